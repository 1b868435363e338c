"""A float32 C kernel for cores with a single-precision FPU, generated from the float law.

The law is stated once, in ``ppaftc_discrete/controller.py``.  For one
configuration, :func:`trace_step` runs ``controller_update`` over the tracing
ops of ``trace.py`` twice (the first sample, whose Delta1 has no previous
sample, and every later one) and :func:`kernel_source_text` writes the two
graphs as straight C99 in ``float``: the configuration's constants folded in
and rounded once to float32, every ``ops.where`` a conditional expression.
``ppaftc export --arith float32`` ships it with the same init/step interface as
the fixed kernel; ``--arith float32`` runs it in the closed loop (compiled for
the host, through ctypes), so that a float32 port can be simulated before it
is flashed.

Float32 is not bit-exact across toolchains (libm's tanhf, coshf differ), so
its golden vectors are the float64 law's steps, and a port passes when its
command stays within :func:`tolerance_v` of them (docs/porting.md).
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ppaftc.discrete.arithmetic import Arithmetic, Telemetry
from ppaftc.discrete.controller import (STAGES, ControllerConfig, ControllerState,
                                        controller_init, controller_update)
from ppaftc.discrete.errors import ParameterError

from .layout import INPUT_FIELDS, OUTPUT_FIELDS, STATE_FIELDS
from .trace import BOOL, FLOAT, FLT_MIN, INT, Graph, Node, float32_value, reachable

KERNEL_HEADER_NAME = "ppaftc_kernel.h"
KERNEL_SOURCE_NAME = "ppaftc_kernel.c"
GOLDEN_NAME = "golden_vectors.csv"
# No double may sneak in: every constant is a float literal, every function the f one.
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wdouble-promotion", "-Wfloat-conversion",
          "-Werror", "-O2")
HOST_FLAGS = (*CFLAGS, "-fPIC", "-shared")


# A float32 command matches the float64 reference when |v32 - v64| <= tolerance_v, a share
# of the command's scale: 1 % of the voltage limit of a drive, 0.1 % of the run's peak
# |v64| for the paper's unlimited actuator (tens of kV at start-up); plus one PWM step.  Measured over every
# golden step of the seven cases at 1 kHz and of case 1 at 10 kHz (docs/porting.md, "The
# float32 kernel"): with a 24 V drive 99.9 % of the steps within 1.5e-4 of the limit and
# the largest error 3.2e-3, on a step where float32 and float64 take different sides of
# a switch of the law (an encoder count, the braking curve); unlimited, within 2.2e-4 of
# the peak.  y rounded to float32 (6e-8 rad at 1 rad) moves the command as much as y
# rounded to the fixed kernel's Q7.24 does: the law's own sensitivity sets these, and
# a fine encoder (a larger gain bound) exceeds the 1 % (docs/porting.md).
SHARE_OF_LIMIT = 1e-2
SHARE_OF_PEAK = 1e-3


def tolerance_v(cfg: ControllerConfig, v64) -> float:
    """The tolerance (V) of a float32 port's command on golden steps whose commands are v64."""
    if cfg.voltage_limit is not None:
        # plus one PWM step: a command on a rounding boundary may round either way
        return SHARE_OF_LIMIT * float(cfg.voltage_limit) + cfg.pwm_lsb
    return SHARE_OF_PEAK * (float(np.max(np.abs(v64), initial=0.0)) or 1.0)


# --- the state struct: the float law's ControllerState, field by field ---------------

class CField(NamedTuple):
    name: str
    ctype: str          # "float" or "int32_t"
    doc: str


_DOCS = {f.name: f.doc for f in STATE_FIELDS}


def state_fields(cfg: ControllerConfig) -> tuple[CField, ...]:
    """The C state of the float32 kernel: ControllerState's fields in order (the delay
    line as v_line0.., oldest first), then the configuration ID."""
    out = []
    for f in fields(ControllerState):
        if f.name == "v_line":
            out += [CField(f"v_line{i}", "float", "command in flight" + (", oldest" if i == 0 else ""))
                    for i in range(cfg.delay_samples)]
        else:
            # the fixed kernel's layout documents the fields both kernels have; a field of
            # the float law alone is named after ControllerState
            doc = _DOCS.get(f.name, f"ControllerState.{f.name} of the float law")
            out.append(CField(f.name, "int32_t" if f.name in ("k", "saturated") else "float", doc))
    return (*out, CField("config_id", "int32_t", _DOCS["config_id"]))


