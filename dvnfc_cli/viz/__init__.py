"""Visualisation sinks (rerun). Core code never logs to rerun."""
