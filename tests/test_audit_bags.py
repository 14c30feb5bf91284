"""`dvnfc replay bag` on bags dvnfc never wrote: discovery, depth pairing and units, topic maps,
odd streams and outputs. Every bag is built here in tmp_path with the rosbags writers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from bag_builders import replay_traced, write_ros2
from rosbags.rosbag2 import StoragePlugin
from typer.testing import CliRunner

from dvnfc_cli import records
from dvnfc_cli.cli import app
from dvnfc_cli.config import DetectorConfig
from dvnfc_cli.errors import InputError
from dvnfc_cli.io import rosmsg as rm
from dvnfc_cli.io.bag_reader import TopicInfo
from dvnfc_cli.io.discovery import discover_streams

runner = CliRunner()
REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
T0 = 1_700_000_000_000_000_000
DT = 33_000_000
W, H = 320, 240
FRAME = "cam"
N = 10


def _rgb() -> np.ndarray:
    img = np.full((H, W, 3), 60, np.uint8)
    img[100:160, 140:180] = (255, 100, 0)  # the orange profile's colour
    return img


def _odom(t: int, x: float = 0.0) -> rm.Odometry:
    o = records.Odometry(
        t, np.array([x, 0.0, 2.0]), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.eye(3) * 0.01
    )
    return rm.odometry_msg(o, uav_id="uav1")


def _depth_msg(t: int, encoding: str = "16UC1", metres: float = 5.0) -> Any:
    if encoding == "mono16":
        mm = np.full((H, W), int(metres * 1000), np.uint16)
        data = np.frombuffer(mm.tobytes(), np.uint8).copy()
        return rm.Image(
            header=rm.header(t, FRAME),
            height=H,
            width=W,
            encoding="mono16",
            is_bigendian=0,
            step=2 * W,
            data=data,
        )
    if encoding == "rgb8":
        return rm.image_msg(t, _rgb(), "rgb8", frame_id=FRAME)
    return rm.image_msg(t, np.full((H, W), metres, np.float32), encoding, frame_id=FRAME)


def _camera(
    ns: str = "/uav1", *, depth: str | None = "16UC1", depth_lag_ns: int = 0, info: bool = True, n: int = N
) -> list[tuple[str, int, Any]]:
    """(topic, log time, message) of one UAV, `n` steps: odometry, camera_info, image, depth
    (same stamps)."""
    out: list[tuple[str, int, Any]] = []
    for k in range(n):
        t = T0 + k * DT
        out.append((f"{ns}/odom", t, _odom(t, 0.1 * k)))
        if info:
            out.append(
                (f"{ns}/camera/camera_info", t + 1, rm.camera_info_msg(t + 1, _intr(), frame_id=FRAME))
            )
        out.append((f"{ns}/camera/image_raw", t + 2, rm.image_msg(t + 2, _rgb(), "rgb8", frame_id=FRAME)))
        if depth is not None:
            out.append((f"{ns}/camera/depth", t + 2 + depth_lag_ns, _depth_msg(t + 2, depth)))
    return out


def _intr(w: int = W, h: int = H) -> records.Intrinsics:
    return records.Intrinsics.from_vfov(w, h, 60.0)


def test_a_topic_without_messages_is_not_preferred(tmp_path: Path) -> None:
    """`image_rect_color` (declared, never published) used to win over the recorded image_raw
    on its name, and the replay ran no frame at all."""
    bag = write_ros2(
        tmp_path / "bag",
        _camera(),
        empty=(("/uav1/camera/image_rect_color", rm.IMAGE), ("/uav1/odom_filtered", rm.ODOMETRY)),
    )
    _result, summary, _lines = replay_traced(bag, tmp_path / "o")
    uav = summary["streams"]["uavs"]["uav1"]
    assert uav["image"]["topic"] == "/uav1/camera/image_raw"
    assert uav["odom"]["topic"] == "/uav1/odom"
    assert summary["metrics"]["frames"] == N and summary["metrics"]["detections"] == N
    only_empty = discover_streams([TopicInfo("/uav1/camera/image_raw", rm.IMAGE, 0, 1)])
    picked = only_empty.uavs["uav1"].get("image")
    assert picked is not None and "no messages" in picked.reason


def test_uav_namespaces_below_a_common_prefix(tmp_path: Path) -> None:
    """`/robot/uav1/...` and `/robot/uav2/...` are two UAVs, not one `robot` with one camera dropped."""
    bag = write_ros2(tmp_path / "bag", _camera("/robot/uav1") + _camera("/robot/uav2"))
    _result, summary, _lines = replay_traced(bag, tmp_path / "o")
    uavs = summary["streams"]["uavs"]
    assert sorted(uavs) == ["uav1", "uav2"]
    assert uavs["uav2"]["image"]["topic"] == "/robot/uav2/camera/image_raw"
    assert summary["metrics"]["frames"] == 2 * N
    # a mocap pose of a UAV that has a namespace of its own is no second UAV
    m = discover_streams(
        [
            TopicInfo("/uav1/camera/image_raw", rm.IMAGE, 5, 1),
            TopicInfo("/uav1/odom", rm.ODOMETRY, 5, 1),
            TopicInfo("/vicon/uav1/pose", rm.POSE_STAMPED, 5, 1),
        ]
    )
    assert m.uav_ids() == ["uav1"]
    # the same id under two prefixes keeps both apart
    m = discover_streams(
        [
            TopicInfo("/a/uav1/camera/image_raw", rm.IMAGE, 5, 1),
            TopicInfo("/b/uav1/camera/image_raw", rm.IMAGE, 5, 1),
        ]
    )
    assert m.uav_ids() == ["a_uav1", "b_uav1"]


def test_a_uav_without_a_camera_among_others_is_said(tmp_path: Path) -> None:
    """uav2 has odometry only: its stack never steps (it gets its teammates' messages, but has no
    frame to fuse them at), which is one warning naming the field to fill, not silence."""
    uav2 = [("/uav2/odom", T0 + k * DT, _odom(T0 + k * DT)) for k in range(N)]
    bag = write_ros2(tmp_path / "bag", _camera("/uav1") + uav2)
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    said = [line for line in result.stderr.splitlines() if "uav2: no camera" in line]
    assert len(said) == 1 and said[0].endswith("name one in --topics MAP.yaml as uavs.uav2.image")
    assert summary["metrics"]["frames"] == N  # uav1's


def test_parallel_camera_rigs_are_one_uav_each() -> None:
    """RealSense and MAVROS names under /drone_a/, /drone_b/ (no UAV-like name, no /K/odom):
    one UAV each, with its own camera and pose; a single rig stays one UAV, and a camera next to
    a namespace with only a pose is no second UAV."""

    def rig(ns: str) -> list[TopicInfo]:
        return [
            TopicInfo(f"/{ns}/camera/color/image_raw/compressed", rm.COMPRESSED_IMAGE, 5, 1),
            TopicInfo(f"/{ns}/camera/aligned_depth_to_color/image_raw", rm.IMAGE, 5, 1),
            TopicInfo(f"/{ns}/camera/color/camera_info", rm.CAMERA_INFO, 5, 1),
            TopicInfo(f"/{ns}/mavros/local_position/odom", rm.ODOMETRY, 5, 1),
        ]

    m = discover_streams([*rig("drone_a"), *rig("drone_b"), *rig("drone_c")])
    assert m.uav_ids() == ["drone_a", "drone_b", "drone_c"]
    b = m.uavs["drone_b"]
    assert b.topic("image") == "/drone_b/camera/color/image_raw/compressed"
    assert b.topic("depth") == "/drone_b/camera/aligned_depth_to_color/image_raw"
    assert b.topic("odom") == "/drone_b/mavros/local_position/odom"
    assert discover_streams(rig("drone_a")).uav_ids() == ["drone_a"]
    mocap = [*rig("drone_a"), TopicInfo("/vicon/pose", rm.POSE_STAMPED, 5, 1)]
    assert discover_streams(mocap).uav_ids() == ["drone_a"]
    tracker = [  # a person tracker's debug image and its target's pose: no second UAV
        *rig("drone_a"),
        TopicInfo("/person_tracker/annotated_image", rm.IMAGE, 5, 1),
        TopicInfo("/person_tracker/target_pose", rm.POSE_STAMPED, 5, 1),
    ]
    assert discover_streams(tracker).uav_ids() == ["drone_a"]


def test_replay_of_another_bag_says_what_it_picked(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "bag", _camera(depth=None, info=False))
    result, _summary, _lines = replay_traced(bag, tmp_path / "o", "--json")
    picked = [line for line in result.stderr.splitlines() if "streams (discovered)" in line]
    assert len(picked) == 1
    assert "image /uav1/camera/image_raw [Image]" in picked[0] and "depth -" in picked[0]
    summary = json.loads(result.stdout)  # still one JSON document on stdout
    # the run directory has the scenario whose stack configuration ran: the defaults
    ran = (tmp_path / "o" / "scenario.yaml").read_text()
    assert "name: bag" in ran and "standoff_m: 5.0" in ran
    assert summary["pass"] is True and summary["failures"] == []  # the defaults expect nothing


def test_a_camera_without_poses_is_said_and_its_frames_still_go_through_the_detector(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "bag", [x for x in _camera() if not x[0].endswith("/odom")])
    result, summary, lines = replay_traced(bag, tmp_path / "o")
    assert (
        f"dvnfc: warning: {bag}: uav1: no odometry for its camera (/uav1/camera/image_raw)" in result.stderr
    )
    assert "name one in --topics MAP.yaml as uavs.uav1.odom" in result.stderr
    assert summary["metrics"]["frames"] == N and summary["counters"]["frames_without_odometry"] == N
    assert summary["metrics"]["blobs"] == N and summary["metrics"]["detections"] == 0
    assert all(line["blob_centroid_px"] is not None and line["detection_p_world_m"] is None for line in lines)


def test_poses_without_a_camera_are_said_and_replayed(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "bag", [x for x in _camera() if x[0].endswith("/odom")])
    result, summary, lines = replay_traced(bag, tmp_path / "o")
    assert f"dvnfc: warning: {bag}: no camera: no UAV has an image stream" in result.stderr
    assert "the replay feeds the stacks odometry only" in result.stderr
    assert summary["counters"]["odometry"] == N and summary["metrics"]["steps"] == 0 and lines == []
    assert np.loadtxt(tmp_path / "o" / "trajectories" / "uav1.tum").shape == (N, 8)
    # what was replayed is the odometry's span (it said 0.0 s with no stack step)
    assert summary["duration_s"] == pytest.approx((N - 1) * DT / 1e9, abs=1e-9)


def test_a_camera_without_depth_is_said(tmp_path: Path) -> None:
    """Its blobs are found, none is placed: the summary's frames_without_depth was the only trace."""
    bag = write_ros2(tmp_path / "bag", _camera(depth=None))
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    assert (
        f"dvnfc: warning: {bag}: uav1: no depth stream for its camera (/uav1/camera/image_raw)"
        in result.stderr
    )
    assert "name one in --topics MAP.yaml as uavs.uav1.depth" in result.stderr
    assert summary["metrics"]["blobs"] == N and summary["metrics"]["detections"] == 0


