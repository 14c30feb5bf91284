"""`dvnfc sweep` through the CLI, for the sweep tests: fast options, invocation, reading its CSVs."""

from __future__ import annotations

import csv
from pathlib import Path

from cli_run import dvnfc

FAST = ("--camera", "geometric", "--duration", "3", "--images", "none", "--workers", "2")
# The controller takes over at sim.approach_s (6 s by default): start it at 1 s so that a 3 s run
# depends on the standoff.
GRID = ("--set", "sim.approach_s=1.0", "--grid", "controller.standoff_m=4.0,6.0")


def invoke(*args: str) -> tuple[int, str, str]:
    """`dvnfc sweep ARGS`: (exit code, stdout, stderr)."""
    return dvnfc("sweep", *args)


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows) of a CSV the sweep wrote."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        return list(reader.fieldnames or []), rows
