"""The typer layer of `dvnfc compare`; cli.py calls `register(app)` to add it to the root app."""

from __future__ import annotations

import json
import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from dvnfc_cli.cli_options import partial_json_on_error

__all__ = ["register"]


class CompareCamera(StrEnum):
    rendered = "rendered"
    geometric = "geometric"


def compare(
    scenarios: Annotated[
        list[str], typer.Argument(help="Scenario files or corpus names; each runs every variant and seed.")
    ],
    variants: Annotated[
        str,
        typer.Option(
            help="Comma list of controller variants (dvnfc, paper, rigid), each optionally with "
            "+ablations: fusion_off, fusion_paper, irprop+, irprop-, rprop+, rprop- (e.g. dvnfc+rprop-)."
        ),
    ] = "dvnfc,paper,rigid",
    seeds: Annotated[
        str, typer.Option(help="A:B is the half-open range A..B-1 (0:5 is five seeds); N is seed N.")
    ] = "0:5",
    camera: Annotated[
        CompareCamera,
        typer.Option(
            help="geometric (default here: fast) or rendered (MuJoCo, EGL, the detector on images)."
        ),
    ] = CompareCamera.geometric,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a scenario key in every run: key.path=value.")
    ] = None,
    duration: Annotated[
        float | None, typer.Option(help="Override every scenario's duration in seconds.")
    ] = None,
    ablations: Annotated[
        bool,
        typer.Option(
            "--ablations",
            help="Add the rows dvnfc+fusion_off, dvnfc+fusion_paper, dvnfc+rprop-, dvnfc+irprop-.",
        ),
    ] = False,
    workers: Annotated[int, typer.Option(help="Runs in parallel (a process pool); 1 runs them in turn.")] = 2,
    keep_logs: Annotated[
        bool, typer.Option("--keep-logs", help="Keep each run's run.mcap and trajectories/.")
    ] = False,
    force: Annotated[bool, typer.Option(help="Re-run the runs already finished in --out.")] = False,
    out: Annotated[
        Path | None,
        typer.Option(help="Output directory (default runs/compare-<time>); the same --out resumes."),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as one JSON document.")] = False,
) -> None:
    """Run every scenario x variant x seed and compare them side by side.

    Writes DIR/compare.csv (one row per scenario, variant and seed: scenario, variant, seed, then
    every metric of summary.json, pass, error), DIR/compare.md (mean ± std per scenario and variant) and
    DIR/compare.json, and prints the table. Exit 1 when a run raised an error.
    """
    from dvnfc_cli.commands.compare import CompareRequest, format_report, run_compare

    with partial_json_on_error(json_out):  # Ctrl-C: the partial report, as compare.json says it
        report = run_compare(
            CompareRequest(
                scenarios=tuple(scenarios),
                variants=variants,
                seeds=seeds,
                camera=camera.value,
                overrides=tuple(set_ or ()),
                duration_s=duration,
                ablations=ablations,
                out_dir=out,
                workers=workers,
                keep_logs=keep_logs,
                force=force,
                progress=sys.stderr.isatty() and not json_out,
            )
        )
    if json_out:
        doc = {k: v for k, v in report.items() if k != "table"}
        typer.echo(json.dumps(doc, indent=2, sort_keys=True, allow_nan=False, default=str))
    else:
        typer.echo(format_report(report))
    if report["errors"]:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add `dvnfc compare` to the root app."""
    app.command("compare")(compare)