INPUTS = tuple(CField(f.name, "float", f.doc + " (rad, rad/s, rad/s^2)") for f in INPUT_FIELDS)
OUTPUTS = tuple(CField(f.name, "float", f.doc + " (V)") for f in OUTPUT_FIELDS)


# --- tracing the law -----------------------------------------------------------------

@dataclass(frozen=True)
class Block:
    """One traced branch of the step: what it assigns (output and next state), the
    names of the law's intermediates (for readable C), and where the law computed each
    operation (the trace's log: its position and section, e.g. the stage)."""
    assigns: tuple[tuple[str, Node], ...]        # ("out->v", node), ("s->x1_hat", node), ...
    names: dict[int, str]                        # node index -> intermediate's name
    positions: dict[int, int]                    # node index -> first position in the log
    sections: dict[int, str | None]              # node index -> section of the law


def _block_log(log) -> tuple[dict[int, int], dict[int, str | None]]:
    positions: dict[int, int] = {}
    sections: dict[int, str | None] = {}
    for i, (node, section) in enumerate(log):
        if node.index not in positions:
            positions[node.index] = i
            sections[node.index] = section
    return positions, sections


def _state_of(cfg: ControllerConfig, k, field) -> ControllerState:
    """The float law's state of a C state: ``field(name, is_flag)`` reads the C field
    ``name`` (the delay line as v_line0.., oldest first); k is given."""
    values = {"k": k,
              "v_line": tuple(field(f"v_line{i}", False) for i in range(cfg.delay_samples))}
    for f in fields(ControllerState):
        if f.name not in values:
            values[f.name] = field(f.name, f.name == "saturated")
    return ControllerState(**values)


def _traced_state(g: Graph, cfg: ControllerConfig, k) -> ControllerState:
    return _state_of(cfg, k, lambda name, flag: g.input(f"s->{name}", BOOL if flag else FLOAT))


def check_config(cfg: ControllerConfig) -> ControllerConfig:
    """``cfg``, refused in one line when no float32 kernel can be generated for it."""
    if cfg.law != "discrete":
        raise ParameterError("the float32 kernel is generated from the discrete law; "
                             f"controller.law is {cfg.law!r}")
    return cfg


def trace_step(cfg: ControllerConfig) -> tuple[Graph, Block, Block]:
    """(graph, first sample's block, every later sample's block) of ``cfg``'s step."""
    check_config(cfg)
    g = Graph()
    ops = g.ops()
    y = g.input("in->y")
    ref = (g.input("in->yd"), g.input("in->dyd"), g.input("in->ddyd"))
    blocks = []
    for k in (0, g.input("s->k", INT, lower=1.0)):   # (the else branch of k == 0)
        start = len(g.log)
        out, nxt = controller_update(cfg, _traced_state(g, cfg, k), y, ref, ops)
        assigns = [("out->v", g.node(out.v_applied))]
        for f in fields(ControllerState):
            if f.name == "k":
                continue          # the emitter counts k, saturating at INT32_MAX
            if f.name == "v_line":
                assigns += [(f"s->v_line{i}", g.node(v)) for i, v in enumerate(nxt.v_line)]
            else:
                assigns.append((f"s->{f.name}", g.node(getattr(nxt, f.name))))
        names: dict[int, str] = {}
        for f in fields(out):
            value = getattr(out, f.name)
            if isinstance(value, Node) and value.op not in ("const", "input"):
                names.setdefault(value.index, f.name)
        blocks.append(Block(tuple(assigns), names, *_block_log(g.log[start:])))
    return g, blocks[0], blocks[1]


# --- C emission ----------------------------------------------------------------------

def c_float(x: float) -> str:
    """The float32 literal of x (trace.float32_value: rounded once from float64)."""
    v = float32_value(float(x))
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    if abs(v) == FLT_MIN:
        return "FLT_MIN" if v > 0 else "-FLT_MIN"
    text = f"{v:.9g}"
    if not any(ch in text for ch in ".e"):
        text += ".0"
    return text + "f"


