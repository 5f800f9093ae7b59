"""The programs on top: the CLI, the launcher, the benchmarks, the health checks. Nothing below imports them."""
