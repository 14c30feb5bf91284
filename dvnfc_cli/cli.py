"""The typer layer: parses options, calls one library function per command, prints results.

Every DvnfcError is caught once, in `DvnfcGroup.invoke`: one line on stderr, its exit code
(2 for bad input, 1 for failed expectations, 130 for Ctrl-C). Heavy imports happen inside the
commands so that `dvnfc --help` stays fast.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

try:  # typer >= 0.2x carries its own click
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover - older typer on the click package
    from click import exceptions as click_exceptions  # type: ignore[no-redef]

from dvnfc_cli import __version__
from dvnfc_cli.cli_options import (
    CameraMode,
    ImageFormat,
    is_tty,
    partial_json_on_error,
    print_json,
    rerun_option,
    warn,
)
from dvnfc_cli.errors import DvnfcError, RunInterrupted, stop_signal, stop_word
from dvnfc_cli.signals import sigterm_stops_the_process


def _flags_without_a_type() -> None:
    """typer 0.29's rich help shows `<bool>` beside every flag (`--json <bool>`), as if it took a
    value (`--json true` is an error); click's plain help shows nothing there. Flags get nothing
    in the rich help too. A presentation detail: where typer's internals differ, help stays as is."""
    from typer.core import TyperOption

    show = getattr(TyperOption, "display_type_rich", None)
    if show is None or getattr(show, "_dvnfc_flags", False):
        return

    def display_type_rich(self: Any, ctx: Any) -> str | None:
        if getattr(self, "is_flag", False) and self.metavar is None:
            return None
        return show(self, ctx)  # type: ignore[no-any-return]

    display_type_rich._dvnfc_flags = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_flags_without_a_type()


