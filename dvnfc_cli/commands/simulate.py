"""`dvnfc simulate`: one closed-loop run into a run directory (SPEC "A run directory")."""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dvnfc_cli import __version__
from dvnfc_cli.config import Scenario
from dvnfc_cli.errors import InputError, RunInterrupted, ScenarioError, Stopped
from dvnfc_cli.io import atomic
from dvnfc_cli.io.output_dir import claimed_output_dir
from dvnfc_cli.io.paths import why_unwritable
from dvnfc_cli.records import FloatArray, TeammateMessage
from dvnfc_cli.scenario import (
    check_duration_option,
    dump_scenario_yaml,
    load_scenario,
    override_key,
    resolve_scenario,
    with_override_origins,
)
from dvnfc_cli.scenario_advice import advise
from dvnfc_cli.score.run_data import RunData, RunRecorder, stamp_s
from dvnfc_cli.score.run_metrics import check_expectations, compute_metrics, incomplete_run_failure
from dvnfc_cli.signals import StopSignals, finalising
from dvnfc_cli.sim.sinks import CameraTick, SimSink, UavTick

RUN_FILES = ("run.mcap", "summary.json", "scenario.yaml", "trajectories", "run.rrd")


@dataclass(frozen=True)
class SimulateRequest:
    scenario: str | None = None
    out_dir: Path | None = None
    seed: int | None = None
    duration_s: float | None = None
    camera: str = "rendered"
    images: str = "png"
    rerun_path: Path | None = None
    overrides: tuple[str, ...] = ()
    force: bool = False
    progress: bool = False
    inputs: tuple[Path, ...] = ()
    """Files the run reads besides its scenario (a replayed log): no output may replace them."""
    warn: Callable[[str], None] | None = None
    """Called with one line per piece of advice on the resolved scenario (`scenario_advice`)
    once the run has started (a start-up that fails says its error alone)."""


class TumSink:
    """Collects the TUM trajectories of a run (true poses, fused estimates)."""

    def __init__(self, uav_ids: Sequence[str]) -> None:
        self.tracks: dict[str, tuple[list[float], list[FloatArray], list[FloatArray]]] = {
            "human_gt": ([], [], [])
        }
        for u in uav_ids:
            self.tracks[u] = ([], [], [])
            self.tracks[f"{u}_human_est"] = ([], [], [])

    def _add(self, name: str, t_ns: int, p: FloatArray, q: FloatArray) -> None:
        t, ps, qs = self.tracks[name]
        t.append(stamp_s(t_ns))  # correctly rounded: epoch stamps too read back as the log's
        ps.append(np.asarray(p, float))
        qs.append(np.asarray(q, float))

    def on_uav(self, tick: UavTick) -> None:
        self._add(tick.uav_id, tick.t_ns, tick.p_true_m, tick.q_true_xyzw)

    def on_human(self, t_ns: int, p_world_m: FloatArray, q_xyzw: FloatArray) -> None:
        self._add("human_gt", t_ns, p_world_m, q_xyzw)

    def on_received(self, uav_id: str, msg: TeammateMessage) -> None:
        pass

    def on_camera(self, tick: CameraTick) -> None:
        fused = tick.step.fused
        if fused is not None:
            self._add(f"{tick.uav_id}_human_est", fused.t_ns, fused.x[:3], np.array([0.0, 0.0, 0.0, 1.0]))

    def on_status(self, t_ns: int, clearance_m: dict[str, float], collisions: list[tuple[str, str]]) -> None:
        pass

    def on_event(self, t_ns: int, kind: str, data: dict[str, object]) -> None:
        pass

    def write(self, directory: Path) -> None:
        from dvnfc_cli.io.tum import write_tum

        directory.mkdir(parents=True, exist_ok=True)
        for name, (t, p, q) in self.tracks.items():  # a track without poses: the header only
            write_tum(
                directory / f"{name}.tum",
                np.asarray(t, dtype=np.float64),
                np.asarray(p, dtype=np.float64).reshape(-1, 3),
                np.asarray(q, dtype=np.float64).reshape(-1, 4),
            )


def claim_run_dir(out_dir: Path) -> contextlib.AbstractContextManager[None]:
    """Hold the run directory (created if need be) for a run: a second simulate or replay into
    it, with --force or not, is one line and exit 2 instead of two runs writing one log."""
    return claimed_output_dir(out_dir, holders="dvnfc command", what="run directory")


