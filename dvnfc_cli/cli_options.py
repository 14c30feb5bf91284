"""Choices and helpers shared by the typer modules (cli.py, cli_score, cli_sweep, cli_compare)."""

from __future__ import annotations

import json
import sys
from enum import StrEnum

import typer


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


def is_tty() -> bool:
    """Progress bars only on a terminal (stderr), quiet in CI and pipes."""
    return sys.stderr.isatty()
