"""Server settings: one pydantic-settings class, read from flags or CANARY_* environment variables."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the server can be told: where data lives, how it binds, and its limits."""

    model_config = SettingsConfigDict(env_prefix="CANARY_", extra="ignore")

    data_dir: Path = Field(
        default=Path("canary-data"), description="SQLite file, token and artifacts live here"
    )
    database_url: str | None = Field(default=None, description="default: sqlite:///<data_dir>/canary.db")
    host: str = Field(default="127.0.0.1", description="bind address; loopback unless told otherwise")
    port: int = Field(default=8000, ge=0, le=65535)
    token: str | None = Field(
        default=None, description="API token; generated into <data_dir>/token when unset"
    )
    max_request_bytes: int = Field(default=32 * 1024 * 1024, ge=1, description="bodies over this get 413")
    lease_seconds: float = Field(default=30.0, gt=0, description="how long a claim holds without a heartbeat")
    heartbeat_seconds: float = Field(default=5.0, gt=0, description="how often workers are told to heartbeat")
    max_attempts: int = Field(default=3, ge=1, description="lost leases before a job fails")
    artifact_dir: Path | None = Field(default=None, description="default: <data_dir>/artifacts")
    reaper_interval_s: float = Field(default=2.0, gt=0, description="how often expired leases are reaped")
    webhooks: list[str] = Field(default_factory=list, description="URLs notified of every alert")

    # -- what outsiders can make the server reach or spend (docs/internals.md: "Webhook address policy",
    # "Trusted hosts", "Compare budget", "Viewer lifecycle") --
    webhook_allow_private: bool = Field(
        default=False,
        description="let webhooks post to loopback, link-local and private addresses (off: public ones only)",
    )
    trusted_hosts: list[str] = Field(
        default_factory=list,
        description="Host names the server answers besides localhost, 127.0.0.1, ::1, the bound address "
        "(this machine's name when bound to all interfaces) and the address a request arrived on: the "
        "DNS-rebinding guard; '*.lab.org' for a domain, '*' for any; JSON list in the env",
    )
    compare_max_cost: int = Field(
        default=100_000_000,
        ge=1,
        description="GET /api/compare refuses a bootstrap costing more than this many resamples × runs × "
        "grid points",
    )
    max_viewers: int = Field(default=2, ge=1, description="Rerun web viewers running at once")
    viewer_idle_s: float = Field(
        default=600.0, gt=0, description="a Rerun viewer not opened again for this long is stopped"
    )

    # -- metric ingest and run liveness (docs/internals.md: "Ingest slicing", "Crashed runs") --
    ingest_slice_points: int = Field(
        default=20_000,
        ge=1,
        description="a batch is stored in write transactions of at most this many points, so no other "
        "write (a heartbeat, a claim) waits long behind a big one",
    )
    crashed_after_s: float = Field(
        default=300.0,
        gt=0,
        description="a run logged from a script (no lease) that sends nothing for this long shows as "
        "crashed until it logs again; the SDK sends a keep-alive every 60 s while it has nothing to send",
    )

    # -- metric retention (server/services/retention.py) --
    retention_days: float | None = Field(
        default=None,
        ge=0,
        allow_inf_nan=False,
        description="thin the raw points of runs finished longer ago than this many days to the extremes "
        "and last point of each rollup chunk (reads and rollups unchanged); unset: keep every point",
    )
    retention_interval_s: float = Field(
        default=3600.0, gt=0, description="how often the retention pass runs while retention_days is set"
    )

    # -- what a submitted run config may ask of a worker (docs/internals.md: "Input limits") --
    env_modules: list[str] = Field(
        default_factory=list,
        description="modules (each with its submodules) that a 'module:Env-v0' env id may import, beyond "
        "gymnasium, mani_skill and the Gymnasium plug-ins installed as entry points; JSON list in the env",
    )
    maniskill_asset_check: bool = Field(
        default=True,
        description="refuse at submission a ManiSkill task whose assets are missing from maniskill_asset_dir; "
        "turn off when the workers keep assets this machine cannot see",
    )
    maniskill_asset_dir: Path | None = Field(
        default=None,
        description="the workers' ManiSkill data dir ($MS_ASSET_DIR/data); default: this machine's, checked "
        "only when ManiSkill is installed beside the server (the workers then share its machine)",
    )

    @model_validator(mode="after")
    def _fill_defaults(self) -> Settings:
        self.data_dir = self.data_dir.expanduser()
        if self.database_url is None:
            self.database_url = f"sqlite:///{self.data_dir.resolve() / 'canary.db'}"
        if self.artifact_dir is None:
            self.artifact_dir = self.data_dir / "artifacts"
        self.artifact_dir = self.artifact_dir.expanduser()
        return self

    @property
    def db_url(self) -> str:
        """The database URL, always filled in after validation."""
        assert self.database_url is not None
        return self.database_url

    @property
    def artifacts(self) -> Path:
        """The artifact directory, always filled in after validation."""
        assert self.artifact_dir is not None
        return self.artifact_dir