def prepare_run_dir(out_dir: Path, *, force: bool) -> None:
    """Create the run directory; refuse to overwrite an existing run unless `force`."""
    existing = [name for name in RUN_FILES if (out_dir / name).exists()]
    if existing and not force:
        raise InputError(
            f"run directory already holds a run ({', '.join(existing)}); use --force to overwrite",
            path=out_dir,
        )
    try:
        for name in existing:
            target = out_dir / name
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink()
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create the run directory: {err.strerror or err}", path=out_dir) from err
    try:  # an existing directory may not be writable (permissions, a read-only mount)
        with tempfile.TemporaryFile(dir=out_dir):
            pass
    except OSError as err:
        raise InputError(f"cannot write into the run directory: {err.strerror or err}", path=out_dir) from err


def write_run_file(path: Path, text: str) -> None:
    """A text file of the run directory; a failed write is one error line naming it."""
    try:
        atomic.write_text(path, text)
    except OSError as err:
        raise InputError(f"cannot write: {why_unwritable(path, err)}", path=path) from err


def check_output_file(path: Path, what: str) -> None:
    """Refuse an output file that cannot be written (a directory, no permission) before the long
    work starts, as one line naming it; an existing file is left as it is until it is written,
    and a new one is not made yet (only its directory)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        existed = path.exists()
        with path.open("ab"):
            pass
        if not existed:
            path.unlink()
    except OSError as err:
        raise InputError(f"cannot write the {what}: {why_unwritable(path, err)}", path=path) from err


def rerun_path_in(run_dir: Path, rerun_path: Path | None, inputs: Sequence[Path] = ()) -> Path | None:
    """Where `--rerun` writes: a bare file name (`--rerun run.rrd`) goes into the run directory,
    where SPEC's run layout has `run.rrd`; a path with a directory part is used as it is. Refused
    (InputError) where it would replace one of the run's own files or one of `inputs`."""
    if rerun_path is None or rerun_path.is_absolute() or rerun_path.parent != Path("."):
        path = rerun_path
    else:
        path = run_dir / rerun_path
    if path is not None:
        refuse_replacing(path, "--rerun", run_dir=run_dir, inputs=inputs)
    return path


def refuse_replacing(path: Path, option: str, *, run_dir: Path | None, inputs: Sequence[Path] = ()) -> None:
    """InputError if the output file of `option` would be one of the run's own files (`--rerun
    run.mcap` wrote the recording over the log, `--rerun summary.json` was overwritten by the
    summary) or would replace a file the command reads (`replay bag a.mcap --trace a.mcap`
    emptied the log before reading it): checked before anything is written."""
    target = path.resolve()
    run = run_dir.resolve() if run_dir is not None else None
    for name in RUN_FILES:
        own = None if run is None else run / name
        if own is None or (name == "run.rrd" and option == "--rerun"):
            continue
        if target == own or own in target.parents:
            raise InputError(
                f"is the run's own {name}: the {option} output would replace it or be replaced; "
                f"choose another file",
                path=path,
            )
    for given in inputs:
        source = given.resolve()
        same = target == source or _same_file(target, source)
        if same or source in target.parents:  # a bag directory's files too
            where = "an input" if same else f"inside {given}, an input"
            raise InputError(
                f"is {where} of this command: the {option} output would replace it; choose another file",
                path=path,
            )


def _same_file(a: Path, b: Path) -> bool:
    """Whether two existing paths are one file (a hard link)."""
    try:
        return a.is_file() and b.is_file() and a.samefile(b)
    except OSError:
        return False


