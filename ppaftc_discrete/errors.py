"""Exceptions that mean "the user gave us something we cannot use", and one
that means "something outside this program failed while it ran".

The CLI turns the first kind into a one-line message and exit code 2,
``RuntimeFailure`` into one line and exit code 3; everything else is a bug and
is allowed to surface as a traceback.
"""


class ParameterError(ValueError):
    """A parameter is outside its valid range or violates a stability condition."""


class InputFileError(ValueError):
    """A file named on the command line cannot be used: missing, not a regular
    file, too large, not valid UTF-8, or not of its format."""


class ScenarioError(InputFileError):
    """A scenario file cannot be read or does not follow the schema."""


class UsageError(Exception):
    """A bad command-line value that argparse itself cannot catch."""


class RuntimeFailure(Exception):
    """A process the run depends on failed while it ran: an emulated processor that
    died or stopped answering (processor in the loop), a HIL node."""
