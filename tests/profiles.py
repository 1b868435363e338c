"""Hypothesis profiles: 'ci' (the default, quick) and 'thorough', selected with
PPAFTC_HYPOTHESIS_PROFILE=thorough (loaded by conftest.py before any test module).

A property test whose examples cost more or less than most scales the profile's
count with ``examples(ratio)`` instead of pinning a number, so that 'thorough'
runs more of every property test.  One whose examples take seconds draws a share of
the count in the fast tier and has a twin marked slow that draws the whole count
(the feasibility verdicts, the float32 generator's drive envelope)."""
import os

from hypothesis import HealthCheck, settings

PROFILE_EXAMPLES = {"ci": 12, "thorough": 200}
for _name, _count in PROFILE_EXAMPLES.items():
    settings.register_profile(_name, max_examples=_count, deadline=None,
                              suppress_health_check=[HealthCheck.too_slow])


def load() -> None:
    settings.load_profile(os.environ.get("PPAFTC_HYPOTHESIS_PROFILE", "ci"))


def examples(ratio: float) -> int:
    """``ratio`` times the active profile's example count (at least 1)."""
    return max(1, round(ratio * settings.default.max_examples))
