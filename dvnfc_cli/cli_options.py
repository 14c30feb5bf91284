"""Choices and helpers shared by the typer modules (cli.py, cli_score, cli_sweep, cli_compare)."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from enum import StrEnum

import typer

from dvnfc_cli.errors import DvnfcError, RunInterrupted


class CameraMode(StrEnum):
    rendered = "rendered"
    geometric = "geometric"


class ImageFormat(StrEnum):
    png = "png"
    jpeg = "jpeg"
    none = "none"


def print_json(obj: object) -> None:
    """One JSON document on stdout (sorted keys, no NaN)."""
    typer.echo(json.dumps(obj, indent=2, sort_keys=True, allow_nan=False, default=str))


def warn(line: str) -> None:
    """A warning on stderr, in the form of the errors (`dvnfc: error: ...`)."""
    typer.echo(f"dvnfc: warning: {line}", err=True)


def is_tty() -> bool:
    """Progress bars only on a terminal (stderr), quiet in CI and pipes."""
    return sys.stderr.isatty()


@contextlib.contextmanager
def partial_json_on_error(json_out: bool) -> Iterator[None]:
    """With --json, a command cut short (Ctrl-C of a run, a sweep or a comparison, a log
    damaged part-way) whose error carries the partial result it wrote (`partial_summary`)
    prints it before its exit code."""
    try:
        yield
    except (DvnfcError, RunInterrupted) as err:
        if json_out and err.partial_summary is not None:
            print_json(err.partial_summary)
        raise
