"""The typer layer of `dvnfc sweep`; cli.py calls `register(app)` to add it to the root app."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from dvnfc_cli.cli_options import CameraMode, ImageFormat, is_tty, partial_json_on_error, warn

__all__ = ["register"]


class SweepExecutor(StrEnum):
    local = "local"
    ray = "ray"


def sweep(
    scenarios: Annotated[
        list[str],
        typer.Argument(help="Scenario files or corpus names; each runs every configuration and seed."),
    ],
    seeds: Annotated[
        str | None,
        typer.Option(
            help="A:B is the half-open range A..B-1 (0:50 is fifty seeds); N is seed N. "
            "Default: each scenario's own seed."
        ),
    ] = None,
    grid: Annotated[
        list[str] | None,
        typer.Option(
            "--grid",
            help="key.path=v1,v2,... (repeatable): the sweep runs the product of all grids. "
            "Each key becomes a column of results.csv.",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a scenario key in every job: key.path=value.")
    ] = None,
    camera: Annotated[
        CameraMode, typer.Option(help="rendered (MuJoCo, EGL) or geometric (fast).")
    ] = CameraMode.rendered,
    duration: Annotated[
        float | None, typer.Option(help="Override every scenario's duration in seconds.")
    ] = None,
    images: Annotated[
        ImageFormat, typer.Option(help="How camera images are logged (off by default in sweeps).")
    ] = ImageFormat.none,
    executor: Annotated[
        SweepExecutor,
        typer.Option(
            help="local: a process pool here; ray: Ray tasks (needs Ray: the 'cluster' extra of dvnfc)."
        ),
    ] = SweepExecutor.local,
    workers: Annotated[
        int | None,
        typer.Option(
            help="Parallel jobs: local pool size or local Ray CPUs (default: os.cpu_count()); "
            "with --ray-address, the most jobs in flight."
        ),
    ] = None,
    ray_address: Annotated[
        str | None, typer.Option(help="Connect to this Ray cluster (HOST:6379, auto, ray://HOST:10001).")
    ] = None,
    rank_by: Annotated[
        str,
        typer.Option(
            help="Rank configurations by the mean of this metric (or pass_rate). Higher is better for "
            "visibility_*, min_*, detections, realtime_factor, pass_rate; lower for the rest. "
            "METRIC:max / METRIC:min to choose."
        ),
    ] = "visibility_any",
    top: Annotated[int, typer.Option(help="How many configurations to show per scenario.")] = 5,
    timeout_s: Annotated[
        float | None, typer.Option("--timeout-s", help="Record a job as failed after this many seconds.")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(help="Sweep directory (default runs/sweep-<time>); the same --out resumes a sweep."),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as one JSON document.")] = False,
) -> None:
    """Run scenario x seed x parameter-grid sweeps, resumably, on a process pool or on Ray.

    Writes DIR/results.csv (one row per run) and DIR/summary.csv (per scenario and configuration).

    Prints the best configurations; exit 1 when a job failed or a run missed its expectations.
    """
    from dvnfc_cli.commands.sweep import SweepRequest, format_report, run_sweep

    with partial_json_on_error(json_out):  # Ctrl-C: the partial report, as sweep.json says it
        report = run_sweep(
            SweepRequest(
                scenarios=tuple(scenarios),
                out_dir=out,
                seeds=seeds,
                grid=tuple(grid or ()),
                overrides=tuple(set_ or ()),
                camera=camera.value,
                duration_s=duration,
                images=images.value,
                executor=executor.value,
                workers=workers,
                ray_address=ray_address,
                rank_by=rank_by,
                timeout_s=timeout_s,
                top=top,
                progress=is_tty() and not json_out,
                warn=warn,
            )
        )
    if json_out:
        typer.echo(json.dumps(report, indent=2, sort_keys=True, allow_nan=False, default=str))
    else:
        typer.echo(format_report(report))
    if report["failed"] or report["passed"] < report["jobs"]:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add `dvnfc sweep` to the root app."""
    app.command("sweep")(sweep)
