"""Every YAML parse (CLI, API, pages) runs within a budget, and the page's parser needs the write token.

Issue 12, item 1: a 329-byte nested-alias document sent to `POST /ui/parse-config` made the server answer a
47 MB body after 10 s, unauthenticated, while every other request waited. The budget refuses it from the
parser's event stream, before anything is built.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from fastapi.testclient import TestClient

from canary.commands.import_logs import Source, find_config
from canary.commands.submit import read_config
from canary.errors import CanaryError
from rl.config import load_config
from rl.yaml_load import YAMLBudget, YAMLBudgetError, check_budget, load_yaml, read_yaml_file

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """The classic "billion laughs": each level repeats the one before `width` times (width**levels strings)."""
    lines = ["a0: &a0 [" + ", ".join(['"lol"'] * width) + "]"]
    for level in range(1, levels):
        lines.append(f"a{level}: &a{level} [" + ", ".join([f"*a{level - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_before_it_is_built() -> None:
    bomb = alias_bomb()
    assert len(bomb) < 600
    with pytest.raises(YAMLBudgetError) as info:
        load_yaml(bomb)
    assert info.value.limit == "nodes"
    assert "through its aliases" in str(info.value)
    assert info.value.line is not None


@pytest.mark.parametrize(
    ("text", "limit"),
    [
        ("a: &a [1, *a]\n", "recursion"),
        ("x: " + "[" * 65 + "]" * 65 + "\n", "depth"),
        ("x: " + "a" * 2000 + "\n", "bytes"),
        ("base: &b 1\nlist: [" + ", ".join(["*b"] * 11) + "]\n", "aliases"),
        ("list: [" + ", ".join(str(i) for i in range(200)) + "]\n", "nodes"),
    ],
)
def test_each_limit_of_the_budget_is_enforced_and_named(text: str, limit: str) -> None:
    budget = YAMLBudget(max_bytes=1000, max_depth=64, max_aliases=10, max_nodes=150)
    with pytest.raises(YAMLBudgetError) as info:
        check_budget(text, budget)
    assert info.value.limit == limit, str(info.value)


def test_ordinary_yaml_with_anchors_and_merge_keys_loads_as_before() -> None:
    text = "base: &base {batch_size: 256, gamma: 0.99}\nsac:\n  <<: *base\n  batch_size: 512\ntags: [a, b]\n"
    assert load_yaml(text) == yaml.safe_load(text)
    for path in sorted(CONFIGS.glob("*.yaml")):
        assert read_yaml_file(path) == yaml.safe_load(path.read_text()), path.name


def test_what_comes_back_is_json_able() -> None:
    assert load_yaml("name: 2024-01-02\n1: one\ntrue: yes\n") == {
        "name": "2024-01-02",
        "1": "one",
        "true": True,
    }
    for text in ("a: !!binary aGVsbG8=\n", "a: !!set {x}\n", "? [a, b]\n: 1\n"):
        with pytest.raises(yaml.YAMLError):
            load_yaml(text)


def test_a_file_over_the_byte_limit_is_refused_without_reading_it_all(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    big.write_text("x: 1\n" * 300_000)  # 1.5 MB
    with pytest.raises(YAMLBudgetError, match="over 1,048,576 bytes"):
        read_yaml_file(big)


def test_parse_config_needs_the_write_token(client: TestClient) -> None:
    r = client.post("/ui/parse-config", json={"text": "algo: sac\n"})
    assert r.status_code == 401
    r = client.post(
        "/ui/parse-config", json={"text": "algo: sac\n"}, headers={"Authorization": "Bearer nope"}
    )
    assert r.status_code in (401, 403)


def test_parse_config_refuses_an_alias_bomb_naming_the_text(
    client: TestClient, auth_headers: dict[str, str]
) -> None:
    r = client.post("/ui/parse-config", json={"text": alias_bomb()}, headers=auth_headers)
    assert r.status_code == 422, r.text[:300]
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body", "text"]
    assert "too much YAML" in err["msg"]
    assert len(r.content) < 2000


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("algo: sac\nname: 2024-01-02\n", {"algo": "sac", "name": "2024-01-02"}),
        ("algo: sac\nenv: !!set {a}\n", None),
    ],
)
def test_parse_config_answers_json_or_a_422_never_a_500(
    client: TestClient, auth_headers: dict[str, str], text: str, expected: dict[str, Any] | None
) -> None:
    r = client.post("/ui/parse-config", json={"text": text}, headers=auth_headers)
    if expected is None:
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"] == ["body", "text"], r.text
    else:
        assert r.status_code == 200
        assert r.json() == expected


def test_the_cli_refuses_an_alias_bomb_config(tmp_path: Path) -> None:
    path = tmp_path / "bomb.yaml"
    path.write_text(alias_bomb())
    with pytest.raises(CanaryError, match="too much YAML for a run config"):
        read_config(str(path))
    with pytest.raises(YAMLBudgetError):
        load_config(path)


def test_import_ignores_an_alias_bomb_config_beside_a_log(tmp_path: Path, capsys: Any) -> None:
    log = tmp_path / "run" / "progress.csv"
    log.parent.mkdir()
    log.write_text("step,wall_time,key,value\n1,1.0,train/return,1.0\n")
    (log.parent / "config.yaml").write_text(alias_bomb())
    assert find_config(Source("csv", log, "run")) == {}
    assert "not a readable config" in capsys.readouterr().err
