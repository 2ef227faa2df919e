"""Benchmarks: speed of each stage beside a reference measured in the same run."""