@pytest.mark.parametrize("option", ["--to", "--from"])
def test_a_huge_time_window_is_the_whole_log_or_past_its_end(tmp_path: Path, option: str) -> None:
    """--to 1e308 overflowed (a traceback); --to 1e12 made a healthy sqlite3 bag look corrupt."""
    bag = write_ros2(tmp_path / "bag", _camera())
    for i, value in enumerate(("1e12", "1e308")):
        out = tmp_path / f"o{i}"
        r = CliRunner().invoke(app, ["replay", "bag", str(bag), "--out", str(out), option, value])
        if option == "--to":
            assert r.exit_code == 0, r.output
            summary = json.loads((out / "summary.json").read_text())
            assert summary["metrics"]["detections"] == N
        else:
            assert r.exit_code == 2 and r.stderr.strip().count("\n") == 0
            assert "is past the end of the log" in r.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "uavs:\n  uav1:\n    image: /uav1/camera/image_raw\n  uav2:\n    image: /uav1/camera/image_raw\n",
            "uavs.uav2.image: topic /uav1/camera/image_raw is already uavs.uav1.image",
        ),
        (
            "uavs:\n  uav1:\n    image: /uav1/camera/image_raw\n    depth: /uav1/camera/image_raw\n",
            "uavs.uav1.depth: topic /uav1/camera/image_raw is already uavs.uav1.image",
        ),
    ],
)
def test_topic_map_gives_a_topic_to_one_stream_only(tmp_path: Path, text: str, message: str) -> None:
    """A topic named twice used to feed only the last UAV named, silently."""
    bag = write_ros2(tmp_path / "bag", _camera())
    topics = tmp_path / "MAP.yaml"
    topics.write_text(text)
    result = runner.invoke(
        app, ["replay", "bag", str(bag), "--topics", str(topics), "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == 2
    assert result.stderr.strip() == f"dvnfc: error: {topics}: {message}"
    with pytest.raises(InputError, match="is already"):
        discover_streams(
            [TopicInfo("/uav1/camera/image_raw", rm.IMAGE, 5, 1)],
            {"uavs": {"a": {"image": "/uav1/camera/image_raw"}, "b": {"image": "uav1/camera/image_raw"}}},
        )


# ------------------------------------------------------------------ depth, images, odometry


def test_depth_logged_after_its_image_pairs_by_stamp(tmp_path: Path) -> None:
    """Depth logged 30 ms (and 70 ms: more than a frame) after its image, same header stamp:
    every frame gets its own depth, with the odometry of its own time."""
    _r, ref, ref_lines = replay_traced(write_ros2(tmp_path / "ref", _camera()), tmp_path / "o_ref")
    for lag in (30_000_000, 70_000_000):
        bag = write_ros2(tmp_path / f"lag{lag}", _camera(depth_lag_ns=lag), storage=StoragePlugin.MCAP)
        _result, summary, lines = replay_traced(bag, tmp_path / f"o{lag}")
        assert summary["metrics"]["frames"] == N and summary["counters"]["frames_without_depth"] == 0
        assert [r["detection_p_world_m"] for r in lines] == [r["detection_p_world_m"] for r in ref_lines]
        assert [r["odom_p_world_m"] for r in lines] == [r["odom_p_world_m"] for r in ref_lines]
    assert ref["metrics"]["detections"] == N


def test_mono16_depth_is_millimetres_and_colour_is_no_depth(tmp_path: Path) -> None:
    """A mono16 depth stream was read as metres (5000 m); an rgb8 image on a depth topic was
    dropped without a word."""
    _result, _summary, lines = replay_traced(
        write_ros2(tmp_path / "mono16", _camera(depth="mono16")), tmp_path / "o16"
    )
    assert lines[0]["blob_depth_m"] == pytest.approx(5.0)
    result, summary, lines = replay_traced(
        write_ros2(tmp_path / "rgb", _camera(depth="rgb8")), tmp_path / "orgb"
    )
    assert "is not depth" in result.stderr and "/uav1/camera/depth" in result.stderr
    assert summary["metrics"]["frames"] == N and summary["counters"]["frames_without_depth"] == N
    assert all(r["blob_depth_m"] is None for r in lines)


def test_depth_of_another_size_and_camera_info_problems_are_said(tmp_path: Path) -> None:
    content = [x for x in _camera(info=False) if x[0] != "/uav1/camera/depth"]
    for k in range(N):
        t = T0 + k * DT
        content.append(
            (
                "/uav1/camera/depth",
                t + 2,
                rm.image_msg(t + 2, np.full((2 * H, 2 * W), 5.0, np.float32), "32FC1", frame_id=FRAME),
            )
        )
        info = rm.camera_info_msg(t + 1, _intr(2 * W, 2 * H), frame_id=FRAME)
        info.distortion_model = "equidistant"
        info.d = np.array([0.1, 0.01, 0.0, 0.0])
        content.append(("/uav1/camera/camera_info", t + 1, info))
    result, summary, _lines = replay_traced(write_ros2(tmp_path / "bag", content), tmp_path / "o")
    err = result.stderr
    assert "depth images are 640x480 but the colour images are 320x240" in err
    assert "camera_info is for 640x480 images" in err and "equidistant distortion" in err
    assert err.count("equidistant distortion") == 1  # once per stream, not per message
    assert summary["counters"]["frames_without_depth"] == N


def test_pose_with_covariance_odometry_and_repeated_image_stamps(tmp_path: Path) -> None:
    """PoseWithCovarianceStamped as the pose stream raised AttributeError (a traceback); an image
    published twice with the same stamp went through the filter twice."""
    content = [x for x in _camera() if x[0] != "/uav1/odom"]
    content += [x for x in content if x[0] == "/uav1/camera/image_raw"]
    for k in range(N):
        t = T0 + k * DT
        content.append(
            ("/uav1/mavros/pose_cov", t, rm.pose_cov_msg(t, [0.1 * k, 0.0, 2.0], np.eye(3) * 0.01))
        )
    result, summary, lines = replay_traced(write_ros2(tmp_path / "bag", content), tmp_path / "o")
    assert summary["streams"]["uavs"]["uav1"]["odom"]["type"] == rm.POSE_COV_STAMPED
    assert summary["counters"]["odometry"] == N
    assert summary["metrics"]["frames"] == N and summary["counters"]["duplicate_frames"] == N
    assert "repeats the stamp" in result.stderr
    assert lines[0]["detection_p_world_m"] is not None


def _mocap(t: int, x: float) -> Any:
    """A vicon_bridge-style pose: geometry_msgs/TransformStamped, world -> the body."""
    return rm.TransformStamped(
        header=rm.header(t, "world"),
        child_frame_id="uav1",
        transform=rm.Transform(
            translation=rm.Vector3(x=x, y=0.0, z=2.0), rotation=rm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        ),
    )


@pytest.mark.parametrize("topic", ["/uav1/vicon_pose", "/vicon/uav1/uav1"])
def test_a_motion_capture_transform_stream_is_the_pose(tmp_path: Path, topic: str) -> None:
    """A TransformStamped stream (vicon_bridge: one topic per body) is a pose stream like
    PoseStamped: found under the UAV's namespace, or named in --topics from the mocap's own; its
    poses place the detections as odometry would."""
    content = [x for x in _camera() if x[0] != "/uav1/odom"]
    content += [(topic, T0 + k * DT, _mocap(T0 + k * DT, 0.1 * k)) for k in range(N)]
    bag = write_ros2(tmp_path / "bag", content)
    args: list[str] = []
    if not topic.startswith("/uav1/"):
        topics = tmp_path / "MAP.yaml"
        streams = {"image": "image_raw", "depth": "depth", "camera_info": "camera_info"}
        named = "".join(f"    {k}: /uav1/camera/{v}\n" for k, v in streams.items())
        topics.write_text(f"uavs:\n  uav1:\n{named}    odom: {topic}\n")
        args = ["--topics", str(topics)]
    _result, summary, lines = replay_traced(bag, tmp_path / "o", *args)
    assert summary["streams"]["uavs"]["uav1"]["odom"]["type"] == rm.TRANSFORM_STAMPED
    assert summary["counters"]["odometry"] == N and summary["metrics"]["frames"] == N
    np.testing.assert_allclose(lines[3]["odom_p_world_m"], [0.3, 0.0, 2.0], atol=1e-6)
    assert all(line["detection_p_world_m"] is not None for line in lines)


def test_a_foreign_camera_tick_is_a_warning_not_a_traceback(tmp_path: Path) -> None:
    string = rm.TYPESTORE.types["std_msgs/msg/String"]
    content = _camera() + [("/dvnfc/camera_tick", T0 + k * DT + 3, string(data='{"x": 1}')) for k in range(3)]
    bag = write_ros2(tmp_path / "bag", content)
    result = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(tmp_path / "o")])
    assert result.exit_code == 0, result.stderr
    assert "not a dvnfc camera tick" in result.stderr


