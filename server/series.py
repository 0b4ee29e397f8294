"""Series reads as the benchmarks outside the server import them: a re-export of `server.metrics.series`."""

from __future__ import annotations

from server.metrics.series import read_series, series_view

__all__ = ["read_series", "series_view"]
