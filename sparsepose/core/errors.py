"""The one exception type for problems a user can fix (bad input, wrong model, missing file)."""


class SparseposeError(Exception):
    """A user-facing error: the CLI prints its message and exits non-zero, without a traceback."""
