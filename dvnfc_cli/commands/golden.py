"""`dvnfc golden update SCENARIO...` and `dvnfc golden check [SCENARIO...]`.

`update` re-records goldens on purpose: it runs `simulate` with the golden's recorded settings
(camera mode, seed, duration, `--set` overrides; options given on the command line win, and a
new golden defaults to the scenario's seed and duration and the rendered camera), then writes
`golden/<scenario>/` (keeping its tolerance.yaml). `check` never writes a golden: it re-runs
every scenario that has one (or those named: a scenario file runs against the golden of its
name) with the recorded settings, compares the run with
the golden (dvnfc_cli.score.golden) and, on failure, writes expected / actual / difference plots
and `golden_check.json` into that scenario's run directory.

Both validate every input before the first (long) run: scenario names and files, the settings
recorded in provenance.json with their `--set` overrides, and for `check` every golden itself
(a broken golden, e.g. a trajectory CSV without samples, is exit 2 naming the file, never a
pass). The `recording ...` / `checking ...` progress lines come only after that, so a bad input
gives one error line.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import shlex
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dvnfc_cli.errors import InputError, Interrupted, Stopped, stop_word
from dvnfc_cli.io import atomic
from dvnfc_cli.scenario import load_scenario, names_a_file, override_key, resolve_scenario
from dvnfc_cli.score import golden as g
from dvnfc_cli.signals import runs_in_sequence

DEFAULT_GOLDEN_ROOT = Path("golden")
CHECK_REPORT = "golden_check.json"
CAMERAS = ("rendered", "geometric")


@dataclass(frozen=True)
class GoldenSettings:
    """How a golden's run is (re-)made."""

    scenario: str
    """A corpus name or a scenario file."""
    camera: str
    seed: int | None
    duration_s: float | None
    overrides: tuple[str, ...]

    def command(self, name: str, golden_root: Path | None = None) -> str:
        """The `dvnfc golden update` that re-records it (`--golden-dir` unless the default)."""
        parts = ["dvnfc", "golden", "update", name, "--camera", self.camera]
        if self.seed is not None:
            parts += ["--seed", str(self.seed)]
        if self.duration_s is not None:
            parts += ["--duration", repr(float(self.duration_s))]
        for o in self.overrides:
            parts += ["--set", o]
        if golden_root is not None and golden_root != DEFAULT_GOLDEN_ROOT:
            parts += ["--golden-dir", str(golden_root)]
        return shlex.join(parts)


def _recorded(golden_dir: Path) -> dict[str, Any]:
    return g.read_json_object(golden_dir / g.PROVENANCE_FILE)


def settings_for(
    scenario: str,
    golden_dir: Path,
    *,
    camera: str | None = None,
    seed: int | None = None,
    duration_s: float | None = None,
    overrides: Sequence[str] | None = None,
) -> GoldenSettings:
    """Command-line options, else what the golden recorded, else the defaults."""
    rec = _recorded(golden_dir)
    prov = golden_dir / g.PROVENANCE_FILE
    cam = camera or str(rec.get("camera", "rendered"))
    if cam not in CAMERAS:
        raise InputError(f"camera must be rendered or geometric, not {cam!r}", path=golden_dir)
    rec_seed = rec.get("seed")
    if rec_seed is not None and (not isinstance(rec_seed, int) or isinstance(rec_seed, bool) or rec_seed < 0):
        raise InputError(f"seed: expected a non-negative integer, got {rec_seed!r}", path=prov)
    rec_duration = rec.get("duration_s")
    if rec_duration is not None and (
        isinstance(rec_duration, bool)
        or not isinstance(rec_duration, int | float)
        or not (math.isfinite(rec_duration) and rec_duration > 0)
    ):
        raise InputError(
            f"duration_s: expected a positive number of seconds, got {rec_duration!r}", path=prov
        )
    rec_overrides = rec.get("overrides", [])
    if not isinstance(rec_overrides, list) or not all(isinstance(o, str) for o in rec_overrides):
        raise InputError(
            f"overrides: expected a list of key.path=value strings, got {rec_overrides!r}", path=prov
        )
    return GoldenSettings(
        scenario=scenario,
        camera=cam,
        seed=seed if seed is not None else rec_seed,
        duration_s=duration_s
        if duration_s is not None
        else (None if rec_duration is None else float(rec_duration)),
        overrides=tuple(overrides) if overrides is not None else tuple(rec_overrides),
    )


