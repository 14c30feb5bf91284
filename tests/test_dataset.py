"""The committed dataset replays to its recorded stack outputs and expected summary."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from log_payloads import payloads
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.io import rosmsg

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s"


def test_dataset_replays_to_its_recorded_outputs(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["replay", "bag", str(DATASET / "run.mcap"), "--out", str(tmp_path / "r"), "--json"]
    )
    assert result.exit_code == 0, result.stderr
    got = json.loads(result.stdout)["metrics"]
    expected = json.loads((DATASET / "expected_replay.json").read_text())
    assert {k: got[k] for k in expected} == expected
    a, b = payloads(DATASET / "run.mcap"), payloads(tmp_path / "r" / "run.mcap")
    for k in ("uav1", "uav2", "uav3"):
        for suffix in ("detection", "human_estimate/state", "desired_pose"):
            topic = f"/{k}/{suffix}"
            assert [t for t, _ in b[topic]] == [t for t, _ in a[topic]], topic
            same = sum(x == y for (_, x), (_, y) in zip(a[topic], b[topic], strict=True))
            if same == len(a[topic]):
                continue  # byte for byte: the usual case on the machine and libraries that recorded it
            # Another numpy / OpenCV build may round the detector's arithmetic differently in the
            # last bit; the numbers must still agree to a few ulp (the same computation).
            for (t, x), (_, y) in zip(a[topic], b[topic], strict=True):
                va, vb = _values(suffix, x), _values(suffix, y)
                assert np.allclose(vb, va, rtol=1e-12, atol=1e-12), (topic, t)


_DECODE: dict[str, Callable[[Any], Any]] = {
    "detection": lambda m: rosmsg.point_from_msg(m)[1],
    "human_estimate/state": lambda m: np.asarray(m.data, dtype=np.float64),
    "desired_pose": lambda m: np.concatenate(rosmsg.pose_from_msg(m)[1:]),
}
_TYPES = {
    "detection": rosmsg.POINT_STAMPED,
    "human_estimate/state": rosmsg.FLOAT64_MULTI_ARRAY,
    "desired_pose": rosmsg.POSE_STAMPED,
}


def _values(suffix: str, cdr: bytes) -> np.ndarray:
    return np.asarray(_DECODE[suffix](rosmsg.deserialize(cdr, _TYPES[suffix])), dtype=np.float64)
