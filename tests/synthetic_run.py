"""A synthetic closed-loop run for golden tests that need no simulator: three UAVs circling a
worker who walks along x at 0.3 m/s, detections on him, fused estimates 5 cm off."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dvnfc_cli.scenario import default_scenario_path, load_scenario
from dvnfc_cli.score.log_reader import LoadedRun
from dvnfc_cli.score.run_data import RunData


def synthetic_run(duration_s: float = 10.0, *, estimates_of: tuple[int, ...] = (0, 1, 2)) -> LoadedRun:
    """The run above over `duration_s` at 100 Hz; only the UAVs in `estimates_of` publish estimates."""
    sc = load_scenario(default_scenario_path())
    d = RunData(
        uav_ids=[u.id for u in sc.uavs], standoff_m=5.0, settle_tol_m=0.5, first_motion_s=1.0, approach_s=0.5
    )
    for k in range(round(duration_s * 100) + 1):
        t = k / 100
        worker = np.array([0.3 * t, 0.0, 1.0])
        d.ctrl_t_s.append(t)
        d.human_t_s.append(t)
        d.human_p_m.append(worker)
        ang = 0.1 * t + np.array([0.0, 2.1, 4.2])
        d.uav_p_m.append(worker + np.stack([5 * np.cos(ang), 5 * np.sin(ang), np.full(3, 2.0)], axis=1))
        d.uav_active.append(np.ones(3, bool))
        if k % 10 == 0 and t >= 1.0:
            for i in range(3):
                d.cam_t_s.append(t)
                d.cam_uav.append(i)
                d.cam_detected.append(True)
                d.cam_gt_visible.append(True)
                d.cam_det_p_m.append(worker + 0.01)
                if i in estimates_of:
                    d.est_t_s.append(t)
                    d.est_uav.append(i)
                    d.est_p_m.append(worker + np.array([0.05, 0.0, 0.0]))
    d.clearance_min_m = 2.0
    d.sim_s = duration_s
    return LoadedRun(
        data=d,
        scenario=sc,
        mcap_path=Path("synthetic/run.mcap"),
        run_dir=Path("synthetic"),
        summary=None,
        run_info={"camera": "geometric"},
    )
