"""The compiled integer kernel, driven from Python: the one integer implementation.

``kernel_for(cfg)`` exports the C kernel for ``cfg`` (the same files that
``ppaftc export`` writes), compiles it with the host C compiler into a shared
library, and loads it through ctypes.  A library is compiled once per distinct
source text and cached on disk (``PPAFTC_CACHE_DIR``, else
``$XDG_CACHE_HOME/ppaftc``, else ``~/.cache/ppaftc``), so a second process
loads it without compiling.  Without a C compiler the fixed-point arithmetic is
unavailable and says so in one line.

The ``Arithmetic`` ``FIXED`` runs it in the closed loop: one controller per
step call, or N at once (``ppaftc_step_many``) for the vectorised sweep.
Floats appear only at the boundary: y and the reference are quantised as an
ADC delivers them (Q7.24), v is read back like a DAC (Q19.12).
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ppaftc.discrete.arithmetic import Arithmetic, Telemetry
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.errors import ParameterError

from .coefficients import F, to_q
from .export import TABLES_SOURCE_NAME, kernel_source, run_recording, write_controller_files
from .layout import DIAGNOSTIC_FIELDS, INPUT_FIELDS, OUTPUT_FIELDS, STATE_FIELDS, names
from .qmath import INT32_MAX

CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2")
HOST_FLAGS = (*CFLAGS, "-fPIC", "-shared", "-DPPAFTC_DIAGNOSTICS")
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror")
HOST_SOURCE_NAME = "ppaftc_host.c"


def _struct(name: str, fields) -> type[ctypes.Structure]:
    return type(name, (ctypes.Structure,), {"_fields_": [(f, ctypes.c_int32) for f in fields]})


CState = _struct("CState", names(STATE_FIELDS))
CInput = _struct("CInput", names(INPUT_FIELDS))
COutput = _struct("COutput", (*names(OUTPUT_FIELDS), *names(DIAGNOSTIC_FIELDS)))
STATE_DTYPE = np.dtype([(f, np.int32) for f in names(STATE_FIELDS)])
INPUT_DTYPE = np.dtype([(f, np.int32) for f in names(INPUT_FIELDS)])
OUTPUT_DTYPE = np.dtype([(f, np.int32) for f in (*names(OUTPUT_FIELDS),
                                                  *names(DIAGNOSTIC_FIELDS))])


def host_compiler() -> str | None:
    return shutil.which("gcc") or shutil.which("cc")


def cache_dir() -> Path:
    if os.environ.get("PPAFTC_CACHE_DIR"):
        return Path(os.environ["PPAFTC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ppaftc"


def build_shared(cfg: ControllerConfig, workdir: Path) -> Path:
    """Export the kernel for ``cfg`` into workdir and compile the host library there."""
    cc = host_compiler()
    if cc is None:
        raise ParameterError("the fixed-point arithmetic compiles its C kernel on first use "
                             "and needs a C compiler (gcc or cc) on PATH; none was found")
    write_controller_files(workdir, cfg)
    (workdir / HOST_SOURCE_NAME).write_text(kernel_source(HOST_SOURCE_NAME), encoding="utf-8")
    lib = workdir / "libppaftc.so"
    done = subprocess.run([cc, *HOST_FLAGS, "-o", str(lib), str(workdir / HOST_SOURCE_NAME),
                           str(workdir / TABLES_SOURCE_NAME)], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"compiling the kernel failed:\n{done.stderr}")
    return lib


def source_digest(directory: Path, *extra: str) -> str:
    """20 hex digits of a hash of every file of ``directory`` (names and bytes) and of
    ``extra`` (the compiler and its flags): the cache key of what is built from them."""
    digest = hashlib.sha256()
    for path in sorted(directory.iterdir()):
        digest.update(path.name.encode() + path.read_bytes())
    for text in extra:
        digest.update(text.encode())
    return digest.hexdigest()[:20]


def cached_library(cfg: ControllerConfig) -> Path:
    """The compiled library for ``cfg``, from the cache or compiled into it (atomically)."""
    with tempfile.TemporaryDirectory(prefix="ppaftc-kernel-") as tmp:
        work = Path(tmp)
        write_controller_files(work, cfg)
        digest = source_digest(work, " ".join((host_compiler() or "", *HOST_FLAGS)),
                               kernel_source(HOST_SOURCE_NAME))
        target = cache_dir() / f"libppaftc-{digest}.so"
        if not target.exists():
            built = build_shared(cfg, work)
            target.parent.mkdir(parents=True, exist_ok=True)
            staged = target.with_suffix(f".{os.getpid()}.tmp")
            shutil.copyfile(built, staged)
            os.replace(staged, target)
        return target


def _pointer(array: np.ndarray, ctype):
    return array.ctypes.data_as(ctypes.POINTER(ctype))


class Kernel:
    """One compiled configuration: init, step (pure: returns a new state), step_many."""

    def __init__(self, lib_path: Path) -> None:
        self.path = lib_path
        self._lib = lib = ctypes.CDLL(str(lib_path))
        lib.ppaftc_init.argtypes = [ctypes.POINTER(CState)]
        lib.ppaftc_step.argtypes = [ctypes.POINTER(CState), ctypes.POINTER(CInput),
                                    ctypes.POINTER(COutput)]
        if hasattr(lib, "ppaftc_step_many"):     # the host build; a port's files lack it
            lib.ppaftc_step_many.argtypes = [ctypes.POINTER(CState), ctypes.POINTER(CInput),
                                             ctypes.POINTER(COutput), ctypes.c_int32]

    def init(self) -> CState:
        st = CState()
        self._lib.ppaftc_init(ctypes.byref(st))
        return st

    def step(self, st: CState, inputs: tuple[int, int, int, int]) -> tuple[COutput, CState]:
        nxt = CState.from_buffer_copy(st)
        out = COutput()
        self._lib.ppaftc_step(ctypes.byref(nxt), ctypes.byref(CInput(*inputs)), ctypes.byref(out))
        return out, nxt

    def init_many(self, n: int) -> np.ndarray:
        one = np.frombuffer(bytes(self.init()), dtype=STATE_DTYPE)
        return np.repeat(one, n)

    def step_many(self, states: np.ndarray, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(outputs, next states) of len(states) independent steps."""
        nxt = np.ascontiguousarray(states, dtype=STATE_DTYPE).copy()
        inputs = np.ascontiguousarray(inputs, dtype=INPUT_DTYPE)
        out = np.zeros(len(nxt), dtype=OUTPUT_DTYPE)
        self._lib.ppaftc_step_many(_pointer(nxt, CState), _pointer(inputs, CInput),
                                   _pointer(out, COutput), len(nxt))
        return out, nxt

    def primitive(self, name: str, restype, *argtypes):
        """A Q primitive of the kernel (ppaftc_test_NAME of the host build), for the tests."""
        fn = getattr(self._lib, f"ppaftc_test_{name}")
        fn.restype, fn.argtypes = restype, list(argtypes)
        return fn


