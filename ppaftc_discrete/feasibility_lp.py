"""The LP test of ``ppaftc feasibility``: can ANY input keep the funnel for this plant?

For one plant (the run as written or a vertex of its envelope) a linear programme
finds the smallest r such that some input sequence within the voltage limit keeps
|y_k - y_d(t_k)| <= r W(t_k) at the checked samples, W = 1/mu.  It is a relaxation
of every closed loop behind the drive, so when even a certified lower bound of r
exceeds 1 + LP_TOLERANCE no controller keeps the prescribed funnel for that plant.

**The relaxation.**  With c = D/J the motor is x1' = x2,
x2' = -c x2 + (k/J)(B(t) w + Jb(t)) + Delta(t)/J + phi(t):

* w is the dead zone's output H(v), held over each control period (ZOH at fs);
  H is continuous and monotone, so every w in [H(-V), H(V)] is reachable, and w
  is free in that interval in every period (no delay, no encoder, no PWM steps,
  full state known: each only removes controllers);
* B, Jb and the pulses and cosine of Delta are the plant's known time functions;
* phi stands for the Coulomb friction and the white noise, free in
  [-a, a] with a = (f_c + NOISE_SIGMAS sigma) / J at every instant.

The linear part is integrated exactly per period (c = D/J); the known terms and
the gain are integrated with Simpson's rule on the loop's own RK4 stage times
(``plant.stage_times``, the same nodes and weights as its RK4), so a bias step
or a pulse edge falls where the simulator puts it.  The friction's effect over
a period is a box (|dx1| <= a G(T), |dx2| <= a F(T)), which contains every
signal in [-a, a].

**Blocks.**  At most LP_MAX_BLOCKS blocks of m = ceil(periods / LP_MAX_BLOCKS)
periods; the funnel is checked at block ends, and the state there (2 variables
per block) is the only unknown.  What the inputs and friction of a block can
add to the state is a zonotope (one segment per period's input, one box per
period's friction): it is replaced by the polygon of its support in
2 + LP_DIRECTIONS directions (the axes and the normals of evenly spaced input
segments), which contains it.  Each period keeps its own input: nothing is held
over more than one period.  With one period per block (up to 0.5 s at 1 kHz) the
polygon is the zonotope itself, a hexagon; merged, it is barely looser (the LP
optimum of a 1.5 s test moves by 1e-4 from 1500 blocks to 100) and far cheaper.

**The certificate.**  The LP is min r subject to the block constraints, the
funnel rows (x1_b - y_d) / W_b within +-r, and |x| <= DIVERGENCE_LIMIT (beyond
it the loop calls a run diverged).  HiGHS's dual values y >= 0, scaled so the
funnel rows' sum is at most 1, give the bound -y.b - DIVERGENCE_LIMIT |M_x^T y|_1
<= min r whatever the solver's tolerances: ``lower_bound``.
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from .loop import DIVERGENCE_LIMIT, default_substeps
from .plant import PlantConfig, plant_params, stage_times, time_terms

LP_MAX_BLOCKS = 500       # funnel-checked block ends per LP (2 state variables each)
LP_DIRECTIONS = 8         # input-segment normals per merged block (besides the 2 axes)
# impossible needs the certified bound above 1 + this: Simpson against the loop's RK4
# (which mirrors it to O((c h)^4) per sub-step) and the float sums of a long horizon
LP_TOLERANCE = 1e-3


def _decay(c: float, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F(tau), e^{-c tau}): the exact response of (x1, x2) at tau to a unit impulse
    of x2' (F = int_0^tau e^{-c u} du)."""
    tau = np.asarray(tau, float)
    if c * float(np.max(tau, initial=0.0)) < 1e-9:
        return tau.copy(), np.ones_like(tau)
    return -np.expm1(-c * tau) / c, np.exp(-c * tau)


