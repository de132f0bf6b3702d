"""Errors the CLI turns into one-line messages with exit status 2."""


class UserError(Exception):
    """Bad input from the user or the machine: a file, field or device and what to do.

    The message is one line and is printed as it is, without a traceback.
    """
