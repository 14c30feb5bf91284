"""`dvnfc replay bag`: open-loop replay of a log into a new run directory.

The run directory is a full one as far as the log allows: run.mcap holds every input the stack
consumed -- /K/odom (each odometry as it was fed, in simulate's message format), /K/received
(teammates' messages), the camera ticks with their detections and camera_info -- next to the
stack's outputs and the source's ground truth, so replaying the replay gives the same stack
outputs byte for byte. trajectories/ holds `K.tum` (the UAV's ground truth where the log has
`/K/ground_truth/pose`, as simulate writes it, else the odometry the stack consumed),
`K_human_est.tum` and `human_gt.tum`.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import numpy as np

from dvnfc_cli import __version__
from dvnfc_cli.commands.simulate import (
    TumSink,
    check_output_file,
    claim_run_dir,
    default_run_dir,
    prepare_run_dir,
    progress_printer,
    refuse_replacing,
    rerun_path_in,
    write_run_file,
    write_summary,
)
from dvnfc_cli.config import Scenario
from dvnfc_cli.core.metrics import error_stats
from dvnfc_cli.errors import (
    BagError,
    DvnfcError,
    InputError,
    OutputError,
    RunInterrupted,
    ScenarioError,
    stop_signal,
)
from dvnfc_cli.io import rosmsg
from dvnfc_cli.io.images import as_rgb8
from dvnfc_cli.records import CameraFrame, FloatArray, Odometry, TeammateMessage
from dvnfc_cli.replay import Replayer, replay_topics_for_copy, trace_record
from dvnfc_cli.scenario import dump_scenario_yaml, load_scenario, override_key
from dvnfc_cli.score.log_reader import REPLAY_DEFAULTS_KEY, ends_early
from dvnfc_cli.score.run_metrics import (
    check_expectations,
    controller_step_percentiles,
    incomplete_run_failure,
)
from dvnfc_cli.signals import StopSignals, finalising
from dvnfc_cli.sim.loop import SimProgress
from dvnfc_cli.sim.sinks import CameraTick, UavTick


@dataclass(frozen=True)
class ReplayRequest:
    bag: Path
    out_dir: Path | None = None
    topics_map: Path | None = None
    scenario: Path | None = None
    overrides: tuple[str, ...] = ()
    from_s: float | None = None
    to_s: float | None = None
    trace: Path | None = None
    rerun_path: Path | None = None
    force: bool = False


def _interp(t_q: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t_q, t, p[:, k]) for k in range(3)], axis=1)


@contextlib.contextmanager
def _trace_io(path: Path | None) -> Iterator[None]:
    """A write, close or open of `--trace` that fails (a full disk, no permission) is one error
    line naming the file."""
    try:
        yield
    except OSError as err:
        raise OutputError(f"cannot write the trace: {err.strerror or err}", path=path) from err


def _write_trace_line(f: IO[str], path: Path | None, rs: Any) -> None:
    with _trace_io(path):
        f.write(json.dumps(trace_record(rs), allow_nan=False) + "\n")


def _close_trace(f: IO[str], path: Path | None) -> None:
    with _trace_io(path):
        f.close()


def _open_trace(path: Path) -> IO[str]:
    with _trace_io(path):
        return path.open("w")


def _inputs(req: ReplayRequest) -> tuple[Path, ...]:
    """The files a replay reads, which none of its outputs may replace."""
    given = (req.bag, req.scenario, req.topics_map)
    return tuple(Path(p) for p in given if p is not None)


def _check_trace(req: ReplayRequest, out_dir: Path) -> None:
    """Refuse a `--trace` file that would replace an input, one of the run's files or the rerun
    recording, or that cannot be written, before anything is written."""
    if req.trace is None:
        return
    refuse_replacing(req.trace, "--trace", run_dir=out_dir, inputs=_inputs(req))
    rerun = rerun_path_in(out_dir, req.rerun_path)
    if rerun is not None and rerun.resolve() == req.trace.resolve():
        raise InputError("is also the --rerun recording: give the trace another file", path=req.trace)
    check_output_file(req.trace, "trace")


def _same_log(bag: Path, out_dir: Path) -> bool:
    """Whether writing a run into `out_dir` would replace the log being replayed."""
    try:
        src = bag.resolve()
        out = out_dir.resolve()
    except OSError:
        return False
    return src == out or src == out / "run.mcap"


Pose = tuple[int, FloatArray, FloatArray]
"""(t_ns, p_world_m, q_xyzw)."""


def _add_increasing(track: list[Pose], pose: Pose) -> None:
    """Append to a track whose TUM stamps (float seconds) must strictly increase: a pose with
    the last one's stamp replaces it, an older one is left out."""
    if track and pose[0] * 1e-9 == track[-1][0] * 1e-9:
        track[-1] = pose
    elif not track or pose[0] * 1e-9 > track[-1][0] * 1e-9:
        track.append(pose)


