"""Benchmarks of ppaftc: ``python -m benchmarks``.

``benchmarks.core`` measures the controller steps and the sweep; optional
modules ``benchmarks.firmware`` and ``benchmarks.hil`` add their own rows by
exposing ``collect() -> list[tuple[str, float | None, str]]`` (figure, value,
unit; value None = not available).  Results and the machine: docs/benchmarks.md.
"""
