"""The ``lrgseg`` command line: one module per group of subcommands, all on one typer app.

``common`` holds the app, the error contract (exit 0 / 1 / 2, one line) and shared options; importing
each command module registers its subcommands.
"""

from lrgseg.cli import evaluate, files, models, results, segment, train  # noqa: F401 - registers the subcommands
from lrgseg.cli.common import app, main

__all__ = ["app", "main"]
