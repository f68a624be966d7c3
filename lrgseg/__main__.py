"""``python -m lrgseg`` runs the command line, as the ``lrgseg`` script does."""

from lrgseg.cli import main

main()
