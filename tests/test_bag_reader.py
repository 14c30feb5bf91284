"""io/bag_reader: one reader over ROS 1 (none / bz2 / lz4), ROS 2 sqlite3 / MCAP and bare MCAP.

Every format gets the same tiny log written in tmp_path (rosbags writers, dvnfc's McapLogWriter)
and must give back the same topics, counts, log-time order and message content; damaged
copies must give the intact prefix and then a BagError naming the file.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_run import dvnfc
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from dvnfc_cli import records
from dvnfc_cli.commands.replay_list import format_listing, list_log, listing_warnings
from dvnfc_cli.errors import BagError
from dvnfc_cli.io import rosmsg as rm
from dvnfc_cli.io.bag_reader import (
    Decoded,
    LogFormat,
    RawMessage,
    Warn,
    detect_format,
    open_log,
    read_pose_samples,
    standard_convert,
)
from dvnfc_cli.io.mcap_log import McapLogWriter

NOETIC = get_typestore(Stores.ROS1_NOETIC)
T0 = 1_700_000_000_000_000_000
DT = 10_000_000  # 10 ms
INTR = records.Intrinsics.from_vfov(8, 6, 60.0)
RNG = np.random.default_rng(7)
RGB = RNG.integers(0, 256, (6, 8, 3), dtype=np.uint8)
MONO = RNG.integers(0, 256, (6, 8), dtype=np.uint8)
DEPTH_MM = RNG.integers(1, 20000, (6, 8), dtype=np.uint16)
DEPTH_M = RNG.uniform(0.3, 15.0, (6, 8)).astype(np.float32)
SMOOTH = np.stack([*np.meshgrid(np.arange(8) * 20, np.arange(6) * 30), np.full((6, 8), 90)], -1).astype(
    np.uint8
)
FRAME = "uav1/camera_optical_frame"


def _padded_image(t_ns: int) -> rm.Image:
    """rgb8 with 5 bytes of padding after each row (step > width * 3)."""
    step = 8 * 3 + 5
    buf = np.full((6, step), 0xEE, dtype=np.uint8)
    buf[:, : 8 * 3] = RGB.reshape(6, 24)
    return rm.Image(
        header=rm.header(t_ns, FRAME),
        height=6,
        width=8,
        encoding="rgb8",
        is_bigendian=0,
        step=step,
        data=buf.ravel(),
    )


def _odom(k: int) -> records.Odometry:
    yaw = 0.1 * k
    return records.Odometry(
        T0 + k * DT,
        np.array([1.0 + k, 2.0, 3.0]),
        np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]),
        np.array([0.5, 0.0, 0.0]),
        np.eye(3) * 0.01,
    )


def _content() -> list[tuple[str, int, Any]]:
    """(topic, log time, ROS 2 message); a second odometry source goes on the same topic."""
    out: list[tuple[str, int, Any]] = []
    for k in range(6):
        t = T0 + k * DT
        out += [
            ("/uav1/odom", t, rm.odometry_msg(_odom(k), uav_id="uav1")),
            ("/uav1/camera/camera_info", t, rm.camera_info_msg(t, INTR, frame_id=FRAME)),
            ("/uav1/ground_truth/pose", t + 1, rm.pose_stamped_msg(t + 1, [k, 0.0, 1.0], [0, 0, 0, 1])),
        ]
    # images of every supported kind, one each
    kinds: list[tuple[str, Any]] = [
        ("/uav1/camera/image_raw", rm.image_msg(T0 + 1000, RGB, "rgb8", frame_id=FRAME)),
        ("/uav1/camera/image_bgr", rm.image_msg(T0 + 2000, RGB, "bgr8", frame_id=FRAME)),
        ("/uav1/camera/image_mono", rm.image_msg(T0 + 3000, MONO, "mono8", frame_id=FRAME)),
        (
            "/uav1/camera/depth",
            rm.image_msg(T0 + 4000, DEPTH_MM.astype(np.float32) / 1000.0, "16UC1", frame_id=FRAME),
        ),
        ("/uav1/camera/depth_f", rm.image_msg(T0 + 5000, DEPTH_M, "32FC1", frame_id=FRAME)),
        ("/uav1/camera/image_padded", _padded_image(T0 + 6000)),
        (
            "/uav1/camera/image_raw/compressed",
            rm.compressed_image_msg(T0 + 7000, RGB, frame_id=FRAME, fmt="png"),
        ),
        ("/uav1/camera/image_jpeg", rm.compressed_image_msg(T0 + 8000, SMOOTH, frame_id=FRAME, fmt="jpeg")),
    ]
    out += [(topic, rm.t_ns_of(msg.header), msg) for topic, msg in kinds]
    # the second odometry publisher: interleaved with the first on the same topic
    for k in range(6):
        t = T0 + k * DT + DT // 2
        out.append(("/uav1/odom", t, rm.odometry_msg(_odom(100 + k), uav_id="uav1")))
    return out


def _to_ros1(msg: Any) -> Any:
    """A ROS 2 message as the ROS 1 Noetic type of the same name (Header gets seq, k -> K)."""
    cls: Any = NOETIC.types[msg.__msgtype__]
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name == "__msgtype__":
            continue
        if hasattr(msg, f.name):
            v = getattr(msg, f.name)
        elif hasattr(msg, f.name.lower()):
            v = getattr(msg, f.name.lower())
        elif f.name == "seq":
            v = 0
        else:
            raise AssertionError(f"no field {f.name} in {msg.__msgtype__}")
        if hasattr(v, "__msgtype__"):
            v = _to_ros1(v)
        elif isinstance(v, list):
            v = [_to_ros1(x) if hasattr(x, "__msgtype__") else x for x in v]
        kwargs[f.name] = v
    return cls(**kwargs)


def write_ros1(path: Path, content: list[tuple[str, int, Any]], compression: str = "none") -> Path:
    writer = Writer1(path)
    if compression != "none":
        writer.set_compression(getattr(Writer1.CompressionFormat, compression.upper()))
    writer.chunk_threshold = 2048  # many chunks, so that truncation keeps a prefix
    with writer:
        conns: dict[tuple[str, int], Any] = {}
        seen: dict[str, int] = {}
        for topic, t, msg in sorted(content, key=lambda x: x[1]):
            # the second odometry source (odd half-steps) is another connection (other callerid)
            src = 1 if topic == "/uav1/odom" and (t - T0) % DT else 0
            key = (topic, src)
            if key not in conns:
                conns[key] = writer.add_connection(
                    topic, msg.__msgtype__, typestore=NOETIC, callerid=f"/publisher_{src}"
                )
            seen[topic] = seen.get(topic, 0) + 1
            r1 = _to_ros1(msg)
            writer.write(conns[key], t, bytes(NOETIC.serialize_ros1(r1, msg.__msgtype__)))
    return path


def write_ros2(path: Path, content: list[tuple[str, int, Any]], storage: StoragePlugin) -> Path:
    with Writer2(path, version=9, storage_plugin=storage) as writer:
        conns: dict[str, Any] = {}
        for topic, t, msg in sorted(content, key=lambda x: x[1]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=rm.TYPESTORE)
            writer.write(conns[topic], t, rm.serialize(msg))
    return path


def write_mcap(path: Path, content: list[tuple[str, int, Any]], **kw: Any) -> Path:
    meta = {"dvnfc": {"version": "0.0-test"}, "scenario": {"name": "demo"}}
    with McapLogWriter(path, metadata=meta, **kw) as w:
        for topic, t, msg in sorted(content, key=lambda x: x[1]):
            w.write_msg(topic, t, msg)
    return path


def write_mcap_ros1(path: Path, content: list[tuple[str, int, Any]]) -> Path:
    """A bare MCAP of ROS 1 messages (profile ros1, `ros1msg` schemas named `pkg/Type`, `ros1`
    message encoding), as `mcap convert x.bag` writes it."""
    from mcap.writer import Writer as McapWriter

    with path.open("wb") as f:
        w = McapWriter(f)
        w.start(profile="ros1", library="test")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for topic, t, msg in sorted(content, key=lambda x: x[1]):
            msgtype = msg.__msgtype__
            if msgtype not in schemas:
                text = NOETIC.generate_msgdef(msgtype, ros_version=1)[0]
                schemas[msgtype] = w.register_schema(
                    name=msgtype.replace("/msg/", "/"), encoding="ros1msg", data=text.encode()
                )
            if topic not in channels:
                channels[topic] = w.register_channel(
                    topic=topic, message_encoding="ros1", schema_id=schemas[msgtype]
                )
            data = bytes(NOETIC.serialize_ros1(_to_ros1(msg), msgtype))
            w.add_message(channel_id=channels[topic], log_time=t, publish_time=t, data=data)
        w.finish()
    return path


FORMATS = [
    "ros1-none",
    "ros1-bz2",
    "ros1-lz4",
    "ros2-sqlite3",
    "ros2-sqlite3-unknown-definition",
    "ros2-mcap",
    "mcap",
    "mcap-ros1",
]


def _unknown_definition(bag: Path, msgtype: str) -> Path:
    """The bag's definition of `msgtype` as rosbag2 writes one it could not find: encoding
    "unknown", no text. rosbags refuses the whole bag (KeyError), dvnfc reads it with sqlite3."""
    import sqlite3

    (db3,) = bag.glob("*.db3")
    with sqlite3.connect(db3) as db:
        n = db.execute(
            "UPDATE message_definitions SET encoding = 'unknown', encoded_message_definition = '' "
            "WHERE topic_type = ?",
            (msgtype,),
        ).rowcount
    assert n == 1
    with pytest.raises(KeyError):
        AnyReader([bag]).open()
    return bag


def make_log(tmp_path: Path, fmt: str, content: list[tuple[str, int, Any]] | None = None) -> Path:
    content = _content() if content is None else content
    if fmt.startswith("ros1"):
        return write_ros1(tmp_path / "log.bag", content, fmt.split("-")[1])
    if fmt == "ros2-sqlite3":
        return write_ros2(tmp_path / "bag_sqlite", content, StoragePlugin.SQLITE3)
    if fmt == "ros2-sqlite3-unknown-definition":
        bag = write_ros2(tmp_path / "bag_u", content, StoragePlugin.SQLITE3)
        return _unknown_definition(bag, rm.ODOMETRY)
    if fmt == "ros2-mcap":
        return write_ros2(tmp_path / "bag_mcap", content, StoragePlugin.MCAP)
    if fmt == "mcap-ros1":
        return write_mcap_ros1(tmp_path / "converted.mcap", content)
    return write_mcap(tmp_path / "run.mcap", content, chunk_size=2048)


EXPECTED_FORMAT = {
    "ros1-none": LogFormat.ROS1,
    "ros1-bz2": LogFormat.ROS1,
    "ros1-lz4": LogFormat.ROS1,
    "ros2-sqlite3": LogFormat.ROS2_SQLITE3,
    "ros2-sqlite3-unknown-definition": LogFormat.ROS2_SQLITE3,
    "ros2-mcap": LogFormat.ROS2_MCAP,
    "mcap": LogFormat.MCAP,
    "mcap-ros1": LogFormat.MCAP,
}


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_reads_the_same_log(tmp_path: Path, fmt: str) -> None:
    content = _content()
    path = make_log(tmp_path, fmt, content)
    with open_log(path) as r:
        assert r.format is EXPECTED_FORMAT[fmt]
        assert r.damage is None
        topics = {t.name: t for t in r.topics()}
        expected_counts: dict[str, int] = {}
        for topic, _, _ in content:
            expected_counts[topic] = expected_counts.get(topic, 0) + 1
        assert {n: t.count for n, t in topics.items()} == expected_counts
        assert topics["/uav1/odom"].msgtype == rm.ODOMETRY
        assert topics["/uav1/camera/image_jpeg"].msgtype == rm.COMPRESSED_IMAGE
        # ROS 1: two publishers on /uav1/odom are two connections, merged in log-time order
        assert topics["/uav1/odom"].connections == (2 if fmt.startswith("ros1") else 1)
        raws = list(r.messages())
        times = [m.log_time_ns for m in raws]
        assert times == sorted(times)
        assert sorted((m.topic, m.log_time_ns) for m in raws) == sorted((t, ts) for t, ts, _ in content)
        odom_times = [m.log_time_ns for m in raws if m.topic == "/uav1/odom"]
        assert odom_times == sorted(T0 + k * DT + h for k in range(6) for h in (0, DT // 2))
        assert r.time_range_ns() == (T0, T0 + 5 * DT + DT // 2)


@pytest.mark.parametrize("fmt", FORMATS)
def test_decoded_content_round_trips(tmp_path: Path, fmt: str) -> None:
    path = make_log(tmp_path, fmt)
    with open_log(path) as r:
        items = list(r.decoded(convert=standard_convert))
    assert not [i for i in items if isinstance(i, Warn)]
    by_topic: dict[str, list[Decoded]] = {}
    for item in items:
        assert isinstance(item, Decoded)
        by_topic.setdefault(item.topic, []).append(item)
    images = {t: by_topic[t][0].msg for t in by_topic if "/camera/image" in t or "/camera/depth" in t}
    np.testing.assert_array_equal(images["/uav1/camera/image_raw"][1], RGB)
    assert images["/uav1/camera/image_raw"][2] == "rgb8"
    np.testing.assert_array_equal(images["/uav1/camera/image_bgr"][1], RGB)
    assert images["/uav1/camera/image_bgr"][2] == "bgr8"
    np.testing.assert_array_equal(images["/uav1/camera/image_mono"][1], MONO)
    np.testing.assert_allclose(images["/uav1/camera/depth"][1], DEPTH_MM / 1000.0, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(images["/uav1/camera/depth_f"][1], DEPTH_M)
    np.testing.assert_array_equal(images["/uav1/camera/image_padded"][1], RGB)
    np.testing.assert_array_equal(images["/uav1/camera/image_raw/compressed"][1], RGB)  # png: lossless
    jpeg = images["/uav1/camera/image_jpeg"][1]
    assert jpeg.shape == SMOOTH.shape and float(np.abs(jpeg.astype(int) - SMOOTH).mean()) < 6.0
    assert images["/uav1/camera/image_jpeg"][0] == T0 + 8000  # header stamp
    intr = by_topic["/uav1/camera/camera_info"][0].msg
    assert dataclasses.astuple(intr) == dataclasses.astuple(INTR)
    odoms = [d.msg for d in by_topic["/uav1/odom"]]
    first = odoms[0]
    ref = _odom(0)
    assert first.t_ns == ref.t_ns
    np.testing.assert_allclose(first.p_world_m, ref.p_world_m)
    np.testing.assert_allclose(first.q_xyzw, ref.q_xyzw)
    np.testing.assert_allclose(first.v_world_mps, ref.v_world_mps, atol=1e-12)
    np.testing.assert_allclose(first.cov_p_m2, ref.cov_p_m2)
    assert [o.p_world_m[0] for o in odoms] == [1.0 + k + j for k in range(6) for j in (0, 100)]


def test_ros1_messages_use_ros1_types(tmp_path: Path) -> None:
    path = make_log(tmp_path, "ros1-none")
    with open_log(path) as r:
        info = next(i for i in r.decoded(["/uav1/camera/camera_info"]) if isinstance(i, Decoded))
        odom = next(i for i in r.decoded(["/uav1/odom"]) if isinstance(i, Decoded))
    assert hasattr(info.msg.header, "seq")  # ROS 1 Header
    assert hasattr(info.msg, "K") and not hasattr(info.msg, "k")  # ROS 1 CameraInfo field names
    assert dataclasses.astuple(rm.intrinsics_from_camera_info(info.msg)) == dataclasses.astuple(INTR)
    assert rm.odometry_from_msg(odom.msg).t_ns == T0


@pytest.mark.parametrize("fmt", ["ros1-lz4", "ros2-mcap", "mcap", "ros2-sqlite3-unknown-definition"])
def test_filters_topics_and_time(tmp_path: Path, fmt: str) -> None:
    path = make_log(tmp_path, fmt)
    with open_log(path) as r:
        got = list(r.messages(["uav1/odom"], start_ns=T0 + DT, stop_ns=T0 + 3 * DT))  # no leading slash
        assert {m.topic for m in got} == {"/uav1/odom"}
        assert [m.log_time_ns for m in got] == [
            T0 + DT,
            T0 + DT + DT // 2,
            T0 + 2 * DT,
            T0 + 2 * DT + DT // 2,
        ]
        with pytest.raises(BagError, match="no topic '/nope'"):
            list(r.messages(["/nope"]))


def test_metadata_of_mcap_logs(tmp_path: Path) -> None:
    with open_log(make_log(tmp_path, "mcap")) as r:
        assert r.metadata() == {"dvnfc": {"version": "0.0-test"}, "scenario": {"name": "demo"}}
    with open_log(make_log(tmp_path, "ros1-none")) as r:
        assert r.metadata() == {}
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copy(tmp_path / "run.mcap", run_dir / "run.mcap")
    assert detect_format(run_dir) == (LogFormat.MCAP, run_dir / "run.mcap")  # a run directory


def test_ros2_dir_given_by_its_files(tmp_path: Path) -> None:
    d = make_log(tmp_path, "ros2-sqlite3")
    db3 = next(d.glob("*.db3"))
    assert detect_format(d / "metadata.yaml") == (LogFormat.ROS2_SQLITE3, d)
    assert detect_format(db3) == (LogFormat.ROS2_SQLITE3, d)


def _data_end(data: bytes) -> int:
    """Where the messages end: a ROS 1 bag's index_pos, an MCAP's summary start."""
    if data.startswith(b"#ROSBAG"):
        return int.from_bytes(data[data.index(b"index_pos=") + 10 :][:8], "little")
    return int.from_bytes(data[-37 + 9 : -37 + 17], "little")  # MCAP footer: summary_start


def _cut(src: Path, dst: Path, frac: float) -> Path:
    """A copy cut at `frac` of the message section (what a crash mid-recording leaves)."""
    data = src.read_bytes()
    dst.write_bytes(data[: int(_data_end(data) * frac)])
    return dst


@pytest.mark.parametrize("fmt", ["ros1-none", "ros1-bz2", "ros1-lz4", "mcap"])
def test_truncated_log_yields_prefix_then_bag_error(tmp_path: Path, fmt: str) -> None:
    full_path = make_log(tmp_path, fmt)
    with open_log(full_path) as r:
        full = [(m.topic, m.log_time_ns, m.data) for m in r.messages()]
    cut = _cut(full_path, tmp_path / f"cut{full_path.suffix}", 0.6)
    got: list[tuple[str, int, bytes]] = []
    with open_log(cut) as r, pytest.raises(BagError) as info:
        for m in r.messages():
            got.append((m.topic, m.log_time_ns, m.data))
    text = str(info.value)
    assert text.startswith(str(cut)) and "truncated/corrupt" in text
    assert 0 < len(got) < len(full)
    # what came through is a time prefix of the intact log: nothing later than what is missing
    missing = set(full) - set(got)
    assert set(got) <= set(full) and len(set(got)) == len(got)
    assert max(t for _, t, _ in got) <= min(t for _, t, _ in missing)
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    # tolerant reading and the listing see the damage without raising
    with open_log(cut) as r:
        assert len(list(r.messages(tolerate_damage=True))) == len(got)
        assert r.damage is not None
    listing = list_log(cut)
    assert listing["damaged"] is True
    assert any("truncated/corrupt" in w for w in listing["warnings"])
    assert any("truncated/corrupt" in w for w in listing_warnings(listing))
    assert "truncated/corrupt" not in format_listing(listing)  # the listing (stdout): the content
    code, out, err = dvnfc("replay", "bag", str(cut), "--list")
    assert code == 0 and "truncated/corrupt" not in out
    assert f"dvnfc: warning: {cut}: damaged: truncated/corrupt" in err


def test_ros1_without_index_is_read_by_scanning(tmp_path: Path) -> None:
    """A bag cut exactly where its index starts lost nothing: read fully, with a note."""
    full_path = make_log(tmp_path, "ros1-bz2")
    with open_log(full_path) as r:
        full = sorted((m.topic, m.log_time_ns, m.data) for m in r.messages())
    raw = full_path.read_bytes()
    index_pos = _data_end(raw)
    active = tmp_path / "log.bag.active"  # not even named .bag
    active.write_bytes(raw[:index_pos])
    with open_log(active) as r:
        got = sorted((m.topic, m.log_time_ns, m.data) for m in r.messages())
        assert r.damage is None
        assert any("scanning" in n for n in r.notes)
        assert {t.name: t.connections for t in r.topics()}["/uav1/odom"] == 2
    assert got == full


def test_decode_errors_become_warnings(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    with McapLogWriter(path) as w:
        for k in range(3):
            w.write_msg("/uav1/odom", T0 + k, rm.odometry_msg(_odom(k), uav_id="uav1"))
        w.write("/uav1/odom", rm.ODOMETRY, T0 + 10, b"\x00\x01\x00\x00\x07")  # garbage CDR
        bad_img = rm.Image(
            header=rm.header(T0 + 11, FRAME), height=480, width=640, encoding="rgb8", is_bigendian=0,
            step=1920, data=np.zeros(30, dtype=np.uint8),
        )  # fmt: skip
        w.write_msg("/uav1/camera/image_raw", T0 + 11, bad_img)
        w.write_msg("/uav1/odom", T0 + 12, rm.odometry_msg(_odom(5), uav_id="uav1"))
    with open_log(path) as r:
        items = list(r.decoded(convert=standard_convert))
        warns = [i for i in items if isinstance(i, Warn)]
        assert [(w.topic, w.t_ns) for w in warns] == [
            ("/uav1/odom", T0 + 10),
            ("/uav1/camera/image_raw", T0 + 11),
        ]
        assert f"/uav1/odom at t={T0 + 10} ns: cannot deserialize" in warns[0].text
        assert "30 bytes" in warns[1].text
        assert [i.t_ns for i in items if isinstance(i, Decoded)] == [T0, T0 + 1, T0 + 2, T0 + 12]
        assert r.warning_counts == {"/uav1/odom": 1, "/uav1/camera/image_raw": 1}
        seen: list[tuple[str, int]] = []
        decoded = list(r.decoded(["/uav1/odom"], on_warning=lambda topic, t, text: seen.append((topic, t))))
        assert all(isinstance(d, Decoded) for d in decoded) and len(decoded) == 4
        assert seen == [("/uav1/odom", T0 + 10)]
        with pytest.raises(BagError, match=rf"/uav1/odom at {T0 + 10} ns: cannot deserialize"):
            r.deserialize(RawMessage("/uav1/odom", rm.ODOMETRY, T0 + 10, b"\x00\x01\x00\x00\x07"))
        samples, warnings = read_pose_samples(r, "/uav1/odom")
        assert [s.t_ns for s in samples] == [T0, T0 + DT, T0 + 2 * DT, T0 + 5 * DT]  # header stamps
        assert len(warnings) == 1 and warnings[0].startswith(f"/uav1/odom at t={T0 + 10} ns")


def test_pose_samples_use_header_stamps(tmp_path: Path) -> None:
    content = [
        ("/uav1/pose", T0 + 5 * k, rm.pose_stamped_msg(T0 + k, [k, 0, 0], [0, 0, 0, 2.0])) for k in range(4)
    ]
    with open_log(write_mcap(tmp_path / "p.mcap", content)) as r:
        samples, warnings = read_pose_samples(r, "/uav1/pose")
    assert not warnings
    assert [s.t_ns for s in samples] == [T0 + k for k in range(4)]  # header, not log time
    np.testing.assert_allclose(samples[2].q_xyzw, [0, 0, 0, 1])  # normalised
    assert samples[3].p_world_m[0] == 3.0 and samples[0].frame_id == "world"


def test_not_a_log_is_a_bag_error_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "nope.bag"
    with pytest.raises(BagError, match=rf"^{missing}: no such file"):
        open_log(missing)
    text = tmp_path / "notes.bag"
    text.write_text("hello\n")
    with pytest.raises(BagError, match=rf"^{text}: not a ROS 1 bag, ROS 2 bag directory or MCAP file"):
        open_log(text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(BagError, match=rf"^{empty}: empty file"):
        open_log(empty)
    d = tmp_path / "dir"
    d.mkdir()
    with pytest.raises(BagError, match=rf"^{d}: not a ROS 2 bag directory"):
        open_log(d)
    header_only = tmp_path / "header_only.bag"
    header_only.write_bytes(b"#ROSBAG V2.0\n\x05\x00")
    cut = rf"^{header_only}: the file ends inside the bag header record \(15 bytes\)$"
    with pytest.raises(BagError, match=cut):
        open_log(header_only)
    garbled = tmp_path / "garbled.bag"  # a header of 5 bytes that are no field, and more after it
    garbled.write_bytes(b"#ROSBAG V2.0\n\x05\x00\x00\x00abcde" + bytes(100))
    with pytest.raises(BagError, match=rf"^{garbled}: bag header is unreadable: "):
        open_log(garbled)


def test_list_log_reports_topics_and_mapping(tmp_path: Path) -> None:
    d = list_log(make_log(tmp_path, "ros1-lz4"))
    assert d["format"] == "ros1"
    names = {t["name"]: t for t in d["topics"]}
    assert names["/uav1/odom"]["count"] == 12 and names["/uav1/odom"]["connections"] == 2
    assert d["message_count"] == len(_content())
    assert d["start_ns"] == T0 and d["duration_s"] == pytest.approx((5 * DT + DT // 2) / 1e9)
    uav = d["mapping"]["uavs"]["uav1"]
    assert uav["image"]["topic"] == "/uav1/camera/image_raw"
    assert uav["odom"]["topic"] == "/uav1/odom"
    assert uav["camera_info"]["topic"] == "/uav1/camera/camera_info"
    assert uav["ground_truth_pose"]["topic"] == "/uav1/ground_truth/pose"
    text = format_listing(d)
    assert "/uav1/camera/image_jpeg" in text and "sensor_msgs/msg/CompressedImage" in text


def test_corrupt_chunk_in_indexed_bag(tmp_path: Path) -> None:
    """A damaged bz2 chunk inside an intact bag: the messages before it, then a BagError."""
    path = make_log(tmp_path, "ros1-bz2")
    with open_log(path) as r:
        n_full = len(list(r.messages()))
    data = bytearray(path.read_bytes())
    starts = [i for i in range(len(data)) if data.startswith(b"compression=bz2", i)]
    assert len(starts) >= 4
    pos = starts[2] + 40  # inside the third chunk's compressed payload
    data[pos : pos + 32] = bytes(32)
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    got = 0
    with open_log(bad) as r, pytest.raises(BagError, match=rf"^{bad}: corrupt after \d+ messages"):
        for _ in r.messages():
            got += 1
    assert 0 < got < n_full


def test_equal_log_times_keep_the_file_order(tmp_path: Path) -> None:
    """Replay of dvnfc's own log must see messages in the order they were written, also among
    messages with the same log time spread over several chunks (intact and footer-less file)."""
    order = [f"/uav{1 + (k * 7) % 3}/topic{k % 5}" for k in range(60)]
    path = tmp_path / "ties.mcap"
    with McapLogWriter(path, chunk_size=256) as w:
        for k, topic in enumerate(order):
            w.write_msg(topic, T0 + (k // 20) * DT, rm.json_msg({"k": k}))
    cut = tmp_path / "ties_nofooter.mcap"
    cut.write_bytes(path.read_bytes()[: _data_end(path.read_bytes())])
    for p in (path, cut):
        with open_log(p) as r:
            items = list(r.decoded(tolerate_damage=True))
            got = [rm.json_from_msg(d.msg)["k"] for d in items if isinstance(d, Decoded)]
            # cut right after DataEnd: every message is there, only the summary is missing
            assert r.damage is None
            assert any("summary section is damaged" in n for n in r.notes) == (p == cut)
        assert got == list(range(60))


def test_an_absurd_length_field_is_said_as_such() -> None:
    """A flipped length field makes the reader's own code overflow: the line says what that
    means, and keeps Python's text; other errors keep their first line."""
    from dvnfc_cli.io.bag_reader import _err_text

    text = _err_text(OverflowError("Python int too large to convert to C ssize_t"))
    assert text == (
        "a record's length or offset is out of range "
        "(OverflowError: Python int too large to convert to C ssize_t)"
    )
    assert _err_text(ValueError("bad magic\nmore")) == "bad magic"
    assert _err_text(RuntimeError()) == "RuntimeError"
