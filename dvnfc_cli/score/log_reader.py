"""Rebuild a run's `RunData` from its `run.mcap`, so a run scored from its log equals the live score.

What comes from where (topics of dvnfc_cli.io.run_log):

- control clock and true UAV positions: `/K/ground_truth/pose` (a tick counts once every UAV
  has a pose at that stamp, as `RunRecorder` does); a UAV is inactive from the stamp of its
  `uav_failure` event on `/dvnfc/events`;
- worker: `/human/ground_truth/pose`;
- camera ticks: `/dvnfc/camera_tick` (uav, detected, gt_visible), with the world position of
  `/K/detection` logged at the same tick;
- fused estimates: `/K/human_estimate` (header stamp = the estimate's time);
- clearance and collisions: `/dvnfc/status`, one per control tick where there is something to
  say (a control tick without a status message had no clearance sample and no collision);
- controller timings, wall time and simulated duration: `summary.json` next to the log when
  present (wall-clock timings are never logged, payloads are deterministic). Only the
  percentiles survive in the summary, so `controller_ms` is rebuilt as a 101-sample series whose
  50th and 99th percentiles are exactly the summary's.

The scenario is the resolved one stored in the log's `scenario` metadata.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dvnfc_cli.config import Scenario
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg
from dvnfc_cli.io.bag_reader import Decoded, open_log
from dvnfc_cli.io.run_log import CAMERA_TICK_TOPIC, STATUS_TOPIC
from dvnfc_cli.records import FloatArray
from dvnfc_cli.scenario import scenario_from_yaml
from dvnfc_cli.score.run_data import RunData, stamp_s

RUN_LOG_NAME = "run.mcap"
SUMMARY_NAME = "summary.json"


@dataclass
class LoadedRun:
    """A run read back from disk: its RunData, scenario and what the run directory says about it."""

    data: RunData
    scenario: Scenario
    mcap_path: Path
    run_dir: Path
    summary: dict[str, Any] | None
    """summary.json next to the log, None if absent."""
    run_info: dict[str, str] = field(default_factory=dict)
    """The log's `run` metadata: camera, images, seed."""
    dvnfc_version: str = ""

    @property
    def incomplete(self) -> str | None:
        """Why the run did not reach its end, None if it did: its summary.json says `partial`
        (interrupted), or, a simulation's log without a summary (killed), its last control tick
        is before the scenario's duration."""
        if self.summary is not None:
            if self.summary.get("partial") is not True:
                return None
            why = self.summary.get("partial_reason")
            return why if isinstance(why, str) and why else "interrupted"
        if self.run_info and ends_early(self.data.sim_s, self.scenario):
            return "the log ends early and the run has no summary.json"
        return None

    @property
    def camera(self) -> str:
        if self.summary is not None and isinstance(self.summary.get("camera"), str):
            return str(self.summary["camera"])
        return self.run_info.get("camera", "unknown")


def ends_early(last_tick_s: float, scenario: Scenario) -> bool:
    """Does a simulation's log whose last control tick is at `last_tick_s` stop before the
    scenario's end (a run killed without its summary)? Half a control period of slack."""
    return last_tick_s + 0.5 / scenario.tracker.rate_hz < scenario.duration_s


def resolve_run_log(path: Path) -> Path:
    """A run directory or its run.mcap -> the run.mcap path (InputError if there is none)."""
    p = Path(path)
    if p.is_dir():
        log = p / RUN_LOG_NAME
        if not log.is_file():
            raise InputError(f"not a run directory (no {RUN_LOG_NAME})", path=p)
        return log
    if not p.exists():
        raise InputError("no such file or directory", path=p)
    return p


REPLAY_DEFAULTS_KEY = "defaults_scenario_yaml"
"""Key in a replay log's `replay` metadata: the defaults scenario the stacks of another project's
bag ran with (read for scoring; never a `scenario` a closed loop would re-run)."""


def _scenario_from_metadata(meta: dict[str, dict[str, str]], path: Path, damage: str | None) -> Scenario:
    entry = meta.get("scenario")
    if entry and "yaml" in entry:
        return scenario_from_yaml(entry["yaml"], source=f"{path} (metadata 'scenario')")
    defaults = meta.get("replay", {}).get(REPLAY_DEFAULTS_KEY)
    if defaults is not None:  # a replay of another project's bag: the defaults its stacks ran with
        return scenario_from_yaml(defaults, source=f"{path} (metadata 'replay.{REPLAY_DEFAULTS_KEY}')")
    if damage is not None:  # a dvnfc log cut off early, or a damaged foreign one: no telling which
        raise BagError(f"the log is {damage}, before any 'scenario' metadata: nothing to score", path=path)
    raise BagError("not a dvnfc run log: no 'scenario' metadata with the resolved scenario", path=path)


def _read_summary(run_dir: Path) -> dict[str, Any] | None:
    f = run_dir / SUMMARY_NAME
    if not f.is_file():
        return None
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"cannot read the run summary: {err}", path=f) from err
    if not isinstance(doc, dict):
        raise InputError("the run summary is not a JSON object", path=f)
    return doc


