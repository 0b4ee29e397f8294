"""Metric ingest as the benchmarks and tests outside the server import it: a re-export of `server.metrics`.

The code lives in `server.metrics.batch` (decoding and validation) and `server.metrics.store` (storing,
with the caller's after-store hooks); the server itself imports those modules.
"""

from __future__ import annotations

from server.metrics.batch import KEY_PATTERN, MAX_KEY_LENGTH, MAX_STEP, Batch, parse_batch, validate_batch
from server.metrics.store import AfterStore, SeriesBatch, store_batch, store_in_slices

__all__ = [
    "KEY_PATTERN",
    "MAX_KEY_LENGTH",
    "MAX_STEP",
    "AfterStore",
    "Batch",
    "SeriesBatch",
    "parse_batch",
    "store_batch",
    "store_in_slices",
    "validate_batch",
]
