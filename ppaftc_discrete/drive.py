"""A physical drive between the controller and the motor: H-bridge, encoder, timing.

    drive = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1)
    y_meas = measured_angle(drive, x1)          # what the encoder counter reads
    v_bridge = applied_voltage(drive, v)        # what the H-bridge puts on the motor
    line = delay_init(drive)                    # commands still in flight
    v_now, line = delay_push(line, v_bridge)    # the command the motor gets now

Every function is pure; the delay line is an explicit tuple that the caller
carries from sample to sample.  ``DriveConfig()`` is the ideal drive of the
paper: no limit, an exact sensor, no delay.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ParameterError
from .ops import SCALAR, Ops

TWO_PI = 2.0 * math.pi
MAX_DELAY_SAMPLES = 100
MAX_PWM_BITS = 32
# sensor-aware bounds the controller derives from an encoder (controller_fields)
ENCODER_OUTER_SLOPE = 100.0        # 1/s: slope of step 1's robust term in e
ENCODER_FLICKER_FRACTION = 0.6     # of the voltage limit: what one count may move v by
ENCODER_FLICKER_VOLTS = 15.0       # the same without a voltage limit
# integral action of step 1 with an encoder (1/s^2): the low-frequency gain that the
# bounded proportional gains lack (docs/drive.md section 3.6; 2000 and more limit-cycle)
ENCODER_INTEGRAL_GAIN = 1000.0
# braking curve under a voltage limit (docs/drive.md section 3.7): a_b is this fraction of
# the nominal actuator's acceleration at the limit (on case 1, 0.25 to 2 keep the effective
# funnel; the overload of section 8 returns fastest near 1: 0.70 s, 0.85 s at 0.25, 1.06 s at 2)
BRAKING_FRACTION = 1.0
# with an encoder under a voltage limit (docs/drive.md section 3.8): the inner gain bound
# scaled by the headroom of the smoothed command, and a slew limit of the command that
# crosses from 0 to the limit in COMMAND_SLEW_TIME time constants of the faster loop,
# 1 / max(b_nom G_max, S_max / 3) (2028 V/s at 24 V and 4096 counts; at 1 kHz 0.54 of
# them limit-cycles)
FLICKER_HEADROOM = 2.0
COMMAND_SLEW_TIME = 0.4


@dataclass(frozen=True)
class DriveConfig:
    """The drive of one run.

    voltage_limit: the H-bridge clamps the applied voltage to +-limit (None: unlimited).
    encoder_cpr:   counts per revolution of the quadrature counter (0: exact angle).
    delay_samples: the command computed from y_k reaches the motor at t_{k+delay}.
    pwm_bits:      resolution of the bridge's duty cycle over [-limit, +limit]
                   (None: continuous); needs a voltage limit.
    """

    voltage_limit: float | None = None
    encoder_cpr: int = 0
    delay_samples: int = 0
    pwm_bits: int | None = None

    def __post_init__(self) -> None:
        validate_drive(self)

    @property
    def is_ideal(self) -> bool:
        return (self.voltage_limit is None and self.encoder_cpr == 0 and self.delay_samples == 0
                and self.pwm_bits is None)

    @property
    def count_rad(self) -> float:
        """One encoder count in rad (0.0 for an exact sensor)."""
        return TWO_PI / self.encoder_cpr if self.encoder_cpr else 0.0

    @property
    def voltage_lsb(self) -> float:
        """One step of the bridge's output in V (0.0 when continuous)."""
        return pwm_lsb(self.voltage_limit, self.pwm_bits)


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def validate_drive(d: DriveConfig) -> None:
    if d.voltage_limit is not None:
        if isinstance(d.voltage_limit, bool) or not isinstance(d.voltage_limit, (int, float)) \
                or not math.isfinite(d.voltage_limit) or d.voltage_limit <= 0:
            raise ParameterError(f"drive.voltage_limit must be a positive number of volts, "
                                 f"got {d.voltage_limit!r}")
    if not _is_int(d.encoder_cpr) or d.encoder_cpr < 0:
        raise ParameterError(f"drive.encoder_cpr must be a whole number >= 0 (0 = exact), "
                             f"got {d.encoder_cpr!r}")
    if not _is_int(d.delay_samples) or not 0 <= d.delay_samples <= MAX_DELAY_SAMPLES:
        raise ParameterError(f"drive.delay_samples must be a whole number in 0..{MAX_DELAY_SAMPLES}, "
                             f"got {d.delay_samples!r}")
    if d.pwm_bits is not None:
        if not _is_int(d.pwm_bits) or not 2 <= d.pwm_bits <= MAX_PWM_BITS:
            raise ParameterError(f"drive.pwm_bits must be a whole number in 2..{MAX_PWM_BITS}, "
                                 f"got {d.pwm_bits!r}")
        if d.voltage_limit is None:
            raise ParameterError("drive.pwm_bits needs drive.voltage_limit (the PWM spans "
                                 "-limit..+limit)")


