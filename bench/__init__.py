"""Shipped suites (``bench/suites/*.toml``) and speed benchmarks (``bench/bench_*.py``)."""
