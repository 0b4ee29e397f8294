"""Request and response bodies of the REST API (pydantic); the OpenAPI document is generated from these."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import Path, Query, Response
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ModelWrapValidatorHandler,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from rl.config import INT64_MAX, MAX_TAG_CHARS, MAX_TAGS, SEED_MAX, FreeFormDict, RunConfig


class APIModel(BaseModel):
    """Base of every response body: reads ORM rows, and writes NaN/±Infinity as the strings the API uses."""

    model_config = ConfigDict(from_attributes=True, ser_json_inf_nan="strings")


class RequestModel(BaseModel):
    """Base of every request body: unknown fields are errors that name the field; types are JSON's, exactly.

    Strict, so a body takes no value its schema does not allow: `false` is not a pid, nor "5" a priority
    (pydantic's lax mode would take both). Integers take AS_JSON_INT, to count as JSON Schema does.
    """

    model_config = ConfigDict(extra="forbid", strict=True)


def _integral_to_int(value: Any) -> Any:
    return int(value) if type(value) is float and value.is_integer() else value


# JSON Schema's integer is any number without a fraction, 5.0 too, which strict pydantic alone would refuse.
# It goes after the Field in an Annotated: before it, pydantic would write ge/le into the schema verbatim.
AS_JSON_INT = BeforeValidator(_integral_to_int)

WorkerId = Field(min_length=1, max_length=200, description="stable id the worker chose (host:pid:uuid)")

# Row ids are Integer columns, 32-bit on PostgreSQL (which answers a larger one with an error, not "none"),
# and steps are 64-bit; a larger number names nothing and is refused (422 naming the field) before it
# reaches the database.
ID_MAX = 2**31 - 1
RowId = Annotated[int, Field(ge=1, le=ID_MAX), AS_JSON_INT]
Step = Annotated[int, Field(ge=0, le=INT64_MAX), AS_JSON_INT]
RunIdPath = Annotated[int, Path(ge=1, le=ID_MAX, description="the run's id")]
JobIdPath = Annotated[int, Path(ge=1, le=ID_MAX, description="the job's id")]
RunIdQuery = Annotated[int | None, Query(ge=1, le=ID_MAX, description="only this run's")]
Offset = Annotated[int, Query(ge=0, le=INT64_MAX)]
PID_MAX = 2**31 - 1  # the pid column is 32-bit; Linux pids stay below 2**22
# A lease a worker asks for: a shorter one (5e-324 s was taken) lapses before any heartbeat could renew it.
MIN_LEASE_S = 1.0


# -- errors -------------------------------------------------------------------------------------------


class ErrorItem(APIModel):
    """One thing wrong with a request: where it is (`loc`, as pydantic names it), what, and its kind."""

    loc: list[str | int]
    msg: str
    type: str
    input: Any = Field(
        default=None, description="the bad value, cut short (objects and lists are not echoed)"
    )


class ErrorOut(APIModel):
    """The body of a refusal: a sentence that says what is wrong."""

    detail: str


class ValidationErrorOut(APIModel):
    """The body of a 422: every bad parameter or field, each named by `loc`."""

    detail: list[ErrorItem]


# What each error status means on this API; a route names the ones it can answer (`errors(404, 422)`), so the
# OpenAPI document lists every status a client can get, each with the body it comes with.
ERROR_STATUSES: dict[int, str] = {
    400: "the Host header names no host this server answers to (trusted_hosts)",
    401: "no bearer token, or not the server's (`Authorization: Bearer <token>`)",
    404: "an id or name that nothing stored has",
    409: "the request does not fit the current state (a lost lease, a job that is not running)",
    413: "the request body is over the server's limit (max_request_bytes)",
    422: "a bad parameter or body field; `loc` names it and `msg` says what is wrong",
    429: "too many at once; Retry-After says when to try again",
    503: "a part of the server this request needs is not available",
}


def errors(*statuses: int, notes: Mapping[int, str] | None = None) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for these error statuses, each with the shared error body; `notes` words one for a route."""
    notes = notes or {}
    return {
        status: {
            "model": ValidationErrorOut if status == 422 else ErrorOut,
            "description": notes.get(status, ERROR_STATUSES[status]),
        }
        for status in statuses
    }


# -- query parameter grammars -------------------------------------------------------------------------


# The white space str.strip() removes, as a regex class in the dialect both Python and JSON Schema read: a
# comma-separated parameter ignores it around each item, so its pattern must say exactly the same.
def _char_class(codes: list[int]) -> str:
    runs: list[list[int]] = []
    for code in codes:
        if runs and code == runs[-1][1] + 1:
            runs[-1][1] = code
        else:
            runs.append([code, code])
    return "[" + "".join(f"\\u{a:04x}" + (f"-\\u{b:04x}" if b > a else "") for a, b in runs) + "]"


_BLANK = _char_class([c for c in range(sys.maxunicode + 1) if chr(c).isspace()])
# Holds something besides white space (unanchored: a pattern is a search).
NOT_BLANK = "[^" + _BLANK[1:]


def decimal_at_most(high: int) -> str:
    """A regex for the decimal numbers 1..high (leading zeros allowed), without lookahead or counting tricks."""
    digits = str(high)
    width = len(digits)
    shorter = f"[1-9][0-9]{{0,{width - 2}}}" if width > 1 else ""
    same_width = []
    for i, d in enumerate(digits):
        low = "1" if i == 0 else "0"
        if d > low:
            rest = f"[0-9]{{{width - i - 1}}}" if i < width - 1 else ""
            same_width.append(f"{digits[:i]}[{low}-{int(d) - 1}]{rest}")
        elif d < low:
            break
    same_width.append(digits)
    return "0*(" + "|".join(filter(None, [shorter, *same_width])) + ")"


def csv_pattern(item: str) -> str:
    """The pattern of a comma-separated parameter: items matching `item`, blanks around them, empty ones skipped."""
    part = f"{_BLANK}*(({item}){_BLANK}*)?"
    return f"^{part}(,{part})*$"


def csv_of(names: Iterable[str]) -> str:
    """csv_pattern for items that are one of `names`."""
    return csv_pattern("|".join(names))


ID_LIST_PATTERN = csv_pattern(decimal_at_most(ID_MAX))


# -- jobs ---------------------------------------------------------------------------------------------


class JobSubmit(RequestModel):
    """POST /api/jobs: one run and one queued job per seed."""

    config: RunConfig
    seeds: list[Annotated[int, Field(ge=0, le=SEED_MAX), AS_JSON_INT]] | None = Field(
        default=None,
        min_length=1,
        max_length=1000,
        description="one run per seed (default: the config's seed)",
        json_schema_extra={"uniqueItems": True},  # _distinct_seeds says which one repeats
    )
    priority: Annotated[int, Field(ge=-1000, le=1000), AS_JSON_INT] = Field(
        default=0, description="higher is claimed first"
    )
    group: str | None = Field(default=None, max_length=200, description="overrides config.group")

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, seeds: list[int] | None) -> list[int] | None:
        if seeds is None:
            return None
        duplicates = sorted({s for s in seeds if seeds.count(s) > 1})
        if duplicates:
            raise ValueError(f"seeds must be distinct, {duplicates[0]} appears twice")
        return seeds


