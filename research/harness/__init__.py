"""Running runs: run specs, one run, many runs (local processes or Ray tasks), data files, parts, the registry."""
