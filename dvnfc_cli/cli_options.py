"""Choices and helpers shared by the typer modules (cli.py, cli_score, cli_sweep, cli_compare)."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Iterator
from enum import StrEnum
from pathlib import Path

import typer

from dvnfc_cli.errors import DvnfcError, InputError, RunInterrupted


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


def rerun_option(text: str | None) -> Path | None:
    """`--rerun` as typed: a bare file name (`run.rrd`) is kept bare, so it goes into the run
    directory; a name with a directory part is used as it is, `./mine.rrd` too (pathlib would
    drop its `./` and make it bare). A name ending in `/` is a directory, not a recording."""
    if text is None:
        return None
    if text.endswith(("/", os.sep)) or text in (".", ".."):
        raise InputError(f"--rerun {text}: names a directory; give the recording a file name (e.g. run.rrd)")
    path = Path(text)
    if path.parent == Path(".") and (os.sep in text or "/" in text):  # ./mine.rrd: here, not the run dir
        return path.absolute()
    return path
