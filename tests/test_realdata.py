"""Ingestion against real recordings from public robotics projects (../shared/realdata/).

None of these files were made by dvnfc: odd topic names, compressed chunks, several
connections per topic, real JPEG frames, malformed messages. The folder is not part of the
repository; every test skips with a reason where it is absent (a fresh clone).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from dvnfc_cli.commands.replay_list import format_listing, list_log
from dvnfc_cli.core.detector import Detector, resolve_builtin_profile
from dvnfc_cli.errors import BagError
from dvnfc_cli.io import images
from dvnfc_cli.io import rosmsg as rm
from dvnfc_cli.io.align import PoseSeries
from dvnfc_cli.io.bag_reader import Decoded, LogFormat, Warn, open_log, read_pose_samples, standard_convert
from dvnfc_cli.io.discovery import StreamKind, discover_streams

REALDATA = Path(os.environ.get("DVNFC_REALDATA", Path(__file__).resolve().parents[2] / "shared" / "realdata"))

LOGS = {
    "fiducials_raspicam/aruco_images.bag": LogFormat.ROS1,
    "fiducials_raspicam/aruco_marker.bag": LogFormat.ROS1,
    "fiducials_raspicam/fiducial_board_611.bag": LogFormat.ROS1,
    "robot_localization/test1.bag": LogFormat.ROS1,
    "robot_localization/test2.bag": LogFormat.ROS1,
    "rosbagjs_compression/example.bag": LogFormat.ROS1,
    "rosbagjs_compression/example-bz2.bag": LogFormat.ROS1,
    "rosbagjs_compression/example-lz4.bag": LogFormat.ROS1,
    "rosbags_rs_ros2_formats/test_bag_mcap": LogFormat.ROS2_MCAP,
    "rosbags_rs_ros2_formats/test_bag_sqlite3": LogFormat.ROS2_SQLITE3,
    "evo_pose_tf/nav2_turtlebot.mcap": LogFormat.MCAP,
    "evo_pose_tf/tf_example.bag": LogFormat.ROS1,
    "evo_pose_tf/tf_example": LogFormat.ROS2_SQLITE3,
}


def real(rel: str) -> Path:
    if not REALDATA.is_dir():
        pytest.skip(f"real recordings not available ({REALDATA} is absent)")
    path = REALDATA / rel
    if not path.exists():
        pytest.skip(f"{rel} is not in {REALDATA}")
    return path


def test_every_file_in_the_folder_is_covered() -> None:
    root = real(".")
    found = {str(p.relative_to(root)) for p in root.rglob("*.bag")} | {
        str(p.parent.relative_to(root)) for p in root.rglob("metadata.yaml")
    }
    found |= {
        str(p.relative_to(root)) for p in root.rglob("*.mcap") if not (p.parent / "metadata.yaml").exists()
    }
    assert found <= set(LOGS), f"new recordings without a test: {sorted(found - set(LOGS))}"


@pytest.mark.parametrize("rel", sorted(LOGS))
def test_list_log_on_every_recording(rel: str) -> None:
    path = real(rel)
    d = list_log(path)
    assert d["format"] == LOGS[rel].value
    assert d["topics"] and d["message_count"] == sum(t["count"] for t in d["topics"]) > 0
    assert not d["damaged"]
    assert d["end_ns"] >= d["start_ns"]
    text = format_listing(d)
    assert all(t["name"] in text for t in d["topics"])


@pytest.mark.parametrize(
    ("rel", "shape"),
    [
        ("fiducials_raspicam/aruco_images.bag", (960, 1280, 3)),
        ("fiducials_raspicam/aruco_marker.bag", (720, 1280, 3)),
        ("fiducials_raspicam/fiducial_board_611.bag", (720, 1280, 3)),
    ],
)
def test_real_jpeg_frames_decode_and_go_through_the_detector(rel: str, shape: tuple[int, int, int]) -> None:
    path = real(rel)
    with open_log(path) as r:
        smap = discover_streams(r.topics())
        (uav,) = smap.uavs.values()  # one camera, found without a UAV namespace
        image = uav.get(StreamKind.IMAGE)
        assert image is not None and image.msgtype == rm.COMPRESSED_IMAGE
        assert uav.get(StreamKind.CAMERA_INFO) is not None
        frames = [item for item in r.decoded([image.topic]) if isinstance(item, Decoded)]
        infos = [i for i in r.decoded([uav.topic(StreamKind.CAMERA_INFO) or ""]) if isinstance(i, Decoded)]
    assert len(frames) == 1
    img, enc = images.decode_compressed_msg(frames[0].msg)
    assert img.shape == shape and img.dtype == np.uint8 and enc == "bgr8"
    assert float(img.std()) > 10.0  # a real picture, not a flat buffer
    intr = rm.intrinsics_from_camera_info(infos[0].msg)  # ROS 1 CameraInfo (field K)
    assert (intr.width_px, intr.height_px) == (shape[1], shape[0]) and intr.fx_px > 500
    # no orange worker in these frames: the detector must find nothing sizeable
    blob = Detector(resolve_builtin_profile("orange")).find_blob(img, enc)
    assert blob is None or blob.area_px < 0.01 * shape[0] * shape[1]


@pytest.mark.parametrize(
    ("rel", "topic", "count"),
    [
        ("robot_localization/test1.bag", "/husky_velocity_controller/odom", 3952),
        ("evo_pose_tf/nav2_turtlebot.mcap", "/odom", 2639),
        ("robot_localization/test2.bag", "/jackal_velocity_controller/odom", 3060),
    ],
)
def test_robot_odometry_reads_as_a_pose_stream(rel: str, topic: str, count: int) -> None:
    path = real(rel)
    with open_log(path) as r:
        smap = discover_streams(r.topics())
        (uav,) = smap.uavs.values()
        assert uav.topic(StreamKind.ODOM) == topic
        samples, warnings = read_pose_samples(r, topic)
    assert not warnings and len(samples) == count
    series = PoseSeries.from_samples(samples, name=topic)
    assert len(series) == count and series.stats.duplicates == 0 and series.stats.out_of_order == 0
    assert np.all(np.diff(series.t_ns) > 0)
    assert np.all(np.isfinite(series.p_world_m)) and np.all(np.isfinite(series.q_xyzw))
    np.testing.assert_allclose(np.linalg.norm(series.q_xyzw, axis=1), 1.0, atol=1e-9)
    assert samples[0].child_frame_id == "base_link"
    mid = int(series.t_ns[count // 2] + series.t_ns[count // 2 + 1]) // 2
    at = series.at(mid)
    assert at is not None
    lo, hi = series.p_world_m[count // 2], series.p_world_m[count // 2 + 1]
    assert np.all(at[0] >= np.minimum(lo, hi) - 1e-12) and np.all(at[0] <= np.maximum(lo, hi) + 1e-12)


@pytest.mark.parametrize(
    "rel", ["rosbags_rs_ros2_formats/test_bag_mcap", "rosbags_rs_ros2_formats/test_bag_sqlite3"]
)
def test_malformed_images_give_warnings_and_the_rest_goes_on(rel: str) -> None:
    path = real(rel)
    with open_log(path) as r:
        items = list(r.decoded(convert=standard_convert))
        counts = dict(r.warning_counts)
    warns = [i for i in items if isinstance(i, Warn)]
    good = [i for i in items if isinstance(i, Decoded)]
    assert {w.topic for w in warns} == {"/test/sensor_msgs/image", "/test/sensor_msgs/compressed_image"}
    assert counts == {"/test/sensor_msgs/image": 2, "/test/sensor_msgs/compressed_image": 2}
    for w in warns:
        assert w.text.startswith(f"{w.topic} at t={w.t_ns} ns: ")
    img_warn = next(w for w in warns if w.topic == "/test/sensor_msgs/image")
    assert "30 bytes" in img_warn.text and "921600" in img_warn.text  # 640x480 rgb8 claimed
    assert len(good) == 188 - 4
    kinds = {d.topic: d.msg for d in good}
    assert isinstance(kinds["/test/nav_msgs/odometry"].p_world_m, np.ndarray)  # -> records.Odometry
    assert kinds["/test/sensor_msgs/camera_info"].width_px > 0  # -> records.Intrinsics


def test_compressed_ros1_bags_and_several_connections_per_topic() -> None:
    plain, bz2, lz4 = (real(f"rosbagjs_compression/example{s}.bag") for s in ("", "-bz2", "-lz4"))
    contents = []
    for path in (plain, bz2, lz4):
        with open_log(path) as r:
            raws = list(r.messages())
            topics = {t.name: t for t in r.topics()}
            assert [m.log_time_ns for m in raws] == sorted(m.log_time_ns for m in raws)
            assert not [i for i in r.decoded() if isinstance(i, Warn)]
            contents.append((sorted((m.topic, m.log_time_ns, m.data) for m in raws), topics))
    (ref, ref_topics), *others = contents
    for got, got_topics in others:  # the same recording whatever the chunk compression
        assert got == ref
        assert {n: t.count for n, t in got_topics.items()} == {n: t.count for n, t in ref_topics.items()}
    # the uncompressed copy keeps one connection per publisher: /rosout has 3, /tf 2, merged by time
    assert ref_topics["/rosout"].connections == 3 and ref_topics["/tf"].connections == 2
    assert ref_topics["/tf"].msgtype == "tf/msg/tfMessage" and ref_topics["/tf"].count == 2688
    with open_log(plain) as r:
        tf_times = [m.log_time_ns for m in r.messages(["/tf"])]
    assert len(tf_times) == 2688 and tf_times == sorted(tf_times)


@pytest.mark.parametrize("rel", ["evo_pose_tf/tf_example.bag", "evo_pose_tf/tf_example"])
def test_tf_recordings_list(rel: str) -> None:
    d = list_log(real(rel))
    counts = {t["name"]: t["count"] for t in d["topics"]}
    assert counts == {"/tf": 517, "/tf_static": 1}
    assert d["mapping"]["tf"] == ["/tf"] and d["mapping"]["tf_static"] == ["/tf_static"]
    # a tf-only log: one UAV whose pose is the tf chain down to its base_link
    uav = d["mapping"]["uavs"]["uav1"]
    assert list(d["mapping"]["uavs"]) == ["uav1"]
    assert uav["odom_tf"]["parent"] == "odom" and uav["odom_tf"]["child"] == "base_link"
    assert uav["odom_tf"]["chain"] == ["odom", "base_footprint", "base_link"]
    assert d["camera_mounts"] == {}


def test_truncated_real_bag_keeps_what_was_written(tmp_path: Path) -> None:
    src = real("robot_localization/test1.bag")
    cut = tmp_path / "test1_cut.bag"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    odom = 0
    with open_log(cut) as r, pytest.raises(BagError, match=rf"^{cut}: truncated/corrupt at byte \d+"):
        for m in r.messages():
            odom += m.topic == "/husky_velocity_controller/odom"
    assert 0 < odom < 3952
