"""Metrics over runs, goldens and tolerances, plots."""
