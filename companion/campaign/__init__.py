"""Monte Carlo campaigns: a sweep file, seeded random scenarios, one row per run.

`sweep` reads the sweep file and draws scenarios; `outcome` turns a flown run into its
row (the one place that says what success is); `runner` executes runs on a local process
pool or a Dask cluster; `summary` computes the per-variant statistics.
"""
