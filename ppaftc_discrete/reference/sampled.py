"""A sampled reference: (t, y) samples, from a CSV file, through a C2 cubic spline.

scipy's ``CubicSpline``: an interpolating cubic spline is C2, so y_d'' is
continuous, and its named end conditions say something physical
("clamped": the trajectory starts and ends at rest, so the holds before the
first and after the last sample join it with a continuous velocity).  Before
the first sample the reference holds the first value, after the last the last
value, with zero derivatives.
"""
from __future__ import annotations

import bisect
import csv
import functools
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputFileError, ParameterError
from ..validation import decode_utf8, read_regular_file

MAX_CSV_BYTES = 64 << 20     # a sampled trajectory: millions of samples at most

BOUNDARIES = ("not-a-knot", "clamped", "natural")
# The fewest samples for which a not-a-knot spline is a true cubic.
MIN_SAMPLES = 4


@dataclass(frozen=True)
class CsvReference:
    # The samples are left out of the hash: the loop evaluates once per sample
    # through an lru_cache, and hashing 10^4 floats each time would dominate it.
    times: tuple[float, ...] = field(hash=False)
    values: tuple[float, ...] = field(hash=False)
    boundary: str = "not-a-knot"
    source: str = "<samples>"  # shown in messages

    def __post_init__(self) -> None:
        check_samples(self.times, self.values, self.source)
        if self.boundary not in BOUNDARIES:
            raise ParameterError(f"reference.boundary must be one of {', '.join(BOUNDARIES)}, "
                                 f"got {self.boundary!r}")


def check_samples(times, values, where: str, lines=None) -> None:
    """Raise a one-line ParameterError for samples a spline cannot take.

    ``lines[i]`` is the file line of sample i, for the message (else "sample i").
    """
    def at(i: int) -> str:
        return f"{where} line {lines[i]}" if lines is not None else f"{where} sample {i + 1}"

    if len(times) != len(values):
        raise ParameterError(f"{where}: {len(times)} times but {len(values)} values")
    if len(times) < MIN_SAMPLES:
        raise ParameterError(f"{where}: {len(times)} samples; a cubic spline needs at least "
                             f"{MIN_SAMPLES}")
    for i, (t, y) in enumerate(zip(times, values)):
        if not (math.isfinite(t) and math.isfinite(y)):
            raise ParameterError(f"{at(i)}: t and y must be finite, got t = {t}, y = {y}")
        if i and t <= times[i - 1]:
            raise ParameterError(f"{at(i)}: t must increase, got {t} after {times[i - 1]}")


def load_csv_reference(path: Path, boundary: str = "not-a-knot") -> CsvReference:
    """Read columns t [s], y [rad]; an optional header row, blank and '#' lines skipped."""
    try:    # a regular file of bounded size only (never a FIFO or a device)
        text = decode_utf8(read_regular_file(path, "reference.file", MAX_CSV_BYTES), path,
                           "reference.file")
    except InputFileError as exc:
        raise ParameterError(str(exc)) from None
    times: list[float] = []
    values: list[float] = []
    lines: list[int] = []
    first_row = True
    reader = csv.reader(io.StringIO(text))
    for row in reader:
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if len(cells) != 2:
            raise ParameterError(f"{path} line {reader.line_num}: expected 2 columns (t, y), "
                                 f"found {len(cells)}")
        try:
            t, y = float(cells[0]), float(cells[1])
        except ValueError:
            if first_row:  # a header
                first_row = False
                continue
            raise ParameterError(f"{path} line {reader.line_num}: not a number: "
                                 f"{','.join(cells)}") from None
        first_row = False
        times.append(t)
        values.append(y)
        lines.append(reader.line_num)
    check_samples(times, values, str(path), lines)
    return CsvReference(tuple(times), tuple(values), boundary, str(path))


@functools.lru_cache(maxsize=16)
def _pieces(cfg: CsvReference) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
    """Knots and per-interval cubic coefficients (highest power first), once per config."""
    # imported here: scipy.interpolate is a third of every HIL node's imports,
    # and only sampled references use it
    from scipy.interpolate import CubicSpline
    spline = CubicSpline(np.array(cfg.times), np.array(cfg.values), bc_type=cfg.boundary)
    return tuple(spline.x.tolist()), tuple(tuple(c) for c in spline.c.T.tolist())


def csv_at(cfg: CsvReference, t: float) -> tuple[float, float, float]:
    knots, coeffs = _pieces(cfg)
    if t < knots[0]:
        return cfg.values[0], 0.0, 0.0
    if t > knots[-1]:
        return cfg.values[-1], 0.0, 0.0
    # Horner on the piece: a scalar call of scipy's PPoly costs ~20 us, this ~1 us.
    i = min(bisect.bisect_right(knots, t) - 1, len(coeffs) - 1)
    c3, c2, c1, c0 = coeffs[i]
    d = t - knots[i]
    return ((c3 * d + c2) * d + c1) * d + c0, (3.0 * c3 * d + 2.0 * c2) * d + c1, 6.0 * c3 * d + 2.0 * c2


def csv_peaks(cfg: CsvReference) -> tuple[float, float]:
    """max |y_d'| and max |y_d''| of the spline (exact: y_d' is quadratic and y_d'' linear
    on each piece)."""
    knots, coeffs = _pieces(cfg)
    x, c = np.array(knots), np.array(coeffs)
    h = np.diff(x)
    c3, c2, c1 = c[:, 0], c[:, 1], c[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(c3 != 0.0, -c2 / (3.0 * c3), 0.0)
    vertex = np.clip(vertex, 0.0, h)
    speed = [np.abs((3.0 * c3 * d + 2.0 * c2) * d + c1) for d in (0.0, h, vertex)]
    accel = [np.abs(6.0 * c3 * d + 2.0 * c2) for d in (0.0, h)]
    return float(np.max(speed)), float(np.max(accel))