# ------------------------------------------------------------------ outputs


def test_outputs_are_checked_before_a_run_is_replaced(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "bag", _camera())
    out = tmp_path / "o"
    replay_traced(bag, out)
    before = (out / "summary.json").read_text()
    result = runner.invoke(
        app, ["replay", "bag", str(bag), "--out", str(out), "--force", "--trace", str(tmp_path)]
    )
    assert result.exit_code == 2 and "cannot write the trace" in result.stderr
    assert (out / "summary.json").read_text() == before and (out / "run.mcap").is_file()
    # the run directory of the log being replayed is never its output
    for given in (out / "run.mcap", out):
        result = runner.invoke(app, ["replay", "bag", str(given), "--out", str(out), "--force"])
        assert result.exit_code == 2 and "run directory of the log being replayed" in result.stderr
    assert (out / "run.mcap").is_file()


@pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata is absent on this machine")
def test_real_raspicam_bag_says_its_streams_and_its_distortion(tmp_path: Path) -> None:
    bag = REALDATA / "fiducials_raspicam" / "fiducial_board_611.bag"
    if not bag.is_file():
        pytest.skip(f"{bag} is absent")
    result = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(tmp_path / "o")])
    assert result.exit_code == 0, result.stderr
    assert "image raspicam_node/camera/image/compressed [CompressedImage]" in result.stderr
    assert "plumb_bob distortion" in result.stderr


