"""The paper's claims on the default scenario (rendered cameras, seed 0): issue 3's floors.

One full closed-loop run of tower_inspection (130 s simulated, about 2 minutes here).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dvnfc_cli.cli import app

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def summary(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("paper") / "run"
    result = CliRunner().invoke(app, ["simulate", "--out", str(out), "--json"])
    assert result.exit_code == 0, result.stderr + result.stdout[-2000:]
    data: dict = json.loads(result.stdout)
    data["_size_mb"] = sum(p.stat().st_size for p in Path(out).rglob("*") if p.is_file()) / 1e6
    return data


def test_worker_always_in_view(summary: dict) -> None:
    assert summary["metrics"]["visibility_any"] >= 0.99


def test_no_collision_and_clear_of_the_tower(summary: dict) -> None:
    m = summary["metrics"]
    assert m["collisions"] == 0
    assert m["min_obstacle_clearance_m"] >= 0.5
    assert m["min_uav_separation_m"] >= 1.0
    assert m["min_human_distance_m"] >= 2.0


def test_formation_settles_and_tracks(summary: dict) -> None:
    m = summary["metrics"]
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 6.0
    assert m["human_rmse_m"] <= 0.35
    assert m["false_detections"] == 0


def test_default_run_directory_stays_under_400_mb(summary: dict) -> None:
    assert summary["_size_mb"] < 400
