"""Hypothesis profiles: 'ci' (default, quick) and 'thorough' (many more examples).

Select with PPAFTC_HYPOTHESIS_PROFILE=thorough.
"""
import os

from hypothesis import HealthCheck, settings

settings.register_profile("ci", max_examples=12, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", max_examples=200, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("PPAFTC_HYPOTHESIS_PROFILE", "ci"))
