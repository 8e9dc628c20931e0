"""Benchmarks: each prints medians and ratios; none is a test (tests never assert times)."""