class _UavTracks:
    """Each UAV's trajectory for `trajectories/K.tum`: ground truth if the log has it, else the
    odometry its stack consumed. TUM stamps (float seconds, as TumSink writes them: ns apart
    only at 1e9 s may be the same number) strictly increase: a pose with the stamp of the one
    before replaces it (a tf correction of the same instant), an older one is left out."""

    def __init__(self, uav_ids: list[str]) -> None:
        self.truth: dict[str, list[Pose]] = {u: [] for u in uav_ids}
        self.odom: dict[str, list[Pose]] = {u: [] for u in uav_ids}

    def on_truth(self, uid: str, t_ns: int, p: FloatArray, q: FloatArray) -> None:
        _add_increasing(self.truth[uid], (t_ns, p, q))

    def on_odometry(self, uid: str, odom: Odometry) -> None:
        _add_increasing(self.odom[uid], (odom.t_ns, odom.p_world_m, odom.q_xyzw))

    def to(self, tum: TumSink) -> None:
        for uid, truth in self.truth.items():
            for t_ns, p, q in truth or self.odom[uid]:  # TumSink writes the tick's pose only
                o = Odometry(t_ns, p, q, np.zeros(3), np.zeros((3, 3)))
                tum.on_uav(UavTick(t_ns, uid, o, p, q, True))


def _say_inactive_detector(replayer: Replayer, overrides: tuple[str, ...]) -> None:
    """--set detector.* on a log without camera images (a geometric or images-none run: its
    camera ticks carry the recorded detections) changes nothing: said, not silent."""
    keys = [k for k in (override_key(o) for o in overrides) if k.split(".")[0] == "detector"]
    if keys and not any(u.topic("image") for u in replayer.streams.uavs.values()):
        print(
            f"dvnfc: note: {replayer.path} has no camera images (its camera ticks carry the recorded "
            f"detections): {', '.join(keys)} of --set does not act in this replay",
            file=sys.stderr,
        )


def _say_streams(replayer: Replayer, own_log: bool) -> None:
    """What the replay used, on stderr once it worked (a replay that fails says only its one
    error line); for a dvnfc log, which holds SPEC's names and its cameras' mounts, just the
    UAVs. How the log was read when it could not be opened as it is (streamed, re-indexed, a
    damaged summary) comes first."""
    for note in replayer.reader.notes:
        print(f"dvnfc: {note}", file=sys.stderr)
    if own_log:
        print(
            f"dvnfc: streams (dvnfc log): UAVs {', '.join(replayer.uav_ids)}; camera mounts as recorded",
            file=sys.stderr,
        )
        for w in replayer.stream_warnings:  # what a --topics map left out
            print(f"dvnfc: warning: {w}", file=sys.stderr)
        return
    print(f"dvnfc: {replayer.streams.brief()}", file=sys.stderr)
    for note in replayer.mount_notes:
        print(f"dvnfc: {note}", file=sys.stderr)
    if replayer.comms is not None:
        f = replayer.cfg.fusion
        print(
            f"dvnfc: no teammates' messages in the log: the stacks exchange estimates as on board "
            f"({f.comm_rate_hz:g} Hz, {f.comm_latency_s * 1e3:g} ms latency, {f.comm_drop_prob:g} drops; "
            "fusion.* of --set)",
            file=sys.stderr,
        )
    for w in (*replayer.streams.warnings, *replayer.stream_warnings):
        print(f"dvnfc: warning: {w}", file=sys.stderr)


def _with_spec_metrics(out_dir: Path, own: dict[str, Any]) -> dict[str, Any]:
    """Every metric name of SPEC's summary.json: computed from the replay's log as `dvnfc score`
    does where the log holds the worker's truth and a scenario (a dvnfc log), else null; the
    replay's own counts (frames, detections, blobs, steps, human error) as they are."""
    from dvnfc_cli.commands.score import finite_metrics
    from dvnfc_cli.scenario import METRIC_NAMES
    from dvnfc_cli.score.log_reader import load_run
    from dvnfc_cli.score.run_metrics import compute_metrics

    scored: dict[str, Any] = {}
    with contextlib.suppress(DvnfcError):  # another project's bag: no worker truth, no scenario
        scored = compute_metrics(load_run(out_dir).data)
    return {**dict.fromkeys(METRIC_NAMES), **finite_metrics(scored), **own}


def _defaults_scenario(bag: Path, uav_ids: Sequence[str], overrides: Sequence[str]) -> Scenario:
    """The scenario defaults for a bag without an embedded scenario, with `--set` applied and
    validated (so a typo or a bad value is exit 2 naming the key). Named after the bag; the
    bag's UAV ids where they are valid scenario ids (else uav1, uav2, ...), one start each."""
    from dvnfc_cli.scenario import MAX_NAME_LEN, is_valid_uav_id, scenario_from_dict

    valid = all(is_valid_uav_id(u) for u in uav_ids)
    ids = list(uav_ids) if valid else [f"uav{i + 1}" for i in range(len(uav_ids))]
    name = re.sub(r"[^a-z0-9_]+", "_", bag.stem.lower()).strip("_")[:MAX_NAME_LEN] or "replay"
    # placeholder starts in a row 5 m behind the default worker's start (a start in him is invalid)
    doc = {"name": name, "uavs": [{"id": u, "start_m": [-5.0, 3.0 * i, 0.2]} for i, u in enumerate(ids)]}
    return scenario_from_dict(
        doc, source=f"{bag} (the defaults: the log has no scenario)", overrides=overrides
    )


