"""`python -m optimizer.cli` runs the `pfsm` command line."""

from optimizer.cli import main

main()
