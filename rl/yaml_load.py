"""Turn YAML that a person or the network sent into JSON-able data, within a budget.

A YAML alias repeats a node without repeating its text, so a few hundred bytes of nested aliases (the
"billion laughs" document) stand for billions of nodes. `yaml.safe_load` builds them as shared references in
milliseconds, but whatever comes after it (validation, JSON encoding, a deep copy) walks the expanded tree.
The budget is checked on the parser's event stream before anything is built, counting each alias as the size
of what it repeats, so a refusal costs one linear pass over a text of bounded size.

What comes back is what JSON can say: mapping keys are the text they were written as, a YAML timestamp stays
the string it was written as, and `!!binary` or `!!set` values are refused. Torch-free and server-free:
`rl`, `server` and `canary` all parse YAML through `load_yaml`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

# libyaml's parser is C and far faster; the pure-Python one gives the same events where it is missing.
_BaseLoader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@dataclass(frozen=True)
class YAMLBudget:
    """How much one YAML document may hold; the defaults are far above any run config or logged config."""

    max_bytes: int = 1024 * 1024
    max_depth: int = 64
    max_aliases: int = 1000
    max_nodes: int = 100_000


DEFAULT_BUDGET = YAMLBudget()


class YAMLBudgetError(yaml.YAMLError, ValueError):
    """A YAML document over the budget: `limit` names which one (bytes, depth, aliases, nodes, recursion)."""

    def __init__(self, message: str, *, limit: str, line: int | None = None) -> None:
        super().__init__(message)
        self.limit = limit
        self.line = line


def _where(event: yaml.Event) -> tuple[str, int | None]:
    mark = event.start_mark
    if mark is None:
        return "", None
    return f" (at line {mark.line + 1}, column {mark.column + 1})", mark.line + 1


def check_budget(text: str, budget: YAMLBudget = DEFAULT_BUDGET) -> None:
    """Raise YAMLBudgetError unless `text` fits the budget; YAML syntax errors raise yaml.YAMLError."""
    size = len(text.encode("utf-8", errors="surrogatepass"))
    if size > budget.max_bytes:
        raise YAMLBudgetError(f"the YAML is {size:,} bytes; the limit is {budget.max_bytes:,}", limit="bytes")
    nodes = 0  # expanded: an alias counts as every node it repeats
    aliases = 0
    sizes: dict[str, int] = {}  # anchor -> expanded nodes of the node it names
    open_anchors: set[str] = set()
    stack: list[tuple[str | None, int]] = []  # open collections: (anchor, nodes before it)
    for event in yaml.parse(text, Loader=_BaseLoader):
        if isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > budget.max_aliases:
                where, line = _where(event)
                raise YAMLBudgetError(
                    f"the YAML uses more than {budget.max_aliases:,} aliases{where}",
                    limit="aliases",
                    line=line,
                )
            if event.anchor in open_anchors:
                where, line = _where(event)
                raise YAMLBudgetError(
                    f"alias *{event.anchor} repeats a node inside itself{where}: a config cannot be recursive",
                    limit="recursion",
                    line=line,
                )
            # An unknown anchor is a syntax error the loader reports below.
            nodes += sizes.get(event.anchor or "", 1)
        elif isinstance(event, yaml.ScalarEvent):
            nodes += 1
            if event.anchor:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.CollectionStartEvent):
            if len(stack) >= budget.max_depth:
                where, line = _where(event)
                raise YAMLBudgetError(
                    f"the YAML nests deeper than {budget.max_depth} levels{where}", limit="depth", line=line
                )
            nodes += 1
            stack.append((event.anchor, nodes))
            if event.anchor:
                open_anchors.add(event.anchor)
        elif isinstance(event, yaml.CollectionEndEvent):
            anchor, before = stack.pop()
            if anchor:
                sizes[anchor] = nodes - before + 1
                open_anchors.discard(anchor)
        else:
            continue
        if nodes > budget.max_nodes:
            where, line = _where(event)
            raise YAMLBudgetError(
                f"the YAML expands to more than {budget.max_nodes:,} values{where}"
                + (" through its aliases" if aliases else ""),
                limit="nodes",
                line=line,
            )


class _JSONLoader(_BaseLoader):
    """A safe loader whose results are JSON-able: text keys, timestamps as written, no binary or sets."""

    def construct_mapping(self, node: Node, deep: bool = False) -> dict[str, Any]:
        if not isinstance(node, MappingNode):
            raise ConstructorError(None, None, f"expected a mapping, found {node.id}", node.start_mark)
        self.flatten_mapping(node)  # merge keys (<<: *base)
        mapping: dict[str, Any] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, ScalarNode):
                raise ConstructorError(
                    "while reading a mapping",
                    node.start_mark,
                    "a key must be a plain value, not a list or a mapping",
                    key_node.start_mark,
                )
            mapping[key_node.value] = self.construct_object(value_node, deep=deep)
        return mapping

    def construct_as_written(self, node: Node) -> str:
        return str(self.construct_scalar(node))

    def construct_refused(self, node: Node) -> None:
        raise ConstructorError(
            None, None, f"{node.tag.rsplit(':', 1)[-1]} values have no JSON form", node.start_mark
        )


_JSONLoader.add_constructor("tag:yaml.org,2002:timestamp", _JSONLoader.construct_as_written)
_JSONLoader.add_constructor("tag:yaml.org,2002:binary", _JSONLoader.construct_refused)
_JSONLoader.add_constructor("tag:yaml.org,2002:set", _JSONLoader.construct_refused)


def syntax_error_text(exc: yaml.YAMLError) -> str:
    """A YAML syntax error as a person reads it, naming where: `not valid YAML at line 3, column 7: …`.

    The Submit page (through /ui/parse-config) and the CLI both say it this way.
    """
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None) or str(exc)
    return f"not valid YAML{where}: {problem}"


def load_yaml(text: str, *, budget: YAMLBudget = DEFAULT_BUDGET) -> Any:
    """The JSON-able value of one YAML (or JSON) document; YAMLBudgetError when it is over the budget."""
    check_budget(text, budget)
    return yaml.load(text, Loader=_JSONLoader)  # a safe loader: only plain YAML types


def read_yaml_file(path: str | Path, *, budget: YAMLBudget = DEFAULT_BUDGET) -> Any:
    """Read and load a YAML (or JSON) file, refusing one over the budget before reading all of it."""
    with Path(path).open("rb") as fh:
        raw = fh.read(budget.max_bytes + 1)
    if len(raw) > budget.max_bytes:
        raise YAMLBudgetError(
            f"{Path(path).name} is over {budget.max_bytes:,} bytes, the limit for a YAML file", limit="bytes"
        )
    return load_yaml(raw.decode("utf-8"), budget=budget)


class _PythonDumpLoader(_JSONLoader):
    """A safe loader for what PyYAML's `yaml.dump` writes of Python objects (the RL Zoo's config.yml, args.yml).

    `!!python/object/apply:collections.OrderedDict` over [key, value] pairs becomes a dict; every other Python
    tag becomes None. Nothing is imported or called.
    """


def _python_apply(loader: yaml.SafeLoader, suffix: str, node: Node) -> Any:
    if suffix == "collections.OrderedDict" and isinstance(node, SequenceNode) and node.value:
        pairs = loader.construct_sequence(node.value[0], deep=True)
        return {str(p[0]): p[1] for p in pairs if isinstance(p, list) and len(p) == 2}
    return None


_PythonDumpLoader.add_multi_constructor("tag:yaml.org,2002:python/object/apply:", _python_apply)
_PythonDumpLoader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)


def load_python_dump(text: str, *, budget: YAMLBudget = DEFAULT_BUDGET) -> Any:
    """The JSON-able value of a PyYAML dump of Python objects: OrderedDicts as dicts, other Python tags None."""
    check_budget(text, budget)
    return yaml.load(text, Loader=_PythonDumpLoader)  # a safe loader: no Python tag is run