def period_responses(plant: PlantConfig, fs_hz: float, periods: int
                     ) -> tuple[np.ndarray, np.ndarray, float]:
    """Per control period k, the state change at its end (shape (periods, 2)) from
    (a) a unit dead-zone output w held over it, (b) the known terms (bias, pulses,
    cosine) with the state at 0; and c = D/J.  Simpson on the RK4 stage times."""
    p = plant_params(plant)
    h = 1.0 / fs_hz
    substeps = default_substeps(fs_hz)
    hs = h / substeps
    start = np.arange(periods) * h
    times = stage_times(start, h, substeps)                # (periods, 3 substeps)
    terms = time_terms(p, times)
    weights = np.tile(np.array([1.0, 4.0, 1.0]) * hs / 6.0, substeps)
    c = p.viscous_friction / p.inertia
    F, E = _decay(c, np.maximum(h - (times - start[:, None]), 0.0))
    kj = p.torque_constant / p.inertia
    unit = kj * terms.gain * weights
    known = (kj * terms.bias + (terms.pulse + terms.cosine) / p.inertia) * weights
    return (np.stack([(unit * F).sum(1), (unit * E).sum(1)], axis=1),
            np.stack([(known * F).sum(1), (known * E).sum(1)], axis=1), c)


def _blocks(periods: int) -> np.ndarray:
    """Block ends (indices of samples), at most LP_MAX_BLOCKS blocks."""
    m = max(1, math.ceil(periods / LP_MAX_BLOCKS))
    return np.unique(np.append(np.arange(m, periods, m), periods))


