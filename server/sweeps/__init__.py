"""Sweeps: many configs × seeds in one submission, searched and pruned by Optuna, its trials ordinary jobs.

The pieces, lowest first:
- `tables`: the sweep, its points (one Optuna trial each) and its trials (one Canary run and job per seed).
- `study`: where the Optuna study lives (its own SQLite file, or its own PostgreSQL schema), and the
  samplers, pruners and distributions the spec asks for.
- `scoring`: a trial's score and a point's mean with its t interval, from the stored metric series.
- `driver`: the one loop that advances every running sweep (ask Optuna, queue jobs, tell Optuna), and the
  after-store hook that reports rungs to the pruner and stops the trials it prunes.
`server.services.sweeps` answers the API from these; `server.routers.sweeps` is the HTTP edge.
"""
