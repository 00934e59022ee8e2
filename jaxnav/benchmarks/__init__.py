"""Benchmark implementations behind `python -m jaxnav.benchmark`."""
