"""Benchmarks: speed and memory claims are measured here, not in tests."""
