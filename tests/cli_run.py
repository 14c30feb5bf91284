"""The dvnfc CLI in-process, for the command tests: `dvnfc(*args)` -> (exit code, stdout, stderr);
`short_default_run(out, s)`: a short geometric run of the default scenario;
`geometric_summary(...)`: the --json document of a geometric-camera run of a scenario file,
`geometric_metrics(...)` its metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from dvnfc_cli.cli import app

runner = CliRunner()


def dvnfc(*args: str) -> tuple[int, str, str]:
    """`dvnfc ARGS` as a user types it (every command is registered by dvnfc_cli.cli)."""
    result = runner.invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr


def short_default_run(out: Path, duration_s: float) -> Path:
    """`dvnfc simulate --camera geometric --duration S --out OUT` of the default scenario: OUT (a
    run that short misses its expectations, exit 1, which the callers do not test)."""
    code, _out, err = dvnfc(
        "simulate", "--camera", "geometric", "--duration", f"{duration_s:g}", "--out", str(out)
    )
    assert code in (0, 1), err
    return out


def geometric_summary(scenario: Path, out: Path, *sets: str) -> dict[str, Any]:
    """`dvnfc simulate SCENARIO --camera geometric --images none --set ... --json` -> its document
    (a run that misses its expectations, exit 1, counts: the caller asserts on the numbers)."""
    args = ["simulate", str(scenario), "--camera", "geometric", "--images", "none", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    code, stdout, stderr = dvnfc(*args, "--json")
    assert code in (0, 1), stderr
    summary: dict[str, Any] = json.loads(stdout)
    return summary


def geometric_metrics(scenario: Path, out: Path, *sets: str) -> dict[str, Any]:
    """The metrics of `geometric_summary`."""
    metrics: dict[str, Any] = geometric_summary(scenario, out, *sets)["metrics"]
    return metrics
