"""Rerun recordings of runs and searches. Nothing in `sim` or `estimators` imports this package."""
