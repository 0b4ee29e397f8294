"""All metric SQL: batches decoded, points stored with their rollups and summaries, and series read back.

The rooms, lowest first, each importing only from those before it:

- `batch`: decode and validate a columnar batch (no database),
- `dialect`: the one placeholder shim and multi-row VALUES for raw SQL on SQLite and PostgreSQL,
- `points`: the metric_points table (upsert, COPY, reads),
- `rollups`: chunk summaries at several resolutions (metric_rollups),
- `summaries`: one summary row per series (metric_keys),
- `store`: `store_batch` / `store_in_slices`, which keep all of the above and then call the caller's
  after-store hooks in the same transaction,
- `series`: one series read for the API, raw or downsampled; keys and latest values,
- `compare_reads`: many series read compactly for a comparison, cached.

Nothing here knows of HTTP, the queue or the collapse detectors; the routers and services call in.
"""