def _first_motion_s(sc: Scenario) -> float | None:
    from dvnfc_cli.sim.human import HumanMotion

    return HumanMotion(sc.human, sc.world.tower).first_motion_s()


def controller_ms_from_percentiles(p50: float | None, p99: float | None) -> list[float]:
    """101 samples whose np.percentile 50 and 99 are exactly `p50` and `p99` (empty if unknown)."""
    if p50 is None or p99 is None or not (math.isfinite(p50) and math.isfinite(p99)):
        return []
    lo, hi = float(p50), float(p99)
    return [lo] * 51 + [hi] * 50


def load_run(path: Path, *, require_worker_truth: bool = True) -> LoadedRun:
    """Read a run directory (or its run.mcap) back into a LoadedRun.

    A log with messages but without the worker's ground truth (a replay of another project's bag)
    is a BagError, unless `require_worker_truth` is false: then it loads with
    `RunData.worker_truth` false (what needs the truth is null; its fused estimates, detections
    and camera ticks are there)."""
    log = resolve_run_log(path)
    run_dir = log.parent
    summary = _read_summary(run_dir)
    with open_log(log) as reader:
        meta = reader.metadata()
        sc = _scenario_from_metadata(meta, log, reader.damage)
        uav_ids = [u.id for u in sc.uavs]
        index = {u: i for i, u in enumerate(uav_ids)}
        gt_topics = {f"/{u}/ground_truth/pose": u for u in uav_ids}
        det_topics = {f"/{u}/detection": u for u in uav_ids}
        est_topics = {f"/{u}/human_estimate": u for u in uav_ids}
        present = {t.name for t in reader.topics()}
        # a run stopped before its first tick has a complete log without messages: it scores as
        # what it is, a partial run (its summary says so) that reached 0 s
        no_truth = rosmsg.HUMAN_GT_TOPIC not in present and reader.message_count > 0
        if no_truth and require_worker_truth:
            damage = f" (the log is {reader.damage})" if reader.damage else ""
            foreign = (
                " (a replay of another project's bag has none: its summary.json holds the metrics "
                "that need none)"
                if REPLAY_DEFAULTS_KEY in meta.get("replay", {})
                else ""
            )
            raise BagError(
                f"no {rosmsg.HUMAN_GT_TOPIC} topic: cannot score without the worker's truth{damage}{foreign}",
                path=log,
            )
        wanted = [
            t
            for t in (
                rosmsg.HUMAN_GT_TOPIC,
                CAMERA_TICK_TOPIC,
                STATUS_TOPIC,
                rosmsg.EVENTS_TOPIC,
                *gt_topics,
                *det_topics,
                *est_topics,
            )
            if t in present
        ]
        human_t: list[int] = []
        human_p: list[FloatArray] = []
        uav_pose: dict[int, dict[str, FloatArray]] = defaultdict(dict)
        cam_rows: list[tuple[int, str, bool, bool]] = []
        det_at: dict[tuple[str, int], FloatArray] = {}
        est_rows: list[tuple[int, int, FloatArray]] = []
        statuses: dict[int, dict[str, Any]] = {}
        failed_at: dict[str, int] = {}
        try:
            for item in reader.decoded(wanted):
                if not isinstance(item, Decoded):
                    raise BagError(item.text, path=log)
                topic, t_log, msg = item.topic, item.t_ns, item.msg
                if topic == rosmsg.HUMAN_GT_TOPIC:
                    t, p, _ = rosmsg.pose_from_msg(msg)
                    human_t.append(t)
                    human_p.append(p)
                elif topic in gt_topics:
                    t, p, _ = rosmsg.pose_from_msg(msg)
                    uav_pose[t][gt_topics[topic]] = p
                elif topic == CAMERA_TICK_TOPIC:
                    j = rosmsg.json_from_msg(msg)
                    cam_rows.append((t_log, str(j["uav"]), bool(j["detected"]), bool(j["gt_visible"])))
                elif topic in det_topics:
                    _, p = rosmsg.point_from_msg(msg)
                    det_at[(det_topics[topic], t_log)] = p
                elif topic in est_topics:
                    t, p, _ = rosmsg.pose_cov_from_msg(msg)
                    est_rows.append((t, index[est_topics[topic]], p))
                elif topic == STATUS_TOPIC:
                    statuses[t_log] = rosmsg.json_from_msg(msg)
                elif topic == rosmsg.EVENTS_TOPIC:
                    j = rosmsg.json_from_msg(msg)
                    if j.get("kind") == "uav_failure" and str(j.get("uav")) not in failed_at:
                        failed_at[str(j["uav"])] = int(j.get("t_ns", t_log))
        except (KeyError, TypeError, ValueError) as err:
            raise BagError(f"unexpected dvnfc message content: {err!r}", path=log) from err
        dvnfc_version = meta.get("dvnfc", {}).get("version", "")
        run_info = dict(meta.get("run", {}))

    d = RunData(
        uav_ids=uav_ids,
        standoff_m=sc.controller.standoff_m,
        settle_tol_m=sc.sim.settle_tol_m,
        first_motion_s=_first_motion_s(sc),
        approach_s=sc.sim.approach_s,
        worker_truth=not no_truth,
    )
    for t_ns in sorted(uav_pose):
        poses = uav_pose[t_ns]
        if len(poses) != len(uav_ids):
            continue
        d.ctrl_t_s.append(t_ns * 1e-9)
        d.uav_p_m.append(np.array([poses[u] for u in uav_ids]))
        d.uav_active.append(np.array([not (u in failed_at and t_ns >= failed_at[u]) for u in uav_ids]))
    d.human_t_s = [stamp_s(t) for t in human_t]
    d.human_p_m = human_p
    for t_ns, uid, detected, gt_visible in cam_rows:
        if uid not in index:
            raise BagError(f"{CAMERA_TICK_TOPIC} at {t_ns} ns names an unknown UAV {uid!r}", path=log)
        d.cam_t_s.append(t_ns * 1e-9)
        d.cam_uav.append(index[uid])
        d.cam_detected.append(detected)
        d.cam_gt_visible.append(gt_visible)
        d.cam_det_p_m.append(det_at.get((uid, t_ns), np.full(3, np.nan)))
    for t_ns, i, p in est_rows:
        d.est_t_s.append(stamp_s(t_ns))
        d.est_uav.append(i)
        d.est_p_m.append(p)
    # statuses: one per control tick (a silent tick had no clearance sample and no collision)
    for t_ns in human_t:
        st = statuses.get(t_ns, {})
        clearance = st.get("clearance_m", {})
        if clearance:
            d.clearance_min_m = min(d.clearance_min_m, *(float(v) for v in clearance.values()))
        now = {(str(a), str(b)) for a, b in st.get("collisions", [])}
        d.collisions += len(now - d.collision_pairs)
        d.collision_pairs = now
    if summary is not None:
        metrics = summary.get("metrics", {}) if isinstance(summary.get("metrics"), dict) else {}
        d.controller_ms = controller_ms_from_percentiles(
            _opt_float(metrics.get("controller_step_ms_p50")),
            _opt_float(metrics.get("controller_step_ms_p99")),
        )
        d.wall_s = _opt_float(summary.get("wall_s")) or 0.0
        d.sim_s = _opt_float(summary.get("duration_s")) or (d.ctrl_t_s[-1] if d.ctrl_t_s else 0.0)
    else:
        d.sim_s = d.ctrl_t_s[-1] if d.ctrl_t_s else 0.0
    return LoadedRun(
        data=d,
        scenario=sc,
        mcap_path=log,
        run_dir=run_dir,
        summary=summary,
        run_info=run_info,
        dvnfc_version=dvnfc_version,
    )