def test_a_cut_bag_of_another_kind_is_one_error_line_and_a_partial_run(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "bag", _camera(), storage=StoragePlugin.MCAP)
    storage = next(bag.glob("*.mcap"))
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) // 2])
    result = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(tmp_path / "o"), "--json"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"dvnfc: error: {bag}") and "truncated" in lines[0]
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["partial"] is True and summary["pass"] is False and summary["metrics"]["frames"] > 0
    printed = json.loads(result.stdout)  # --json: the partial run's summary, as written
    assert printed["run_dir"] == str(tmp_path / "o")
    assert {k: v for k, v in printed.items() if k != "run_dir"} == summary


@pytest.mark.parametrize("cam_frame", ["cam", "camera_link"])
def test_the_camera_mount_in_tf_static_places_the_detections(tmp_path: Path, cam_frame: str) -> None:
    """A level camera 0.1 m ahead of the body, given by /tf_static (base_link -> the image's
    frame): `--list` showed it, but the replay used the default 20 deg pitch and put the worker
    1.7 m too low. Now the mount is used, as an optical frame or (`camera_link`, x forward) as a
    body-style one, and what the replay used is said on stderr."""
    from dvnfc_cli.core.geometry import R_BODY_OPT0, rot_to_quat

    R_mount = R_BODY_OPT0 if cam_frame == "cam" else np.eye(3)  # both: looking along body +x
    tf = rm.tf_msg([("uav1/base_link", cam_frame, T0, np.array([0.1, 0.0, 0.0]), rot_to_quat(R_mount))])
    frames = [
        (
            topic,
            t,
            rm.image_msg(t, _rgb(), "rgb8", frame_id=cam_frame) if topic.endswith("image_raw") else msg,
        )
        for topic, t, msg in _camera()
    ]
    bag = write_ros2(tmp_path / "bag", [("/tf_static", T0, tf), *frames])
    result, _summary, lines = replay_traced(bag, tmp_path / "o")
    assert f"uav1: camera mount from tf uav1/base_link -> {cam_frame}" in result.stderr
    K = _intr()
    u, v = lines[0]["blob_centroid_px"]
    # the back-projection at 5 m depth, moved body_half_depth_m further along the ray
    p_cam = 5.0 * np.array([(u - K.cx_px) / K.fx_px, (v - K.cy_px) / K.fy_px, 1.0])
    n = float(np.linalg.norm(p_cam))
    p_cam *= (n + DetectorConfig().body_half_depth_m) / n
    assert lines and all(line["detection_p_world_m"] is not None for line in lines)
    for line in lines:
        odom = np.array(line["odom_p_world_m"])
        p = np.array(line["detection_p_world_m"])
        # level optical axis along world +x (yaw 0), x right = world -y, y down = world -z
        expected = odom + np.array([0.1 + p_cam[2], -p_cam[0], -p_cam[1]])
        assert p == pytest.approx(expected, abs=1e-6)