def _stamp() -> str:
    return _dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def _run(settings: GoldenSettings, run_dir: Path, extra: Sequence[str], progress: bool) -> dict[str, Any]:
    from dvnfc_cli.commands.simulate import SimulateRequest, run_simulation

    overrides = (*settings.overrides, *extra)
    # a `--set seed=...` or `--set duration_s=...` wins over the recorded seed and duration
    # (they were passed as --seed / --duration, which override the scenario: the --set was lost)
    keys = {override_key(o) for o in overrides}
    return run_simulation(
        SimulateRequest(
            scenario=settings.scenario,
            out_dir=run_dir,
            seed=None if "seed" in keys else settings.seed,
            duration_s=None if "duration_s" in keys else settings.duration_s,
            camera=settings.camera,
            images="none",
            overrides=overrides,
            force=True,
            progress=progress,
        )
    )


def _duration_of(run_dir: Path, fallback: float | None) -> float | None:
    try:
        return load_scenario(run_dir / "scenario.yaml").duration_s
    except InputError:
        return fallback


def _scenario_name(arg: str) -> tuple[str, str]:
    """(scenario name, what to pass to simulate) of a corpus name or a scenario file."""
    path = resolve_scenario(arg)
    sc = load_scenario(path)
    return sc.name, arg


def _update_source(s: str, golden_root: Path) -> tuple[str, str]:
    """(scenario name, what to simulate) of a SCENARIO of `golden update`: a corpus name or a
    scenario file; else a golden's name or its directory under `golden_root`, re-recorded from
    the scenario it was recorded from (`golden update mine` of a golden recorded from
    ../mine.yaml said "not a file and not a scenario of the corpus")."""
    try:
        return _scenario_name(s)
    except InputError:
        d = golden_root / s
        if not g.is_golden_dir(d):
            d = Path(s)
            if not (g.is_golden_dir(d) and d.resolve().parent == golden_root.resolve()):
                raise
    return _scenario_name(_recorded_source(_recorded(d), d, d.name))


def _source_to_record(arg: str, golden_dir: Path) -> str:
    """provenance.json's `scenario_source`: a corpus name as it is; a file relative to the
    golden directory, so that a check finds it from any working directory and in any clone."""
    if not Path(arg).is_file():
        return arg
    return Path(os.path.relpath(Path(arg).resolve(), golden_dir.resolve())).as_posix()


def _recorded_source(rec: dict[str, Any], golden_dir: Path, name: str) -> str:
    """What a check runs: the scenario file the golden was recorded from (relative to the golden
    directory, or to the working directory as older goldens wrote it), else the corpus scenario
    `name` (the golden's). A recorded file that is gone is an error, not the corpus namesake."""
    src = rec.get("scenario_source")
    if not isinstance(src, str) or not src or ("/" not in src and not src.endswith((".yaml", ".yml"))):
        resolve_scenario(name)
        return name
    # relative to the golden directory as the OS finds it: through a symbolic link to it,
    # golden_dir/../x is the link's parent's x, not the one the file was recorded from
    real = Path(os.path.normpath(golden_dir.resolve() / src))
    said = Path(os.path.normpath(golden_dir / src))  # as the user knows it (not golden/x/../../x.yaml)
    for candidate in (said if said.is_file() and said.samefile(real) else real, Path(src)):
        if candidate.is_file():
            return str(candidate)
    raise InputError(
        f"scenario_source: {src!r}, the scenario file it was recorded from, is not found "
        "(relative to the golden directory); re-record the golden from where the file is now",
        path=golden_dir / g.PROVENANCE_FILE,
    )


