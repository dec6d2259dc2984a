"""``python -m cops.cli`` runs the ``cops-sweep`` command line."""

from cops.cli import main

main()
