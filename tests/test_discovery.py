"""io/discovery (which topic feeds which UAV, --topics maps, camera mounts from tf) and
io/align (nearest-stamp association and pose interpolation against brute-force references)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dvnfc_cli.core.geometry import quat_to_rot, rot_to_quat, rot_z
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg as rm
from dvnfc_cli.io.align import (
    PoseSeries,
    StampIndex,
    associate_nearest,
    interpolate_pose,
    slerp,
    sort_unique,
)
from dvnfc_cli.io.bag_reader import TopicInfo, open_log
from dvnfc_cli.io.discovery import (
    GlobalKind,
    StreamKind,
    discover_streams,
    find_camera_mounts,
    load_topic_map,
)
from dvnfc_cli.io.mcap_log import McapLogWriter

IMG, CIMG, INFO = rm.IMAGE, rm.COMPRESSED_IMAGE, rm.CAMERA_INFO
ODOM, POSE, POSE_COV = rm.ODOMETRY, rm.POSE_STAMPED, rm.POSE_COV_STAMPED
TF = "tf2_msgs/msg/TFMessage"


def T(name: str, msgtype: str, count: int = 10, connections: int = 1) -> TopicInfo:
    return TopicInfo(name, msgtype, count, connections)


MULTI = [
    # uav1: raw rgb + a compressed copy, raw depth, two camera infos, odometry + ground truth
    T("/uav1/camera/image_raw", IMG, 300),
    T("/uav1/camera/image_raw/compressed", CIMG, 300),
    T("/uav1/camera/depth", IMG, 300),
    T("/uav1/camera/camera_info", INFO, 300),
    T("/uav1/camera/depth/camera_info", INFO, 300),
    T("/uav1/odom", ODOM, 1000),
    T("/uav1/ground_truth/pose", POSE, 1000),
    T("/uav1/desired_pose", POSE, 100),
    T("/uav1/human_estimate", POSE_COV, 100),
    T("/uav1/detection/covariance", POSE_COV, 50),
    # uav2: compressed rgb, compressedDepth, only a pose stream
    T("/uav2/camera/color/image_raw/compressed", CIMG, 300),
    T("/uav2/camera/depth/image_raw/compressedDepth", CIMG, 300),
    T("/uav2/camera/color/camera_info", INFO, 300),
    T("/uav2/mavros/local_position/pose", POSE, 900),
    # uav3: realsense-like names, aligned depth preferred, PoseWithCovarianceStamped over PoseStamped
    T("/uav3/camera/color/image_raw", IMG, 300),
    T("/uav3/camera/depth/image_rect_raw", IMG, 300),
    T("/uav3/camera/aligned_depth_to_color/image_raw", IMG, 300),
    T("/uav3/camera/infra1/image_rect_raw", IMG, 300),
    T("/uav3/camera/color/camera_info", INFO, 300),
    T("/uav3/pose", POSE, 900),
    T("/uav3/pose_cov", POSE_COV, 900),
    # globals
    T("/human/ground_truth/pose", POSE, 1000),
    T("/dvnfc/events", rm.STRING, 3),
    T("/tf", TF, 50),
    T("/tf_static", TF, 1),
    T("/camera/image_raw", IMG, 5),  # outside any UAV namespace
]


def test_multi_uav_discovery() -> None:
    m = discover_streams(MULTI)
    assert m.uav_ids() == ["uav1", "uav2", "uav3"]
    u1, u2, u3 = (m.uavs[k] for k in ("uav1", "uav2", "uav3"))
    assert u1.topic(StreamKind.IMAGE) == "/uav1/camera/image_raw"  # raw beats compressed
    assert u1.topic(StreamKind.DEPTH) == "/uav1/camera/depth"
    assert u1.topic(StreamKind.CAMERA_INFO) == "/uav1/camera/camera_info"  # not the depth camera's
    assert u1.topic(StreamKind.ODOM) == "/uav1/odom"
    assert u1.topic(StreamKind.GROUND_TRUTH_POSE) == "/uav1/ground_truth/pose"
    assert u1.topic(StreamKind.DESIRED_POSE) == "/uav1/desired_pose"
    assert u1.topic(StreamKind.HUMAN_ESTIMATE) == "/uav1/human_estimate"
    assert u1.topic(StreamKind.DETECTION_COVARIANCE) == "/uav1/detection/covariance"
    u1_odom = u1.get("odom")
    assert u1_odom is not None and not u1_odom.pose_only
    assert u2.topic("image") == "/uav2/camera/color/image_raw/compressed"
    assert u2.topic("depth") == "/uav2/camera/depth/image_raw/compressedDepth"
    assert u2.topic("camera_info") == "/uav2/camera/color/camera_info"
    u2_odom = u2.get("odom")
    assert u2_odom is not None and u2_odom.topic == "/uav2/mavros/local_position/pose" and u2_odom.pose_only
    assert u3.topic("image") == "/uav3/camera/color/image_raw"  # not infra, not depth
    assert u3.topic("depth") == "/uav3/camera/aligned_depth_to_color/image_raw"
    assert u3.topic("odom") == "/uav3/pose_cov"
    assert m.globals[GlobalKind.HUMAN_GROUND_TRUTH].topic == "/human/ground_truth/pose"
    assert m.globals[GlobalKind.EVENTS].topic == "/dvnfc/events"
    assert m.tf_topics == ("/tf",) and m.tf_static_topics == ("/tf_static",)
    assert any("/camera/image_raw" in w and "outside any UAV namespace" in w for w in m.warnings)
    text = m.describe()
    for line in (
        "uav1:",
        "/uav2/camera/depth/image_raw/compressedDepth",
        "pose stream (PoseStamped, no velocity)",
    ):
        assert line in text
    assert "preferred over /uav1/camera/image_raw/compressed" in text


def _rig(ns: str, pose: str = rm.ODOMETRY, pose_name: str = "odom") -> list[TopicInfo]:
    return [
        T(f"{ns}/camera/image_raw", rm.IMAGE),
        T(f"{ns}/camera/depth", rm.IMAGE),
        T(f"{ns}/camera/camera_info", rm.CAMERA_INFO),
        T(f"{ns}/{pose_name}", pose, 50),
    ]


def test_uavs_named_by_letters_and_rigs_inside_a_wrapper_namespace() -> None:
    """`/robot/uavA/...` is three UAVs, not one `robot` fed by one UAV's camera and another's
    odometry; so are parallel camera rigs inside one wrapper namespace, a pose stream as good as
    odometry; `/robots/...` is a word, not a UAV."""
    m = discover_streams(
        [*_rig("/robot/uavA"), *_rig("/robot/uavB"), *_rig("/robot/uavC", rm.POSE_STAMPED, "pose")]
    )
    assert m.uav_ids() == ["uavA", "uavB", "uavC"]
    for k in ("A", "B"):
        assert m.uavs[f"uav{k}"].topic("image") == f"/robot/uav{k}/camera/image_raw"
        assert m.uavs[f"uav{k}"].topic("odom") == f"/robot/uav{k}/odom"
    assert m.uavs["uavC"].topic("odom") == "/robot/uavC/pose"
    assert discover_streams([*_rig("/drone_a"), *_rig("/drone_b")]).uav_ids() == ["drone_a", "drone_b"]
    fleet = discover_streams([*_rig("/fleet/left"), *_rig("/fleet/right", rm.POSE_COV_STAMPED, "pose")])
    assert fleet.uav_ids() == ["left", "right"]
    assert fleet.uavs["right"].topic("camera_info") == "/fleet/right/camera/camera_info"
    one = discover_streams(_rig("/robots/front"))  # one rig: the whole log is one UAV
    assert "no UAV namespace" in one.describe() and one.uav_ids() == ["robots"]
    assert one.uavs["robots"].topic("image") == "/robots/front/camera/image_raw"


def test_dvnfc_namespace_with_any_id() -> None:
    topics = [
        T("/alpha/camera/image_raw", IMG),
        T("/alpha/odom", ODOM),
        T("/alpha/desired_pose", POSE),
        T("/bravo/camera/image_raw/compressed", CIMG),
        T("/bravo/odom", ODOM),
        T("/husky_velocity_controller/odom", ODOM),
    ]
    m = discover_streams(topics)
    assert m.uav_ids() == ["alpha", "bravo"]
    assert "dvnfc streams" in m.uavs["alpha"].why and "odom and a camera" in m.uavs["bravo"].why
    assert any("/husky_velocity_controller/odom" in w for w in m.warnings)


def test_single_uav_without_namespace_and_without_leading_slash() -> None:
    topics = [
        T("raspicam_node/camera/image/compressed", CIMG, 1),
        T("/raspicam_node/camera/camera_info", INFO, 32),
        T("/other_cam/camera_info", INFO, 100),
        T("/husky_velocity_controller/odom", ODOM, 3952),
        T("/move_base_simple/goal", POSE, 3),
        T("/initialpose", POSE_COV, 1),
    ]
    m = discover_streams(topics)
    assert m.uav_ids() == ["raspicam_node"]
    u = m.uavs["raspicam_node"]
    assert u.topic("image") == "raspicam_node/camera/image/compressed"  # the recorded name, to read with
    assert u.topic("camera_info") == "/raspicam_node/camera/camera_info"  # shares the image's prefix
    assert u.topic("odom") == "/husky_velocity_controller/odom"
    assert "camera namespace /raspicam_node/" in u.why
    assert discover_streams(topics, single_uav_id="uav7").uav_ids() == ["uav7"]
    plain = discover_streams([T("/image_raw", IMG), T("/odom", ODOM), T("/amcl_pose", POSE_COV)])
    assert plain.uav_ids() == ["uav1"] and plain.uavs["uav1"].topic("odom") == "/odom"
    assert discover_streams([T("/tf", TF), T("/rosout", "rosgraph_msgs/msg/Log")]).uavs == {}


def test_ground_truth_is_never_the_odometry() -> None:
    m = discover_streams([T("/uav1/ground_truth/pose", POSE), T("/uav1/camera/image_raw", IMG)])
    assert m.uavs["uav1"].get("odom") is None
    assert m.uavs["uav1"].topic("ground_truth_pose") == "/uav1/ground_truth/pose"


def test_require_names_the_missing_streams() -> None:
    m = discover_streams([*MULTI[:10], T("/uav2/camera/color/image_raw", IMG)], log_path="log.bag")
    m.require(["image", "odom"], ["uav1"])
    with pytest.raises(BagError) as info:
        m.require([StreamKind.IMAGE, StreamKind.ODOM, StreamKind.CAMERA_INFO])
    text = str(info.value)
    assert text.startswith("log.bag: missing required stream(s) for uav2: odom, camera_info (found: image ")
    assert "uav1" not in text
    with pytest.raises(BagError, match="no UAV streams found"):
        discover_streams([T("/tf", TF)]).require(["odom"])
    with pytest.raises(BagError, match="uav9: not in the log"):
        m.require(["odom"], ["uav9"])


def test_topic_map_replaces_discovery(tmp_path: Path) -> None:
    f = tmp_path / "MAP.yaml"
    f.write_text(
        "uavs:\n"
        "  uav1: {image: uav1/camera/image_raw/compressed, odom: /uav1/ground_truth/pose, depth: null}\n"
        "  scout: {image: /camera/image_raw, camera_info: /uav3/camera/color/camera_info}\n"
        "human_ground_truth: null\n"
    )
    m = discover_streams(MULTI, load_topic_map(f), map_file=f)
    assert m.uav_ids() == ["uav1", "scout"]
    assert m.uavs["uav1"].topic("image") == "/uav1/camera/image_raw/compressed"
    uav1_odom = m.uavs["uav1"].get("odom")
    assert uav1_odom is not None and uav1_odom.pose_only
    assert m.uavs["uav1"].get("depth") is None and m.uavs["uav1"].get("camera_info") is None
    assert GlobalKind.HUMAN_GROUND_TRUTH not in m.globals
    assert m.source == str(f) and "MAP.yaml" in m.describe()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("uavs: {uav1: {imgae: /uav1/camera/image_raw}}", "uavs.uav1.imgae: unknown key"),
        (
            "uavs: {uav1: {image: /uav1/cam/nope}}",
            "uavs.uav1.image: topic '/uav1/cam/nope' is not in the log",
        ),
        ("uavs: {uav1: {image: /uav1/odom}}", "uavs.uav1.image: topic /uav1/odom is nav_msgs/msg/Odometry"),
        (
            "uavs: {uav1: {odom: /uav1/camera/camera_info}}",
            "uavs.uav1.odom: topic /uav1/camera/camera_info is",
        ),
        ("uavs: {uav1: {image: 3}}", "uavs.uav1.image: expected a topic name"),
        ("uavs: {}", "uavs: expected a non-empty mapping"),
        ("uav: {uav1: {}}", "uav: unknown key"),
        ("uavs: {uav-1: {image: /uav1/camera/image_raw}}", "uavs.uav-1: a UAV id is"),
        ("uavs: {uav1: [a]}", "uavs.uav1: expected a mapping"),
        ("uavs: {uav1: {}}\nhuman_ground_truth: /uav1/odom", "human_ground_truth: topic /uav1/odom is"),
    ],
)
def test_topic_map_validation(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "MAP.yaml"
    f.write_text(text + "\n")
    with pytest.raises(InputError) as info:
        discover_streams(MULTI, load_topic_map(f), map_file=f)
    assert str(info.value).startswith(f"{f}: {message}")


def test_load_topic_map_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("uavs: [unclosed\n")
    with pytest.raises(InputError, match=rf"^{bad}: not valid YAML"):
        load_topic_map(bad)
    lst = tmp_path / "list.yaml"
    lst.write_text("- a\n")
    with pytest.raises(InputError, match="a topic map is a mapping"):
        load_topic_map(lst)
    with pytest.raises(InputError, match="cannot read the topic map"):
        load_topic_map(tmp_path / "missing.yaml")


def _tf_msg(t_ns: int, items: list[tuple[str, str, list[float], np.ndarray]]) -> object:
    types = rm.TYPESTORE.types
    transforms = [
        types["geometry_msgs/msg/TransformStamped"](
            header=rm.header(t_ns, parent),
            child_frame_id=child,
            transform=types["geometry_msgs/msg/Transform"](
                translation=rm.Vector3(x=p[0], y=p[1], z=p[2]),
                rotation=rm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )
        for parent, child, p, q in items
    ]
    return types["tf2_msgs/msg/TFMessage"](transforms=transforms)


def test_camera_mount_from_tf_static(tmp_path: Path) -> None:
    from dvnfc_cli import records

    R_link = rot_z(0.3) @ np.array([[np.cos(0.2), 0, np.sin(0.2)], [0, 1, 0], [-np.sin(0.2), 0, np.cos(0.2)]])
    p_link = np.array([0.1, -0.02, -0.05])
    R_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical in link (REP-103)
    p_opt = np.array([0.0, 0.015, 0.0])
    t0 = 1_000_000_000
    path = tmp_path / "tf.mcap"
    with McapLogWriter(path) as w:
        w.write_msg(
            "/tf_static",
            t0,
            _tf_msg(
                t0,
                [
                    ("uav1/base_link", "uav1/camera_link", list(p_link), rot_to_quat(R_link)),
                    ("/uav1/camera_link", "uav1/camera_optical_frame", list(p_opt), rot_to_quat(R_opt)),
                    ("world", "other", [1.0, 2.0, 3.0], np.array([0, 0, 0, 1.0])),
                ],
            ),
        )
        w.write_msg(
            "/tf", t0, _tf_msg(t0, [("world", "uav1/base_link", [5.0, 5.0, 5.0], np.array([0, 0, 1.0, 0]))])
        )
        odom = records.Odometry(t0, np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3), np.eye(3))
        w.write_msg("/uav1/odom", t0, rm.odometry_msg(odom, uav_id="uav1"))
        img = rm.image_msg(t0, np.zeros((4, 4, 3), np.uint8), "rgb8", frame_id="uav1/camera_optical_frame")
        w.write_msg("/uav1/camera/image_raw", t0, img)
    with open_log(path) as r:
        smap = discover_streams(r.topics())
        mounts = find_camera_mounts(r, smap)
    m = mounts["uav1"]
    assert (m.base_frame, m.camera_frame) == ("uav1/base_link", "uav1/camera_optical_frame")
    assert m.chain == ("uav1/base_link", "uav1/camera_link", "uav1/camera_optical_frame")
    np.testing.assert_allclose(m.R_body_cam, R_link @ R_opt, atol=1e-12)
    np.testing.assert_allclose(m.p_body_cam_m, p_link + R_link @ p_opt, atol=1e-12)
    np.testing.assert_allclose(quat_to_rot(m.q_xyzw), R_link @ R_opt, atol=1e-12)


# ------------------------------------------------------------------ io/align


def _brute_nearest(q: int, t: np.ndarray, tol: int) -> int:
    d = np.abs(t.astype(np.int64) - q)
    j = int(np.argmin(d))  # first minimum: the earlier stamp on ties and among equal stamps
    return j if d[j] <= tol else -1


def test_associate_nearest_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        t = np.sort(rng.integers(0, 1000, rng.integers(1, 12)))  # duplicates allowed
        for q in rng.integers(-50, 1050, 20):
            tol = int(rng.integers(0, 80))
            assert associate_nearest(int(q), t, tol) == _brute_nearest(int(q), t, tol)
    assert associate_nearest(15, [10, 20], 5) == 0  # a tie goes to the earlier stamp
    assert associate_nearest(5, [], 100) == -1
    with pytest.raises(ValueError, match="sorted"):
        associate_nearest(5, [3, 1, 2], 10)
    with pytest.raises(ValueError, match="integer"):
        associate_nearest(5, [1.0, 2.0], 10)


def test_stamp_index_sorts_and_counts() -> None:
    raw = np.array([30, 10, 20, 20, 40, 10, 50])
    ts, idx, dup, ooo = sort_unique(raw)
    assert ts.tolist() == [10, 20, 30, 40, 50] and idx.tolist() == [1, 2, 0, 4, 6]
    assert (dup, ooo) == (2, 2)  # 20 and 10 repeated; 10 after 30 and 10 after 40
    s = StampIndex(raw, name="depth")
    assert s.nearest(21, 2) == 2 and s.nearest(44, 5) == 4 and s.nearest(100, 5) == -1
    assert s.stats.to_dict() == {"samples": 5, "duplicates": 2, "out_of_order": 2, "matched": 2, "dropped": 1}


def test_slerp_and_interpolation_closed_forms() -> None:
    def yaw_q(a: float) -> np.ndarray:
        return np.array([0.0, 0.0, np.sin(a / 2), np.cos(a / 2)])

    for alpha in (0.0, 0.25, 0.5, 0.9, 1.0):
        np.testing.assert_allclose(slerp(yaw_q(0.2), yaw_q(1.4), alpha), yaw_q(0.2 + 1.2 * alpha), atol=1e-12)
    # the same rotation given with the opposite sign takes the short way
    np.testing.assert_allclose(slerp(yaw_q(0.1), -yaw_q(0.5), 0.5), yaw_q(0.3), atol=1e-12)
    times = [0, 100, 200]
    p = [[0, 0, 0], [1, 2, 3], [3, 2, 1]]
    q = [yaw_q(0.0), yaw_q(1.0), yaw_q(-1.0)]
    out = interpolate_pose(25, times, p, q)
    assert out is not None
    np.testing.assert_allclose(out[0], [0.25, 0.5, 0.75])
    np.testing.assert_allclose(out[1], yaw_q(0.25), atol=1e-12)
    out = interpolate_pose(150, times, p, q)
    assert out is not None
    np.testing.assert_allclose(out[0], [2, 2, 2])
    np.testing.assert_allclose(out[1], yaw_q(0.0), atol=1e-12)
    assert interpolate_pose(-1, times, p, q) is None and interpolate_pose(201, times, p, q) is None
    end = interpolate_pose(205, times, p, q, tol_ns=10)
    assert end is not None
    np.testing.assert_allclose(end[0], [3, 2, 1])
    assert interpolate_pose(150, times, p, q, max_gap_ns=99) is None
    with pytest.raises(ValueError, match="distinct"):
        interpolate_pose(5, [0, 0, 10], p, q)


def test_pose_series_from_unsorted_duplicated_samples() -> None:
    t = np.array([200, 0, 100, 100])
    p = np.array([[2.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [9.0, 9, 9]])
    q = np.array([[0, 0, 0, 2.0], [0, 0, 0, 1.0], [0, 0, 0, 1.0], [0, 0, 0, 1.0]])
    s = PoseSeries.from_arrays(t, p, q, name="odom")
    assert s.t_ns.tolist() == [0, 100, 200] and s.p_world_m[:, 0].tolist() == [0.0, 1.0, 2.0]
    np.testing.assert_allclose(s.q_xyzw[2], [0, 0, 0, 1])
    assert (s.stats.duplicates, s.stats.out_of_order) == (1, 1)
    got = s.at(150)
    assert got is not None
    np.testing.assert_allclose(got[0], [1.5, 0, 0])
    assert s.at(300) is None and s.nearest(90, 20) == 1 and s.nearest(50, 10) == -1
    assert (s.stats.matched, s.stats.dropped) == (2, 2)
    with pytest.raises(ValueError, match="quaternion"):
        PoseSeries.from_arrays([0], [[0, 0, 0]], [[0, 0, 0, 0]])


def test_a_cameras_namespace_does_not_make_its_colour_stream_depth() -> None:
    """`/uav1/depth_cam/color/image_raw` was taken for depth (the name holds `depth`) and
    dropped: the replay ran no frame. The stream's own segments decide."""
    m = discover_streams(
        [
            TopicInfo("/uav1/depth_cam/color/image_raw", rm.IMAGE, 10, 1),
            TopicInfo("/uav1/depth_cam/aligned_depth_to_color/image_raw", rm.IMAGE, 10, 1),
            TopicInfo("/uav1/depth_cam/color/camera_info", rm.CAMERA_INFO, 10, 1),
            TopicInfo("/uav1/depth_cam/depth/camera_info", rm.CAMERA_INFO, 10, 1),
            TopicInfo("/uav1/odom", rm.ODOMETRY, 10, 1),
        ]
    )
    uav = m.uavs["uav1"]
    assert uav.topic("image") == "/uav1/depth_cam/color/image_raw"
    assert uav.topic("depth") == "/uav1/depth_cam/aligned_depth_to_color/image_raw"
    assert uav.topic("camera_info") == "/uav1/depth_cam/color/camera_info"