def default_run_dir(name: str) -> Path:
    """`runs/<name>-<YYYYmmdd-HHMMSS>`, with `-2`, `-3`, ... when a run of the same second exists."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{name}-{stamp}"
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    atomic.write_text(path, json.dumps(_json_safe(summary), indent=2, sort_keys=True, allow_nan=False) + "\n")


def progress_printer(enabled: bool) -> tuple[Callable[[Any], None] | None, Callable[[bool], None]]:
    """A progress bar on stderr: (update with a SimProgress-like record, close(completed)); a
    completed run's bar closes at 100 %. (None, no-op) when not enabled."""
    if not enabled:
        return None, lambda completed: None
    from tqdm import tqdm

    bar = tqdm(
        total=100,
        unit="%",
        file=sys.stderr,
        dynamic_ncols=True,
        leave=True,
        # the percentage first: a narrow terminal cuts the status, not the progress
        bar_format="{percentage:3.0f}%|{bar}| {desc}",  # the status as desc: no ", " a postfix gets
    )
    last = [0]
    shown: list[tuple[float, float]] = []
    """(duration, real-time factor) of the last update."""

    def update(p: Any) -> None:
        pct = int(100 * p.t_s / p.duration_s) if p.duration_s > 0 else 100
        if pct > last[0]:
            bar.update(pct - last[0])
            last[0] = pct
        rtf = p.t_s / p.wall_s if p.wall_s > 0 else 0.0
        seen = "seen" if p.visible_now else "LOST"
        shown[:] = [(p.duration_s, rtf)]
        bar.set_description_str(
            f"t={p.t_s:6.1f}/{p.duration_s:.0f}s  rtf={rtf:5.1f}x  worker {seen}", refresh=False
        )

    def close(completed: bool) -> None:
        if completed and last[0] < 100:
            bar.update(100 - last[0])
        if completed and shown:  # the whole run, not the last update's time
            ((duration, rtf),) = shown
            bar.set_description_str(f"t={duration:6.1f}/{duration:.0f}s  rtf={rtf:5.1f}x", refresh=False)
        bar.close()

    return update, close


def resolve_request(req: SimulateRequest) -> tuple[Path, Scenario]:
    # the options are checked as options (the scenario's own check would blame a --set)
    if req.seed is not None and (isinstance(req.seed, bool) or not isinstance(req.seed, int) or req.seed < 0):
        raise InputError(f"--seed must be a non-negative integer, not {req.seed!r}")
    check_duration_option(req.duration_s)
    path = resolve_scenario(req.scenario)
    overrides = list(req.overrides)
    replaced = {k for k, v in (("seed", req.seed), ("duration_s", req.duration_s)) if v is not None}
    if any(override_key(o) in replaced for o in overrides):
        load_scenario(path, overrides)  # a --set that --seed / --duration replaces is still checked
    origins = [f"--set {override_key(o)}" for o in overrides]
    if req.seed is not None:
        overrides.append(f"seed={req.seed}")
        origins.append("--seed")
    if req.duration_s is not None:
        overrides.append(f"duration_s={req.duration_s}")
        origins.append("--duration")
    try:
        return path, load_scenario(path, overrides)
    except ScenarioError as err:  # a field made invalid by them names the options they came from
        named = with_override_origins(err, overrides, origins)
        if named is None:
            raise
        raise named from None


def run_simulation(req: SimulateRequest) -> dict[str, Any]:
    """Run one scenario in closed loop; returns the summary (with `run_dir`).

    KeyboardInterrupt is finalised here (log closed and readable, summary `partial: true`)
    and then re-raised for the CLI to exit 130.
    """
    path, sc = resolve_request(req)
    return simulate_scenario(sc, req, source=str(path))


def simulate_scenario(
    sc: Scenario,
    req: SimulateRequest,
    *,
    source: str,
    extra_metadata: dict[str, dict[str, str]] | None = None,
) -> dict[str, Any]:
    """`run_simulation` for an already resolved scenario (closed-loop replay uses it directly).

    Ctrl-C at any point from here on ends with a readable run.mcap, a summary.json that says
    `"partial": true` and KeyboardInterrupt; a start-up that fails (the world cannot be built)
    takes back the files it made, so the same command can be run again without --force."""
    if req.camera not in ("rendered", "geometric"):
        raise InputError(f"--camera must be rendered or geometric, not {req.camera!r}")
    if req.images not in ("png", "jpeg", "none"):
        raise InputError(f"--images must be png, jpeg or none, not {req.images!r}")
    if req.camera == "geometric":  # no frames: the log, its metadata and the summary say none
        req = replace(req, images="none")
    stops = StopSignals()  # Ctrl-C or SIGTERM: the start-up ends at once, the loop after its tick
    with stops.installed(), contextlib.ExitStack() as held:
        return _simulate(sc, req, source, extra_metadata, stops, held)


