"""A replay's run directory is a full run directory: its run.mcap holds every input the stack
consumed (/K/odom, /K/received, the camera ticks and detections) and its trajectories/ the
UAV, estimate and worker TUM files, so replaying the replay reproduces it exactly."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from log_payloads import STACK_OUTPUTS, payloads
from typer.testing import CliRunner

from dvnfc_cli.cli import app

# a simulated run and two replays in a row (~3.5 s): the fast subset stays under 3 min
pytestmark = pytest.mark.slow

runner = CliRunner()
UAVS = ("uav1", "uav2", "uav3")
INPUTS = ("odom", "received", "camera/camera_info", "ground_truth/pose")


def _replay(log: Path, out: Path) -> dict[str, object]:
    result = runner.invoke(app, ["replay", "bag", str(log), "--out", str(out), "--json"])
    assert result.exit_code in (0, 1), result.stderr  # 1: the short log misses its expect
    summary: dict[str, object] = json.loads(result.stdout)
    return summary


@pytest.fixture(scope="module")
def chain(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, Path, Path, dict[str, object], dict[str, object]]:
    """A short geometric simulate run, its replay and the replay of that replay."""
    root = tmp_path_factory.mktemp("chain")
    sim = root / "sim"
    args = ["simulate", "--out", str(sim), "--duration", "6", "--camera", "geometric", "--images", "none"]
    result = runner.invoke(app, args)
    assert result.exit_code in (0, 1), result.stderr
    first = _replay(sim, root / "r1")
    second = _replay(root / "r1", root / "r2")
    return sim, root / "r1", root / "r2", first, second


def test_a_replay_of_a_replay_reproduces_its_stack_outputs_byte_for_byte(
    chain: tuple[Path, Path, Path, dict[str, object], dict[str, object]],
) -> None:
    sim, r1, r2, first, second = chain
    s, a, b = (payloads(d / "run.mcap") for d in (sim, r1, r2))
    compared = 0
    for k in UAVS:
        for suffix in STACK_OUTPUTS:
            topic = f"/{k}/{suffix}"
            assert b.get(topic) == a.get(topic), topic  # the replay of the replay
            assert a.get(topic) == s.get(topic), topic  # and the replay of the simulate run
            compared += len(a.get(topic, []))
    assert compared > 500
    assert all(f"/{k}/desired_pose" in a and f"/{k}/human_estimate" in a for k in UAVS)
    timing = {"realtime_factor", "controller_step_ms_p50", "controller_step_ms_p99"}  # wall clock

    def measured(summary: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in summary["metrics"].items() if k not in timing}

    assert measured(first) == measured(second)
    assert first["metrics"]["human_rmse_m"] is not None  # the SPEC metrics, scored from the log
    assert first["counters"] == second["counters"]


def test_a_replay_logs_the_inputs_its_stack_consumed(
    chain: tuple[Path, Path, Path, dict[str, object], dict[str, object]],
) -> None:
    sim, r1, r2, first, _second = chain
    s, a, b = (payloads(d / "run.mcap") for d in (sim, r1, r2))
    for k in UAVS:
        for suffix in INPUTS:
            topic = f"/{k}/{suffix}"
            # simulate's own messages, at the same log times: odometry, teammates' messages
            assert a[topic] == s[topic] == b[topic], topic
    counters = first["counters"]
    assert isinstance(counters, dict)
    assert counters["odometry"] == sum(len(a[f"/{k}/odom"]) for k in UAVS)
    assert counters["received"] == sum(len(a[f"/{k}/received"]) for k in UAVS) > 0


def test_a_replay_writes_the_trajectories_of_a_run_directory(
    chain: tuple[Path, Path, Path, dict[str, object], dict[str, object]],
) -> None:
    sim, r1, r2, _first, _second = chain
    names = sorted(p.name for p in (sim / "trajectories").iterdir())
    assert names == [
        "human_gt.tum",
        *sorted([f"{k}.tum" for k in UAVS] + [f"{k}_human_est.tum" for k in UAVS]),
    ]
    for name in names:
        ref = (sim / "trajectories" / name).read_bytes()
        assert (r1 / "trajectories" / name).read_bytes() == ref, name
        assert (r2 / "trajectories" / name).read_bytes() == ref, name