@functools.lru_cache(maxsize=64)
def kernel_for(cfg: ControllerConfig) -> Kernel:
    return Kernel(cached_library(cfg))


# --- the Arithmetic: ADC in, DAC out -------------------------------------------------

def quantise_inputs(y: float, ref: tuple[float, float, float]) -> tuple[int, int, int, int]:
    """y and (yd, yd', yd'') as the ADC / reference generator delivers them: Q24."""
    return to_q(y, F["y"]), to_q(ref[0], F["y"]), to_q(ref[1], F["y"]), to_q(ref[2], F["y"])


def to_q_array(x: np.ndarray, frac: int) -> np.ndarray:
    """``coefficients.to_q`` elementwise (the same float operations); NaN reads as 0."""
    scaled = np.abs(np.nan_to_num(x, nan=0.0)) * 2.0 ** frac + 0.5
    q = np.where(scaled >= INT32_MAX, float(INT32_MAX), np.floor(scaled)).astype(np.int32)
    return np.where(x < 0, -q, q)


@dataclass(frozen=True)
class FixedState:
    """The kernel's state (a C struct) with the library that steps it."""

    kernel: Kernel
    c: CState


@dataclass(frozen=True)
class FixedBatch:
    kernel: Kernel
    states: np.ndarray      # STATE_DTYPE, shape (n,)


