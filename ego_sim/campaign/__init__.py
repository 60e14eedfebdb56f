"""Monte Carlo campaigns: TOML specs, the runner, and where episodes run (local processes, Dask)."""