_INFIX = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<=", "gt": ">",
          "ge": ">=", "eq": "==", "ne": "!=", "and": "&&", "or": "||"}
_CALL = {"tanh": "ppaftc_tanhf", "sqrt": "sqrtf", "cosh": "coshf", "abs": "fabsf",
         "copysign": "copysignf", "round": "rintf", "floor": "floorf", "isfinite": "isfinite"}
_CTYPE = {FLOAT: "float", BOOL: "int", INT: "int32_t"}


def _expression(node: Node, ref) -> str:
    """C of one node over its operands' names; ``ref(a, kind)`` names operand a as a value
    of ``kind`` (casting an integer or a boolean where a float is computed)."""
    a = node.args
    kind = FLOAT if any(x.kind == FLOAT for x in a) else node.kind
    if node.op == "div" and a[1].is_const and a[1].value != 0:
        # by the reciprocal, rounded once: one VMUL (1 cycle) for one VDIV (14), within an ulp
        return f"{ref(a[0], FLOAT)} * {c_float(1.0 / a[1].value)}"
    if node.op in _INFIX:
        operand = BOOL if node.op in ("and", "or") else kind
        return f"{ref(a[0], operand)} {_INFIX[node.op]} {ref(a[1], operand)}"
    if node.op == "neg":
        return f"-{ref(a[0], kind)}"
    if node.op == "not":
        return f"!{ref(a[0], BOOL)}"
    if node.op in _CALL:
        if node.op == "abs" and node.kind != FLOAT:
            raise ParameterError("abs of an integer in the float32 trace")
        return f"{_CALL[node.op]}({', '.join(ref(x, FLOAT) for x in a)})"
    if node.op == "where":
        return f"{ref(a[0], BOOL)} ? {ref(a[1], node.kind)} : {ref(a[2], node.kind)}"
    if node.op == "maximum":         # as Python's max(a, b): a unless b is larger
        x, y = ref(a[0], kind), ref(a[1], kind)
        return f"{y} > {x} ? {y} : {x}"
    if node.op == "minimum":
        x, y = ref(a[0], kind), ref(a[1], kind)
        return f"{y} < {x} ? {y} : {x}"
    if node.op == "clip":
        x, lo, hi = (ref(v, kind) for v in a)
        return f"{x} < {lo} ? {lo} : ({x} > {hi} ? {hi} : {x})"
    raise ParameterError(f"the float32 emitter has no C for {node.op!r}")


# intermediates whose name the step's parameters already take
_RENAMED = {"s": "s_chi", "v": "v_law"}


def _section_comment(section: str | None) -> str:
    """A stage as the fixed kernel names its function; another section by its function."""
    return f"/* stage ppaftc_{section} */" if section in STAGES else f"/* {section} */"


def _block_lines(block: Block, indent: str) -> list[str]:
    """The block's C: the law's operations in the order the law computed them, a comment
    where each section (a stage of the law, or the composition) begins."""
    order = sorted(reachable([node for _, node in block.assigns]),
                   key=lambda n: block.positions.get(n.index, -1))
    local: dict[int, str] = {}
    used_names: set[str] = set()

    def ref(node: Node, kind: str) -> str:
        if node.is_const:
            v = node.value
            return c_float(float(v)) if kind == FLOAT else str(int(v))
        text = local.get(node.index) or node.args[0]      # a temporary, or the input it reads
        if kind == FLOAT and node.kind != FLOAT:
            return f"(float){text}"
        return text

    lines = []
    section = None
    for node in order:
        if node.op in ("const", "input"):
            continue
        if any(a.op not in ("const", "input") and a.index not in local for a in node.args):
            raise ParameterError("the float32 trace logged an operation before its operands")
        if block.sections.get(node.index) != section or not lines:
            section = block.sections.get(node.index)
            lines.append(f"{indent}{_section_comment(section)}")
        name = _RENAMED.get(block.names.get(node.index), block.names.get(node.index))
        if name is None or name in used_names:
            name = f"t{node.index}"
        used_names.add(name)
        lines.append(f"{indent}const {_CTYPE[node.kind]} {name} = {_expression(node, ref)};")
        local[node.index] = name
    # every value is formed before the state is written (a new field may read an old one)
    for _, node in block.assigns:
        if node.op == "input" and node.args[0].startswith("s->") and node.index not in local:
            name = f"old_{node.args[0][3:]}"
            lines.append(f"{indent}const {_CTYPE[node.kind]} {name} = {node.args[0]};")
            local[node.index] = name
    for target, node in block.assigns:
        kind = INT if target == "s->saturated" else FLOAT
        lines.append(f"{indent}{target} = {ref(node, kind) if kind == FLOAT else _as_int(ref(node, BOOL))};")
    return lines


