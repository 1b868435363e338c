"""Linear MPC with a box input constraint, one OSQP solve per sample.

Model (the nominal motor, plus a constant input disturbance d that makes the
tracking offset-free):

    x1' = x2,   x2' = b_nom v - a_nom x2 + d,   d' = 0

discretised exactly (zero-order hold) at the controller's period h.  Every
sample the controller

1. corrects its state estimate [x1, x2, d] with the measured y (a current-form
   Luenberger observer with poles exp(-omega_obs h {1, 1.1, 1.2}));
2. predicts the reference over the horizon from (y_d, y_d', y_d'') by a
   second-order Taylor expansion (the controller is not told that y_d is a sine)
   and the input that holds the nominal model on it,
   v_ref = (y_d'' + a_nom y_d' - d_hat) / b_nom;
3. solves, with OSQP, warm-started from the last solution,

       min  sum_{j=1..N} |x_j - r_j|^2_Q  (P_N at j = N)  +  sum_{j=0..N-1} R (v_j - v_ref,j)^2
       s.t. |v_j| <= v_max

   where P_N solves the discrete Riccati equation, so a short horizon still
   behaves like the constrained LQR;
4. applies the first move.  If OSQP does not report "solved", the command is
   the unconstrained optimum clipped to the box, and ``qp_failures`` counts it.

The solver workspace lives in the state and is updated in place by each solve
(warm start): an MPC state is used once, like a hardware controller's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import expm, solve_discrete_are

from ..errors import ParameterError
from ..plant import nominal_input_gain
from ._common import baseline_telemetry, saturate, validate_positive


@dataclass(frozen=True)
class MPCConfig:
    horizon: int = 20
    q_position: float = 1e6       # weight of (x1 - y_d)^2
    q_speed: float = 1e2          # weight of (x2 - y_d')^2
    r_input: float = 1.0          # weight of (v - v_ref)^2
    omega_obs: float = 400.0      # rad/s, observer bandwidth
    a_nom: float = 2.0            # D/J
    b_nom: float = nominal_input_gain()   # k psi / J
    v_max: float = 100.0          # V, the input constraint
    eps: float = 1e-7             # OSQP absolute and relative tolerance
    max_iter: int = 4000          # OSQP iteration limit per solve (OSQP's default)

    def __post_init__(self) -> None:
        validate_positive(self, "mpc", ("q_position", "r_input", "omega_obs", "b_nom", "v_max",
                                        "eps"))
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            raise ParameterError(f"mpc.horizon must be an integer >= 1, got {self.horizon!r}")
        if not isinstance(self.max_iter, int) or isinstance(self.max_iter, bool) or self.max_iter < 1:
            raise ParameterError(f"mpc.max_iter must be an integer >= 1, got {self.max_iter!r}")
        if self.q_speed < 0:
            raise ParameterError(f"mpc.q_speed must be >= 0, got {self.q_speed}")


@dataclass(frozen=True)
class MPCPlan:
    """Everything fixed at init: model, observer gain, condensed QP matrices."""

    h: float
    A: np.ndarray          # 3x3 augmented model [x1, x2, d]
    B: np.ndarray          # 3
    L: np.ndarray          # 3, current-form observer gain
    Phi: np.ndarray        # (2N, 3): stacked x_j from the augmented state
    Gamma: np.ndarray      # (2N, N): stacked x_j from the inputs
    Qbar: np.ndarray       # (2N, 2N) state weights, blocks Q and P_N last
    PN: np.ndarray         # 2x2 terminal weight
    H: np.ndarray          # (N, N) Hessian
    tau: np.ndarray        # (N,) prediction times j h, j = 1..N


def _discretise(cfg: MPCConfig, h: float) -> tuple[np.ndarray, np.ndarray]:
    ac = np.array([[0.0, 1.0, 0.0], [0.0, -cfg.a_nom, 1.0], [0.0, 0.0, 0.0]])
    bc = np.array([0.0, cfg.b_nom, 0.0])
    m = np.zeros((4, 4))
    m[:3, :3], m[:3, 3] = ac * h, bc * h
    e = expm(m)
    return e[:3, :3], e[:3, 3]


def make_plan(cfg: MPCConfig, fs_hz: float) -> MPCPlan:
    # imported here: scipy.signal takes about a second to import, and every command
    # line imports this module (for the choices of campaign --controllers)
    from scipy.signal import place_poles
    h = 1.0 / fs_hz
    a, b = _discretise(cfg, h)
    c = np.array([[1.0, 0.0, 0.0]])
    poles = np.exp(-cfg.omega_obs * h * np.array([1.0, 1.1, 1.2]))
    gain = place_poles(a.T, (c @ a).T, poles).gain_matrix.T[:, 0]
    n = cfg.horizon
    q = np.diag([cfg.q_position, cfg.q_speed])
    pn = solve_discrete_are(a[:2, :2], b[:2, None], q, np.array([[cfg.r_input]]))
    phi = np.zeros((2 * n, 3))
    gamma = np.zeros((2 * n, n))
    power = np.eye(3)
    for j in range(n):          # x_{j+1} = A^{j+1} x0 + sum_i A^{j-i} B v_i
        power = a @ power
        phi[2 * j:2 * j + 2] = power[:2]
        for i in range(j + 1):
            gamma[2 * j:2 * j + 2, i] = (np.linalg.matrix_power(a, j - i) @ b)[:2]
    weights = np.kron(np.eye(n), q)
    weights[-2:, -2:] = pn
    hess = gamma.T @ weights @ gamma + cfg.r_input * np.eye(n)
    return MPCPlan(h, a, b, gain, phi, gamma, weights, pn, hess, h * np.arange(1, n + 1))


@dataclass(frozen=True, slots=True)
class MPCState:
    plan: MPCPlan
    workspace: object             # the OSQP solver, warm-started in place
    z_pred: np.ndarray | None     # predicted [x1, x2, d] for this sample; None before the first
    z: np.ndarray | None = None   # corrected estimate of the last sample
    e: float = 0.0
    v_qp: float = 0.0             # first move of the QP solution, before the safety clip
    saturated: bool = False       # the constraint is active (|v| at v_max)
    qp_failures: int = 0


def init(cfg: MPCConfig, fs_hz: float) -> MPCState:
    plan = make_plan(cfg, fs_hz)
    n = cfg.horizon
    solver = osqp.OSQP()
    solver.setup(sp.csc_matrix(np.triu(plan.H)), np.zeros(n), sp.identity(n, format="csc"),
                 -cfg.v_max * np.ones(n), cfg.v_max * np.ones(n), verbose=False,
                 warm_starting=True, polishing=False, eps_abs=cfg.eps, eps_rel=cfg.eps,
                 max_iter=cfg.max_iter)
    return MPCState(plan, solver, None)


def step(cfg: MPCConfig, st: MPCState, y: float, ref: tuple[float, float, float]):
    plan = st.plan
    yd, dyd, ddyd = ref
    z_pred = st.z_pred if st.z_pred is not None else np.array([y, 0.0, 0.0])
    z = z_pred + plan.L * (y - z_pred[0])
    tau = plan.tau
    r = np.empty(2 * cfg.horizon)
    r[0::2] = yd + dyd * tau + 0.5 * ddyd * tau * tau
    r[1::2] = dyd + ddyd * tau
    tau0 = tau - plan.h               # inputs act at j = 0..N-1
    v_ref = (ddyd + cfg.a_nom * (dyd + ddyd * tau0) - z[2]) / cfg.b_nom
    q = plan.Gamma.T @ (plan.Qbar @ (plan.Phi @ z - r)) - cfg.r_input * v_ref
    solver = st.workspace
    solver.update(q=q)
    result = solver.solve(raise_error=False)   # a failure is handled below, not raised
    failures = st.qp_failures
    if result.info.status == "solved":
        v_qp = float(result.x[0])
    else:
        failures += 1
        v_qp = float(np.linalg.solve(plan.H, -q)[0])
    v = saturate(v_qp, cfg.v_max)      # OSQP meets the box to within eps only
    nxt = MPCState(plan, solver, plan.A @ z + plan.B * v, z, y - yd, v_qp,
                   abs(v) >= cfg.v_max * (1.0 - 1e-6), failures)
    return v, nxt


def telemetry(st: MPCState):
    if st.z is None:
        return baseline_telemetry(math.nan, math.nan, st.e, st.saturated)
    return baseline_telemetry(float(st.z[0]), float(st.z[1]), st.e, st.saturated)
