"""``ppaftc hil decode LOG`` and ``ppaftc hil plot LOG``: read a python-can log
with the project's DBC."""
from __future__ import annotations

import logging
import struct
import sys
import zlib
from pathlib import Path
from typing import NamedTuple

import can
import numpy as np

from ppaftc.discrete.errors import InputFileError

from . import protocol as P
from .secoc import VERDICTS, FreshnessWindow, RecordingVerifier, SessionKey, is_secured

# What python-can's readers raise on a file that is not of their format.
_READER_ERRORS = (ValueError, struct.error, zlib.error, EOFError, IndexError, KeyError,
                  can.CanError, can.io.blf.BLFParseError)


class _ParseFailures(logging.Handler):
    """Collects the lines a reader skips with a warning (the TRC reader does)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def log_messages(log: Path, absolute_time: bool = False):
    """The frames of a python-can log (its format from the suffix); a file that
    is not of that format, or holds no frame, is an ``InputFileError``.
    ``absolute_time``: timestamps as seconds since the epoch where the format
    keeps them (an ASC log's are relative to its header's date otherwise)."""
    failures, logger = _ParseFailures(), logging.getLogger("can.io")
    logger.addHandler(failures)
    propagate, logger.propagate = logger.propagate, False   # counted, not printed
    what = f"{log} is not a valid {Path(log).suffix or 'suffix-less'} CAN log"
    options = {"relative_timestamp": False} if absolute_time and _is_asc(log) else {}
    count = 0
    try:
        with can.LogReader(str(log), **options) as reader:
            for msg in reader:
                count += 1
                yield msg
    except _READER_ERRORS as exc:
        raise InputFileError(f"{what}: {type(exc).__name__}: {exc}") from None
    finally:
        logger.removeHandler(failures)
        logger.propagate = propagate
    if failures.messages:
        raise InputFileError(f"{what}: {len(failures.messages)} unreadable line(s), the first: "
                             f"{failures.messages[0]}")
    if count == 0:
        raise InputFileError(f"{what}: it holds no CAN frame")


def _is_asc(log: Path) -> bool:
    suffixes = [s.lower() for s in Path(log).suffixes]
    return bool(suffixes) and (suffixes[-1] == ".asc" or suffixes[-2:-1] == [".asc"])


def decoded_frames(log: Path, dbc: Path | None = None):
    """(message, Frame or the reason it is refused) for every frame of the log
    (authenticated frames: the payload, MAC not checked)."""
    proto = P.load_protocol(dbc)
    for msg in log_messages(log):
        yield msg, P.decode_logged(proto, msg)


# A timestamp before 2001 is not seconds since the epoch: a log of relative times.
_EPOCH_2001 = 978_307_200
# The column of each verdict in ``hil decode``; without a key, secured frames are unchecked.
MAC_MARKS = {"ok": "MAC-ok", "bad_mac": "MAC-BAD", "stale": "MAC-STALE",
             "not_authenticated": "NO-MAC", None: "MAC-unchecked"}


def verified_frames(log: Path, key: SessionKey, dbc: Path | None = None,
                    window: FreshnessWindow | None = None):
    """(message, verdict, Frame or reason) for every frame of the log, its MAC
    checked under ``key`` (``secoc.RecordingVerifier``); the log needs absolute
    timestamps, from which the freshness values are rebuilt."""
    proto, verifier = P.load_protocol(dbc), RecordingVerifier(key, window)
    for msg in log_messages(log, absolute_time=True):
        if msg.timestamp < _EPOCH_2001:
            raise InputFileError(f"{log} has relative timestamps ({msg.timestamp:g} s): the "
                                 f"MACs cannot be checked without the time of each frame")
        yield msg, verifier.check(msg), P.decode_logged(proto, msg)


def print_decoded(log: Path, dbc: Path | None = None, limit: int | None = None,
                  key: SessionKey | None = None, drop_unverified: bool = False,
                  window: FreshnessWindow | None = None) -> int:
    """Every frame of the log with its MAC verdict (``MAC_MARKS``) and its signals;
    the counts by verdict on stderr.  Without ``key`` the MACs are not checked and
    the output says so; ``drop_unverified`` (with a key) prints only the frames
    whose MAC is ``ok``."""
    if key is None:
        frames = ((msg, None if is_secured(msg, bytes(msg.data)) else "not_authenticated", f)
                  for msg, f in decoded_frames(log, dbc))
    else:
        frames = verified_frames(log, key, dbc, window)
    counts = dict.fromkeys((*VERDICTS, None), 0)
    printed = examined = 0
    for msg, verdict, frame in frames:
        if limit is not None and printed >= limit:
            break
        examined += 1
        counts[verdict] += 1
        if drop_unverified and verdict != "ok":
            continue
        printed += 1
        mark = MAC_MARKS[verdict]
        if isinstance(frame, str):
            print(f"{msg.timestamp:14.6f} {msg.arbitration_id:03X} {mark:<13} REJECTED ({frame}) "
                  f"{bytes(msg.data).hex(' ')}")
            continue
        signals = " ".join(f"{k.split('_', 1)[1]}={_fmt(v)}" for k, v in frame.signals.items())
        print(f"{msg.timestamp:14.6f} {frame.frame_id:03X} {mark:<13} {frame.name:<10} {signals}")
    scope = f"the first {examined} frames" if limit is not None and printed >= limit \
        else f"{examined} frames"
    if key is None:
        print(f"hil decode: MACs NOT checked (no --key-file): {scope}, {counts[None]} "
              f"authenticated shown as MAC-unchecked, {counts['not_authenticated']} not "
              f"authenticated", file=sys.stderr)
    else:
        dropped = f"; {examined - printed} not printed (--unverified drop)" if drop_unverified else ""
        print(f"hil decode: {scope}, MACs checked: ok {counts['ok']}, bad MAC "
              f"{counts['bad_mac']}, stale (replayed) {counts['stale']}, not authenticated "
              f"{counts['not_authenticated']}{dropped}", file=sys.stderr)
    return 0


def _fmt(value) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


class Series(NamedTuple):
    """One signal of a log: step numbers, values, and their unit."""

    k: np.ndarray
    values: np.ndarray
    unit: str


def _sensor_value(frame: P.Frame, count_rad: float) -> tuple[float, str]:
    """y of a Sensor frame: its angle, or its encoder count (in rad if one count of
    ``count_rad`` rad is given, else in counts)."""
    if int(frame.signals["Sensor_Kind"]) != P.SENSOR_COUNT:
        return P.sensor_reading(frame, 0.0), "rad"
    if count_rad > 0.0:
        return P.sensor_reading(frame, count_rad), "rad"
    return frame.signals["Sensor_Count"], "counts"


def log_series(log: Path, dbc: Path | None = None, count_rad: float = 0.0) -> dict[str, Series]:
    """Step numbers and values of y (sensor), v (command) and z1 (telemetry).

    y is in rad, or in counts where the frames carry an encoder's count and
    ``count_rad`` (one count in rad) is not given."""
    series = {name: ([], []) for name in ("y", "v", "z1")}
    units = {"y": "rad", "v": "V", "z1": ""}
    keys = {"Sensor": ("y", "Sensor_Seq", None),
            "Command": ("v", "Command_Seq", "Command_Voltage"),
            "TelemError": ("z1", "TelemError_Seq", "TelemError_Z1")}
    # a log may start anywhere in the 16-bit sequence (a recording joined mid-run):
    # each stream's first frame is its own step number, the rest unwrap near the last
    near: dict[str, int | None] = {name: None for name in series}
    for _, frame in decoded_frames(log, dbc):
        if isinstance(frame, str) or frame.name not in keys:
            continue
        name, seq_key, value_key = keys[frame.name]
        if value_key is None:
            value, units[name] = _sensor_value(frame, count_rad)
        else:
            value = frame.signals[value_key]
        seq = int(frame.signals[seq_key])
        k = seq if near[name] is None else P.unwrap_seq(seq, near[name])
        near[name] = k
        series[name][0].append(k)
        series[name][1].append(value)
    return {name: Series(np.array(k), np.array(v), units[name])
            for name, (k, v) in series.items()}


def _with_gaps(k: np.ndarray, values: np.ndarray):
    """NaN where frames are missing, so that an outage shows as a gap, not a line."""
    if k.size < 3:
        return k, values
    step = np.median(np.diff(k))          # 1 for y and v, the telemetry interval for z1
    breaks = np.flatnonzero(np.diff(k) > 2 * step) + 1
    return (np.insert(k.astype(float), breaks, np.nan),
            np.insert(values.astype(float), breaks, np.nan))


def plot_log(log: Path, out: Path, dbc: Path | None = None, fs_hz: float = 1000.0,
             count_rad: float = 0.0) -> Path:
    from ppaftc.discrete.plotting import save_figure  # selects the non-interactive backend

    import matplotlib.pyplot as plt
    series = log_series(log, dbc, count_rad)
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    labels = {"y": f"y [{series['y'].unit}] (Sensor)", "v": "v [V] (Command)",
              "z1": "z1 = mu e (TelemError)"}
    for ax, name in zip(axes, ("y", "v", "z1")):
        k, values = _with_gaps(*series[name][:2])
        ax.plot(k / fs_hz, values, lw=0.8)
        ax.set_ylabel(labels[name])
        ax.grid(alpha=0.3)
    k, v, _ = series["v"]
    late = v[k / fs_hz >= 0.1] if k.size else v
    if late.size:
        peak = float(np.max(np.abs(late))) or 1.0
        axes[1].set_ylim(-1.1 * peak, 1.1 * peak)
    z1 = series["z1"][1]
    reach = max(1.0, float(np.max(np.abs(z1)))) if z1.size else 1.0
    axes[2].set_ylim(-1.05 * reach, 1.05 * reach)       # |z1| < 1 is the funnel
    for bound in (-1.0, 1.0):
        axes[2].axhline(bound, color="k", ls="--", lw=0.6)
    axes[2].set_xlabel(f"sample time k / fs [s] (fs = {fs_hz:g} Hz)")
    return save_figure(fig, out, f"CAN log {Path(log).name}", dpi=120)