def _as_int(text: str) -> str:
    return text if text in ("0", "1") else f"(int32_t)({text} != 0)"


# tanh as x P(x^2) / Q(x^2), P and Q of degree 4 with P(0) = Q(0) = 1 (an odd degree-9 /
# even degree-8 rational, minimax-fitted on [0, TANH_CLAMP] by benchmarks/float32_tanh.py;
# 8.8e-9 in float64).  Over every float32, TANH_MAX_ERROR, about 6 ulps of 1: the float32
# rounding of its ten operations, not the fit.  It replaced Eigen's degree-13 / degree-6
# fit (4.1e-7 over every float32): eight coefficients to load instead of eleven, and
# beyond the clamp no polynomial at all (docs/porting.md, "The float32 kernel").
TANH_MAX_ERROR = 3.6e-7
# Eigen's clamp: beyond it the kernel returns +-1, within 1 - tanh(7.905) = 2.7e-7 of tanh
TANH_CLAMP = 7.90531110763549805
TANH_NUMERATOR = (1.0, 0.134582070670253, 0.00358815520788458, 2.21834094159991e-05,
                  1.5675834849216e-08)
TANH_DENOMINATOR = (1.0, 0.467915385025626, 0.0262266688070187, 0.000343899429435824,
                    8.69423314984147e-07)


def _horner(coefficients, variable: str) -> str:
    text = c_float(coefficients[-1])
    for c in reversed(coefficients[:-1]):
        text = f"({text} * {variable} + {c_float(c)})"
    return text


def _tanh_lines() -> list[str]:
    # static inline: four calls a step, each short once the clamp returns early
    return [
        f"/* tanh(x): a rational fit, max error {TANH_MAX_ERROR:.2g} (docs/porting.md, \"The float32 kernel\"). */",
        "static inline float ppaftc_tanhf(float x)",
        "{",
        "    const float c2 = x * x;",
        f"    if (fabsf(x) >= {c_float(TANH_CLAMP)}) {{",
        "        return x < 0.0f ? -1.0f : 1.0f;",
        "    }",
        f"    return x * {_horner(TANH_NUMERATOR, 'c2')} / {_horner(TANH_DENOMINATOR, 'c2')};",
        "}", ""]


def _summary(cfg: ControllerConfig) -> str:
    fc = cfg.funnel
    drive = "ideal actuator" if cfg.voltage_limit is None else (
        f"voltage limit {cfg.voltage_limit:g} V, encoder count {cfg.encoder_count_rad:g} rad, "
        f"delay {cfg.delay_samples}")
    return (f"fs = {cfg.fs_hz:g} Hz, funnel = {fc.form} (epsilon {fc.epsilon:g}, Ts "
            f"{fc.settling_time_s:g} s), c1 = {cfg.c1:g}, c2 = {cfg.c2:g}, {drive}")


def _struct(tag: str, doc: str, members: tuple[CField, ...]) -> list[str]:
    return [f"/* {doc} */", f"typedef struct {tag} {{",
            *(f"    {m.ctype} {m.name};  /* {m.doc} */" for m in members), f"}} {tag}_t;", ""]


