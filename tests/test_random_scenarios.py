"""The closed loop on scenarios nobody chose (tests/random_scenarios.py): whatever the worker's
way, the world and the team, a run completes, reports every metric, and keeps the safety
bounds of the paper's claims (no contact, UAVs 1 m apart, 0.5 m clear of structures, 2 m from
the worker) and an estimate within 0.35 m RMS; and crowded searches (`crowded_scenario`) keep
their UAVs apart."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from cli_run import dvnfc
from random_scenarios import (
    MAX_RMSE_M,
    MIN_CLEARANCE_M,
    MIN_SEPARATION_M,
    MIN_WORKER_DISTANCE_M,
    crowded_scenario,
    random_scenario_yaml,
)
from spec_contract import SPEC_METRICS

N_SCENARIOS = 6


@pytest.mark.slow  # six closed-loop runs of up to 25 s
@pytest.mark.parametrize("index", range(N_SCENARIOS))
def test_a_random_scenario_runs_and_keeps_the_safety_bounds(index: int, tmp_path: Path) -> None:
    scn = tmp_path / "scenario.yaml"
    scn.write_text(random_scenario_yaml(index))
    args = ["simulate", str(scn), "--camera", "geometric", "--images", "none", "--out", str(tmp_path / "run")]
    code, stdout, stderr = dvnfc(*args, "--json")
    assert code == 0, stderr  # no expect in the file: a complete run passes
    m = json.loads(stdout)["metrics"]
    assert set(SPEC_METRICS) <= set(m)
    assert all(v is None or math.isfinite(v) for v in m.values()), m
    assert m["collisions"] == 0, m
    assert m["min_uav_separation_m"] is None or m["min_uav_separation_m"] >= MIN_SEPARATION_M, m
    assert m["min_obstacle_clearance_m"] is None or m["min_obstacle_clearance_m"] >= MIN_CLEARANCE_M, m
    assert m["min_human_distance_m"] >= MIN_WORKER_DISTANCE_M, m
    assert m["detections"] > 0 and m["human_rmse_m"] <= MAX_RMSE_M, m


@pytest.mark.slow  # three closed-loop runs of 35 s, four to six UAVs each
@pytest.mark.parametrize("index", [8, 11, 17])
def test_a_crowded_search_keeps_the_uavs_apart(index: int, tmp_path: Path) -> None:
    """Indices of `crowded_scenario` in which UAVs pass teammates still looking too, at their
    hold points or on the way: 1.19, 1.34 and 1.31 m apart when those said nothing, 1.75, 1.89
    and 1.66 m once they said where they are (sim.comms.Presence; avoid_radius_m is 2 m), and
    1.49, 1.97 and 1.51 m with the same code since each link and camera draws its own random
    stream (another noise realisation: the bound sits between the two groups)."""
    scn = tmp_path / "scenario.yaml"
    scn.write_text(yaml.safe_dump(crowded_scenario(index), sort_keys=False))
    args = ["simulate", str(scn), "--camera", "geometric", "--images", "none", "--out", str(tmp_path / "run")]
    code, stdout, stderr = dvnfc(*args, "--json")
    assert code == 0, stderr
    m = json.loads(stdout)["metrics"]
    assert all(v is None or math.isfinite(v) for v in m.values()), m
    assert m["collisions"] == 0 and m["min_uav_separation_m"] >= 1.4, m
    assert m["min_obstacle_clearance_m"] is None or m["min_obstacle_clearance_m"] >= MIN_CLEARANCE_M, m
    assert m["min_human_distance_m"] >= MIN_WORKER_DISTANCE_M and m["detections"] > 0, m
