"""Exceptions that mean "the user gave us something we cannot use".

The CLI turns these into a one-line message and exit code 2; everything else
is a bug and is allowed to surface as a traceback.
"""


class ParameterError(ValueError):
    """A parameter is outside its valid range or violates a stability condition."""


class ScenarioError(ValueError):
    """A scenario file cannot be read or does not follow the schema."""
