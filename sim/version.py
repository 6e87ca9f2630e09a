"""The simulator's version: bumped whenever a change moves any run's result, so that runs of two versions are
never mixed (the search log and the benchmarks' records carry it). docs/simulator.md lists the versions."""

SIMULATOR_VERSION = 2
