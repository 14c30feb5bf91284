"""A bag of several UAVs that recorded no teammates' messages: the replayed stacks exchange
their estimates through the comms model, as on board, instead of never fusing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from cli_run import runner
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from dvnfc_cli.cli import app

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"
INPUTS = ("camera/image_raw/compressed", "camera/depth", "camera/camera_info", "odom")
CUT_NS = 3_000_000_000


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The dataset's first 3 s as another project would have recorded it: camera, depth,
    camera_info and odometry of three UAVs, nothing else (no scenario, no /K/received)."""
    out = tmp_path_factory.mktemp("foreign") / "bag"
    wanted = {f"/uav{k}/{s}" for k in (1, 2, 3) for s in INPUTS}
    with AnyReader([DATASET]) as r, Writer2(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = [c for c in r.connections if c.topic in wanted]
        out_conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=r.typestore) for c in conns}
        for conn, t_ns, raw in r.messages(connections=conns):
            if t_ns < CUT_NS:
                w.write(out_conns[conn.topic], t_ns, raw)
    return out


def _replay(bag: Path, out: Path, *args: str) -> tuple[dict, dict[str, list[int]], str]:
    result = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(out), *args])
    assert result.exit_code == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    stamps: dict[str, list[int]] = {}
    with (out / "run.mcap").open("rb") as f:
        for _sch, ch, msg in make_reader(f).iter_messages():
            stamps.setdefault(ch.topic, []).append(msg.log_time)
    return summary, stamps, result.stderr


def test_a_multi_uav_bag_without_teammates_messages_is_fused_as_on_board(
    foreign: Path, tmp_path: Path
) -> None:
    summary, stamps, err = _replay(foreign, tmp_path / "fused")
    assert "the stacks exchange estimates as on board (30 Hz" in err
    assert summary["metrics"]["realtime_factor"] == summary["realtime_factor"] > 0
    assert (
        summary["scenario"]
        == "bag"
        == yaml.safe_load((tmp_path / "fused" / "scenario.yaml").read_text())["name"]
    )
    comms = summary["counters"]["comms"]
    # every UAV broadcasts at 30 Hz to two teammates once it has an estimate; nothing is lost
    assert comms["sent"] >= 2 * 3 * 30 * 2 and comms["dropped_random"] == comms["dropped_link"] == 0
    assert summary["counters"]["received"] == comms["delivered"] > 0
    for k in (1, 2, 3):
        assert len(stamps[f"/uav{k}/received"]) > 100  # what each stack was handed is in the log
    # the teammates that hardly see the worker (uav2 and uav3 see him in a few frames of the
    # first 3 s) have an estimate from the start, from uav1's broadcasts, and plan with it
    alone, stamps_alone, _ = _replay(foreign, tmp_path / "alone", "--set", "fusion.enabled=false")
    assert "comms" not in alone["counters"] and alone["counters"]["received"] == 0
    for k in (2, 3):
        est, est_alone = stamps[f"/uav{k}/human_estimate"], stamps_alone.get(f"/uav{k}/human_estimate", [])
        assert len(est) > 60 > len(est_alone)
        assert len(stamps[f"/uav{k}/desired_pose"]) > len(stamps_alone.get(f"/uav{k}/desired_pose", []))
    # the same bag, the same messages: deterministic
    again, stamps_again, _ = _replay(foreign, tmp_path / "again")
    assert stamps_again == stamps and again["counters"]["comms"] == comms


def test_a_dvnfc_log_replays_its_recorded_messages_not_simulated_ones(tmp_path: Path) -> None:
    summary, _stamps, err = _replay(DATASET, tmp_path / "own", "--to", "1")
    assert "comms" not in summary["counters"] and summary["counters"]["received"] > 0
    assert "exchange estimates" not in err


def test_score_of_a_foreign_bags_replay_says_why_it_cannot(foreign: Path, tmp_path: Path) -> None:
    """The replay's log carries the defaults it ran with, so `score` reads it as a run log and
    names what is missing: the worker's truth, which no other project's bag has."""
    _replay(foreign, tmp_path / "rp")
    scored = runner.invoke(app, ["score", str(tmp_path / "rp")])
    assert scored.exit_code == 2
    assert "cannot score without the worker's truth (a replay of another project's bag" in scored.stderr