def kernel_texts(cfg: ControllerConfig) -> dict[str, str]:
    """{file name: text} of the float32 kernel of ``cfg``: header and source."""
    _, first, running = trace_step(cfg)
    init = controller_init(cfg)
    init_lines = []
    for f in state_fields(cfg):
        if f.name == "config_id":
            value = "PPAFTC_CONFIG_ID"
        elif f.name.startswith("v_line"):
            value = c_float(float(init.v_line[int(f.name[6:])]))
        else:
            value = getattr(init, f.name)
            value = str(int(value)) if f.ctype == "int32_t" else c_float(float(value))
        init_lines.append(f"    s->{f.name} = {value};")
    body = [
        "void ppaftc_init(ppaftc_state_t *s)", "{", *init_lines, "}", "",
        "void ppaftc_step(ppaftc_state_t *s, const ppaftc_input_t *in, ppaftc_output_t *out)",
        "{",
        "    if (s->k == 0) {   /* the first sample: Delta1 has no previous alpha1 */",
        *_block_lines(first, " " * 8),
        "    } else {",
        *_block_lines(running, " " * 8),
        "    }",
        "    s->k = s->k < INT32_MAX ? s->k + 1 : s->k;",
        "}", ""]
    config_id = int(hashlib.sha256("\n".join(body).encode()).hexdigest()[:8], 16) & 0x7FFFFFFF
    header = [
        "/* ppaftc_kernel.h - float32 PPAFTC controller: types and entry points.",
        " * Generated by `ppaftc export --arith float32`; do not edit.",
        f" * Controller: {_summary(cfg)}.",
        " * C99, float only (no double): for a core with a single-precision FPU.",
        " */",
        "#ifndef PPAFTC_KERNEL_H", "#define PPAFTC_KERNEL_H", "",
        "#include <stdint.h>", "",
        "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
        "/* ID of the generated step: ppaftc_init writes it into the state, the golden",
        " * vectors carry it. */",
        f"#define PPAFTC_CONFIG_ID ((int32_t){config_id})",
        f"#define PPAFTC_SAMPLE_RATE_HZ {c_float(cfg.fs_hz)}  /* call ppaftc_step at this rate */",
        "",
        *_struct("ppaftc_state", "Everything the controller remembers between samples.",
                 state_fields(cfg)),
        *_struct("ppaftc_input", "One sample's inputs.", INPUTS),
        *_struct("ppaftc_output", "One sample's output.", OUTPUTS),
        "void ppaftc_init(ppaftc_state_t *s);",
        "void ppaftc_step(ppaftc_state_t *s, const ppaftc_input_t *in, ppaftc_output_t *out);",
        "", "#ifdef __cplusplus", "}", "#endif", "", "#endif /* PPAFTC_KERNEL_H */", ""]
    source = [
        "/* ppaftc_kernel.c - float32 PPAFTC controller step.",
        " * Generated by `ppaftc export --arith float32` from the float law",
        " * (ppaftc_discrete/controller.py, traced by firmware_model/trace.py); do not edit.",
        f" * Controller: {_summary(cfg)}.",
        " * Each temporary is one operation of the law, named after the law's intermediate",
        " * where it is one; constants are the float64 values rounded once to float32.",
        " */",
        "#include <float.h>", "#include <math.h>", "#include <stdint.h>", "",
        f'#include "{KERNEL_HEADER_NAME}"', "", *_tanh_lines(), *body]
    return {KERNEL_HEADER_NAME: "\n".join(header), KERNEL_SOURCE_NAME: "\n".join(source)}


def write_float32_files(out: Path, cfg: ControllerConfig) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in kernel_texts(cfg).items():
        (out / name).write_text(text, encoding="utf-8")
        written.append(out / name)
    return written


# --- the host build, driven through ctypes -------------------------------------------

_CTYPES = {"float": ctypes.c_float, "int32_t": ctypes.c_int32}


def _ctypes_struct(name: str, members: tuple[CField, ...]) -> type[ctypes.Structure]:
    return type(name, (ctypes.Structure,), {"_fields_": [(m.name, _CTYPES[m.ctype]) for m in members]})


CInput = _ctypes_struct("CInput32", INPUTS)
COutput = _ctypes_struct("COutput32", OUTPUTS)


