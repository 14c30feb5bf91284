"""A UAV with no estimate of the worker turns in place to look for him (controller.search_yaw_rate_dps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.config import TrackerConfig, UavModelConfig
from dvnfc_cli.core.flight import FlightController

runner = CliRunner()

# every camera faces away from the worker at the start: nobody sees him
AWAY = """\
name: all_face_away
duration_s: 16.0
human:
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [-6.0, 0.0, 0.2], yaw_deg: 180.0}
  - {id: uav2, start_m: [-5.0, 4.0, 0.2], yaw_deg: 150.0}
  - {id: uav3, start_m: [-4.0, -5.0, 0.2], yaw_deg: -120.0}
"""


def test_turn_rotates_the_goal_in_place() -> None:
    fc = FlightController(UavModelConfig(), TrackerConfig(), np.array([1.0, 2.0, 3.0]), 3.0)
    fc.turn(0.2)
    assert np.array_equal(fc.tracker.goal_p_world_m, [1.0, 2.0, 3.0])
    assert fc.tracker.goal_yaw_rad == pytest.approx(3.2 - 2 * np.pi)  # wrapped into (-pi, pi]


def _estimates(run: Path) -> dict[str, int]:
    out = {}
    for k in ("uav1", "uav2", "uav3"):
        lines = (run / "trajectories" / f"{k}_human_est.tum").read_text().splitlines()
        out[k] = len([ln for ln in lines if not ln.startswith("#")])
    return out


@pytest.mark.slow  # two 16 s closed-loop runs
def test_uavs_that_start_facing_away_find_the_worker(tmp_path: Path) -> None:
    scn = tmp_path / "away.yaml"
    scn.write_text(AWAY)
    runs = {}
    for rate in ("0", "30"):
        out = tmp_path / f"r{rate}"
        args = ["simulate", str(scn), "--camera", "geometric", "--images", "none", "--out", str(out)]
        result = runner.invoke(app, [*args, "--set", f"controller.search_yaw_rate_dps={rate}", "--json"])
        assert result.exit_code in (0, 1), result.stderr
        runs[rate] = (json.loads(result.stdout)["metrics"], _estimates(out))
    held, searched = runs["0"], runs["30"]
    assert held[0]["detections"] == 0 and held[1] == {"uav1": 0, "uav2": 0, "uav3": 0}
    # from approach_s = 6 s a turn of at most 180 deg at 30 deg/s brings him into some view
    m, est = searched
    assert m["detections"] > 100 and m["false_detections"] == 0
    assert all(n > 50 for n in est.values()), est  # every UAV has an estimate (own or a teammate's)
    assert m["human_rmse_m"] < 0.35
    assert m["collisions"] == 0