class JobRef(APIModel):
    id: int
    run_id: int
    status: str
    seed: int | None = None
    run_name: str | None = Field(
        default=None, description="the run's name (the config's, else algo-env-sSEED)"
    )


class SubmitWarning(APIModel):
    """Something about a submission worth knowing that did not stop it (e.g. a reward change on resume)."""

    code: str
    message: str
    changed: dict[str, Any] = Field(default_factory=dict)


class JobsSubmitted(APIModel):
    jobs: list[JobRef]
    warnings: list[SubmitWarning] = Field(default_factory=list)


class JobEventOut(APIModel):
    id: int
    from_status: str | None
    to_status: str
    reason: str
    at: datetime
    detail: dict[str, Any]


class JobOut(APIModel):
    """A job as the queue sees it, with the few run fields a queue view shows."""

    id: int
    run_id: int
    status: str
    priority: int
    attempts: int = Field(description="leases lost so far (each one is retried until max_attempts)")
    attempt: int = Field(
        default=1, description="the attempt the job is on, or ended on, from 1 (as the worker logs it)"
    )
    max_attempts: int
    worker_id: str | None
    lease_expires_at: datetime | None
    requested_action: str | None
    rollbacks: int
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    run_name: str | None = None
    algo: str | None = None
    env_id: str | None = None
    seed: int | None = None
    group: str | None = None
    last_step: int | None = None
    total_timesteps: int | None = None