def cached_library(cfg: ControllerConfig) -> Path:
    """The host library of ``cfg``'s float32 kernel, from the cache or compiled into it."""
    from .ckernel import cache_dir, host_compiler, source_digest
    cc = host_compiler()
    if cc is None:
        raise ParameterError("the float32 arithmetic compiles its generated C kernel and needs "
                             "a C compiler (gcc or cc) on PATH; none was found")
    with tempfile.TemporaryDirectory(prefix="ppaftc-f32-") as tmp:
        work = Path(tmp)
        write_float32_files(work, cfg)
        target = cache_dir() / f"libppaftc-f32-{source_digest(work, cc, *HOST_FLAGS)}.so"
        if not target.exists():
            lib = work / "libppaftc_f32.so"
            done = subprocess.run([cc, *HOST_FLAGS, "-o", str(lib), str(work / KERNEL_SOURCE_NAME),
                                   "-lm"], capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"compiling the float32 kernel failed:\n{done.stderr}")
            target.parent.mkdir(parents=True, exist_ok=True)
            staged = target.with_suffix(f".{os.getpid()}.tmp")
            shutil.copyfile(lib, staged)
            os.replace(staged, target)
        return target


class Float32Kernel:
    """One compiled float32 configuration: init and a pure step (returns a new state)."""

    def __init__(self, cfg: ControllerConfig, lib_path: Path) -> None:
        self.state_type = _ctypes_struct("CState32", state_fields(cfg))
        self._lib = lib = ctypes.CDLL(str(lib_path))
        lib.ppaftc_init.argtypes = [ctypes.POINTER(self.state_type)]
        lib.ppaftc_step.argtypes = [ctypes.POINTER(self.state_type), ctypes.POINTER(CInput),
                                    ctypes.POINTER(COutput)]

    def init(self):
        st = self.state_type()
        self._lib.ppaftc_init(ctypes.byref(st))
        return st

    def step(self, st, inputs: tuple[float, float, float, float]):
        nxt = self.state_type.from_buffer_copy(st)
        out = COutput()
        self._lib.ppaftc_step(ctypes.byref(nxt), ctypes.byref(CInput(*inputs)), ctypes.byref(out))
        return out, nxt


@functools.lru_cache(maxsize=32)
def kernel_for(cfg: ControllerConfig) -> Float32Kernel:
    return Float32Kernel(cfg, cached_library(cfg))


@dataclass(frozen=True)
class Float32State:
    kernel: Float32Kernel
    c: ctypes.Structure


def f32_init(cfg: ControllerConfig) -> Float32State:
    kernel = kernel_for(cfg)
    return Float32State(kernel, kernel.init())


def f32_step(_cfg, st: Float32State, y: float, ref) -> tuple[float, Float32State]:
    out, nxt = st.kernel.step(st.c, (y, *ref))
    return float(out.v), Float32State(st.kernel, nxt)


def f32_telemetry(st: Float32State) -> Telemetry:
    c = st.c
    return Telemetry(c.x1_hat, c.x2_hat, c.theta1_hat, c.theta2_hat, c.D1_hat, c.xi_hat,
                     c.Xi_hat, c.z1, c.z2, bool(c.saturated), c.omega)


def f32_unavailable() -> str | None:
    from .ckernel import host_compiler
    return None if host_compiler() else "it needs a C compiler (gcc or cc) on PATH"


FLOAT32 = Arithmetic("float32", f32_init, f32_step, f32_telemetry, unavailable=f32_unavailable)


# --- golden vectors: the float64 law's steps -----------------------------------------

GOLDEN_STATE = ("x1_hat", "x2_hat", "theta1_hat", "theta2_hat", "D1_hat", "xi_hat", "Xi_hat",
                "omega")
GOLDEN_COLUMNS = ("step", "y", "yd", "dyd", "ddyd", "v", *GOLDEN_STATE)


def golden_rows(cfg: ControllerConfig, spec, duration_s: float, progress=None) -> list[tuple]:
    """(step, y, yd, dyd, ddyd, v, estimates...) of every step of the float64 law in the
    closed loop of ``spec`` with its drive: what a float32 port replays."""
    from ppaftc.discrete.arithmetic import FLOAT as FLOAT64

    from .export import run_recording
    rows: list[tuple] = []

    def step(cfg_, st: ControllerState, y: float, ref):
        out, nxt = controller_update(cfg_, st, y, ref)
        rows.append((st.k, y, *ref, out.v_applied, *(getattr(nxt, n) for n in GOLDEN_STATE)))
        return out.v_applied, nxt

    run_recording(cfg, spec, duration_s, Arithmetic("float", FLOAT64.init, step,
                                                    FLOAT64.telemetry), progress)
    return rows


