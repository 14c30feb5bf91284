"""`dvnfc score` and `dvnfc golden check|update`, added to the root app by `register(app)`.

Bad input raises dvnfc_cli.errors subclasses (the root group prints one line, exit 2); a run
that worked but failed its expectations, a golden tolerance or a golden check prints its result
and exits 1. Heavy imports happen inside the commands so that `dvnfc --help` stays fast.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from dvnfc_cli.cli_options import CameraMode, is_tty, partial_json_on_error, print_json


class AlignChoice(StrEnum):
    none = "none"
    se3 = "se3"
    sim3 = "sim3"


def score(
    run: Annotated[Path, typer.Argument(help="Run directory, its run.mcap, or a TUM trajectory file.")],
    golden: Annotated[
        Path | None,
        typer.Option(help="Golden directory (golden/<scenario>, or the golden root) to compare against."),
    ] = None,
    against: Annotated[
        Path | None,
        typer.Option(
            help="Reference: a run (its worker ground truth) or a TUM file; APE of the run's fused "
            "estimate (or of the TUM file RUN), as evo_ape."
        ),
    ] = None,
    align: Annotated[
        AlignChoice,
        typer.Option(help="Umeyama alignment before the APE: none, se3 (evo -a), sim3 (evo -as)."),
    ] = AlignChoice.none,
    uav: Annotated[
        str | None,
        typer.Option(help="Whose fused estimate --against compares (default: the first UAV that has one)."),
    ] = None,
    t_max_diff: Annotated[
        float, typer.Option("--t-max-diff", help="Largest stamp difference of an associated pair (s).")
    ] = 0.01,
    t_offset: Annotated[
        float, typer.Option("--t-offset", help="Added to the estimate's stamps for the association (s).")
    ] = 0.0,
    plot: Annotated[
        Path | None,
        typer.Option(
            help="Write the run's figure (PNG); with --against also NAME_ape.png, the comparison "
            "(TUM files: the comparison only)."
        ),
    ] = None,
    report: Annotated[
        Path | None, typer.Option(help="Write one self-contained HTML page: metrics, plots, scenario.")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as one JSON document.")] = False,
) -> None:
    """Score a run: metrics, the scenario's expectations, a golden's tolerances, APE against a reference."""
    from dvnfc_cli.commands.score import ScoreRequest, format_score, score_run

    result = score_run(
        ScoreRequest(
            run=run,
            golden=golden,
            against=against,
            align=align.value,
            uav=uav,
            max_diff_s=t_max_diff,
            offset_s=t_offset,
            plot=plot,
            report=report,
        )
    )
    if json_out:
        print_json(result)
    else:
        typer.echo(format_score(result))
    if not result["pass"]:
        raise typer.Exit(1)


def golden_check(
    scenarios: Annotated[
        list[str] | None,
        typer.Argument(
            help="Goldens to check: a golden's name or directory, or a scenario file (it runs against "
            "the golden of its name); default: every golden under --golden-dir."
        ),
    ] = None,
    golden_dir: Annotated[Path, typer.Option(help="The golden root.")] = Path("golden"),
    out: Annotated[
        Path | None,
        typer.Option(
            help="Run directories go to OUT/<scenario> (replaced); default runs/golden-check-<time>."
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Extra scenario override on top of the recorded ones (repeatable)."),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as one JSON document.")] = False,
) -> None:
    """Re-run every scenario that has a golden, compare, exit 1 on regression (never writes a golden)."""
    from dvnfc_cli.commands.golden import check_goldens, format_check

    with partial_json_on_error(json_out):  # Ctrl-C: the goldens checked so far
        result = check_goldens(
            tuple(scenarios or ()),
            golden_root=golden_dir,
            out_root=out,
            extra_overrides=tuple(set_ or ()),
            progress=is_tty() and not json_out,
            echo=None if json_out else (lambda s: typer.echo(s, err=True)),
        )
    if json_out:
        print_json(result)
    else:
        typer.echo(format_check(result))
    if result["failed"]:
        raise typer.Exit(1)


def golden_update(
    scenarios: Annotated[list[str], typer.Argument(help="Scenarios to re-record (corpus names or files).")],
    golden_dir: Annotated[Path, typer.Option(help="The golden root.")] = Path("golden"),
    out: Annotated[
        Path | None,
        typer.Option(
            help="Run directories go to OUT/<scenario> (replaced); default runs/golden-update-<time>."
        ),
    ] = None,
    camera: Annotated[
        CameraMode | None, typer.Option(help="Camera mode (default: the golden's, else rendered).")
    ] = None,
    seed: Annotated[
        int | None, typer.Option(help="Seed (default: the golden's, else the scenario's).")
    ] = None,
    duration: Annotated[
        float | None, typer.Option(help="Duration in seconds (default: the golden's, else the scenario's).")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Scenario overrides to record with (default: the golden's). Repeatable."),
    ] = None,
    note: Annotated[
        str | None, typer.Option(help="Free text for provenance.json (default: the golden's note).")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as one JSON document.")] = False,
) -> None:
    """Re-record goldens on purpose: simulate with the golden's settings, write golden/<scenario>/."""
    from dvnfc_cli.commands.golden import format_update, update_goldens, update_warnings

    done = update_goldens(
        scenarios,
        golden_root=golden_dir,
        out_root=out,
        camera=None if camera is None else camera.value,
        seed=seed,
        duration_s=duration,
        overrides=None if set_ is None else tuple(set_),
        note=note,
        progress=is_tty() and not json_out,
        echo=None if json_out else (lambda s: typer.echo(s, err=True)),
    )
    for line in update_warnings(done):
        typer.echo(f"dvnfc: warning: {line}", err=True)
    if json_out:
        print_json(done)
    else:
        typer.echo(format_update(done))


def register(app: typer.Typer) -> None:
    """Add `score` and the `golden` group (`check`, `update`) to the root app."""
    app.command("score")(score)
    golden_app = typer.Typer(no_args_is_help=True, help="Record and check golden trajectories.")
    golden_app.command("check")(golden_check)
    golden_app.command("update")(golden_update)
    app.add_typer(golden_app, name="golden")