class JobDetail(JobOut):
    """One job with its history and the run's error tail."""

    events: list[JobEventOut]
    error_tail: str | None
    config: dict[str, Any]


class JobList(APIModel):
    jobs: list[JobOut]
    total: int


# -- runs ---------------------------------------------------------------------------------------------


class RunCreate(RequestModel):
    """POST /api/runs: a run logged from outside the queue (the SDK, or an imported log)."""

    project: str = Field(min_length=1, max_length=200)
    name: str | None = Field(default=None, max_length=200)
    group: str | None = Field(default=None, max_length=200)
    config: FreeFormDict = Field(default_factory=dict, description="free-form: whatever the script logs")
    tags: list[str] = Field(default_factory=list, max_length=MAX_TAGS)
    source: Literal["sdk", "import"] = "sdk"

    @field_validator("tags")
    @classmethod
    def _tags_short(cls, tags: list[str]) -> list[str]:
        for index, tag in enumerate(tags):
            if not tag or len(tag) > MAX_TAG_CHARS:
                raise ValueError(f"tag {index} must be 1 to {MAX_TAG_CHARS} characters")
            if any("\ud800" <= char <= "\udfff" for char in tag):
                raise ValueError(f"tag {index} holds a lone UTF-16 surrogate, which is not text")
        return tags


class RunCreated(APIModel):
    id: int


MAX_NOTES_CHARS = 20_000
# A tag holds no comma (the pages edit tags as one comma-separated line) and something besides white space.
# Neither holds a NUL character: PostgreSQL's text cannot, so no backend stores one (the schema says so too).
TAG_PATTERN = "^[^,\\u0000]*[^,\\u0000" + _BLANK[1:] + "[^,\\u0000]*$"
NAME_PATTERN = "^[^\\u0000]*[^\\u0000" + _BLANK[1:] + "[^\\u0000]*$"
NOTES_PATTERN = "^[^\\u0000]*$"


def _no_surrogate(field: str, text: str) -> None:
    if any("\ud800" <= char <= "\udfff" for char in text):
        raise ValueError(f"{field} holds a lone UTF-16 surrogate, which is not text")
    if "\x00" in text:
        raise ValueError(f"{field} holds a NUL character (U+0000), which stored text cannot hold")