def run_replay(req: ReplayRequest, *, progress: bool = False) -> dict[str, Any]:
    """Replay a log through the onboard stack; returns the summary (with `run_dir`).

    `progress`: a progress bar on stderr over the log's time span (for a terminal)."""
    with contextlib.ExitStack() as held:  # the run directory, claimed once it is known
        return _run_replay(req, progress, held)


def _run_replay(req: ReplayRequest, progress: bool, held: contextlib.ExitStack) -> dict[str, Any]:
    from dvnfc_cli.commands.kernels import prepare_kernels
    from dvnfc_cli.io.run_log import McapRunSink

    scenario = load_scenario(req.scenario, req.overrides) if req.scenario is not None else None
    # here, not in Replayer(): a Ctrl-C while they load ends the replay at once (nothing is
    # written yet) instead of landing inside numba's compiler
    prepare_kernels(notice=progress)
    replayer = Replayer(
        req.bag, scenario=scenario, topics_map=req.topics_map, from_s=req.from_s, to_s=req.to_s
    )
    if scenario is None and replayer.scenario is not None and req.overrides:
        from dvnfc_cli.scenario import scenario_from_dict, scenario_to_dict

        replayer.close()
        scenario = scenario_from_dict(
            scenario_to_dict(replayer.scenario), source=str(req.bag), overrides=req.overrides
        )
        replayer = Replayer(
            req.bag, scenario=scenario, topics_map=req.topics_map, from_s=req.from_s, to_s=req.to_s
        )
    defaults_only = scenario is None and replayer.scenario is None
    """Another project's bag without --scenario: the stacks run the defaults (with --set)."""
    if defaults_only and req.overrides:
        # another project's bag: --set applies to the defaults, validated like a scenario file
        replayer.close()
        scenario = _defaults_scenario(Path(req.bag), replayer.uav_ids, req.overrides)
        replayer = Replayer(
            req.bag, scenario=scenario, topics_map=req.topics_map, from_s=req.from_s, to_s=req.to_s
        )
    # the scenario that ran: the log's, --scenario's, or (another project's bag) the defaults
    # whose stack configuration the replay used; its name is the run's (summary, run directory)
    ran = replayer.scenario or _defaults_scenario(Path(req.bag), replayer.uav_ids, ())
    name = ran.name
    out_dir = req.out_dir if req.out_dir is not None else default_run_dir(f"replay-{name}")
    if _same_log(Path(req.bag), out_dir):
        replayer.close()
        raise InputError("is the run directory of the log being replayed; choose another --out", path=out_dir)
    try:  # every output is checked before an existing run in out_dir is replaced
        req = replace(req, rerun_path=rerun_path_in(out_dir, req.rerun_path, _inputs(req)))
        if req.rerun_path is not None:
            check_output_file(req.rerun_path, "rerun recording")
        _check_trace(req, out_dir)
        held.enter_context(claim_run_dir(out_dir))
        prepare_run_dir(out_dir, force=req.force)
    except BaseException:
        replayer.close()
        raise
    trace_f = _open_trace(req.trace) if req.trace is not None else None  # before any long work
    own_log = "dvnfc" in replayer.reader.metadata()
    ran_yaml = dump_scenario_yaml(ran)
    write_run_file(out_dir / "scenario.yaml", ran_yaml)
    meta: dict[str, dict[str, str]] = {
        # with the source simulation's camera, so a closed loop of this log re-simulates it alike
        "replay": {"source": str(req.bag), "mode": "open-loop", **_recorded_run(replayer.reader.metadata())}
    }
    if not defaults_only:
        meta["scenario"] = {"yaml": ran_yaml, "name": name}
    else:  # what `score` reads its expectations from (not a scenario a closed loop could re-run:
        # the defaults have no tower, and the worker stands at the origin)
        meta["replay"][REPLAY_DEFAULTS_KEY] = ran_yaml
    stops = StopSignals()  # Ctrl-C or SIGTERM: the replay stops between two log messages

    def stop_replay() -> None:
        replayer.stop_requested = True

    stops.on_request = stop_replay
    # installed from before the log is opened: a signal while the replay still starts stops it at
    # its first step, with the same readable log and partial summary as later
    with stops.installed():
        sink = McapRunSink(out_dir / "run.mcap", uav_ids=replayer.uav_ids, metadata=meta, images="none")
        tum = TumSink(replayer.uav_ids)
        rr = None
        if req.rerun_path is not None:
            from dvnfc_cli.config import Scenario, UavSpec
            from dvnfc_cli.viz.rerun_sink import RerunSink

            rr_scenario = replayer.scenario or Scenario(
                name="replay", uavs=tuple(UavSpec(u, (0.0, 0.0, 0.0)) for u in replayer.uav_ids)
            )
            rr = RerunSink(req.rerun_path, rr_scenario, replayer.uav_ids)
        human_t: list[float] = []
        human_p: list[np.ndarray] = []
        tracks = _UavTracks(replayer.uav_ids)
        truth_topics = {rosmsg.UavTopics(u).ground_truth_pose: u for u in replayer.uav_ids}

        logged = {t.name for t in replayer.reader.topics() if t.count}
        logged_truth = {u for topic, u in truth_topics.items() if topic in logged}
        """UAVs whose true pose the log holds: the rerun recording draws them there."""
        odom_now: dict[str, tuple[Odometry, FloatArray]] = {}
        """Each such UAV's latest odometry, drawn with the true pose that follows it."""

        def passthrough(topic: str, t_ns: int, msg: object) -> None:
            sink.copy_msg(topic, t_ns, msg)
            if topic == rosmsg.HUMAN_GT_TOPIC:
                _t, p, _q = rosmsg.pose_from_msg(msg)
                human_t.append(t_ns * 1e-9)
                human_p.append(p)
                tum.on_human(t_ns, p, _q)
                if rr is not None:
                    rr.on_human(t_ns, p, _q)
            elif topic in truth_topics:
                uid = truth_topics[topic]
                _t, p, q = rosmsg.pose_from_msg(msg)
                tracks.on_truth(uid, t_ns, p, q)
                if rr is not None and uid in odom_now:  # a dvnfc log: the true pose follows the
                    # odometry of its tick, and the recording draws the UAV where it truly is then
                    odom, v_body = odom_now[uid]
                    rr.on_uav(UavTick(t_ns, uid, odom, p, q, True, v_body))

        def consumed_odometry(uid: str, t_ns: int, odom: Odometry, v_body: FloatArray) -> None:
            sink.on_odometry(uid, t_ns, odom, v_body)
            tracks.on_odometry(uid, odom)
            if rr is None:
                return
            if uid in logged_truth:  # drawn with its true pose, which comes next (above)
                odom_now[uid] = (odom, v_body)
            else:  # positions, paths and camera frusta of the UAVs: where their odometry says
                rr.on_uav(UavTick(t_ns, uid, odom, odom.p_world_m, odom.q_xyzw, True, v_body))

        def consumed_received(uid: str, t_ns: int, msg: TeammateMessage) -> None:
            sink.on_received(uid, msg)

        replayer.passthrough_topics = tuple(replay_topics_for_copy(replayer.reader))
        replayer.on_passthrough = passthrough
        replayer.on_odometry = consumed_odometry
        replayer.on_received = consumed_received
        frames: dict[str, CameraFrame] = {}
        """Each UAV's latest frame, for the rerun recording's camera view (the log gets none)."""
        if rr is not None:
            replayer.on_frame = lambda frame: frames.__setitem__(frame.uav_id, frame)
        est_t: list[float] = []
        est_p: list[np.ndarray] = []
        controller_ms: list[float] = []
        steps = 0
        seen: dict[str, bool] = {}
        """Whether each UAV's latest step detected the worker (the progress bar's 'worker seen')."""
        show, close_bar = progress_printer(progress)
        span_ns = replayer.span_ns()
        whole_s, short_of_whole = _whole_run(replayer, req, span_ns)
        wall0 = time.perf_counter()
        error: BagError | None = None
        write_error: DvnfcError | None = None
        """Why the replay's own log could not be written (a full disk), raised once all is closed."""
        partial = interrupted = False
        t_first_ns: int | None = None
        t_last_ns: int | None = None
        try:
            for rs in replayer:
                steps += 1
                s = rs.step
                seen[s.uav_id] = s.detection.found
                t_first_ns = s.t_ns if t_first_ns is None else t_first_ns
                t_last_ns = s.t_ns
                tick = rs.tick or {}
                K = replayer.intrinsics(s.uav_id)
                mount_R, mount_p = replayer._mount(s.uav_id)
                cam_tick = CameraTick(
                    s.t_ns,
                    s.uav_id,
                    None,
                    None,
                    K,
                    mount_R,
                    mount_p,
                    s,
                    bool(tick.get("gt_visible", False)),
                    bool(tick.get("dropped", False)),
                )
                sink.on_camera(cam_tick)
                tum.on_camera(cam_tick)
                if rr is not None:
                    frame = frames.pop(s.uav_id, None)
                    rgb = (
                        as_rgb8(frame.image, frame.encoding)
                        if frame is not None and frame.t_ns == s.t_ns
                        else None
                    )
                    rr.on_camera(cam_tick if rgb is None else replace(cam_tick, rgb=rgb))
                if s.fused is not None:
                    est_t.append(s.fused.t_ns * 1e-9)
                    est_p.append(s.fused.x[:3].copy())
                if trace_f is not None:
                    _write_trace_line(trace_f, req.trace, rs)
                if s.controller_ms is not None:
                    controller_ms.append(s.controller_ms)
                if show is not None and span_ns is not None and steps % 10 == 0:
                    t0_ns, t1_ns = span_ns
                    show(
                        SimProgress(
                            (s.t_ns - t0_ns) * 1e-9,
                            (t1_ns - t0_ns) * 1e-9,
                            time.perf_counter() - wall0,
                            any(seen.values()),  # as simulate's bar: any UAV sees him
                        )
                    )
        except BagError as err:
            error = err
            partial = True
        except OutputError as err:  # the replay's log or trace could not be written: raised below
            write_error, partial = err, True
        except KeyboardInterrupt:  # the summary says the run is incomplete; raised once it is written
            partial = interrupted = True
        except BaseException:  # a bug: the summary says the run is incomplete
            partial = True
            raise
        finally:
            with finalising():  # a second Ctrl-C must not leave the run without its summary
                close_bar(not partial)
                try:  # a full disk: the run's files are closed and its summary written all the same
                    if trace_f is not None:
                        _close_trace(trace_f, req.trace)
                finally:
                    try:
                        sink.close()
                    except DvnfcError as err:  # the log could not be written to its end
                        write_error, partial = write_error or err, True
                replayer.close()
                if rr is not None:
                    rr.close()
                wall = time.perf_counter() - wall0
                # / 1e9, not * 1e-9: 33.87, not 33.870000000000005, for a whole number of milliseconds
                if t_first_ns is None or t_last_ns is None:  # no stack step: the messages read
                    t_first_ns, t_last_ns = replayer.consumed_ns or (0, 0)
                replayed_s = (t_last_ns - t_first_ns) / 1e9
                tracks.to(tum)
                tum.write(out_dir / "trajectories")
                metrics: dict[str, Any] = {
                    "frames": replayer.counters.frames,
                    "detections": replayer.counters.detections,
                    "blobs": replayer.counters.blobs,
                    "steps": steps,
                }
                if est_t and human_t:
                    errors_m = np.linalg.norm(
                        np.asarray(est_p)
                        - _interp(np.asarray(est_t), np.asarray(human_t), np.asarray(human_p)),
                        axis=1,
                    )
                    st = error_stats(errors_m)
                    metrics["human_rmse_m"] = float(st.rmse)
                    metrics["human_error_max_m"] = float(st.max)
                why = None
                if write_error is not None:
                    why = f"an output could not be written ({write_error})"
                elif partial:
                    why = "interrupted" if interrupted else "the log could not be read to its end"
                elif short_of_whole is not None:
                    why = short_of_whole
                summary: dict[str, Any] = {
                    "source": str(req.bag),
                    "scenario": name,
                    "mode": "open-loop",
                    "camera": _source_camera(replayer),
                    "dvnfc_version": __version__,
                    "partial": why is not None,
                    **({"partial_reason": why} if why is not None else {}),
                    "seed": replayer.scenario.seed if replayer.scenario is not None else None,
                    "duration_s": replayed_s,
                    "wall_s": wall,
                    "realtime_factor": replayed_s / wall if wall > 0 else None,
                    "metrics": metrics,
                    "counters": {
                        "odometry": replayer.counters.odometry,
                        "received": replayer.counters.received,
                        "frames_without_depth": replayer.counters.frames_without_depth,
                        "frames_without_odometry": replayer.counters.frames_without_odometry,
                        "duplicate_frames": replayer.counters.duplicate_frames,
                        "warnings": dict(replayer.counters.warnings),
                        **({"comms": replayer.comms.counters()} if replayer.comms is not None else {}),
                    },
                    "streams": replayer.streams.to_dict(),
                    "pass": why is None,
                    "failures": [],
                }
                incomplete = [] if why is None else [incomplete_run_failure(replayed_s, whole_s, why)]
                summary["failures"] = incomplete
                # a whole replay's summary is complete once its SPEC metrics are in (below): until
                # then the file on disk says it is not, so a stop in between leaves no "pass"
                write_summary(out_dir / "summary.json", summary if partial else _provisional(summary))
    if write_error is not None:
        write_error.partial_summary = {**summary, "run_dir": str(out_dir)}
        raise write_error
    void: list[tuple[str, int, str]] = []
    if error is None:
        with finalising():  # Ctrl-C waits for the summary (a third press stops: it stays provisional)
            void = _complete_summary(
                out_dir, summary, metrics, controller_ms, replayer, partial=partial, incomplete=incomplete
            )
    summary["run_dir"] = str(out_dir)
    if interrupted:
        raise RunInterrupted(summary, stops.signum)
    if error is not None:
        error.partial_summary = summary  # for --json: the partial run's summary, as written
        raise error
    _say_streams(replayer, own_log)
    _say_inactive_detector(replayer, req.overrides)
    for topic, n, first in void:
        print(
            f"dvnfc: warning: {req.bag}: none of the {n} images on {topic} could be used (the first: "
            f"{first}); the rest of the log was replayed",
            file=sys.stderr,
        )
    return summary


