"""Continuous-time reference: the paper's law integrated by scipy's solve_ivp.

The plant and all controller states form one ODE,
[x1, x2, x1_hat, x2_hat, theta1_hat, theta2_hat, D1_hat, xi_hat, Xi_hat],
whose right-hand side evaluates ``evaluate_law`` of the controller module, the
same code the sampled step uses: for ``law="discrete"`` its h -> 0 limit
(mode "continuous"), for ``law="literal"`` the paper's law.  The funnel's
mu'/mu is singular at t = 0, so the integration starts at ``t_start``
(default 1e-6 s).  Projection bounds are not applied here (in the paper's
cases the estimates stay far inside them; tests/test_continuous.py checks it).
White noise is not modelled (it has no continuous-time meaning here).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from .controller import ControllerConfig, evaluate_law
from .funnel import funnel
from .plant import PlantConfig, plant_derivative
from .reference import ReferenceConfig, reference
from .simulate import Signals


@dataclass(frozen=True)
class ContinuousResult(Signals):
    estimates: np.ndarray     # (n, 7): x1_hat, x2_hat, theta1, theta2, D1, xi, Xi
    success: bool
    message: str
    nfev: int


def closed_loop_rhs(ctrl: ControllerConfig, plant: PlantConfig, ref: ReferenceConfig):
    """f(t, state) of the continuous closed loop, and the law's output at (t, state).

    ``ctrl.law`` "discrete" integrates its h -> 0 limit (mode "continuous"),
    "literal" the paper's law.
    """
    mode = "continuous" if ctrl.law == "discrete" else "literal"
    tiny = 1e-12

    def command(t, s):
        out = evaluate_law(ctrl, t, s[0], reference(ref, t), tuple(s[2:9]), mode=mode, h=tiny)
        return out

    def rhs(t, s):
        out = command(t, s)
        dx1, dx2 = plant_derivative(plant, t, s[0], s[1], out.v_applied, 0.0)
        return [dx1, dx2, *out.rates]

    return rhs, command


def simulate_continuous(ctrl: ControllerConfig, plant: PlantConfig, ref: ReferenceConfig,
                        x0: tuple[float, float], duration_s: float, sample_hz: float = 1000.0,
                        method: str = "Radau", rtol: float = 1e-8, atol: float = 1e-10,
                        t_start: float = 1e-6) -> ContinuousResult:
    """Integrate the literal law in continuous time; samples the result at ``sample_hz``."""
    rhs, command = closed_loop_rhs(ctrl, plant, ref)
    s0 = [x0[0], x0[1], *ctrl.x_hat0, *ctrl.theta_hat0, ctrl.D1_hat0, ctrl.xi_hat0, ctrl.Xi_hat0]
    t_eval = np.arange(0.0, duration_s + 0.5 / sample_hz, 1.0 / sample_hz)
    t_eval[0] = t_start
    sol = solve_ivp(rhs, (t_start, t_eval[-1]), s0, method=method, t_eval=t_eval,
                    rtol=rtol, atol=atol)
    t = sol.t
    ys = sol.y
    yd = np.array([reference(ref, ti)[0] for ti in t])
    mu = np.array([funnel(ctrl.funnel, ti)[0] for ti in t])
    v = np.array([command(ti, ys[:, i]).v_applied for i, ti in enumerate(t)])
    return ContinuousResult(t=t, y=ys[0], x2=ys[1], yd=yd, mu=mu, v=v, estimates=ys[2:9].T,
                            success=bool(sol.success), message=str(sol.message), nfev=int(sol.nfev))
