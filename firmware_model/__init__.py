"""Fixed-point firmware model of the PPAFTC controller.

``FIXED`` is the ``Arithmetic`` that ``ppaftc simulate --arith fixed`` runs:
integers with C semantics inside, floats only at the ADC/DAC boundary.
``derive_coefficients`` turns a ControllerConfig into the integer constants
that the model, the C header, the JSON file and the golden vectors share.
"""
from ppaftc_discrete.arithmetic import Arithmetic

from .coefficients import FixedCoefficients, derive_coefficients
from .model import FixedState, fixed_init, fixed_step, fixed_telemetry, step_q

FIXED = Arithmetic("fixed", fixed_init, fixed_step, fixed_telemetry)

__all__ = ["FIXED", "FixedCoefficients", "FixedState", "derive_coefficients", "fixed_init",
           "fixed_step", "fixed_telemetry", "step_q"]
