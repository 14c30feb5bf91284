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


def _write_foreign(
    out: Path,
    *,
    reverse_uavs: bool = False,
    topics: tuple[str, ...] = (),
    first_at_a_stamp: tuple[str, ...] = (),
) -> Path:
    """The dataset's first 3 s as another project would have recorded it: camera, depth,
    camera_info and odometry of three UAVs, nothing else (no scenario, no /K/received), and
    `topics`; `reverse_uavs`: the messages that share a stamp in the other UAV order;
    `first_at_a_stamp`: topic endings written first among the messages of a stamp, in that order."""
    wanted = {f"/uav{k}/{s}" for k in (1, 2, 3) for s in INPUTS} | set(topics)
    with AnyReader([DATASET]) as r, Writer2(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = [c for c in r.connections if c.topic in wanted]
        out_conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=r.typestore) for c in conns}
        rows = [(t, c.topic, raw) for c, t, raw in r.messages(connections=conns) if t < CUT_NS]
        if reverse_uavs:
            rows.sort(key=lambda row: (row[0], -int(row[1][4])))  # /uavK/...: K descending

        def rank(topic: str) -> int:
            return next(
                (i for i, end in enumerate(first_at_a_stamp) if topic.endswith(end)), len(first_at_a_stamp)
            )

        rows.sort(key=lambda row: (row[0], rank(row[1])))
        for t_ns, topic, raw in rows:
            w.write(out_conns[topic], t_ns, raw)
    return out


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write_foreign(tmp_path_factory.mktemp("foreign") / "bag")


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


def test_lossy_comms_do_not_depend_on_the_file_order_of_one_instant(foreign: Path, tmp_path: Path) -> None:
    """With latency and drops, the same bag with the messages of each stamp in the other UAV
    order fuses the same: broadcasts go out in UAV order once the log moves on, so the drops'
    random draws fall on the same messages."""
    lossy = ("--set", "fusion.comm_latency_s=0.05", "--set", "fusion.comm_drop_prob=0.3")
    reordered = _write_foreign(tmp_path / "reordered", reverse_uavs=True)
    a, _sa, _ = _replay(foreign, tmp_path / "a", *lossy)
    b, _sb, _ = _replay(reordered, tmp_path / "b", *lossy)
    assert a["counters"]["comms"] == b["counters"]["comms"] and a["counters"]["comms"]["dropped_random"] > 0

    def payloads(d: Path) -> dict[str, list[bytes]]:
        out: dict[str, list[bytes]] = {}
        with (d / "run.mcap").open("rb") as f:
            for _sch, ch, msg in make_reader(f).iter_messages():
                if ch.topic.endswith(("human_estimate", "desired_pose", "received")):
                    out.setdefault(ch.topic, []).append(msg.data)
        return out

    assert payloads(tmp_path / "a") == payloads(tmp_path / "b")


def test_a_foreign_replay_with_set_is_no_scenario_to_re_simulate(foreign: Path, tmp_path: Path) -> None:
    """--set on another project's bag changes the defaults the stacks run; its replay's log
    still holds no scenario a closed loop could re-run (no tower, the worker at the origin)."""
    _replay(foreign, tmp_path / "rp", "--set", "fusion.comm_latency_s=0.1")
    again = runner.invoke(app, ["replay", "bag", str(tmp_path / "rp" / "run.mcap"), "--closed-loop"])
    assert again.exit_code == 2 and "no scenario embedded" in again.stderr


def test_the_inputs_of_one_instant_are_read_in_the_stacks_order(tmp_path: Path) -> None:
    """Another bag's messages that share a log time go to the stacks as a stack reads an
    instant (pose, teammates' messages, camera_info, depth, image, then the rest), whatever order
    the file has them in (a ROS 1 bag's reader gives them by connection): the same outputs. Here a
    dvnfc log without its metadata, whose camera ticks, written first at their stamp, would
    step the stacks with the images before theirs."""
    dvnfc = (*(f"/uav{k}/received" for k in (1, 2, 3)), "/dvnfc/camera_tick")
    _replay(_write_foreign(tmp_path / "in_order", topics=dvnfc), tmp_path / "a")
    shuffled = _write_foreign(
        tmp_path / "shuffled",
        topics=dvnfc,
        first_at_a_stamp=("camera_tick", "compressed", "depth", "received"),
    )
    _replay(shuffled, tmp_path / "b")

    def outputs(d: Path) -> dict[str, list[bytes]]:
        out: dict[str, list[bytes]] = {}
        with (d / "run.mcap").open("rb") as f:
            for _sch, ch, msg in make_reader(f).iter_messages():
                if ch.topic.endswith(("detection", "human_estimate", "desired_pose", "received")):
                    out.setdefault(ch.topic, []).append(msg.data)
        return out

    a = outputs(tmp_path / "a")
    assert a == outputs(tmp_path / "b") and len(a["/uav1/detection"]) > 50
