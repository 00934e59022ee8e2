"""Benchmark implementations behind `python -m jaxnav.benchmark`.

Each module is one command: it defines its absl flags when it is imported, so a process
imports one of them (`jaxnav.benchmark` does; the tests run them as subprocesses).
"""
