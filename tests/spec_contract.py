"""Names that SPEC.md fixes, written out here from the SPEC text (not imported from the code), so a
test fails when the code drops or renames one."""

from __future__ import annotations

SPEC_METRICS = (
    "visibility_any",
    "visibility_all",
    "gt_visibility_any",
    "human_rmse_m",
    "human_error_max_m",
    "standoff_error_rmse_m",
    "settling_time_s",
    "min_uav_separation_m",
    "min_obstacle_clearance_m",
    "min_human_distance_m",
    "collisions",
    "detections",
    "false_detections",
    "realtime_factor",
    "controller_step_ms_p50",
    "controller_step_ms_p99",
)
"""summary.json metric names (SPEC "summary.json: metric names")."""