V_SCALE = float(1 << F["beta"])


def fixed_init(cfg: ControllerConfig) -> FixedState:
    kernel = kernel_for(cfg)
    return FixedState(kernel, kernel.init())


def fixed_step(_cfg, st: FixedState, y: float, ref) -> tuple[float, FixedState]:
    out, nxt = st.kernel.step(st.c, quantise_inputs(y, ref))
    return out.v / V_SCALE, FixedState(st.kernel, nxt)


def fixed_telemetry(st: FixedState) -> Telemetry:
    return state_telemetry(st.c)


def state_telemetry(c: CState) -> Telemetry:
    """The telemetry view of a kernel state, in real units."""
    return Telemetry(c.x1_hat / 2.0 ** F["y"], c.x2_hat / 2.0 ** F["x2"],
                     c.theta1_hat / 2.0 ** F["theta"], c.theta2_hat / 2.0 ** F["theta"],
                     c.D1_hat / 2.0 ** F["theta"], c.xi_hat / 2.0 ** F["xi"],
                     c.Xi_hat / 2.0 ** F["theta"], c.z1 / 2.0 ** F["y"],
                     c.z2 / 2.0 ** F["x2"], bool(c.saturated), c.omega / 2.0 ** F["y"])


def fixed_batch_init(cfg: ControllerConfig, n: int) -> FixedBatch:
    kernel = kernel_for(cfg)
    return FixedBatch(kernel, kernel.init_many(n))


def fixed_batch_step(_cfg, st: FixedBatch, y: np.ndarray, ref):
    inputs = np.zeros(len(st.states), dtype=INPUT_DTYPE)
    inputs["y"] = to_q_array(y, F["y"])
    inputs["yd"], inputs["dyd"], inputs["ddyd"] = (to_q(r, F["y"]) for r in ref)
    out, nxt = st.kernel.step_many(st.states, inputs)
    return out["v"] / V_SCALE, nxt["saturated"] != 0, FixedBatch(st.kernel, nxt)


def fixed_batch_widening(st: FixedBatch) -> np.ndarray:
    """omega (rad) of the input-constrained funnel each controller enforced at its last step."""
    return st.states["omega"] / 2.0 ** F["y"]


FIXED = Arithmetic("fixed", fixed_init, fixed_step, fixed_telemetry,
                   fixed_batch_init, fixed_batch_step, fixed_batch_widening)


def state_ints(c: CState) -> dict[str, int]:
    """The integer fields of a state, in C struct order."""
    return {name: getattr(c, name) for name in names(STATE_FIELDS)}


def recording_fixed() -> tuple[Arithmetic, list[tuple[int, ...]]]:
    """``FIXED``, appending one golden row per step to the returned list:
    (step, y, yd, dyd, ddyd, v, next state fields...) in integers."""
    rows: list[tuple[int, ...]] = []

    def step(_cfg, st: FixedState, y: float, ref):
        inputs = quantise_inputs(y, ref)
        out, nxt = st.kernel.step(st.c, inputs)
        rows.append((st.c.k, *inputs, out.v, *state_ints(nxt).values()))
        return out.v / V_SCALE, FixedState(st.kernel, nxt)

    return Arithmetic("fixed", fixed_init, step, fixed_telemetry), rows


def golden_rows(cfg: ControllerConfig, spec, duration_s: float, progress=None):
    """Golden rows of one run of a scenario: (step, inputs, v, next state) of every
    step of the compiled kernel in the closed loop (with the run's drive), in integers.
    ``cfg`` is the controller of ``spec`` including its drive (drive.controller_fields)."""
    recorder, rows = recording_fixed()
    run_recording(cfg, spec, duration_s, recorder, progress)
    return rows

