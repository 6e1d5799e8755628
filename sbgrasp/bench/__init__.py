"""Regression benchmarks: suites of quality and speed figures, checked against stored references."""