class RunPatch(RequestModel):
    """PATCH /api/runs/{id}: rename a run, set its tags, write its notes; a field left out stays as it is."""

    name: str | None = Field(
        default=None,
        max_length=200,
        description="the run's name (surrounding blanks are trimmed); null clears it",
        json_schema_extra={"pattern": NAME_PATTERN},
    )
    tags: list[
        Annotated[str, Field(max_length=MAX_TAG_CHARS, json_schema_extra={"pattern": TAG_PATTERN})]
    ] = Field(
        default_factory=list,
        max_length=MAX_TAGS,
        description="the whole new list (surrounding blanks trimmed, repeats dropped); [] clears it",
    )
    notes: str | None = Field(
        default=None,
        max_length=MAX_NOTES_CHARS,
        description="free text; null or empty clears it",
        json_schema_extra={"pattern": NOTES_PATTERN},
    )

    @model_validator(mode="wrap")
    @classmethod
    def _name_unknown_fields(cls, data: Any, handler: ModelWrapValidatorHandler[RunPatch]) -> RunPatch:
        """An unknown field is named with the fields that can be edited (pydantic says only "Extra inputs")."""
        try:
            return handler(data)
        except ValidationError as exc:
            unknown = [e for e in exc.errors(include_url=False) if e["type"] == "extra_forbidden"]
            if not unknown:
                raise
            *others, last = cls.model_fields
            editable = f"{', '.join(others)} and {last}"
            raise ValidationError.from_exception_data(
                exc.title,
                [
                    InitErrorDetails(
                        type=PydanticCustomError(
                            "extra_forbidden",
                            f"unknown field '{e['loc'][-1]}': a run's {editable} can be edited",
                        ),
                        loc=tuple(e["loc"]),
                        input=e.get("input"),
                    )
                    for e in unknown
                ],
            ) from None

    @field_validator("name")
    @classmethod
    def _name_not_blank(cls, name: str | None) -> str | None:
        if name is None:
            return None
        _no_surrogate("name", name)
        if not name.strip():
            raise ValueError("name must not be empty (send null to clear it)")
        return name.strip()

    @field_validator("notes")
    @classmethod
    def _notes_storable(cls, notes: str | None) -> str | None:
        if notes is not None:
            _no_surrogate("notes", notes)
        return notes

    @field_validator("tags")
    @classmethod
    def _tags_are_labels(cls, tags: list[str]) -> list[str]:
        kept: list[str] = []
        for index, tag in enumerate(tags):
            _no_surrogate(f"tag {index}", tag)
            if "," in tag:
                raise ValueError(f"tag {index} ({tag[:40]!r}) holds a comma; give each tag as its own item")
            if not tag.strip():
                raise ValueError(f"tag {index} is empty or only white space")
            if tag.strip() not in kept:
                kept.append(tag.strip())
        return kept

    @field_validator("notes")
    @classmethod
    def _notes_text(cls, notes: str | None) -> str | None:
        if notes is not None:
            _no_surrogate("notes", notes)
        return notes or None


class RunFinish(RequestModel):
    """POST /api/runs/{id}/finish: the final status and summary of an SDK run."""

    status: Literal["succeeded", "stopped", "failed", "cancelled"] = Field(
        default="succeeded", description="stopped: ended early on purpose (e.g. an early-stopping rule)"
    )
    summary: FreeFormDict | None = None
    error: str | None = Field(default=None, description="what went wrong, for a failed run")


class RunOut(APIModel):
    """A run with its config, progress, summary, alert count and latest key metrics."""

    id: int
    project: str
    name: str | None
    group: str | None
    tags: list[str]
    config: dict[str, Any]
    algo: str | None
    env_id: str | None
    seed: int | None
    status: str
    source: str
    total_timesteps: int | None
    last_step: int | None
    progress: float | None
    summary: dict[str, Any]
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    last_seen_at: datetime | None = Field(
        default=None, description="when the run last sent anything; a silent script's run shows as crashed"
    )
    error_tail: str | None
    notes: str | None = Field(default=None, description="what a person wrote about the run")
    alerts_count: int
    latest: dict[str, Any]
    job_id: int | None


class RunList(APIModel):
    runs: list[RunOut]
    total: int


class ProjectOut(APIModel):
    name: str
    runs: int = Field(description="how many runs the project holds")


class ProjectList(APIModel):
    projects: list[ProjectOut]


# -- configs ------------------------------------------------------------------------------------------


class ConfigSummary(APIModel):
    """A config file as the Submit page lists it."""

    name: str
    algo: str | None
    env_id: str | None
    description: str = Field(description="the comment the file opens with")


