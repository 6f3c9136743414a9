"""The one error type the command line reports as a user mistake."""


class UsageError(Exception):
    """A user mistake the command line reports in one line with exit status 2."""