STOPPED_WHILE_SUMMING_UP = "stopped while its summary was completed"


def _provisional(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary of a whole replay before its SPEC metrics are computed: on disk it says the
    run is not complete, so a stop before the complete one replaces it leaves no false pass."""
    return {**summary, "partial": True, "partial_reason": STOPPED_WHILE_SUMMING_UP, "pass": False}


def _complete_summary(
    out_dir: Path,
    summary: dict[str, Any],
    metrics: dict[str, Any],
    controller_ms: list[float],
    replayer: Replayer,
    *,
    partial: bool,
    incomplete: list[dict[str, object]],
) -> list[tuple[str, int, str]]:
    """The summary with SPEC's metrics and the scenario's expectations, written; returns the
    image streams none of whose images could be used."""
    summary["metrics"] = _with_spec_metrics(out_dir, metrics)
    summary["metrics"]["realtime_factor"] = summary["realtime_factor"]  # the replay's own
    if controller_ms:  # the replayed formation controller's own step times
        summary["metrics"].update(controller_step_percentiles(controller_ms))
    if replayer.scenario is not None and not partial:  # judged like a run: the scenario's expect
        summary["failures"] = check_expectations(summary["metrics"], replayer.scenario.expect) + incomplete
        summary["pass"] = not summary["failures"]
    void = [] if partial else replayer.void_image_streams()
    if void:  # warned per message and replayed the rest (realdata's README); said once more
        summary["counters"]["unusable_image_streams"] = [topic for topic, _n, _first in void]
    write_summary(out_dir / "summary.json", summary)
    return void


def _whole_run(
    replayer: Replayer, req: ReplayRequest, span_ns: tuple[int, int] | None
) -> tuple[float | None, str | None]:
    """(seconds the whole replay would cover, why the log falls short of them or None).

    A simulation's log replayed whole (no --from/--to) covers the duration it was recorded with
    (not that of a --scenario or --set duration_s: the log is what it is); one that ends before
    (the simulation was killed, or interrupted) cannot pass. Any other log: its own time span, as
    far as its index (or a scan) says."""
    sc = replayer.recorded_scenario
    if sc is not None and "run" in replayer.reader.metadata() and req.from_s is None and req.to_s is None:
        end_s = None if span_ns is None else span_ns[1] / 1e9
        if end_s is None or ends_early(end_s, sc):
            at = "holds no messages" if end_s is None else f"ends at {end_s:g} s"
            return sc.duration_s, f"the log {at}, before the end of its {sc.duration_s:g} s scenario"
        return sc.duration_s, None
    return (None if span_ns is None else (span_ns[1] - span_ns[0]) / 1e9), None


RUN_KEYS = ("camera", "images")
"""What a closed loop takes from the simulation that made the log (the scenario aside)."""


def _recorded_run(metadata: dict[str, dict[str, str]]) -> dict[str, str]:
    """The camera and images of the simulation a dvnfc log comes from: its `run` metadata, or
    for an open-loop replay's log the ones it carried over from its source (empty if none)."""
    run = metadata.get("run") or {k: v for k, v in metadata.get("replay", {}).items() if k in RUN_KEYS}
    return {k: v for k, v in run.items() if k in RUN_KEYS and isinstance(v, str) and v}


def _source_camera(replayer: Replayer) -> str:
    """The camera of the simulation that made the log (see `_recorded_run`), `log` otherwise."""
    return _recorded_run(replayer.reader.metadata()).get("camera", "log")


@dataclass(frozen=True)
class _ClosedLoopSource:
    scenario: Scenario
    """What the closed loop simulates."""
    run_meta: dict[str, str]
    """The log's camera and images (`_recorded_run`)."""
    damage: str | None
    """Where a cut or corrupt log ends, None for a whole one."""
    recorded_s: float
    """The recorded scenario's whole duration."""


def _closed_loop_scenario(req: ReplayRequest) -> _ClosedLoopSource:
    """The scenario a closed-loop replay simulates, and what else it takes from the log.

    A dvnfc log's own scenario, or `--scenario FILE` for its world, UAVs and stack; the file must
    have the log's UAV ids. The worker moves as the log recorded him (its scenario's `human`,
    which made the log's ground truth: the file's own is not used), and the recorded seed and
    duration are kept; a `--set` may change any of them. `--to S` ends the simulation S seconds
    in."""
    from dvnfc_cli.io.bag_reader import open_log
    from dvnfc_cli.replay import _scenario_from_log
    from dvnfc_cli.scenario import scenario_from_dict, scenario_to_dict

    if req.from_s is not None:
        raise InputError("--from is not available with --closed-loop: the world is simulated from its start")
    if req.topics_map is not None:
        raise InputError("--topics does not apply to --closed-loop: the UAVs are the scenario's")
    if req.to_s is not None and not (math.isfinite(req.to_s) and req.to_s > 0.0):
        raise InputError(f"--to must be a finite number of seconds > 0, got {req.to_s}")
    with open_log(req.bag) as reader:
        embedded = _scenario_from_log(reader)
        run_meta = _recorded_run(reader.metadata())
        span = reader.time_range_ns()
        damage = reader.damage
    if embedded is None:  # another project's bag: no run of a scenario to re-simulate
        hint = f"dvnfc simulate {req.scenario}" if req.scenario is not None else "dvnfc simulate SCENARIO"
        raise BagError(
            "is not a dvnfc log (no scenario embedded): --closed-loop re-simulates a dvnfc run (its "
            f"scenario, seed and UAVs) and would use nothing of this bag; open-loop replay uses its "
            f"streams, `{hint}` runs a scenario",
            path=req.bag,
        )
    # the recorded run's seed and length, before the user's --set: an interrupted (or killed) run's
    # log ends early, and the closed loop re-simulates what it holds, not the whole scenario
    reached_s = embedded.duration_s if span is None else min(embedded.duration_s, span[1] / 1e9)
    if reached_s < embedded.duration_s - 1e-6:
        set_duration = any(override_key(o) == "duration_s" for o in req.overrides)
        why = f"the log is {damage}" if damage is not None else "an interrupted run"
        print(
            f"dvnfc: note: {req.bag} ends at {reached_s:g} s of its {embedded.duration_s:g} s ({why}): "
            "the closed loop runs "
            + (
                "as long as --set duration_s says"
                if set_duration
                else "as far (--set duration_s runs longer)"
            ),
            file=sys.stderr,
        )
    else:
        reached_s = embedded.duration_s
    recorded = [f"seed={embedded.seed}", f"duration_s={reached_s!r}"]
    base = load_scenario(req.scenario) if req.scenario is not None else embedded
    overrides = [*recorded, *req.overrides]
    source = f"{req.scenario}" if req.scenario is not None else f"{req.bag} (embedded)"
    raw = scenario_to_dict(base)
    other_worker = False
    if req.scenario is not None:  # the worker of the log: his recorded motion, in the file's world
        recorded_human = scenario_to_dict(embedded)["human"]
        set_human = any(override_key(o).split(".")[0].split("[")[0] == "human" for o in req.overrides)
        other_worker = raw["human"] != recorded_human and not set_human  # --set human.* says where he is
        raw["human"] = recorded_human
    sc = scenario_from_dict(raw, source=source, overrides=tuple(overrides))
    log_ids = [u.id for u in embedded.uavs]
    run_ids = [u.id for u in sc.uavs]
    if sorted(log_ids) != sorted(run_ids):  # from --scenario or from --set alike
        by_set = sorted(log_ids) == sorted(u.id for u in base.uavs)
        raise ScenarioError(
            f"ids {', '.join(run_ids)} are not the log's ({', '.join(log_ids)} in {req.bag}): "
            "--closed-loop re-simulates the log's UAVs" + (" (from --set)" if by_set else ""),
            file=source,
            field="uavs",
        )
    if req.to_s is not None and req.to_s < sc.duration_s:
        sc = scenario_from_dict(scenario_to_dict(sc), source=source, overrides=(f"duration_s={req.to_s!r}",))
    if other_worker:
        print(
            f"dvnfc: note: the worker moves as {req.bag} recorded him, not as {req.scenario}'s "
            "human block says (--set human.* changes him)",
            file=sys.stderr,
        )
    return _ClosedLoopSource(sc, run_meta, damage, embedded.duration_s)


def _mark_closed_loop(
    out_dir: Path, req: ReplayRequest, damaged: _ClosedLoopSource | None = None
) -> dict[str, Any] | None:
    """summary.json of a closed-loop run says what it is (also when it was interrupted), and for
    a `damaged` source log that the run is partial: the log could not be read to its end, so the
    re-simulation stops where it does (as an open-loop replay of it does). Returns the summary
    as written, None if there is none."""
    path = out_dir / "summary.json"
    try:
        summary: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    summary["mode"] = "closed-loop"
    summary["source"] = str(req.bag)
    if damaged is not None:
        why = "the log could not be read to its end"
        summary["partial"] = True
        summary["partial_reason"] = why
        summary["failures"] = [
            *summary.get("failures", []),
            incomplete_run_failure(damaged.scenario.duration_s, damaged.recorded_s, why),
        ]
        summary["pass"] = False
    write_summary(path, summary)
    return summary


def _trace_closed_loop(run_log: Path, trace: Path) -> None:
    """`--trace` of a closed-loop run: its stack steps, read back from the run's own log (an
    open-loop replay of a dvnfc log reproduces them exactly). The trace is emptied first: a log
    that cannot be replayed (a run interrupted before its first tick) leaves no stale lines."""
    f = _open_trace(trace)
    try:
        with Replayer(run_log) as rp:
            for rs in rp:
                _write_trace_line(f, trace, rs)
    finally:
        _close_trace(f, trace)


def run_closed_loop(req: ReplayRequest, *, progress: bool = False) -> dict[str, Any]:
    """`--closed-loop`: re-simulate the UAVs in the log's scenario world under the stack's commands.

    The scenario comes from the log's metadata (dvnfc logs) or `--scenario` (for a dvnfc log it
    must have the log's UAV ids), with `--set` overrides applied; the camera mode, seed and
    duration are the recorded run's (an interrupted run's: as far as its log goes), so with no
    change the run's trajectories come back exactly.
    The worker follows the scenario's keyframes, which is what produced the log's ground truth.
    `--to S` ends the simulation at S s; `--from` and `--topics` are refused (the world starts at
    its beginning, the UAVs are the scenario's). `--trace` is written from the new run's log.
    """
    from dvnfc_cli.commands.simulate import SimulateRequest, simulate_scenario

    source = _closed_loop_scenario(req)
    sc, run_meta = source.scenario, source.run_meta
    out_dir = (
        req.out_dir
        if req.out_dir is not None
        else Path("runs") / f"closed-loop-{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    if _same_log(Path(req.bag), out_dir):
        raise InputError("is the run directory of the log being replayed; choose another --out", path=out_dir)
    _check_trace(req, out_dir)
    sim_req = SimulateRequest(
        out_dir=out_dir,
        camera=run_meta.get("camera", "rendered"),
        images=run_meta.get("images", "png"),
        rerun_path=req.rerun_path,
        inputs=_inputs(req),
        force=req.force,
        progress=progress,
    )
    try:
        summary = simulate_scenario(
            sc,
            sim_req,
            source=f"closed-loop replay of {req.bag}",
            extra_metadata={
                "replay": {
                    "source": str(req.bag),
                    "mode": "closed-loop",
                    "overrides": json.dumps(req.overrides),
                }
            },
        )
    except KeyboardInterrupt:
        with finalising():
            _mark_closed_loop(out_dir, req)
        if req.trace is not None and (out_dir / "run.mcap").is_file():
            # the partial run's trace, from its finalised log (a second Ctrl-C cuts it short:
            # the lines written so far stay readable)
            with contextlib.suppress(DvnfcError, KeyboardInterrupt):
                _trace_closed_loop(out_dir / "run.mcap", req.trace)
        raise
    written = _mark_closed_loop(out_dir, req, source if source.damage is not None else None)
    if req.trace is not None:
        try:
            _trace_closed_loop(out_dir / "run.mcap", req.trace)
        except KeyboardInterrupt as stop:  # the run is whole, its trace is not: the summary says so
            with finalising():
                cut = {
                    **(written or summary),
                    "partial": True,
                    "partial_reason": f"stopped while the trace was written ({req.trace}: its first steps)",
                    "pass": False,
                }
                write_summary(out_dir / "summary.json", {k: v for k, v in cut.items() if k != "run_dir"})
            raise RunInterrupted({**cut, "run_dir": str(out_dir)}, stop_signal(stop)) from None
    if source.damage is not None and written is not None:  # as an open-loop replay: exit 2, run kept
        err = BagError(
            f"{source.damage}; the closed loop re-simulated the {sc.duration_s:g} s before it "
            f"(the partial run is in {out_dir})",
            path=req.bag,
        )
        err.partial_summary = {**written, "run_dir": summary.get("run_dir", str(out_dir))}
        raise err
    summary["mode"] = "closed-loop"
    summary["source"] = str(req.bag)
    world = f"the scenario of {req.scenario}" if req.scenario is not None else "the log's scenario"
    changed = f", with --set {' '.join(req.overrides)}" if req.overrides else ""
    print(  # what it picked, as the open-loop replay says its streams
        f"dvnfc: closed loop: UAVs {', '.join(u.id for u in sc.uavs)} re-simulated in {world} "
        f"({sc.name}; {sim_req.camera} camera, seed {sc.seed}){changed}",
        file=sys.stderr,
    )
    return summary


def format_replay_summary(summary: dict[str, Any]) -> str:
    """The text report of an open-loop replay: what went through the stack, the metric table of a
    log with the worker's truth (as simulate prints it), the misses, and the verdict."""
    from dvnfc_cli.commands.score import format_failure
    from dvnfc_cli.commands.simulate import format_metric_rows

    m = summary["metrics"]
    rmse = f", human RMSE {m['human_rmse_m']:.3f} m" if m.get("human_rmse_m") is not None else ""
    unplaced = m.get("blobs", 0) - m["detections"]
    blobs = f" ({unplaced} more blobs not placed: no depth or no pose there)" if unplaced > 0 else ""
    lines = [
        f"replayed {summary['source']} -> {summary['run_dir']}: {m['steps']} stack steps, "
        f"{m['frames']} frames, {m['detections']} detections{blobs}{rmse}"
    ]
    shown: set[str] = set()
    if m.get("human_rmse_m") is not None:  # scored from the log's truth: the table, as simulate
        lines += format_metric_rows(m, summary["failures"])
        shown = set(m)
    lines += [f"  {format_failure(f)}" for f in summary["failures"] if f["metric"] not in shown]
    verdict = "PASS" if summary["pass"] else ("PARTIAL" if summary.get("partial") else "FAIL")
    lines.append(f"{verdict}  ({summary['duration_s']:.1f} s replayed in {summary['wall_s']:.1f} s)")
    return "\n".join(lines)