def _opt_float(value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


def run_data_from_log(run_mcap: Path) -> tuple[RunData, Scenario]:
    """(RunData, resolved Scenario) of a dvnfc run log (or its run directory)."""
    run = load_run(run_mcap)
    return run.data, run.scenario


def estimate_track(d: RunData, uav_id: str) -> tuple[FloatArray, FloatArray]:
    """(t_s, p_world_m) of one UAV's published fused estimates, in publication order."""
    if uav_id not in d.uav_ids:
        raise InputError(f"--uav {uav_id!r}: the run has UAVs {', '.join(d.uav_ids)}")
    i = d.uav_ids.index(uav_id)
    sel = [k for k, u in enumerate(d.est_uav) if u == i]
    t = np.array([d.est_t_s[k] for k in sel], dtype=np.float64)
    p = np.array([d.est_p_m[k] for k in sel], dtype=np.float64).reshape(-1, 3)
    return t, p


def per_uav_human_error(d: RunData) -> dict[str, dict[str, float | int | None]]:
    """Per UAV: RMSE and max of its published estimates against the worker's truth at their stamps
    (the worker linearly interpolated, as for `human_rmse_m`), and how many estimates it published."""
    from dvnfc_cli.core.metrics import error_stats

    ht = np.asarray(d.human_t_s, dtype=np.float64)
    hp = np.asarray(d.human_p_m, dtype=np.float64).reshape(-1, 3)
    out: dict[str, dict[str, float | int | None]] = {}
    for uid in d.uav_ids:
        t, p = estimate_track(d, uid)
        if t.size == 0 or ht.size == 0:
            out[uid] = {"human_rmse_m": None, "human_error_max_m": None, "estimates": int(t.size)}
            continue
        truth = np.stack([np.interp(t, ht, hp[:, k]) for k in range(3)], axis=1)
        stats = error_stats(np.linalg.norm(p - truth, axis=1))
        out[uid] = {"human_rmse_m": stats.rmse, "human_error_max_m": stats.max, "estimates": int(t.size)}
    return out


__all__ = [
    "LoadedRun",
    "controller_ms_from_percentiles",
    "estimate_track",
    "load_run",
    "per_uav_human_error",
    "resolve_run_log",
    "run_data_from_log",
]