def _take_back(out_dir: Path, dir_existed: bool, rerun: Path | None, rerun_existed: bool) -> None:
    """Remove what a failed start-up made: its run files (the directory too if it made it)."""
    if rerun is not None and not rerun_existed:
        with contextlib.suppress(OSError):  # e.g. its "parent" is a file: there is nothing to remove
            rerun.unlink(missing_ok=True)
    for name in RUN_FILES:
        target = out_dir / name
        with contextlib.suppress(OSError):
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink(missing_ok=True)
    if not dir_existed:
        with contextlib.suppress(OSError):  # not empty: something else was put there meanwhile
            out_dir.rmdir()


def _simulate(
    sc: Scenario,
    req: SimulateRequest,
    source: str,
    extra_metadata: dict[str, dict[str, str]] | None,
    stops: StopSignals,
    held: contextlib.ExitStack,
) -> dict[str, Any]:
    """The run; `held` keeps the run directory claimed until the caller's block ends."""
    out_dir = req.out_dir if req.out_dir is not None else default_run_dir(sc.name)
    inputs = (*req.inputs, *((Path(req.scenario),) if req.scenario is not None else ()))
    req = replace(req, rerun_path=rerun_path_in(out_dir, req.rerun_path, inputs))
    dir_existed = out_dir.exists()
    rerun_existed = req.rerun_path is not None and req.rerun_path.exists()
    held.enter_context(claim_run_dir(out_dir))
    try:  # every output is checked before an existing run in out_dir is replaced (--force)
        if req.rerun_path is not None:
            check_output_file(req.rerun_path, "rerun recording")
        prepare_run_dir(out_dir, force=req.force)
    except BaseException:
        if not dir_existed:  # made by the claim: nothing of this run is left behind
            with contextlib.suppress(OSError):
                out_dir.rmdir()
        raise
    uav_ids = [u.id for u in sc.uavs]
    data = RunData(
        uav_ids=uav_ids,
        standoff_m=sc.controller.standoff_m,
        settle_tol_m=sc.sim.settle_tol_m,
        first_motion_s=None,
        approach_s=sc.sim.approach_s,
    )
    mcap: McapRunSink | None = None
    sim: Simulation | None = None
    wall0 = time.perf_counter()

    def stop_starting() -> None:  # nothing has run yet: a signal ends the start-up at once
        raise Stopped(stops.signum)

    metadata = {
        "scenario": {"yaml": dump_scenario_yaml(sc), "source": str(source), "name": sc.name},
        "run": {"camera": req.camera, "images": req.images, "seed": str(sc.seed)},
        **(extra_metadata or {}),
    }
    try:
        stops.on_request = stop_starting
        if stops.requested:  # a signal came while the scenario was being resolved
            stop_starting()
        # the heavy modules (MuJoCo, numba, the log writer) load inside the Ctrl-C-safe start-up
        from dvnfc_cli.commands.kernels import prepare_kernels
        from dvnfc_cli.io.run_log import McapRunSink
        from dvnfc_cli.sim.loop import SimOptions, Simulation

        write_run_file(out_dir / "scenario.yaml", metadata["scenario"]["yaml"])
        # the log writer process starts first: its interpreter boots while the world is built
        mcap = McapRunSink(
            out_dir / "run.mcap", uav_ids=uav_ids, metadata=metadata, images=req.images, writer="process"
        )
        prepare_kernels(notice=req.progress)
        sim = Simulation(sc, SimOptions(camera=req.camera, images=req.images), [])
        built = sim

        def stop_sim() -> None:
            built.stop_requested = True

        stops.on_request = stop_sim  # from here on a signal stops the loop after its current tick
    except BaseException as err:
        if not (isinstance(err, KeyboardInterrupt) or stops.requested):  # the start-up failed
            if mcap is not None:
                with contextlib.suppress(Exception):  # the start-up's error is the one to report
                    mcap.close()
            _take_back(out_dir, dir_existed, req.rerun_path, rerun_existed)
            raise
        # Ctrl-C or SIGTERM while starting, or what it broke (a stop inside `import mujoco` comes
        # out as its ImportError): an empty but complete partial run
        with finalising():
            with contextlib.suppress(Exception):
                if mcap is None:  # stopped before the log was opened: an empty but readable one
                    from dvnfc_cli.io.run_log import McapRunSink

                    mcap = McapRunSink(
                        out_dir / "run.mcap", uav_ids=uav_ids, metadata=metadata, images=req.images
                    )
                mcap.close()
            if not (out_dir / "scenario.yaml").exists():
                write_run_file(out_dir / "scenario.yaml", metadata["scenario"]["yaml"])
            if sim is not None:
                sim.close()
            data.wall_s = time.perf_counter() - wall0
            summary = _write_run_summary(out_dir, sc, req, data, partial=True)
        raise RunInterrupted(summary, stops.signum) from None
    if req.warn is not None:
        for advice in advise(sc):
            req.warn(advice.line(source))
    data.first_motion_s = sim.human.first_motion_s()
    tum = TumSink(uav_ids)
    sinks: list[SimSink] = [RunRecorder(data), mcap, tum]
    rr = None
    if req.rerun_path is not None:
        from dvnfc_cli.viz.rerun_sink import RerunSink

        rr = RerunSink(req.rerun_path, sc, uav_ids)
        sinks.append(rr)
    sim.sinks = sinks
    progress, close_progress = progress_printer(req.progress)
    partial = False
    wall0 = time.perf_counter()
    sim_s = 0.0
    with contextlib.ExitStack() as finish:
        try:
            sim_s = sim.run(progress)
        except KeyboardInterrupt:
            partial = True
            sim_s = sim.last_t_s
        finally:
            finish.enter_context(finalising())  # from here on the run's files are being completed
            close_progress(not partial and sim_s > 0.0)
            try:
                mcap.close()  # the log is part of the run: its last batches count in the wall time
            finally:  # a log that failed is reported (exit 2) after the rest is closed too
                wall = time.perf_counter() - wall0
                sim.close()
                if rr is not None:
                    rr.close()
        data.sim_s = sim_s
        data.wall_s = wall
        try:
            tum.write(out_dir / "trajectories")
        except Stopped:  # pressed again and again while they were written: they are not whole
            partial = True
            raise
        finally:  # the summary is written even when a trajectory file cannot be
            summary = _write_run_summary(
                out_dir,
                sc,
                req,
                data,
                partial=partial,
                timing={**sim.stats, "log_writer_cpu_s": mcap.writer_cpu_s},
                counters=sim.counters(),
            )
    if partial:
        raise RunInterrupted(summary, stops.signum)
    return summary