class DvnfcGroup(TyperGroup):
    """Root command group: the one place where dvnfc's errors become exit codes."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        """A bad option or argument is one line too (click draws a box of several), exit 2."""
        kw: dict[str, Any] = dict(
            args=args, prog_name=prog_name, complete_var=complete_var, windows_expand_args=windows_expand_args
        )
        if not standalone_mode:
            return super().main(**kw, standalone_mode=False, **extra)
        try:
            rv = super().main(**kw, standalone_mode=False, **extra)
        except getattr(click_exceptions, "NoArgsIsHelpError", ()) as err:  # `dvnfc replay`: the help
            if err.format_message():  # rich's help is printed as it is made (the message is empty)
                err.show()
            sys.exit(err.exit_code)
        except click_exceptions.ClickException as err:
            ctx = getattr(err, "ctx", None)
            where = ctx.command_path if ctx is not None else self._command_path(args)
            sub = f"{where.removeprefix('dvnfc').strip()}: " if where != "dvnfc" else ""
            typer.echo(f"dvnfc: error: {sub}{err.format_message()} (see {where} --help)", err=True)
            sys.exit(err.exit_code)
        except typer.Abort:
            typer.echo("dvnfc: aborted", err=True)
            sys.exit(1)
        sys.exit(rv if type(rv) is int else 0)  # an Exit(code) comes back as its code

    def _command_path(self, args: Sequence[str] | None) -> str:
        """`dvnfc simulate` (`dvnfc replay bag`) from the command line, for an error click raised
        without its context (`simulate --seed` with no value)."""
        words = list(sys.argv[1:] if args is None else args)
        path: list[str] = ["dvnfc"]
        group: Any = self
        for word in words:
            sub = (getattr(group, "commands", None) or {}).get(word)
            if sub is None:
                break
            path.append(word)
            group = sub
        return " ".join(path)

    def invoke(self, ctx: typer.Context) -> Any:  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except DvnfcError as err:
            typer.echo(f"dvnfc: error: {err}", err=True)
            ctx.exit(err.exit_code)
        except KeyboardInterrupt as err:
            signum = stop_signal(err)
            run_dir = err.summary.get("run_dir") if isinstance(err, RunInterrupted) else None
            where = f"; the partial run is in {run_dir}" if run_dir else ""  # its default has a timestamp
            typer.echo(f"dvnfc: {stop_word(signum)}{where}", err=True)
            ctx.exit(128 + signum)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"dvnfc {__version__}")
        raise typer.Exit()


app = typer.Typer(
    cls=DvnfcGroup,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="Replay, simulate and score multi-UAV vision-based formation control (DVNFC).",
)
scenarios_app = typer.Typer(no_args_is_help=True, help="List and validate scenario files.")
app.add_typer(scenarios_app, name="scenarios")
replay_app = typer.Typer(no_args_is_help=True, help="Replay recorded logs through the onboard stack.")
app.add_typer(replay_app, name="replay")


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version_callback, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """dvnfc: log-first replay and evaluation toolkit for multi-UAV formation control."""


@app.command()
def simulate(
    scenario: Annotated[
        str | None, typer.Argument(help="Scenario file or corpus name (default: tower_inspection).")
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Run directory (default runs/<scenario>-<time>).")] = None,
    seed: Annotated[int | None, typer.Option(help="Override the scenario's seed.")] = None,
    duration: Annotated[float | None, typer.Option(help="Override the duration in seconds.")] = None,
    camera: Annotated[
        CameraMode, typer.Option(help="rendered (MuJoCo, EGL) or geometric.")
    ] = CameraMode.rendered,
    images: Annotated[ImageFormat, typer.Option(help="How camera images are logged.")] = ImageFormat.png,
    rerun: Annotated[
        str | None,
        typer.Option(
            "--rerun",
            help="Also write a rerun recording (.rrd); a bare file name goes into the run directory.",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a scenario key: key.path=value (repeatable).")
    ] = None,
    force: Annotated[bool, typer.Option(help="Overwrite an existing run directory.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as one JSON document.")] = False,
) -> None:
    """Run a scenario in closed loop in MuJoCo and write a run directory."""
    from dvnfc_cli.commands.simulate import SimulateRequest, format_summary, run_simulation

    with partial_json_on_error(json_out):  # Ctrl-C: the partial run's summary
        summary = run_simulation(
            SimulateRequest(
                scenario=scenario,
                out_dir=out,
                seed=seed,
                duration_s=duration,
                camera=camera.value,
                images=images.value,
                rerun_path=rerun_option(rerun),
                overrides=tuple(set_ or ()),
                force=force,
                progress=is_tty() and not json_out,
                warn=warn,
            )
        )
    if json_out:
        print_json(summary)
    else:
        typer.echo(format_summary(summary))
    if not summary["pass"]:
        raise typer.Exit(1)


@app.command()
def detect(
    inputs: Annotated[
        # not click's readable check: an unreadable input is that input's error line, not the run's
        list[Path],
        typer.Argument(help="Image files or directories of images.", readable=False),
    ],
    profile: Annotated[
        str, typer.Option(help="orange | blue | gray | red | FILE.yaml with custom HSV ranges.")
    ] = "orange",
    annotate: Annotated[
        Path | None, typer.Option(help="Write annotated copies (contour, box, centroid) into this directory.")
    ] = None,
    min_area_px: Annotated[
        int | None,
        typer.Option(help="Smallest blob area in pixels (default: 20 at 240 rows, scaled with the image)."),
    ] = None,
    open_px: Annotated[
        int | None,
        typer.Option(help="Opening kernel in pixels, 0..255 (default: 3 at any size: speckle is per pixel)."),
    ] = None,
    close_px: Annotated[
        int | None,
        typer.Option(
            help="Closing kernel in pixels, 0..255 (default: 7 at 240 rows, scaled with the image)."
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Run the worker detector on images: centroid, bounding box, area per image.

    Pixel sizes are those of 320x240 frames, scaled with each image's short side (stripes stay bridged).

    Giving --open-px, --close-px or --min-area-px turns the scaling off: those sizes at any resolution.

    A file that cannot be read gets one line on stderr naming it; the others are still detected,
    the JSON lists it as not found with an "error", and the exit code is 2.
    """
    from dvnfc_cli.commands.detect import detect_images, format_report, progress_bar

    show, close_bar = progress_bar(is_tty() and not json_out)
    try:
        report = detect_images(
            inputs,
            profile=profile,
            min_area_px=min_area_px,
            open_px=open_px,
            close_px=close_px,
            annotate_dir=annotate,
            progress=show,
        )
    finally:
        close_bar()
    if json_out:
        print_json(report.results)
    else:
        typer.echo(format_report(report))
    for line in report.errors:
        typer.echo(f"dvnfc: error: {line}", err=True)
    if report.stopped is not None:  # the images done are printed above; exit 130 (143)
        raise report.stopped
    if report.errors:
        raise typer.Exit(2)