def write_golden(path: Path, rows) -> None:
    """golden_vectors.csv of the float64 law: each float as Python writes it back exactly."""
    from . import export
    export.write_golden(path, [(int(r[0]), *(repr(float(x)) for x in r[1:])) for r in rows],
                        GOLDEN_COLUMNS)


GOLDEN_BIN_NAME = "golden_vectors_f32.bin"
GOLDEN_BIN_MAGIC = 0x46475050       # "PPGF", as harness_f32.c reads it
GOLDEN_BIN_VERSION = 1


def write_golden_bin(path: Path, cfg: ControllerConfig, rows) -> float:
    """The little-endian binary file harness_f32.c replays: a header (magic, version, rows,
    first step, the tolerance in volts), then y, yd, dyd, ddyd, v of each row as float32.
    Returns the tolerance (V)."""
    v64 = np.array([r[5] for r in rows], dtype=float)
    tolerance = tolerance_v(cfg, v64)
    header = np.array([GOLDEN_BIN_MAGIC, GOLDEN_BIN_VERSION, len(rows),
                       int(rows[0][0]) if rows else 0], dtype="<u4").tobytes()
    body = np.array([r[1:6] for r in rows], dtype="<f4").reshape(-1, 5)
    path.write_bytes(header + np.array([tolerance], dtype="<f4").tobytes() + body.tobytes())
    return tolerance


def golden_bin_prefix(src: Path, dst: Path, n: int) -> None:
    """The first n rows of a golden_vectors_f32.bin (same tolerance), e.g. for a trace."""
    data = src.read_bytes()
    header = np.frombuffer(data[:16], dtype="<u4").copy()
    n = min(n, int(header[2]))
    header[2] = n
    dst.write_bytes(header.tobytes() + data[16:20] + data[20:20 + n * 20])


@dataclass(frozen=True)
class ReplayResult:
    steps: int
    outside: int                # steps whose command is outside the tolerance
    max_abs_error: float        # max |v32 - v64| (V)
    tolerance_v: float
    first_outside: int | None   # the first such step

    @property
    def max_share(self) -> float:
        """The largest error as a share of the tolerance (<= 1 passes)."""
        return self.max_abs_error / self.tolerance_v


def replay(cfg: ControllerConfig, kernel: Float32Kernel, rows) -> ReplayResult:
    """Every row's inputs through the float32 step, from init; each command against the row's."""
    st = kernel.init()
    v32 = np.empty(len(rows))
    for i, row in enumerate(rows):
        out, st = kernel.step(st, tuple(row[1:5]))
        v32[i] = out.v
    return _judged(cfg, rows, v32, np.array([row[5] for row in rows], dtype=float))


def _judged(cfg: ControllerConfig, rows, v32: np.ndarray, v64: np.ndarray) -> ReplayResult:
    """The float32 commands v32 of ``rows`` against the float64 law's v64."""
    err = np.abs(v32 - v64)
    tolerance = tolerance_v(cfg, v64)
    outside = np.flatnonzero(~(err <= tolerance))       # (a NaN command is outside too)
    return ReplayResult(len(rows), int(outside.size), float(err.max(initial=0.0)), tolerance,
                        int(rows[outside[0]][0]) if outside.size else None)


def law_state(cfg: ControllerConfig, c: ctypes.Structure) -> ControllerState:
    """A float32 kernel state as the float law's state (every float32 is a float64)."""
    return _state_of(cfg, int(c.k),
                     lambda name, flag: bool(getattr(c, name)) if flag else float(getattr(c, name)))


def replay_stepwise(cfg: ControllerConfig, kernel: Float32Kernel, rows) -> ReplayResult:
    """Every row's inputs through the float32 step, from init; each command against the
    float64 law's evaluated from the kernel's own state of that step.  Where the law
    amplifies its own rounding over a run (replay leaves the tolerance though no single
    step does), this tells that the kernel still computes the law."""
    st = kernel.init()
    v32 = np.empty(len(rows))
    v64 = np.empty(len(rows))
    for i, row in enumerate(rows):
        law, _ = controller_update(cfg, law_state(cfg, st), row[1], tuple(row[2:5]))
        out, st = kernel.step(st, tuple(row[1:5]))
        v32[i], v64[i] = out.v, law.v_applied
    return _judged(cfg, rows, v32, v64)