def pwm_lsb(voltage_limit: float | None, pwm_bits: int | None) -> float:
    """Step of a signed duty cycle of ``pwm_bits`` bits over [-limit, +limit]:
    2**(bits-1) steps from 0 to the limit."""
    if pwm_bits is None or voltage_limit is None:
        return 0.0
    return voltage_limit / float(1 << (pwm_bits - 1))


def physical_drive(drive: DriveConfig | None) -> DriveConfig | None:
    """``drive``, or None where it changes nothing (no drive, or the paper's ideal one).
    The plant process applies it so (a caller passes a run's drive as it is);
    ``simulate`` records the enforced funnel only for a drive it is given."""
    return None if drive is None or drive.is_ideal else drive


def measured_angle(drive: DriveConfig, x1, ops: Ops = SCALAR):
    """The angle a quadrature counter reports: floor(x1 / count) counts.

    An ideal incremental counter with an edge at every multiple of one count
    holds the count of the last edge crossed, whichever the direction, so the
    reading is the floor (not the nearest count): it lies up to one count
    below the true angle, half a count on average.  Non-finite angles pass
    through, so divergence is still detected.  x1 is a float or an array (ops).
    """
    q = drive.count_rad
    if q == 0.0:
        return x1
    finite = ops.isfinite(x1)
    return ops.where(finite, ops.floor(ops.where(finite, x1, 0.0) / q) * q, x1)


def clamp_voltage(v, voltage_limit: float | None, lsb: float = 0.0, ops: Ops = SCALAR):
    """v clamped to +-limit, then rounded to the PWM step ``lsb`` (0: continuous).

    The one bridge model, used by the plant side and by the controller alike
    (the controller's observer integrates exactly what the bridge applies);
    v is a float (``ops.SCALAR``) or an array (``ops.ARRAY``)."""
    if voltage_limit is not None:
        v = ops.clip(v, -voltage_limit, voltage_limit)
    if lsb > 0.0:      # (where() evaluates both branches: round only finite values)
        finite = ops.isfinite(v)
        v = ops.where(finite, ops.round(ops.where(finite, v, 0.0) / lsb) * lsb, v)
    return v


def applied_voltage(drive: DriveConfig, v, ops: Ops = SCALAR):
    """What the H-bridge applies for a command v (a float or an array)."""
    return clamp_voltage(v, drive.voltage_limit, drive.voltage_lsb, ops)


def delay_init(drive: DriveConfig, v0: float = 0.0) -> tuple[float, ...]:
    """The commands in flight at t = 0: ``delay_samples`` of them, all v0 (the
    motor sees v0 until the first computed command arrives)."""
    return (float(v0),) * drive.delay_samples


def delay_push(line: tuple[float, ...], v: float) -> tuple[float, tuple[float, ...]]:
    """Enter the newest command; return (the command applied now, the new line).
    An empty line is no delay: v itself is applied."""
    if not line:
        return v, line
    return line[0], line[1:] + (v,)


# the fields of controller_fields that state what the drive is, not how to control it,
# and the field of DriveConfig that sets each
DRIVE_FACTS = {"voltage_limit": "voltage_limit", "pwm_lsb": "pwm_bits",
               "encoder_count_rad": "encoder_cpr", "delay_samples": "delay_samples"}


def controller_fields(drive: DriveConfig) -> dict:
    """The ControllerConfig fields through which the controller knows this drive.

    An ideal drive gives {} (today's controller, bit for bit)."""
    fields: dict = {}
    if drive.voltage_limit is not None:
        fields["voltage_limit"] = float(drive.voltage_limit)
        fields["braking_fraction"] = BRAKING_FRACTION
    if drive.pwm_bits is not None:
        fields["pwm_lsb"] = drive.voltage_lsb
    if drive.encoder_cpr:
        # Sensor-aware gains (docs/drive.md): one count of flicker through the
        # outer slope and the inner gain moves the command by at most
        # ENCODER_FLICKER_FRACTION of the limit (or ENCODER_FLICKER_VOLTS unlimited).
        flicker = (ENCODER_FLICKER_FRACTION * drive.voltage_limit
                   if drive.voltage_limit is not None else ENCODER_FLICKER_VOLTS)
        fields["encoder_count_rad"] = drive.count_rad
        fields["outer_slope_max"] = ENCODER_OUTER_SLOPE
        fields["inner_gain_max"] = flicker / (ENCODER_OUTER_SLOPE * drive.count_rad)
        fields["error_integral_gain"] = ENCODER_INTEGRAL_GAIN
        if drive.voltage_limit is not None:
            fields["flicker_headroom"] = FLICKER_HEADROOM
            fields["command_slew_time"] = COMMAND_SLEW_TIME
    if drive.delay_samples:
        fields["delay_samples"] = drive.delay_samples
    return fields
