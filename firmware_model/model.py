"""The fixed-point controller step: integers only, C semantics (qmath).

It mirrors ``evaluate_law(..., discrete=True)`` and the Euler/projection
update of ``controller_step`` in ``ppaftc_discrete/controller.py`` step for
step, with equivalent forms that keep the ranges small (all listed in
docs/fixed-point.md, "How the law is restated"), chiefly:

* the command of (52) with the sample-aware eta,
  v = -z2 g / sqrt(g z2**2 + eta**2),  g = a**2,  a = |xi_hat beta|,
  eta = max(eta0, a**2 / K),  K = kappa_inner / (h b_nom),
  is computed as  v = -a z2 / sqrt(z2**2 + c**2)  with  c = eta / a = max(eta0 / a, a / K);
* the funnel is evaluated from the sample counter k (t = k h): the rational
  form as mu = mu_max k / (k + c) and mu'/mu = fs (c / (k + c)) / k.
  The previous sample's mu, mu'/mu and 1/width are kept in the state instead
  of being evaluated again for Delta1.

Floats appear only at the boundary (``fixed_step`` quantises y and the
reference like an ADC, and returns v like a DAC); ``step_q`` is the integer
step that the C kernel reproduces bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

from ppaftc_discrete.arithmetic import Telemetry
from ppaftc_discrete.controller import ControllerConfig

from .coefficients import F, FixedCoefficients, derive_coefficients, to_q
from .qmath import (INT32_MAX, ONE_Q30, SatCounter, clamp, hypot_ratio_q30, mul, qdiv,
                    requant, rshift_round, sat32, tanh_q30)

F_Y, F_MU, F_MU2, F_Z1, F_S = F["y"], F["mu"], F["mu2"], F["z1"], F["s"]
F_TARG, F_A, F_X2, F_TH, F_XI, F_B, F_ZB = (F["targ"], F["alpha"], F["x2"], F["theta"],
                                             F["xi"], F["beta"], F["z2beta"])
F_INVW = F["invw"]
F_DAL2 = 8          # dalpha**2 + L2**2/2 of beta


@dataclass(frozen=True, slots=True)
class FixedState:
    """Integer state of the fixed-point controller (the C struct ppaftc_state_t)."""

    coef: FixedCoefficients
    k: int
    x1_hat: int         # Q24
    x2_hat: int         # Q20
    theta1_hat: int     # Q26
    theta2_hat: int     # Q26
    D1_hat: int         # Q26
    xi_hat: int         # Q24
    Xi_hat: int         # Q26
    prev_D1_hat: int    # Q26
    prev_yd: int        # Q24
    prev_dyd: int       # Q24
    prev_mu: int        # Q20
    prev_rate: int      # Q20
    prev_inv_width: int  # Q29
    sat_events: int     # saturation events since init (saturates at INT32_MAX)
    # diagnostics of the last step
    z1: int = 0         # mu e, Q24 (unclamped, for telemetry)
    z2: int = 0         # Q20
    beta: int = 0       # Q12
    v_unlimited: int = 0  # Q12
    saturated: int = 0  # 1 when the optional output limit acted

STATE_FIELDS = ("k", "x1_hat", "x2_hat", "theta1_hat", "theta2_hat", "D1_hat", "xi_hat",
                "Xi_hat", "prev_D1_hat", "prev_yd", "prev_dyd", "prev_mu", "prev_rate",
                "prev_inv_width", "sat_events", "z1", "z2", "beta", "v_unlimited", "saturated")


def state_init(coef: FixedCoefficients) -> FixedState:
    q = coef.q
    return FixedState(coef=coef, k=0, x1_hat=q["x1_hat0"], x2_hat=q["x2_hat0"],
                      theta1_hat=q["theta1_hat0"], theta2_hat=q["theta2_hat0"],
                      D1_hat=q["D1_hat0"], xi_hat=q["xi_hat0"], Xi_hat=q["Xi_init"],
                      prev_D1_hat=q["D1_hat0"], prev_yd=0, prev_dyd=0, prev_mu=0, prev_rate=0,
                      prev_inv_width=0, sat_events=0)


def funnel_q(coef: FixedCoefficients, k: int, sat: SatCounter) -> tuple[int, int]:
    """(mu, min(mu'/mu, rate_cap)) at sample k, both Q20."""
    q, f = coef.q, coef.f
    if k == 0:
        return 0, q["rate_cap"]
    if coef.funnel_form == "rational":
        den = (k << 8) + q["funnel_c"]
        r = qdiv(k << 8, den, 30, None)                             # k / (k + c)
        mu = mul(q["mu_max"], r, f["mu_max"] + 30 - F_MU, sat)
        one_minus_r = ONE_Q30 - r                                   # c / (k + c)
        rate = qdiv(one_minus_r * q["fs"], k, F_MU - 30 - f["fs"], None)
    else:
        if k >= q["k_settle"]:
            return requant(q["inv_eps"], f["inv_eps"] - F_MU, sat), 0
        r = ONE_Q30 - qdiv(k << 8, q["funnel_K"], 30, None)         # (Ts - t) / Ts
        r_pm1 = ONE_Q30
        for _ in range(coef.funnel_p - 1):
            r_pm1 = rshift_round(r_pm1 * r, 30)
        one_minus_rp = ONE_Q30 - rshift_round(r_pm1 * r, 30)
        mu = mul(q["inv_eps"], one_minus_rp, f["inv_eps"] + 30 - F_MU, sat)
        rate = qdiv(coef.funnel_p * r_pm1, one_minus_rp * q["settling_time"],
                    F_MU + f["settling_time"], None)
    return mu, min(rate, q["rate_cap"])


def width_q(coef: FixedCoefficients, D1: int, mu: int, sat: SatCounter) -> int:
    """max(m, h D1 mu**2 / kappa_outer), Q20: the tanh width of the discrete law."""
    q, f = coef.q, coef.f
    mu2 = mul(mu, mu, 2 * F_MU - F_MU2, sat)
    d1mu2 = mul(D1, mu2, F_TH, sat)
    w = mul(q["width_gain"], d1mu2, f["width_gain"] + F_MU2 - F_MU, sat)
    return w if w > q["m"] else q["m"]


def alpha1_q(coef: FixedCoefficients, e: int, mu: int, rate: int, D1: int, inv_width: int,
             dyd: int, sat: SatCounter, derivative: bool):
    """Virtual control (31): (alpha1 Q22, d alpha1/d x1 Q16, s Q16, tanh(s/width) Q30).

    ``inv_width`` is 1/width in Q29 (one division per sample, reused)."""
    q, f = coef.q, coef.f
    z = mu * e                                                      # Q44, int64
    z_lim = q["z_lim"]
    if z > z_lim or z < -z_lim:                                     # barrier guard
        z = z_lim if z > 0 else -z_lim
        e = qdiv(z, mu, F_Y + F_MU - 44, sat)
    z1 = rshift_round(z, 44 - F_Z1)
    z1sq = rshift_round(z1 * z1, F_Z1)
    one_minus = ONE_Q30 - z1sq                                      # >= ~2 barrier_guard
    chi = qdiv(ONE_Q30, one_minus, F_MU, sat)
    mz = mul(mu, z1, F_Z1, sat)
    s = mul(mz, chi, 2 * F_MU - F_S, sat)
    th = tanh_q30(mul(s, inv_width, F_S + F_INVW - F_TARG, None), coef.tanh)
    t1 = mul(mul(q["c1"], e, f["c1"] + F_Y - F_A, sat), one_minus, F_Z1, sat)
    t2 = mul(rate, e, F_MU + F_Y - F_A, sat)
    t3 = mul(th, D1, F_Z1 + F_TH - F_A, sat)
    alpha = sat32(requant(dyd, F_Y - F_A, sat) - t1 - t2 - t3, sat)
    if not derivative:
        return alpha, 0, s, th
    sech2 = ONE_Q30 - rshift_round(th * th, F_Z1)
    mc = mul(mu, chi, 2 * F_MU - F_S, sat)
    g = mul(D1, sech2, F_Z1, sat)                                   # Q26
    g = mul(g, mc, F_TH, sat)                                       # Q16
    g = mul(g, mc, F_S, sat)
    g = mul(g, ONE_Q30 + z1sq, F_Z1, sat)
    g = mul(g, inv_width, F_INVW, sat)                              # D1 sech2 ds/de / width
    lin = mul(q["c1"], ONE_Q30 - 3 * z1sq, f["c1"] + F_Z1 - F_S, sat)
    dalpha = sat32(-lin - requant(rate, F_MU - F_S, sat) - g, sat)
    return alpha, dalpha, s, th


def step_q(st: FixedState, y: int, yd: int, dyd: int, ddyd: int) -> tuple[int, FixedState]:
    """One sample in integers: y, yd, dyd, ddyd in Q24 -> (v in Q12, next state)."""
    coef = st.coef
    q, f = coef.q, coef.f
    sat = SatCounter()
    k = st.k
    x1, x2, th1, th2 = st.x1_hat, st.x2_hat, st.theta1_hat, st.theta2_hat
    D1, xi, Xi = st.D1_hat, st.xi_hat, st.Xi_hat

    # Step 1: alpha1 and the D1 law (31), (33).
    mu, rate = funnel_q(coef, k, sat)
    e = sat32(y - yd, sat)
    inv_width = qdiv(ONE_Q30, width_q(coef, D1, mu, sat), F_INVW + F_MU - 30, sat)
    alpha, dalpha, s, th = alpha1_q(coef, e, mu, rate, D1, inv_width, dyd, sat, True)
    D1_rate = sat32(mul(q["gamma12"], mul(s, th, F_S + F_Z1 - F_MU, sat),
                        f["gamma12"], sat)
                    - mul(q["gamma12_sigma12"], D1, f["gamma12_sigma12"] + F_TH - F_MU, sat), sat)
    if k == 0:
        delta1 = requant(ddyd, F_Y - F_S, sat)
    else:
        alpha_p = alpha1_q(coef, sat32(y - st.prev_yd, sat), st.prev_mu, st.prev_rate,
                           st.prev_D1_hat, st.prev_inv_width, st.prev_dyd, sat, False)[0]
        delta1 = mul(alpha - alpha_p, q["fs"], F_A + f["fs"] - F_S, sat)

    # Step 2: z2, beta (50), the command (52).
    phi_b = tanh_q30(mul(q["friction_slope"], x2, f["friction_slope"] + F_X2 - F_TARG, None),
                     coef.tanh)
    theta_phi = sat32(mul(th1, x2, F_TH, sat) + mul(th2, phi_b, F_TH + F_Z1 - F_X2, sat), sat)
    z2 = sat32(x2 - requant(alpha, F_A - F_X2, sat), sat)
    tz2 = tanh_q30(mul(q["inv_m"], z2, f["inv_m"] + F_X2 - F_TARG, None), coef.tanh)
    dal2 = sat32(requant(q["half_L2sq"], f["half_L2sq"] - F_DAL2, sat)
                 + mul(dalpha, dalpha, 2 * F_S - F_DAL2, sat), sat)
    beta = sat32(mul(q["c2"], z2, f["c2"] + F_X2 - F_B, sat)
                 + requant(s, F_S - F_B, sat)
                 - requant(delta1, F_S - F_B, sat)
                 + requant(theta_phi, F_X2 - F_B, sat)
                 - mul(dalpha, x2, F_S + F_X2 - F_B, sat)
                 + mul(tz2, Xi, F_Z1 + F_TH - F_B, sat)
                 + mul(z2, dal2, F_X2 + F_DAL2 - F_B, sat), sat)
    a = sat32(abs(mul(xi, beta, F_XI, sat)), sat)                   # |xi beta|, Q12
    if a == 0:
        v = 0
    else:
        c_gain = mul(q["inv_secant_gain"], a, f["inv_secant_gain"] + F_B - F_X2, sat)
        c_eta = qdiv(q["eta"], a, F_B, None)                        # eta0 / a, clamped
        ratio = hypot_ratio_q30(z2, c_gain if c_gain > c_eta else c_eta)
        v = -mul(a, ratio, F_Z1, sat)
    v_unlimited = v
    limit = q["output_limit"]
    if limit > 0:
        v = clamp(v, -limit, limit)

    # Adaptive laws (55), (24), rate-limited, and the observer (13).
    lim = q["adapt_rate_max"]
    zb = mul(z2, beta, F_X2 + F_B - F_ZB, sat)
    # int64 before the rate limit: gamma2 z2 beta is far beyond it at start-up
    xi_rate = (rshift_round(q["gamma2"] * zb, f["gamma2"] + F_ZB - F_MU)
               - mul(q["gamma2_sigma2"], xi, f["gamma2_sigma2"] + F_XI - F_MU, sat))
    Xi_rate = sat32(mul(q["gamma3"], mul(z2, tz2, F_Z1, sat), f["gamma3"], sat)
                    - mul(q["gamma3_sigma3"], Xi, f["gamma3_sigma3"] + F_TH - F_MU, sat), sat)
    innov = sat32(y - x1, sat)
    gain = mul(q["theta_gain"], innov, f["theta_gain"] + F_Y - F_MU, sat)
    leak1 = mul(q["sigma0"], th1, f["sigma0"] + F_TH - F_MU, sat)
    leak2 = mul(q["sigma0"], th2, f["sigma0"] + F_TH - F_MU, sat)
    th1_rate = clamp(sat32(mul(gain, x2, F_X2, sat) - leak1, sat), -lim, lim)
    th2_rate = clamp(sat32(mul(gain, phi_b, F_Z1, sat) - leak2, sat), -lim, lim)
    D1_rate = clamp(D1_rate, -lim, lim)
    xi_rate = clamp(xi_rate, -lim, lim)
    Xi_rate = clamp(Xi_rate, -lim, lim)
    x1_rate = sat32(x2 + mul(q["L1"], innov, f["L1"] + F_Y - F_MU, sat), sat)        # Q20
    x2_rate = sat32(mul(q["b_nom"], v, f["b_nom"], sat) + requant(theta_phi, F_X2 - F_B, sat)
                    + mul(q["L2"], innov, f["L2"] + F_Y - F_B, sat), sat)             # Q12

    hq, fh = q["h"], f["h"]
    tb = q["theta_bound"]
    nxt = FixedState(
        coef=coef, k=k + 1 if k < INT32_MAX else k,
        x1_hat=sat32(x1 + mul(hq, x1_rate, fh + F_MU - F_Y, sat), sat),
        x2_hat=sat32(x2 + mul(hq, x2_rate, fh + F_B - F_X2, sat), sat),
        theta1_hat=clamp(sat32(th1 + mul(hq, th1_rate, fh + F_MU - F_TH, sat), sat), -tb, tb),
        theta2_hat=clamp(sat32(th2 + mul(hq, th2_rate, fh + F_MU - F_TH, sat), sat), -tb, tb),
        D1_hat=clamp(sat32(D1 + mul(hq, D1_rate, fh + F_MU - F_TH, sat), sat), 0, q["D1_max"]),
        xi_hat=clamp(sat32(xi + mul(hq, xi_rate, fh + F_MU - F_XI, sat), sat),
                     q["xi_min"], q["xi_max"]),
        Xi_hat=clamp(sat32(Xi + mul(hq, Xi_rate, fh + F_MU - F_TH, sat), sat), 0, q["Xi_bound"]),
        prev_D1_hat=D1, prev_yd=yd, prev_dyd=dyd, prev_mu=mu, prev_rate=rate,
        prev_inv_width=inv_width, sat_events=min(INT32_MAX, st.sat_events + sat.n),
        z1=sat32(rshift_round(mu * (y - yd), F_MU), None), z2=z2, beta=beta,
        v_unlimited=v_unlimited, saturated=1 if v != v_unlimited else 0)
    return v, nxt


# --- the float boundary: ADC in, DAC out -------------------------------------------

def quantise_inputs(y: float, ref: tuple[float, float, float]) -> tuple[int, int, int, int]:
    """y and (yd, yd', yd'') as the ADC / reference generator delivers them: Q24."""
    return to_q(y, F_Y), to_q(ref[0], F_Y), to_q(ref[1], F_Y), to_q(ref[2], F_Y)


def fixed_init(cfg: ControllerConfig) -> FixedState:
    return state_init(derive_coefficients(cfg))


def fixed_step(cfg: ControllerConfig, st: FixedState, y: float,
               ref: tuple[float, float, float]) -> tuple[float, FixedState]:
    """Arithmetic.step of the fixed-point model (cfg is already folded into st.coef)."""
    v, nxt = step_q(st, *quantise_inputs(y, ref))
    return v / float(1 << F_B), nxt


def fixed_telemetry(st: FixedState) -> Telemetry:
    return Telemetry(st.x1_hat / 2.0 ** F_Y, st.x2_hat / 2.0 ** F_X2,
                     st.theta1_hat / 2.0 ** F_TH, st.theta2_hat / 2.0 ** F_TH,
                     st.D1_hat / 2.0 ** F_TH, st.xi_hat / 2.0 ** F_XI, st.Xi_hat / 2.0 ** F_TH,
                     st.z1 / 2.0 ** F_Y, st.z2 / 2.0 ** F_X2, bool(st.saturated))


def state_ints(st: FixedState) -> dict[str, int]:
    """The integer fields of the state, in C struct order."""
    return {name: getattr(st, name) for name in STATE_FIELDS}


__all__ = ["FixedState", "STATE_FIELDS", "fixed_init", "fixed_step", "fixed_telemetry",
           "quantise_inputs", "state_init", "state_ints", "step_q"]