def test_set_on_a_bag_without_a_scenario_applies_to_the_defaults_and_is_validated(tmp_path: Path) -> None:
    """`--set` was silently ignored on another project's bag, typos and bad values included."""
    bag = write_ros2(tmp_path / "bag", _camera())
    _r, _s, pitched = replay_traced(bag, tmp_path / "pitched")
    _result, summary, level = replay_traced(bag, tmp_path / "level", "--set", "camera.pitch_deg=0")
    z_pitched = [line["detection_p_world_m"][2] for line in pitched]
    z_level = [line["detection_p_world_m"][2] for line in level]
    # the blob is 10 px below the image centre: about 0.25 m below the camera when level, 2 m
    # lower when the camera is taken to look 20 deg down
    assert all(1.5 < z < 2.0 for z in z_level) and all(z < 0.5 for z in z_pitched)
    written = (tmp_path / "level" / "scenario.yaml").read_text()
    assert "pitch_deg: 0.0" in written and summary["scenario"] == "bag"
    assert "pitch_deg: 20.0" in (tmp_path / "pitched" / "scenario.yaml").read_text()
    for bad, field in (
        ("controller.standof_m=3", "controller.standof_m"),
        ("camera.pitch_deg=abc", "camera.pitch_deg"),
    ):
        r = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(tmp_path / "bad"), "--set", bad])
        assert r.exit_code == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and field in lines[0] and "(from --set)" in lines[0], r.stderr
    assert not (tmp_path / "bad" / "run.mcap").exists()


