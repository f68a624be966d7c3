"""Errors that the command line reports as one line with exit status 2.

Library code speaks parameters (``param="voxel_size"``); the CLI renders them as flags
(``--voxel-size``).  :class:`LrgsegError` is also a ``ValueError``, so ``except ValueError`` around
``lrgseg.segment(...)`` catches bad settings, as it does for scikit-learn's estimators.
"""

from __future__ import annotations


class LrgsegError(ValueError):
    """Bad usage or bad input: the message names the file or the parameter and the problem.

    ``param`` is the name of the offending parameter (as the Python API spells it), or None.
    """

    def __init__(self, message: str, *, param: str | None = None):
        super().__init__(message)
        self.param = param


class InputError(LrgsegError):
    """An input file is missing, empty, truncated, corrupt or unusable."""


class OutputError(LrgsegError):
    """An output cannot be written (exists without --force, unwritable folder, ...)."""