def block_polygons(unit: np.ndarray, known: np.ndarray, c: float, h: float,
                   w_range: tuple[float, float], friction: float, ends: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, dirs, bound) per block b: the end state x_{b+1} = A_b x_b + s with
    dirs_b . s <= bound_b for every reachable s (A_b: shape (blocks, 2, 2), dirs
    (blocks, K, 2), bound (blocks, K))."""
    lo, hi = w_range
    starts = np.concatenate([[0], ends[:-1]])
    lengths = ends - starts
    block_of = np.repeat(np.arange(len(ends)), lengths)
    remaining = (np.repeat(ends, lengths) - 1 - np.arange(ends[-1])) * h
    Fr, Er = _decay(c, remaining)

    def to_end(v):                  # propagate each period's end effect to its block end
        return np.stack([v[:, 0] + Fr * v[:, 1], Er * v[:, 1]], axis=1)

    gen, base = to_end(unit), to_end(known)
    # the directions: the axes and the normals of up to LP_DIRECTIONS input segments
    picks = []
    for s, n in zip(starts, lengths):
        k = min(LP_DIRECTIONS, int(n))
        picks.append(s + np.round(np.linspace(0, n - 1, k)).astype(int))
    k_max = max(len(q) for q in picks)
    pick = np.array([np.pad(q, (0, k_max - len(q)), mode="edge") for q in picks])
    normals = np.stack([gen[pick, 1], -gen[pick, 0]], axis=-1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    axes = np.broadcast_to(np.eye(2), (len(ends), 2, 2))
    half = np.concatenate([axes, normals], axis=1)               # (blocks, K, 2)
    dirs = np.concatenate([half, -half], axis=1)
    # support of the block's zonotope in each direction: centre + sum of |d . generator|
    d = dirs[block_of]                                           # (periods, K, 2)
    dot = lambda v: d[..., 0] * v[:, None, 0] + d[..., 1] * v[:, None, 1]
    Fh, _ = _decay(c, np.array([h]))
    Gh = (h - Fh[0]) / c if c * h >= 1e-9 else 0.5 * h * h
    fric = friction * Fh[0] * np.stack([Fr, Er], axis=1)         # the x2 side of the box
    per = (dot(base + 0.5 * (lo + hi) * gen) + 0.5 * (hi - lo) * np.abs(dot(gen))
           + np.abs(dot(fric)) + friction * Gh * np.abs(d[..., 0]))
    bound = np.add.reduceat(per, starts, axis=0)
    Fm, Em = _decay(c, lengths * h)
    A = np.zeros((len(ends), 2, 2))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 1] = 1.0, Fm, Em
    return A, dirs, bound


def best_ratio(plant: PlantConfig, x0, w_range: tuple[float, float], friction: float,
               fs_hz: float, periods: int, yd_of, width_of) -> dict:
    """The LP for one plant: ``ratio``, the smallest max |e_k| / W_k the relaxation
    reaches (HiGHS's optimum), ``lower_bound`` certified from its duals, ``at_s`` the
    sample where the optimum is tight, and the LP's size.  ``yd_of(t)`` and
    ``width_of(t)`` give y_d and W at sample times (numpy arrays)."""
    c0 = time.perf_counter()
    h = 1.0 / fs_hz
    ends = _blocks(periods)
    unit, known, c = period_responses(plant, fs_hz, periods)
    A, dirs, bound = block_polygons(unit, known, c, h, w_range, friction, ends)
    nb, k = dirs.shape[:2]
    t = ends * h
    w = width_of(t)
    checked = np.flatnonzero(np.isfinite(w))
    nv = 2 * nb + 1                                     # x_1 .. x_nb, then r
    r_col = nv - 1
    # block rows: d . x_{b+1} - (d A_b) . x_b <= bound (x_0 known: on the right)
    rows = np.arange(nb * k)
    blk = np.repeat(np.arange(nb), k)
    dflat = dirs.reshape(-1, 2)
    dA = np.einsum("bki,bij->bkj", dirs, A).reshape(-1, 2)
    cols_new = 2 * blk[:, None] + np.array([0, 1])
    first = blk == 0
    prev = ~first
    data = [dflat.ravel(), -dA[prev].ravel()]
    ri = [np.repeat(rows, 2), np.repeat(rows[prev], 2)]
    ci = [cols_new.ravel(), (cols_new[prev] - 2).ravel()]
    rhs = bound.ravel().copy()
    rhs[first] += dA[first] @ np.asarray(x0, float)
    # funnel rows: +-(x1_b - y_d) / W_b - r <= 0
    nf = len(checked)
    yd, wc = yd_of(t[checked]), w[checked]
    frow = nb * k + np.arange(2 * nf)
    sign = np.concatenate([np.ones(nf), -np.ones(nf)])
    xcol = np.tile(2 * checked, 2)
    data += [sign / np.tile(wc, 2), -np.ones(2 * nf)]
    ri += [frow, frow]
    ci += [xcol, np.full(2 * nf, r_col)]
    rhs = np.concatenate([rhs, sign * np.tile(yd / wc, 2)])
    M = sp.csr_array((np.concatenate(data), (np.concatenate(ri), np.concatenate(ci))),
                     shape=(nb * k + 2 * nf, nv))
    cost = np.zeros(nv)
    cost[r_col] = 1.0
    bounds = np.array([(-DIVERGENCE_LIMIT, DIVERGENCE_LIMIT)] * (2 * nb) + [(0.0, np.inf)])
    res = linprog(cost, A_ub=M, b_ub=rhs, bounds=bounds, method="highs")
    out = {"blocks": int(nb), "periods_per_block": int(ends[0]), "variables": int(nv),
           "constraints": int(M.shape[0])}
    if res.status != 0:                    # no verdict from a failed solve
        return {**out, "ratio": None, "lower_bound": None, "at_s": None,
                "status": res.message, "wall_s": time.perf_counter() - c0}
    bound_lo = lower_bound(M, rhs, -res.ineqlin.marginals, frow, r_col)
    e = np.abs(res.x[2 * checked] - yd) / wc
    return {**out, "ratio": float(res.fun), "lower_bound": bound_lo,
            "at_s": float(t[checked][int(np.argmax(e))]) if nf else None,
            "status": "optimal", "wall_s": time.perf_counter() - c0}


def lower_bound(M, rhs: np.ndarray, y: np.ndarray, funnel_rows: np.ndarray,
                r_col: int) -> float:
    """A bound min r >= -y.b - X |M_x^T y|_1 from any y >= 0 (weak duality, |x| <= X =
    DIVERGENCE_LIMIT), with y scaled so r's reduced cost 1 - sum(y over the funnel rows)
    stays >= 0."""
    y = np.maximum(y, 0.0)
    total = float(y[funnel_rows].sum())
    if total > 1.0:
        y = y / total
    q = M.T @ y
    q[r_col] = 0.0
    return float(-y @ rhs - DIVERGENCE_LIMIT * np.abs(q).sum())