@scenarios_app.command("list")
def scenarios_list(
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """List the scenario corpus (packaged scenarios and ./scenarios)."""
    from dvnfc_cli.commands.scenarios import format_corpus, list_corpus

    rows = list_corpus()
    if json_out:
        print_json(rows)
        return
    typer.echo(format_corpus(rows))


@scenarios_app.command("validate")
def scenarios_validate(
    files: Annotated[list[Path], typer.Argument(help="Scenario YAML files.")],
    json_out: Annotated[
        bool,
        typer.Option("--json", help='One JSON document: [{"path", "valid", "field", "error", "warnings"}].'),
    ] = False,
) -> None:
    """Validate scenario files; exit 2 naming the first bad field of each bad file."""
    from dvnfc_cli.commands.scenarios import validate_files, validation_to_json

    checks = validate_files(files)
    if json_out:
        print_json(validation_to_json(checks))
    for check in checks:  # errors and warnings on stderr, with --json too
        if check.error is not None:
            typer.echo(f"dvnfc: error: {check.error}", err=True)
            continue
        if not json_out:
            typer.echo(f"ok   {check.path}")
        for line in check.warnings():
            warn(line)
    if any(check.error is not None for check in checks):
        raise typer.Exit(2)


@replay_app.command("bag")
def replay_bag(
    bag: Annotated[Path, typer.Argument(help="ROS 1 .bag, ROS 2 bag directory, or .mcap file.")],
    topics: Annotated[
        Path | None, typer.Option("--topics", help="MAP.yaml: which topics feed which UAV.")
    ] = None,
    list_: Annotated[
        bool, typer.Option("--list", help="Print topics, types, counts and the mapping; exit.")
    ] = False,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default runs/replay-<name>-<time>).")
    ] = None,
    scenario: Annotated[
        Path | None, typer.Option(help="Scenario for bags without one embedded (dvnfc logs carry theirs).")
    ] = None,
    from_: Annotated[
        float | None, typer.Option("--from", help="Start, seconds from the log's start.")
    ] = None,
    to: Annotated[float | None, typer.Option("--to", help="End, seconds from the log's start.")] = None,
    trace: Annotated[Path | None, typer.Option(help="Write one JSON line per stack step.")] = None,
    rerun: Annotated[
        str | None,
        typer.Option(
            "--rerun",
            help="Also write a rerun recording (.rrd) of the replay; a bare file name goes into "
            "the run directory.",
        ),
    ] = None,
    closed_loop: Annotated[
        bool,
        typer.Option("--closed-loop", help="Re-simulate the UAVs in the scenario world under the stack."),
    ] = False,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a scenario key (repeatable).")
    ] = None,
    force: Annotated[bool, typer.Option(help="Overwrite an existing run directory.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Replay a recorded log through the onboard stack, step by step (open loop)."""
    if list_:
        from dvnfc_cli.commands.replay_list import format_listing, list_log, listing_warnings

        listing = list_log(bag, topics)
        if json_out:
            print_json(listing)
        else:
            typer.echo(format_listing(listing))
            for line in listing_warnings(listing):  # on stderr, as every warning
                warn(f"{bag}: {line}")
        return
    from dvnfc_cli.commands.replay import ReplayRequest, run_closed_loop, run_replay

    request = ReplayRequest(
        bag=bag,
        out_dir=out,
        topics_map=topics,
        scenario=scenario,
        overrides=tuple(set_ or ()),
        from_s=from_,
        to_s=to,
        trace=trace,
        rerun_path=rerun_option(rerun),
        force=force,
    )
    if closed_loop:
        with partial_json_on_error(json_out):
            summary = run_closed_loop(request, progress=is_tty() and not json_out)
        if json_out:
            print_json(summary)
        else:
            from dvnfc_cli.commands.simulate import format_summary

            typer.echo(format_summary(summary))
        if not summary["pass"]:  # a re-simulated run is judged like `simulate`: exit 1 on a miss
            raise typer.Exit(1)
        return
    with partial_json_on_error(json_out):  # Ctrl-C, or a log damaged part-way
        summary = run_replay(request, progress=is_tty() and not json_out)
    if json_out:
        print_json(summary)
    else:
        from dvnfc_cli.commands.replay import format_replay_summary

        typer.echo(format_replay_summary(summary))
    if not summary["pass"]:  # judged by the scenario's expect, like simulate: exit 1 on a miss
        raise typer.Exit(1)


def _register_command_modules() -> None:
    """Commands that live in their own modules (score, golden, sweep, compare)."""
    from dvnfc_cli.cli_compare import register as register_compare
    from dvnfc_cli.cli_score import register as register_score
    from dvnfc_cli.cli_sweep import register as register_sweep

    register_score(app)
    register_sweep(app)
    register_compare(app)


_register_command_modules()


def main() -> None:
    """Console entry point. Once the command has returned (its output complete, or finalised
    after a Ctrl-C), a Ctrl-C (or SIGTERM) is ignored: it can change nothing any more, and it must not turn
    the exit (interpreter shutdown joins helper processes and threads) into a death by signal
    or an "interrupted" that contradicts a complete summary.json."""
    sigterm_stops_the_process()  # already so under the console script (entry.py); `python -m` too
    try:
        os.getcwd()
    except OSError as err:  # relative paths, numba's compiler and Path.resolve all need it
        sys.stderr.write(
            f"dvnfc: error: the current directory cannot be used ({err.strerror}): cd to another\n"
        )
        sys.exit(2)
    try:
        sys.exit(app(standalone_mode=True, prog_name="dvnfc"))
    except SystemExit:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise


if __name__ == "__main__":
    main()