def _write_run_summary(
    out_dir: Path,
    sc: Scenario,
    req: SimulateRequest,
    data: RunData,
    *,
    partial: bool,
    timing: dict[str, Any] | None = None,
    counters: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """summary.json of the run (SPEC), returned with `run_dir`."""
    metrics = compute_metrics(data)
    failures = check_expectations(metrics, sc.expect)
    if partial:  # says why a partial run does not pass, as a bound missed does
        failures.append(incomplete_run_failure(data.sim_s, sc.duration_s, "interrupted"))
    summary: dict[str, Any] = {
        "scenario": sc.name,
        "seed": sc.seed,
        "dvnfc_version": __version__,
        "camera": req.camera,
        "images": req.images,
        "duration_s": data.sim_s,
        "wall_s": data.wall_s,
        "realtime_factor": metrics["realtime_factor"],
        "partial": partial,
        **({"partial_reason": "interrupted"} if partial else {}),
        "metrics": metrics,
        "pass": not failures and not partial,
        "failures": failures,
        "timing_s": timing or {},
        "counters": counters or {},
    }
    write_summary(out_dir / "summary.json", summary)
    summary["run_dir"] = str(out_dir)
    return summary


def format_metric_rows(metrics: dict[str, Any], failures: list[dict[str, Any]]) -> list[str]:
    """One line per metric, sorted by name: its value ("-" for null) and FAIL with the bound it missed."""
    fails = {f["metric"]: f for f in failures}
    lines = []
    for name, value in sorted(metrics.items()):
        shown = "-" if value is None else (f"{value:.4g}" if isinstance(value, float) else str(value))
        mark = f"  FAIL ({fails[name]['bound']})" if name in fails else ""
        lines.append(f"  {name:<28} {shown:>12}{mark}")
    return lines


def format_summary(summary: dict[str, Any]) -> str:
    """A short human table of a run's metrics and verdict."""
    lines = [f"run {summary['run_dir']}  scenario {summary['scenario']}  seed {summary['seed']}"]
    lines += format_metric_rows(summary["metrics"], summary["failures"])
    verdict = "PASS" if summary["pass"] else ("PARTIAL" if summary["partial"] else "FAIL")
    lines.append(f"{verdict}  ({summary['duration_s']:.1f} s simulated in {summary['wall_s']:.1f} s)")
    return "\n".join(lines)
