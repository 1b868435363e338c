"""The C structs of the kernel, declared once.

The generated ``ppaftc_kernel.h``, the ctypes structures that drive the compiled
kernel from Python, the golden-vector columns and the telemetry view all come
from these tuples, so a field is added in one place.  Every field is an int32;
``fmt`` names its signal format in ``coefficients.SIGNAL_FORMATS`` (None: a
plain integer).
"""
from __future__ import annotations

from typing import NamedTuple


class Field(NamedTuple):
    name: str
    fmt: str | None
    doc: str


STATE_FIELDS: tuple[Field, ...] = (
    Field("k", None, "sample counter (stops at INT32_MAX)"),
    Field("x1_hat", "y", "observer estimate of y"),
    Field("x2_hat", "x2", "observer estimate of y'"),
    Field("theta1_hat", "theta", "regressor weight of x2_hat"),
    Field("theta2_hat", "theta", "regressor weight of tanh(f_s x2_hat)"),
    Field("D1_hat", "theta", "step-1 disturbance bound estimate"),
    Field("xi_hat", "xi", "estimate of 1/a0"),
    Field("Xi_hat", "theta", "actuator bias bound estimate"),
    Field("prev_D1_hat", "theta", "D1_hat of the previous sample (Delta1)"),
    Field("prev_yd", "y", "y_d of the previous sample"),
    Field("prev_dyd", "y", "y_d' of the previous sample"),
    Field("prev_mu", "mu", "enforced funnel mu_eff of the previous sample"),
    Field("prev_rate", "mu", "mu'/mu of the previous sample over its widening, capped"),
    Field("prev_inv_width", "invw", "1 / tanh width of the previous sample"),
    Field("sat_events", None, "saturation events since init (stops at INT32_MAX)"),
    Field("z1", "y", "diagnostics of the last step: mu e"),
    Field("z2", "x2", "z2 = x2_hat - alpha1"),
    Field("beta", "beta", "beta of (50)"),
    Field("v_unlimited", "beta", "command before the output limit"),
    Field("saturated", None, "1 when the command exceeded the voltage limit"),
    Field("omega", "y", "widening of the enforced funnel, 1/mu_eff - 1/mu (rad)"),
    # the delay line of a drive that applies a command delay_samples periods later
    # (oldest first; as many slots as PPAFTC_DELAY_SAMPLES uses, at most DELAY_SLOTS)
    Field("v_line0", "beta", "command in flight, oldest"),
    Field("v_line1", "beta", "command in flight"),
    Field("v_line2", "beta", "command in flight"),
    Field("v_line3", "beta", "command in flight, newest with a delay of 4"),
    Field("velocity_correction", "y", "integral action: correction c of y_d' (rad/s)"),
    Field("v_smooth", "beta", "flicker headroom: low-pass of the applied command"),
    Field("v_prev", "beta", "slew limit: the previous applied command"),
    # set by ppaftc_init from the generated header: the golden vectors carry it in every
    # row, so a replay of vectors made for other constants fails at its first row
    Field("config_id", None, "configuration ID of the constants (PPAFTC_CONFIG_ID)"),
)
DELAY_SLOTS = 4

INPUT_FIELDS: tuple[Field, ...] = (
    Field("y", "y", "measured output"),
    Field("yd", "y", "reference y_d"),
    Field("dyd", "y", "y_d'"),
    Field("ddyd", "y", "y_d''"),
)

OUTPUT_FIELDS: tuple[Field, ...] = (
    Field("v", "beta", "command (after the optional output limit)"),
)

# Filled only in a build with PPAFTC_DIAGNOSTICS defined (the host build the
# tests use); a port leaves it undefined and pays nothing for them.
DIAGNOSTIC_FIELDS: tuple[Field, ...] = (
    Field("mu", "mu", "funnel mu(t_k)"),
    Field("rate", "mu", "mu'/mu, capped at start-up"),
    Field("inv_width", "invw", "1 / tanh width of the D1 term"),
    Field("s", "s", "s = z1 chi mu"),
    Field("alpha1", "alpha", "virtual control alpha1 (31)"),
    Field("dalpha_dx1", "s", "d alpha1 / d x1"),
    Field("delta1", "s", "Delta1, the known part of alpha1'"),
    Field("z2", "x2", "z2 = x2_hat - alpha1"),
    Field("beta", "beta", "beta of (50)"),
    Field("v_unlimited", "beta", "command before the output limit"),
    Field("omega", "y", "widening of the enforced funnel (rad)"),
)


def names(fields: tuple[Field, ...]) -> tuple[str, ...]:
    return tuple(f.name for f in fields)