def test_detections_count_what_was_placed_in_the_world_not_the_blobs(tmp_path: Path) -> None:
    """Without depth a blob has no world point, so no /K/detection: `metrics.detections` said
    10 where the log had none. Now `detections` is what the log holds, `blobs` what the
    detector saw, and the frames without depth are counted."""
    bag = write_ros2(tmp_path / "bag", _camera(depth=None))
    result, summary, lines = replay_traced(bag, tmp_path / "o")
    m = summary["metrics"]
    assert m["detections"] == 0 and m["blobs"] == N and m["frames"] == N
    assert summary["counters"]["frames_without_depth"] == N
    assert all(line["detection_p_world_m"] is None for line in lines)
    assert f"0 detections ({N} more blobs not placed" in result.stdout
    # and every SPEC metric name is there, null where another project's bag cannot give it
    from dvnfc_cli.scenario import METRIC_NAMES

    assert set(METRIC_NAMES) <= set(m) and m["human_rmse_m"] is None
    assert summary["seed"] is None  # no scenario: no seed; the stamps replayed, first to last
    assert summary["duration_s"] == pytest.approx((N - 1) * DT * 1e-9)
    assert summary["realtime_factor"] == pytest.approx(summary["duration_s"] / summary["wall_s"])


def _recoded(encoding: str) -> list[tuple[str, int, Any]]:
    """_camera() with its colour images in another encoding (raw bytes as the camera sends them)."""
    out = []
    for topic, t, msg in _camera():
        if topic.endswith("image_raw"):
            bgr = cv2.cvtColor(_rgb(), cv2.COLOR_RGB2BGR)
            data = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_YUY2) if encoding == "yuyv" else bgr[:, :, 0]
            msg = rm.Image(
                header=rm.header(t, FRAME),
                height=H,
                width=W,
                encoding=encoding,
                is_bigendian=0,
                step=data.nbytes // H,
                data=np.frombuffer(data.tobytes(), np.uint8).copy(),
            )
        out.append((topic, t, msg))
    return out


def test_a_usb_cameras_yuyv_images_are_detected(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "bag", _recoded("yuyv"))
    _result, summary, _lines = replay_traced(bag, tmp_path / "o")
    assert summary["metrics"]["detections"] == N and summary["counters"]["warnings"] == {}


def test_mono_images_under_a_colour_profile_are_said_once(tmp_path: Path) -> None:
    """A grey camera cannot show an orange uniform: one line for its stream, not silence; the
    gray profile, which can match grey pixels, gets no such line."""
    bag = write_ros2(tmp_path / "bag", _recoded("mono8"))
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    said = [line for line in result.stderr.splitlines() if "images have no colour" in line]
    assert len(said) == 1 and "mono8" in said[0] and "detector.profile orange" in said[0]
    assert summary["metrics"]["blobs"] == 0
    result, _summary, _lines = replay_traced(bag, tmp_path / "g", "--set", "detector.profile=gray")
    assert "images have no colour" not in result.stderr


def test_per_message_warnings_are_capped_per_topic_and_all_counted(tmp_path: Path) -> None:
    """An unusable stream printed one line per message (tens of thousands in a real bag)."""
    from dvnfc_cli.replay import WARNINGS_PRINTED

    bag = write_ros2(tmp_path / "bag", _recoded("yuv420"))  # 4:2:0 planar: not a ROS encoding we read
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    assert summary["counters"]["warnings"] == {"/uav1/camera/image_raw": N}
    lines = [x for x in result.stderr.splitlines() if x.startswith("dvnfc: warning:")]
    assert len(lines) == WARNINGS_PRINTED + 2 < N  # and the last: none of them could be used
    assert all("yuv420" in x for x in lines[:WARNINGS_PRINTED]) and "counted in the summary" in lines[-2]
    assert "none of the" in lines[-1] and "yuv420" in lines[-1]


def test_a_colour_stream_in_a_depth_encoding_is_warned_about_on_its_own_topic(tmp_path: Path) -> None:
    """16UC1 on the colour topic, with a depth topic beside it: the frame is built when its depth
    comes, and the warning still names the colour topic."""
    content = []
    for topic, t, msg in _camera():
        if topic.endswith("image_raw"):
            msg = rm.image_msg(t, np.full((H, W), 1000, np.uint16), "16UC1", frame_id=FRAME)
        content.append((topic, t, msg))
    bag = write_ros2(tmp_path / "bag", content)
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    assert summary["counters"]["warnings"] == {"/uav1/camera/image_raw": N}
    assert "/uav1/camera/image_raw at t=" in result.stderr and "unsupported encoding '16UC1'" in result.stderr


def test_a_jpeg_the_decoder_complains_about_is_used_and_warned_about_on_its_topic(tmp_path: Path) -> None:
    """Bytes between a JPEG's data and its end marker: libjpeg decodes it and complains. The
    complaint is a per-message warning naming the topic and stamp, counted like the others."""
    ok, enc = cv2.imencode(".jpg", cv2.cvtColor(_rgb(), cv2.COLOR_RGB2BGR))
    assert ok
    jpeg = enc.tobytes()
    damaged = jpeg[:-2] + b"\x00" * 40 + jpeg[-2:]  # 40 extraneous bytes before 0xFFD9
    content = []
    for topic, t, msg in _camera(depth=None):
        if topic.endswith("image_raw"):
            topic, msg = f"{topic}/compressed", rm.compressed_image_msg_of(t, "jpeg", damaged, frame_id=FRAME)
        content.append((topic, t, msg))
    bag = write_ros2(tmp_path / "bag", content)
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    topic = "/uav1/camera/image_raw/compressed"
    assert summary["counters"]["warnings"] == {topic: N} and summary["metrics"]["blobs"] == N  # used
    first = next(x for x in result.stderr.splitlines() if "decoder warning" in x)
    assert first.startswith(f"dvnfc: warning: {topic} at t={T0 + 2} ns: compressed image (format 'jpeg')")
    assert "extraneous bytes before marker 0xd9" in first


