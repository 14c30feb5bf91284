"""A dvnfc log that is damaged is bad input: embedded metadata that does not parse (the resolved
scenario, a camera mount), or one of SPEC's topics that the replay needs missing (a UAV's
/K/odom, every camera). `replay bag` and `score` say so in one line naming the log and the
record or topic, exit 2, no traceback. The logs are `datasets/tower_10s/run.mcap` rewritten here
with one record changed or some topics left out."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_rewrite import rewrite_mcap
from typer.testing import CliRunner

from dvnfc_cli.cli import app

runner = CliRunner()
DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"


def rewrite_metadata(
    src: Path, dst: Path, name: str, record: dict[str, str], drop: Callable[[str], bool] = lambda t: False
) -> Path:
    """`src` copied into `dst` with metadata record `name` replaced and the topics for which
    `drop` is true left out."""
    return rewrite_mcap(src, dst, metadata={name: record}, drop_topic=drop)


@pytest.fixture(scope="module")
def metadata_names() -> list[str]:
    with DATASET.open("rb") as f:
        return [m.name for m in make_reader(f).iter_metadata()]


@pytest.mark.parametrize(
    ("name", "record", "message"),
    [
        (
            "scenario",
            {"yaml": "name: [", "source": "x", "name": "x"},
            "(metadata 'scenario'): invalid YAML at line 1",
        ),
        (
            "scenario",
            {"yaml": "name: tower\nuavs: 3\n", "source": "x", "name": "x"},
            "(metadata 'scenario'): uavs:",
        ),
        (
            "camera_mount/uav1",
            {"R_body_cam": "{not json", "p_body_cam_m": "[0, 0, 0]"},
            "metadata 'camera_mount/uav1': 'R_body_cam' is not a JSON array of 3x3 numbers",
        ),
        (
            "camera_mount/uav1",
            {"R_body_cam": "[1, 0, 0]", "p_body_cam_m": "[0, 0, 0]"},
            "metadata 'camera_mount/uav1': 'R_body_cam' is not a JSON array of 3x3 numbers",
        ),
        ("camera_mount/uav1", {"p_body_cam_m": "[0, 0, 0]"}, "metadata 'camera_mount/uav1': no 'R_body_cam'"),
    ],
)
def test_damaged_log_metadata_is_one_error_line(
    tmp_path: Path, metadata_names: list[str], name: str, record: dict[str, str], message: str
) -> None:
    assert name in metadata_names
    log = rewrite_metadata(DATASET, tmp_path / "damaged.mcap", name, record)
    result = runner.invoke(app, ["replay", "bag", str(log), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert result.stderr.count("\n") == 1 and str(log) in result.stderr and message in result.stderr
    assert "Traceback" not in result.output
    if name == "scenario":  # score reads the same record
        scored = runner.invoke(app, ["score", str(log)])
        assert scored.exit_code == 2 and scored.stderr.count("\n") == 1 and message in scored.stderr


@pytest.mark.parametrize("size", [60, 3000])
def test_a_log_cut_before_its_scenario_scores_as_damaged(tmp_path: Path, size: int) -> None:
    """Cut after its header (60 bytes) or its first metadata record (3000): the scenario that
    scoring needs never made it into the file, and the line says the log is cut short rather
    than that it is not dvnfc's."""
    log = tmp_path / "cut.mcap"
    log.write_bytes(DATASET.read_bytes()[:size])
    scored = runner.invoke(app, ["score", str(log)])
    assert scored.exit_code == 2, scored.output
    assert scored.stderr.startswith(f"dvnfc: error: {log}: the log is truncated/corrupt after record ")
    tail = ": unexpected end of file, before any 'scenario' metadata: nothing to score\n"
    assert scored.stderr.endswith(tail) and scored.stderr.count("\n") == 1


def test_the_undamaged_copy_replays(tmp_path: Path, metadata_names: list[str]) -> None:
    """The rewriting itself keeps the log usable (the errors above are the record's)."""
    log = rewrite_metadata(DATASET, tmp_path / "copy.mcap", "scenario", _scenario_record())
    result = runner.invoke(app, ["replay", "bag", str(log), "--out", str(tmp_path / "o"), "--to", "2"])
    assert result.exit_code in (0, 1), result.output
    assert (tmp_path / "o" / "summary.json").exists()


def _scenario_record() -> dict[str, str]:
    with DATASET.open("rb") as f:
        return dict(next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "scenario"))


@pytest.mark.parametrize(
    ("dropped", "message"),
    [
        (
            lambda t: t == "/uav2/odom",
            "uav2: no /uav2/odom topic: the odometry its stack needs for the camera "
            "(/uav2/camera/image_raw/compressed) is missing",
        ),
        (
            lambda t: t == "/dvnfc/camera_tick" or "/camera/image" in t,
            "no camera: no UAV has an image stream (sensor_msgs/Image or CompressedImage) and the log "
            "has no /dvnfc/camera_tick: the stacks would have nothing to see",
        ),
    ],
)
def test_a_missing_topic_of_a_dvnfc_log_is_one_error_line(
    tmp_path: Path, dropped: Callable[[str], bool], message: str
) -> None:
    log = rewrite_metadata(DATASET, tmp_path / "cut.mcap", "scenario", _scenario_record(), drop=dropped)
    out = tmp_path / "o"
    result = runner.invoke(app, ["replay", "bag", str(log), "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert result.stderr == f"dvnfc: error: {log}: {message}\n"
    assert not out.exists()  # refused before anything was written


def test_an_odometry_topic_of_another_type_is_named_with_its_type(tmp_path: Path) -> None:
    """/uav2/odom holding std_msgs/String is not "no /uav2/odom topic"."""
    from mcap.writer import Writer

    log = rewrite_mcap(DATASET, tmp_path / "cut.mcap", drop_topic=lambda t: t == "/uav2/odom")
    retyped = tmp_path / "retyped.mcap"
    with log.open("rb") as f_in, retyped.open("wb") as f_out:
        reader = make_reader(f_in)
        w = Writer(f_out)
        w.start(profile="ros2", library="test")
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, meta.metadata)
        ids: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages():
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data) if schema else 0
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            w.add_message(ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/uav2/odom", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00\x02\x00\x00\x00x\x00", 1)
        w.finish()
    result = runner.invoke(app, ["replay", "bag", str(retyped), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert result.stderr == (
        f"dvnfc: error: {retyped}: uav2: /uav2/odom is std_msgs/msg/String, not nav_msgs/msg/Odometry: "
        "the odometry its stack needs for the camera (/uav2/camera/image_raw/compressed) is missing\n"
    )
