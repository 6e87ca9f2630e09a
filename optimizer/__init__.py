"""Mutation operators, the local-search design loop, experiment protocols and the `pfsm` CLI."""