def test_colour_and_depth_stamps_that_never_pair_are_said_once(tmp_path: Path) -> None:
    """Colour header stamps 1000 s ahead of the depth's (a clock set wrong): every frame goes
    without depth, and one warning says why (once more frames wait than a replay holds back)."""
    from dvnfc_cli.replay import MAX_WAITING

    n = 2 * MAX_WAITING
    content = []
    for topic, t, msg in _camera(n=n):
        if topic.endswith("image_raw"):
            msg = rm.image_msg(t + 1_000_000_000_000, _rgb(), "rgb8", frame_id=FRAME)
        content.append((topic, t, msg))
    bag = write_ros2(tmp_path / "bag", content)
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    said = [x for x in result.stderr.splitlines() if "no depth image within 20 ms" in x]
    assert len(said) == 1 and said[0].startswith("dvnfc: warning: /uav1/camera/depth: ")
    assert summary["counters"]["frames_without_depth"] == n and summary["metrics"]["detections"] == 0


def test_odometry_stamps_that_go_back_are_said_once(tmp_path: Path) -> None:
    content = []
    for topic, t, msg in _camera():
        if topic.endswith("/odom") and t >= T0 + 5 * DT:  # from step 5 on, stamped 1 s earlier
            msg = _odom(t - 1_000_000_000)
        content.append((topic, t, msg))
    bag = write_ros2(tmp_path / "bag", content)
    result, _summary, _lines = replay_traced(bag, tmp_path / "o")
    said = [x for x in result.stderr.splitlines() if "header stamps go back" in x]
    assert len(said) == 1 and said[0].startswith("dvnfc: warning: /uav1/odom: header stamps go back (")


def test_camera_info_for_images_resized_after_calibration_is_scaled(tmp_path: Path) -> None:
    """camera_info for 640x480, images 320x240 (republished smaller): its K, halved, instead of
    the configured 60 deg pinhole. A 50 deg camera: the same detections as its own 320x240 K."""

    def content(info: records.Intrinsics) -> list[tuple[str, int, Any]]:
        return [
            (topic, t, rm.camera_info_msg(t, info, frame_id=FRAME) if topic.endswith("camera_info") else msg)
            for topic, t, msg in _camera()
        ]

    big = records.Intrinsics.from_vfov(640, 480, 50.0)
    small = records.Intrinsics.from_vfov(320, 240, 50.0)
    result, _s, scaled = replay_traced(write_ros2(tmp_path / "big", content(big)), tmp_path / "o1")
    _r, _s2, exact = replay_traced(write_ros2(tmp_path / "small", content(small)), tmp_path / "o2")
    assert "its K scaled by 0.5" in result.stderr
    for a, b in zip(scaled, exact, strict=True):
        assert a["detection_p_world_m"] == pytest.approx(b["detection_p_world_m"], abs=1e-9)


def test_the_first_frame_of_a_from_window_has_the_pose_of_before_it(tmp_path: Path) -> None:
    """`--from` started reading at the window: its first image came before any odometry of the
    window and went without a pose (no detection). The last odometry before it is fed first."""
    bag = write_ros2(tmp_path / "bag", _camera())
    # 1 ns after the 4th odometry message, so the window opens with the 4th image (2 ns later)
    from_s = (3 * DT + 1) * 1e-9
    _result, summary, lines = replay_traced(bag, tmp_path / "o", "--from", f"{from_s:.9f}")
    assert len(lines) == N - 3
    assert summary["counters"]["frames_without_odometry"] == 0
    assert lines and all(line["odom_p_world_m"] is not None for line in lines)
    assert summary["metrics"]["detections"] == summary["metrics"]["frames"] == len(lines)


def test_a_frame_gets_the_pose_interpolated_to_its_header_stamp(tmp_path: Path) -> None:
    """A UAV at 1 m/s with 10 Hz odometry; images stamped halfway between two odometry samples
    and logged 30 ms later. The frame went with the odometry held at its log time (5 cm behind);
    now it waits for the next sample and gets the pose at its stamp, as a tf lookup would."""
    period = 100_000_000
    content: list[tuple[str, int, Any]] = []
    for k in range(N):
        t = T0 + k * period
        content.append(("/uav1/odom", t, _odom(t, 0.1 * k)))
        stamp = t + period // 2
        content.append(
            (
                "/uav1/camera/camera_info",
                stamp + 30_000_000,
                rm.camera_info_msg(stamp, _intr(), frame_id=FRAME),
            )
        )
        content.append(
            (
                "/uav1/camera/image_raw",
                stamp + 30_000_000,
                rm.image_msg(stamp, _rgb(), "rgb8", frame_id=FRAME),
            )
        )
        content.append(("/uav1/camera/depth", stamp + 30_000_000, _depth_msg(stamp)))
    bag = write_ros2(tmp_path / "bag", content)
    _result, summary, lines = replay_traced(bag, tmp_path / "o")
    assert len(lines) == N and summary["counters"]["frames_without_odometry"] == 0
    xs = [line["odom_p_world_m"][0] for line in lines]
    assert xs[:-1] == pytest.approx([0.1 * k + 0.05 for k in range(N - 1)], abs=1e-9)
    assert xs[-1] == pytest.approx(0.1 * (N - 1))  # no sample after the last one: held


