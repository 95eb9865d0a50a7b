"""jaxcal benchmarks: ``python -m bench`` runs every ``bench_*.py`` (timings are ratios against
baselines measured in the same run; nothing here is a test)."""
