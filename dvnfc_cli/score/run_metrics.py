"""SPEC summary.json metrics from a RunData (definitions in docs/metrics.md)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Final

import numpy as np

from dvnfc_cli.core.metrics import error_stats, rms_jerk, settling_time_s
from dvnfc_cli.score.run_data import RunData

FALSE_DETECTION_M = 1.0
"""A detection farther than this from the worker's torso centre is a false detection."""
SETTLE_HOLD_S = 2.0


def _interp(t_q: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t_q, t, p[:, k]) for k in range(p.shape[1])], axis=1)


def _nan_to_none(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)


NEEDS_WORKER_TRUTH: Final = (
    "false_detections",
    "gt_visibility_any",
    "human_rmse_m",
    "human_error_max_m",
    "standoff_error_rmse_m",
    "settling_time_s",
    "min_human_distance_m",
    "collisions",
)
"""The metrics a log without the worker's ground truth (a replay of another project's bag, which
no simulator judged) cannot give: null there. (`visibility_*` count every detection there.)"""


def compute_metrics(d: RunData) -> dict[str, float | int | None]:
    """Every metric of SPEC 'summary.json: metric names' plus smoothness."""
    m = _compute_metrics(d)
    if not d.worker_truth:
        m.update(dict.fromkeys(NEEDS_WORKER_TRUTH))
    return m


def _compute_metrics(d: RunData) -> dict[str, float | int | None]:
    m: dict[str, float | int | None] = {}
    ht = np.asarray(d.human_t_s)
    hp = np.asarray(d.human_p_m).reshape(-1, 3)

    # detections, and which of them are of the worker (within FALSE_DETECTION_M of him)
    cam_t = np.asarray(d.cam_t_s)
    det_p = np.asarray(d.cam_det_p_m).reshape(-1, 3)
    found = np.all(np.isfinite(det_p), axis=1) if det_p.size else np.zeros(0, bool)
    false_det = np.zeros(found.size, bool)
    if found.any() and ht.size:
        truth = _interp(cam_t[found], ht, hp)
        false_det[found] = np.linalg.norm(det_p[found] - truth, axis=1) > FALSE_DETECTION_M
    m["detections"] = int(found.sum())
    m["false_detections"] = int(false_det.sum())

    # visibility over camera ticks, grouped by tick time: a UAV saw the worker when its detector
    # found something that is him (an orange cone 10 m away is not), whatever the gate made of it
    det = np.asarray(d.cam_detected, bool)
    if false_det.size == det.size:
        det = det & ~false_det
    gtv = np.asarray(d.cam_gt_visible, bool)
    if cam_t.size:
        ticks, inv = np.unique(cam_t, return_inverse=True)
        any_det = np.zeros(ticks.size, bool)
        all_det = np.ones(ticks.size, bool)
        any_gt = np.zeros(ticks.size, bool)
        np.logical_or.at(any_det, inv, det)
        np.logical_and.at(all_det, inv, det)
        np.logical_or.at(any_gt, inv, gtv)
        m["visibility_any"] = float(any_det.mean())
        m["visibility_all"] = float(all_det.mean())
        m["gt_visibility_any"] = float(any_gt.mean())
    else:  # no camera tick at all: nothing to take a fraction of
        m["visibility_any"] = m["visibility_all"] = m["gt_visibility_any"] = None

    # fused estimate error
    est_t = np.asarray(d.est_t_s)
    if est_t.size and ht.size:
        err = np.linalg.norm(np.asarray(d.est_p_m) - _interp(est_t, ht, hp), axis=1)
        stats = error_stats(err)
        m["human_rmse_m"] = float(stats.rmse)
        m["human_error_max_m"] = float(stats.max)
    else:
        m["human_rmse_m"] = None
        m["human_error_max_m"] = None

    # formation geometry on the control clock
    ct = np.asarray(d.ctrl_t_s)
    if ct.size:
        up = np.asarray(d.uav_p_m)  # (T, n, 3)
        act = np.asarray(d.uav_active, bool)  # (T, n)
        worker = _interp(ct, ht, hp) if ht.size else np.zeros((ct.size, 3))
        dist = np.linalg.norm(up - worker[:, None, :], axis=2)
        serr = np.abs(dist - d.standoff_m)
        serr_act = np.where(act, serr, np.nan)
        after = ct >= d.approach_s
        vals = serr_act[after][np.isfinite(serr_act[after])]
        m["standoff_error_rmse_m"] = float(np.sqrt(np.mean(vals**2))) if vals.size else None
        t0 = d.first_motion_s if d.first_motion_s is not None else d.approach_s
        m["settling_time_s"] = settling_time_s(ct, serr_act, d.settle_tol_m, SETTLE_HOLD_S, t0)
        n = up.shape[1]
        if n >= 2:
            iu, ju = np.triu_indices(n, 1)
            sep = np.linalg.norm(up[:, iu, :] - up[:, ju, :], axis=2)
            m["min_uav_separation_m"] = float(sep.min())
        else:
            m["min_uav_separation_m"] = None
        m["min_human_distance_m"] = float(dist.min())
        lengths = [float(np.linalg.norm(np.diff(up[:, i, :], axis=0), axis=1).sum()) for i in range(n)]
        m["path_length_m"] = float(np.mean(lengths))
        jerks = [j for j in (rms_jerk(ct, up[:, i, :]) for i in range(n)) if j is not None]
        m["rms_jerk_mps3"] = float(np.mean(jerks)) if jerks else None
    else:
        for key in (
            "standoff_error_rmse_m",
            "settling_time_s",
            "min_uav_separation_m",
            "min_human_distance_m",
            "path_length_m",
            "rms_jerk_mps3",
        ):
            m[key] = None

    m["min_obstacle_clearance_m"] = _nan_to_none(d.clearance_min_m)
    m["collisions"] = int(d.collisions)
    m["realtime_factor"] = float(d.sim_s / d.wall_s) if d.wall_s > 0 else None
    m.update(controller_step_percentiles(d.controller_ms))
    return m


