"""Errors that the command line reports as one line with exit status 2."""


class LrgsegError(Exception):
    """Bad usage or bad input: the message names the file and the problem."""


class InputError(LrgsegError):
    """An input file is missing, empty, truncated, corrupt or unusable."""


class OutputError(LrgsegError):
    """An output cannot be written (exists without --force, unwritable folder, ...)."""
