"""Baseline controllers of the paper's case 2: Nussbaum, PID, MPC, SMC.

Each module has a frozen, validated Config, an explicit State and
``init(cfg, fs_hz)`` / ``step(cfg, state, y, ref) -> (v, state)`` /
``telemetry(state)``.  ``baseline_arithmetic(name)`` wraps one as an
``Arithmetic``, so ``simulate(..., arithmetic=...)`` and
``run_scenario(..., arithmetic=...)`` run it through the same plant, actuator
chain and faults as PPAFTC.  The simulation loop passes a ``ControllerConfig``
to init/step; the wrapper reads only its sample rate from it (the funnel is
used by the metrics, not by the baselines) and hands the baseline its own
config, bound with ``functools.partial``.  PID, SMC and Nussbaum are written over
``ops`` (as the PPAFTC law) and so also have a batch step over numpy arrays
(``vectorized.simulate``, the campaigns); the MPC, one OSQP solve per loop and
sample, runs one loop at a time.

Defaults were tuned by ``python -m ppaftc.discrete.baselines.tune``
(docs/baselines.md).
"""
from __future__ import annotations

from functools import partial

import numpy as np

from ..arithmetic import Arithmetic
from ..errors import ParameterError
from ..ops import ARRAY
from . import mpc, nussbaum, pid, smc

BASELINES = {
    "nussbaum": (nussbaum.NussbaumConfig, nussbaum),
    "pid": (pid.PIDConfig, pid),
    "mpc": (mpc.MPCConfig, mpc),
    "smc": (smc.SMCConfig, smc),
}
CONTROLLERS = ("ppaftc", *BASELINES)
# the baselines whose step is written over ``ops`` (a batch step over arrays)
BATCHED = ("nussbaum", "pid", "smc")


def _init(module, cfg, ctrl):
    return module.init(cfg, ctrl.fs_hz)


def _step(module, cfg, ctrl, state, y, ref):
    return module.step(cfg, state, y, ref)


def _batch_init(module, cfg, ctrl, count):
    return module.init(cfg, ctrl.fs_hz)     # scalars broadcast to the N loops


def _batch_step(module, cfg, ctrl, state, y, ref):
    v, nxt = module.step(cfg, state, y, ref, ARRAY)
    return v, np.broadcast_to(nxt.saturated, np.shape(v)), nxt


def _no_widening(state):
    return 0.0        # a baseline promises no input-constrained funnel of its own


def baseline_arithmetic(name: str, cfg=None) -> Arithmetic:
    """The baseline ``name`` with config ``cfg`` (default: the tuned defaults)."""
    if name not in BASELINES:
        raise ParameterError(f"baseline must be one of {tuple(BASELINES)}, got {name!r}")
    config_cls, module = BASELINES[name]
    cfg = config_cls() if cfg is None else cfg
    if not isinstance(cfg, config_cls):
        raise ParameterError(f"the {name} baseline needs a {config_cls.__name__}")
    batch = ((partial(_batch_init, module, cfg), partial(_batch_step, module, cfg), _no_widening)
             if name in BATCHED else (None, None, None))
    return Arithmetic(name, partial(_init, module, cfg), partial(_step, module, cfg),
                      module.telemetry, *batch)