def test_an_image_stream_none_of_whose_images_can_be_used_is_said_at_the_end(tmp_path: Path) -> None:
    """Every image 1000 bytes short: each is a warning (realdata's README: warn per message and
    go on), the rest (odometry) replays, and a last warning says none could be used, naming the
    topic and the first message's fault; the summary lists the stream. One good image: not."""
    import dataclasses

    def short(msgs: list[tuple[str, int, Any]], keep: int) -> list[tuple[str, int, Any]]:
        out = []
        for i, (topic, t, msg) in enumerate(msgs):
            if topic.endswith("image_raw") and i // 4 != keep:
                msg = dataclasses.replace(msg, data=msg.data[:-1000])
            out.append((topic, t, msg))
        return out

    bag = write_ros2(tmp_path / "bag", short(_camera(), keep=-1))
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(
        f"dvnfc: warning: {bag}: none of the {N} images on /uav1/camera/image_raw could be used"
    )
    assert "image data has" in last and last.endswith("the rest of the log was replayed")
    assert summary["counters"]["unusable_image_streams"] == ["/uav1/camera/image_raw"]
    assert summary["counters"]["odometry"] == N
    one_good = write_ros2(tmp_path / "bag2", short(_camera(), keep=3))
    result, summary, _lines = replay_traced(one_good, tmp_path / "o2")
    assert (
        summary["metrics"]["frames"] == 1
        and summary["counters"]["warnings"]["/uav1/camera/image_raw"] == N - 1
    )
    assert "unusable_image_streams" not in summary["counters"] and "could be used" not in result.stderr


def test_a_bag_without_camera_info_or_a_camera_tf_says_what_camera_it_assumed(tmp_path: Path) -> None:
    """Without camera_info and without a tf to the images' frame the replay still runs, on the
    configured camera; it says so (not as a warning), naming the values and the keys to set."""
    bag = write_ros2(tmp_path / "bag", _camera(info=False))
    result, summary, _lines = replay_traced(bag, tmp_path / "o", "--set", "camera.vfov_deg=50")
    assert summary["metrics"]["frames"] == N
    notes = [x for x in result.stderr.splitlines() if x.startswith("dvnfc: uav1: ")]
    assert any("no camera_info" in x and "camera.vfov_deg = 50 deg" in x for x in notes), result.stderr
    assert any("camera mount as configured" in x and "camera.pitch_deg = 20 deg" in x for x in notes)
    assert "warning" not in result.stderr
    with_info = write_ros2(tmp_path / "bag2", _camera())
    result, _summary, _lines = replay_traced(with_info, tmp_path / "o2")
    assert "no camera_info" not in result.stderr


def test_header_stamps_on_another_clock_are_said_once(tmp_path: Path) -> None:
    """Recorded 100 s after the stamps (sim time headers in a bag on wall time, say): the
    estimates come out on the log's clock, the odometry on the headers', with nothing said."""
    bag = write_ros2(tmp_path / "bag", [(topic, t + 100 * 10**9, msg) for topic, t, msg in _camera()])
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    clock = [x for x in result.stderr.splitlines() if "from the log's times (another clock" in x]
    assert len(clock) == 1 and "header stamps -100 s from the log's times" in clock[0]
    assert summary["metrics"]["detections"] == N
    same_clock = write_ros2(tmp_path / "same", _camera())
    result, _summary, _lines = replay_traced(same_clock, tmp_path / "o2")
    assert "another clock" not in result.stderr


def test_declared_streams_without_messages(tmp_path: Path) -> None:
    """A log of declared topics only replayed to a passing run of nothing (exit 0); a picked
    stream that is declared only was not said."""
    empty = write_ros2(
        tmp_path / "empty", [], empty=(("/uav1/odom", rm.ODOMETRY), ("/uav1/camera/image_raw", rm.IMAGE))
    )
    r = CliRunner().invoke(app, ["replay", "bag", str(empty), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and r.stderr.strip().count("\n") == 0
    assert f"{empty}: the log holds no messages (its 2 topics: declared, never published)" in r.stderr
    bag = write_ros2(tmp_path / "bag", _camera(), empty=(("/uav2/odom", rm.ODOMETRY),))
    result, summary, _lines = replay_traced(bag, tmp_path / "o2")
    assert (
        f"{bag}: uav2: its odom stream /uav2/odom has no messages (declared, never published)"
        in result.stderr
    )
    assert summary["metrics"]["detections"] == N


def test_images_before_the_first_odometry_wait_for_it(tmp_path: Path) -> None:
    """Odometry logged 150 ms after its stamps (transport delay), the camera's on time: the first
    images came before any odometry and went without a pose (3 of 10 not placed), and the last,
    with no odometry after its stamp when the log ended, took the pose of 150 ms before it."""
    lag = 150_000_000
    content = [(topic, t + lag if topic.endswith("/odom") else t, msg) for topic, t, msg in _camera()]
    bag = write_ros2(tmp_path / "bag", content)
    _result, summary, lines = replay_traced(bag, tmp_path / "o")
    assert summary["counters"]["frames_without_odometry"] == 0
    assert summary["metrics"]["detections"] == N
    xs = [line["odom_p_world_m"][0] for line in lines]
    assert xs == pytest.approx([0.1 * k for k in range(N)], abs=1e-6)
