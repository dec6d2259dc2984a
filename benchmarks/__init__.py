"""Benchmarks: not tests. Each ``bench_*.py`` prints ratios measured side by side in one run.

Run one with ``.venv/bin/python -m benchmarks.bench_<name>``, or all with ``make bench``.
The latest figures, with the machine they ran on, are kept in ``BENCHMARKS.md``.
"""
