"""The CLI's error type: a one-line message and exit status 2."""


class UsageError(Exception):
    """Bad CLI input (argument, file, trajectory): printed as one line, exit 2."""
