"""Benchmark scripts (they print figures; tests check correctness)."""