def controller_step_percentiles(controller_ms: Sequence[float]) -> dict[str, float | None]:
    """`controller_step_ms_p50` and `_p99` of the formation controller's step times (null: none)."""
    if not controller_ms:
        return {"controller_step_ms_p50": None, "controller_step_ms_p99": None}
    ms = np.asarray(controller_ms, dtype=np.float64)
    return {
        "controller_step_ms_p50": float(np.percentile(ms, 50)),
        "controller_step_ms_p99": float(np.percentile(ms, 99)),
    }


NULL_MEANS_NOTHING_NEAR: Final = frozenset({"min_uav_separation_m", "min_obstacle_clearance_m"})
"""Distances that are null when there is nothing to be near (one UAV; a world without tower,
walkways or obstacles): as far as can be, they meet any `_min` bound."""


def incomplete_run_failure(reached_s: float, whole_s: float | None, why: str) -> dict[str, object]:
    """The failure entry of a run that did not reach its end (interrupted, a log that ends
    early): metric `duration_s`, the seconds it reached against the whole run's, and why."""
    if whole_s is None:
        return {"metric": "duration_s", "value": reached_s, "bound": f"the whole run ({why})", "excess": None}
    return {
        "metric": "duration_s",
        "value": reached_s,
        "bound": f">= {whole_s:g} ({why})",
        "excess": max(0.0, whole_s - reached_s),
    }


def check_expectations(
    metrics: Mapping[str, float | int | None], expect: Mapping[str, float]
) -> list[dict[str, object]]:
    """Failures of `<metric>_min` / `<metric>_max` bounds: metric, value, bound, excess."""
    failures: list[dict[str, object]] = []
    for key, bound in sorted(expect.items()):
        name, _, kind = key.rpartition("_")
        value = metrics.get(name)
        if value is None and kind == "min" and name in NULL_MEANS_NOTHING_NEAR and name in metrics:
            continue
        if value is None:
            shown = f">= {bound}" if kind == "min" else f"<= {bound}"
            failures.append({"metric": name, "value": None, "bound": shown, "excess": None})
            continue
        v = float(value)  # the value is reported as the metric holds it (counts stay integers)
        if kind == "min" and v < bound:
            failures.append({"metric": name, "value": value, "bound": f">= {bound}", "excess": bound - v})
        elif kind == "max" and v > bound:
            failures.append({"metric": name, "value": value, "bound": f"<= {bound}", "excess": v - bound})
    return failures
