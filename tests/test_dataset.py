"""The committed dataset replays to its recorded stack outputs and expected summary."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from dvnfc_cli.cli import app

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s"


def _payloads(mcap_path: Path) -> dict[str, list[tuple[int, bytes]]]:
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = {}
    with mcap_path.open("rb") as f:
        for _s, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))
    return out


def test_dataset_replays_to_its_recorded_outputs(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["replay", "bag", str(DATASET / "run.mcap"), "--out", str(tmp_path / "r"), "--json"]
    )
    assert result.exit_code == 0, result.stderr
    got = json.loads(result.stdout)["metrics"]
    expected = json.loads((DATASET / "expected_replay.json").read_text())
    assert {k: got[k] for k in expected} == expected
    a, b = _payloads(DATASET / "run.mcap"), _payloads(tmp_path / "r" / "run.mcap")
    for k in ("uav1", "uav2", "uav3"):
        for suffix in ("detection", "human_estimate/state", "desired_pose"):
            assert b[f"/{k}/{suffix}"] == a[f"/{k}/{suffix}"], (k, suffix)
