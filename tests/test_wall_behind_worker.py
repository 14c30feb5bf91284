"""(slow, rendered) A worker walking along an orange wall 2 m behind him: the colour mask merges
him with it, and only the depth cut (`detector.depth_jump_ratio`) keeps the team on him."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from dvnfc_cli.commands.simulate import SimulateRequest, run_simulation

# Two UAVs follow him 6 m along x to the wall (3 m wide, 1 m high, at x = 8), then 4 m along it.
SCENARIO = """\
name: wall_behind_worker
duration_s: 24.0
seed: 9
world:
  distractors:
    - {center_m: [8.0, 0.0, 0.5], half_size_m: [0.1, 1.5, 0.5], color: orange}
human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 8.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 14.0, position_m: [6.0, 0.0, 0.0]}
    - {t_s: 18.0, position_m: [6.0, 4.0, 0.0]}
    - {t_s: 24.0, position_m: [0.0, 4.0, 0.0]}
uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
"""


def _run(tmp_path: Path, name: str, *overrides: str) -> dict[str, Any]:
    path = tmp_path / "wall.yaml"
    path.write_text(SCENARIO)
    req = SimulateRequest(str(path), tmp_path / name, camera="rendered", images="none", overrides=overrides)
    metrics: dict[str, Any] = run_simulation(req)["metrics"]
    return metrics


@pytest.mark.slow
def test_the_depth_cut_keeps_the_team_on_a_worker_in_front_of_an_orange_wall(tmp_path: Path) -> None:
    """Uncut, the merged blob pulls the estimate metres onto the wall while he walks along it and
    a UAV follows it to within 1 m of him (measured: human_rmse 1.11 m, 0.88 m); cut, the error
    is 0.07 m and the UAVs keep 4 m from him."""
    uncut = _run(tmp_path, "uncut", "detector.depth_jump_ratio=null")
    assert uncut["human_rmse_m"] > 0.4
    cut = _run(tmp_path, "cut")
    assert cut["human_rmse_m"] < 0.15
    assert uncut["min_human_distance_m"] < 2.0
    assert cut["min_human_distance_m"] >= 2.0
    assert cut["visibility_any"] >= 0.98