class ConfigList(APIModel):
    configs: list[ConfigSummary]


class ConfigFile(ConfigSummary):
    """One config file: its text as written and the mapping it holds."""

    text: str
    config: dict[str, Any]


# -- workers ------------------------------------------------------------------------------------------


class ClaimRequest(RequestModel):
    worker_id: str = WorkerId
    name: str | None = Field(default=None, max_length=200)
    host: str | None = Field(default=None, max_length=200)
    pid: Annotated[int, Field(ge=0, le=PID_MAX), AS_JSON_INT] | None = None
    lease_seconds: float | None = Field(
        default=None,
        ge=MIN_LEASE_S,
        le=3600,
        description="the lease this claim grants; default: the server's",
    )


class ResumeOut(APIModel):
    checkpoint_id: int
    path: str
    step: int


class ClaimedJob(APIModel):
    id: int
    run_id: int
    attempt: int
    config: dict[str, Any]
    lease_expires_at: datetime
    heartbeat_seconds: float
    resume: ResumeOut | None
    artifact_dir: str


class ClaimOut(APIModel):
    job: ClaimedJob


class HeartbeatRequest(RequestModel):
    worker_id: str = WorkerId
    job_id: RowId
    step: Step | None = None
    lease_seconds: float | None = Field(
        default=None,
        ge=MIN_LEASE_S,
        le=3600,
        description="the lease this renewal grants; default: the server's",
    )


class HeartbeatOut(APIModel):
    action: Literal["continue", "cancel", "stop", "rollback"]
    lease_expires_at: datetime
    rollback_to: ResumeOut | None = None
    record_next_eval: bool = False


class CompleteRequest(RequestModel):
    worker_id: str = WorkerId
    status: Literal["succeeded", "stopped", "failed", "cancelled"]
    error: str | None = None
    summary: FreeFormDict | None = None


class ReleaseRequest(RequestModel):
    worker_id: str = WorkerId
    reason: str = Field(default="released", max_length=200)


class WorkerOut(APIModel):
    id: str
    name: str | None
    host: str | None
    pid: int | None
    started_at: datetime
    last_heartbeat: datetime
    current_job_id: int | None
    alive: bool


# -- checkpoints and alerts ---------------------------------------------------------------------------


class CheckpointCreate(RequestModel):
    step: Step
    path: str = Field(min_length=1, max_length=4000)
    metrics: FreeFormDict = Field(default_factory=dict)
    healthy: bool = True


class CheckpointCreated(APIModel):
    id: int
    deleted: list[int] = Field(default_factory=list, description="checkpoints retention removed just now")


class CheckpointOut(APIModel):
    id: int
    run_id: int
    step: int
    path: str
    metrics: dict[str, Any]
    healthy: bool
    created_at: datetime
    deleted_at: datetime | None
    kept_reason: str | None


class AlertOut(APIModel):
    id: int
    run_id: int
    signature: str
    severity: str
    onset_step: int
    detected_step: int
    evidence: dict[str, Any]
    advice: str
    created_at: datetime
    updated_at: datetime | None = None
    run_name: str | None = None
    key: str | None = Field(default=None, description="the metric that tripped the detector")
    infrastructure: bool = False


def json_response(body: APIModel | list[APIModel], *, status_code: int = 200) -> Response:
    """Serialize response models with their own config, so NaN/±Infinity anywhere (even in free-form dicts) become strings.

    FastAPI's fast path serializes a declared return type through a TypeAdapter whose config wins for values
    typed Any, writing non-finite numbers as null; summaries and metrics must keep saying "NaN".
    """
    if isinstance(body, list):
        content = b"[" + b",".join(item.model_dump_json().encode() for item in body) + b"]"
    else:
        content = body.model_dump_json().encode()
    return Response(content=content, status_code=status_code, media_type="application/json")