def update_goldens(
    scenarios: Sequence[str],
    *,
    golden_root: Path = DEFAULT_GOLDEN_ROOT,
    out_root: Path | None = None,
    camera: str | None = None,
    seed: int | None = None,
    duration_s: float | None = None,
    overrides: Sequence[str] | None = None,
    note: str | None = None,
    progress: bool = False,
    echo: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Re-record the goldens of `scenarios`; returns one `{scenario, golden, run_dir, command}` each.

    `note` goes into provenance.json (default: the golden's existing note)."""
    if not scenarios:
        raise InputError(
            "golden update needs at least one SCENARIO (goldens are never re-recorded implicitly)"
        )
    out_root = out_root if out_root is not None else Path("runs") / f"golden-update-{_stamp()}"
    named = [_update_source(s, golden_root) for s in scenarios]  # every input before the first run
    if golden_root.exists() and not golden_root.is_dir():
        raise InputError("not a directory (--golden-dir)", path=golden_root)
    planned: list[tuple[str, str, Path, GoldenSettings]] = []
    for name, arg in named:
        gdir = golden_root / name
        st = settings_for(arg, gdir, camera=camera, seed=seed, duration_s=duration_s, overrides=overrides)
        _validate_run_settings(st, ())
        g.check_golden_writable(gdir)  # a read-only golden is refused before its long run
        planned.append((name, arg, gdir, st))
    done: list[dict[str, Any]] = []
    for name, arg, gdir, st in planned:
        try:
            _update_one(name, arg, gdir, st, out_root, golden_root, note, progress, echo, done)
        except KeyboardInterrupt as stop:  # say which goldens were rewritten (--json prints them)
            signum = stop.signum if isinstance(stop, Stopped) else signal.SIGINT
            rewritten = ", ".join(d["golden"] for d in done) or "none"
            cut = Interrupted(
                f"golden update {stop_word(signum)}: {len(done)} of {len(planned)} goldens rewritten "
                f"({rewritten}); {gdir} was left as it was",
                signum=signum,
            )
            cut.partial_summary = done  # type: ignore[assignment]  # the list a whole update prints
            raise cut from None
    return done


def _update_one(
    name: str,
    arg: str,
    gdir: Path,
    st: GoldenSettings,
    out_root: Path,
    golden_root: Path,
    note: str | None,
    progress: bool,
    echo: Callable[[str], None] | None,
    done: list[dict[str, Any]],
) -> None:
    """Record one golden (see `update_goldens`); appends its entry to `done` once it is written."""
    run_dir = out_root / name
    if echo is not None:
        echo(f"recording {name} (camera {st.camera}) into {run_dir}")
    summary = _run(st, run_dir, (), progress)
    # the command as it can be re-typed: the seed and duration that actually ran
    st = replace(st, seed=int(summary["seed"]), duration_s=_duration_of(run_dir, st.duration_s))
    cmd = st.command(arg, golden_root)  # the file as it was given, or the corpus name
    before = _recorded(gdir)

    def written() -> None:
        omitted = [str(n) for n in _recorded(gdir).get(g.OMITTED_KEY, [])]
        done.append(
            {
                "scenario": name,
                "golden": str(gdir),
                "run_dir": str(run_dir),
                "command": cmd,
                "omitted_trajectories": omitted,
                "expect_failures": list(summary.get("failures", [])),
            }
        )
        if echo is not None:
            echo(f"wrote {gdir}")

    try:
        g.record_golden(
            run_dir,
            gdir,
            command=cmd,
            overrides=st.overrides,
            scenario_source=_source_to_record(arg, gdir),
            note=note if note is not None else str(before.get("note", "")),
        )
    except KeyboardInterrupt:  # a stop while it was written: swapped in whole (then the update
        if _recorded(gdir) != before:  # stops), or not at all
            written()
        raise
    written()


def update_warnings(done: Sequence[dict[str, Any]]) -> list[str]:
    """One line per recorded golden whose run failed its scenario's `expect`: a golden is what
    a known-good version produced, so recording a failing run is said, not refused (a scenario
    may expect what no version does yet)."""
    from dvnfc_cli.commands.score import format_failure

    out = []
    for d in done:
        fails = d.get("expect_failures") or []
        if fails:
            what = "; ".join(format_failure(f).removeprefix("FAIL ") for f in fails)
            out.append(f"{d['golden']}: recorded from a run that fails its expect: {what}")
    return out


def _golden_named(s: str, golden_root: Path) -> tuple[Path, str | None]:
    """(golden directory it may be, the scenario file to run or None) of one SCENARIO: a golden's
    name or its directory (its recorded source runs), a scenario file (it runs, against the golden
    of its scenario's name, as `golden update FILE` wrote it) or a corpus file's stem (the golden
    of its scenario's name). The directory is not checked here."""
    d = golden_root / s
    if g.is_golden_dir(d):
        return d, None
    if g.is_golden_dir(Path(s)):  # the golden directory itself
        return Path(s), None
    if names_a_file(s):
        name, source = _scenario_name(s)  # a file that does not load is its own error
        return golden_root / name, source
    with contextlib.suppress(InputError):  # a corpus file's stem, its scenario named otherwise
        return golden_root / _scenario_name(s)[0], None
    return d, None


def _goldens_to_check(scenarios: Sequence[str], golden_root: Path) -> list[tuple[Path, str | None]]:
    """(golden directory, the scenario file to run or None) of each SCENARIO (`_golden_named`);
    with none, every golden under `golden_root`."""
    where = "" if golden_root == DEFAULT_GOLDEN_ROOT else f" --golden-dir {shlex.quote(str(golden_root))}"
    if scenarios:
        planned: list[tuple[Path, str | None]] = []
        for s in scenarios:
            d, source = _golden_named(s, golden_root)
            if not g.is_golden_dir(d):
                what = repr(s) if source is None else f"{d.name!r} (the scenario of {s})"
                raise InputError(
                    f"no golden for {what} under {golden_root} (record one: "
                    f"dvnfc golden update {shlex.quote(s)}{where})"
                )
            planned.append((d, source))
        return planned
    dirs = g.list_goldens(golden_root)
    if not dirs:
        raise InputError(
            f"no golden directories under {golden_root} (record one: dvnfc golden update SCENARIO{where})"
        )
    return [(d, None) for d in dirs]


def _validate_run_settings(st: GoldenSettings, extra: Sequence[str]) -> None:
    """The scenario with the recorded and extra overrides, as `simulate` will load it (InputError)."""
    from dvnfc_cli.commands.simulate import SimulateRequest, resolve_request

    resolve_request(
        SimulateRequest(
            scenario=st.scenario,
            seed=st.seed,
            duration_s=st.duration_s,
            camera=st.camera,
            overrides=(*st.overrides, *extra),
        )
    )


def _check_plan(
    gdir: Path, source: str | None, extra: Sequence[str]
) -> tuple[Path, str, GoldenSettings, g.Golden]:
    """(golden dir, scenario name, run settings, the golden read and validated) of one check;
    `source` is the scenario file the user named, None for the golden's own."""
    name = g.scenario_of_golden(gdir)
    if source is None:
        # the file it was recorded from if there is one (a corpus scenario of the same name may
        # differ), else the corpus scenario of its name
        source = _recorded_source(_recorded(gdir), gdir, name)
    st = settings_for(source, gdir)
    _validate_run_settings(st, extra)
    return gdir, name, st, g.load_golden(gdir)


def check_goldens(
    scenarios: Sequence[str] = (),
    *,
    golden_root: Path = DEFAULT_GOLDEN_ROOT,
    out_root: Path | None = None,
    extra_overrides: Sequence[str] = (),
    progress: bool = False,
    echo: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Re-run and compare; `{"checked": [...], "failed": [{"scenario", "failures", ...}], "runs": {...}}`.

    `extra_overrides` (`--set`) are applied on top of the recorded ones: a way to ask "would this
    change pass the goldens?" without editing a scenario.
    """
    # every input before the first run
    planned = [_check_plan(d, src, extra_overrides) for d, src in _goldens_to_check(scenarios, golden_root)]
    out_root = out_root if out_root is not None else Path("runs") / f"golden-check-{_stamp()}"
    checked: list[str] = []
    failed: list[dict[str, Any]] = []
    runs: dict[str, str] = {}
    default_tolerances: list[str] = []
    changed: list[str] = []
    diffs: dict[str, list[str]] = {}

    def result() -> dict[str, Any]:
        return {
            "checked": checked,
            "failed": failed,
            "runs": runs,
            "default_tolerances": default_tolerances,
            "scenario_changed": changed,
            "scenario_diff": diffs,
            "overridden": bool(extra_overrides),
        }

    def check_one(gdir: Path, name: str, st: GoldenSettings, golden: g.Golden) -> None:
        run_dir = out_root / gdir.name
        if echo is not None:
            echo(f"checking {name} against {gdir}")
        with runs_in_sequence():  # a Ctrl-C as a run ends stops here, not at the next run
            _run(st, run_dir, tuple(extra_overrides), progress)
        check = g.compare_to_golden(run_dir, golden, plot_dir=run_dir)
        report = {
            "scenario": name,
            "golden": str(gdir),
            "run_dir": str(run_dir),
            "pass": check.passed,
            "failures": check.failures,
            "trajectories": check.deviations,
            "scenario_changed": check.scenario_changed,
            "scenario_diff": check.scenario_diff,
            "default_tolerances": golden.default_tolerances,
            "plots": [str(p) for p in check.plots],
            "overrides": [*st.overrides, *extra_overrides],
        }
        atomic.write_text(
            run_dir / CHECK_REPORT, json.dumps(report, indent=2, sort_keys=True, allow_nan=False) + "\n"
        )
        checked.append(name)
        runs[name] = str(run_dir)
        if golden.default_tolerances:
            default_tolerances.append(name)
        if check.scenario_changed:
            changed.append(name)
            diffs[name] = check.scenario_diff
        if not check.passed:
            failed.append(
                {
                    "scenario": name,
                    "failures": check.failures,
                    "run_dir": str(run_dir),
                    "plots": report["plots"],
                    "scenario_changed": check.scenario_changed,
                }
            )

    for gdir, name, st, golden in planned:
        try:
            check_one(gdir, name, st, golden)
        except KeyboardInterrupt as stop:  # the goldens checked so far are a result (--json prints it)
            signum = stop.signum if isinstance(stop, Stopped) else signal.SIGINT
            done = f"{len(checked)} of {len(planned)} goldens checked, {len(failed)} failed"
            cut = Interrupted(f"golden check {stop_word(signum)}: {done}", signum=signum)
            cut.partial_summary = {**result(), "partial": True, "stopped_in": name}
            raise cut from None
    return result()


def format_check(result: dict[str, Any]) -> str:
    from dvnfc_cli.commands.score import NO_TOLERANCE_FILE, format_failure

    bad = {f["scenario"]: f for f in result["failed"]}
    lines = []
    overridden = " (the --set options change it)" if result.get("overridden") else ""
    for name in result["checked"]:
        run_dir = result["runs"].get(name, "")
        note = [f"  note: {NO_TOLERANCE_FILE}"] if name in result.get("default_tolerances", []) else []
        if name in result.get("scenario_changed", []):  # said for a check that passes, too
            note.append(
                f"  {g.scenario_diff_note(result.get('scenario_diff', {}).get(name) or [])}{overridden}"
            )
        if name not in bad:
            lines.append(f"ok   {name}  (run {run_dir})")
            lines.extend(note)
            continue
        f = bad[name]
        lines.append(f"FAIL {name}: {len(f['failures'])} bound(s) exceeded  (run {run_dir})")
        lines.extend(f"  {format_failure(x)}" for x in f["failures"])
        lines.extend(note)
        lines.extend(f"  plot {p}" for p in f["plots"])
    n = len(result["checked"])
    lines.append(
        f"{n - len(bad)} of {n} golden(s) match"
        + ("" if not bad else f"; regression in {', '.join(sorted(bad))}")
    )
    return "\n".join(lines)


def format_update(done: list[dict[str, Any]]) -> str:
    lines = []
    for d in done:
        lines.append(f"wrote {d['golden']}  (from run {d['run_dir']}; {d['command']})")
        if d.get("omitted_trajectories"):
            lines.append(
                "  not recorded (fewer than 2 samples on the golden clock; a check fails if they "
                f"appear): {', '.join(d['omitted_trajectories'])}"
            )
    return "\n".join(lines)
