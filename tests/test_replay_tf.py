"""`dvnfc replay bag` with poses only in tf: discovery of the chain (world/map/odom frame down to
the body frame), composition through intermediate and static frames, `--topics` `tf:` odometry,
bad tf data as per-message warnings. The bags are written here with the rosbags writers (ROS 1
with tf/tfMessage, ROS 2 MCAP with tf2_msgs/TFMessage); the real tf recordings of
../shared/realdata are replayed where that folder exists."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_builders import replay_traced, write_ros2
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.core.geometry import quat_to_rot, rot_to_quat, rot_z
from dvnfc_cli.io import rosmsg as rm
from dvnfc_cli.io.discovery import TfBuffer

runner = CliRunner()
REALDATA = Path(os.environ.get("DVNFC_REALDATA", Path(__file__).resolve().parents[2] / "shared" / "realdata"))
T0 = 1_700_000_000_000_000_000
DT = 33_000_000
W, H = 320, 240
N = 12
MAP_EVERY = 3
"""map -> odom comes every third step (as a localiser publishes it), odom -> base_footprint every step."""
Q_ID = np.array([0.0, 0.0, 0.0, 1.0])

NOETIC = get_typestore(Stores.ROS1_NOETIC)
NOETIC.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf/msg/tfMessage"))

Content = list[tuple[str, int, Any]]


def warnings_but_no_depth(stderr: str) -> list[str]:
    """The replay's warning lines, but the one that these bags' cameras have no depth (said once
    per camera; only their poses are under test)."""
    warned = [x for x in stderr.splitlines() if "warning" in x]
    assert sum("no depth stream for its camera" in x for x in warned) == 1
    return [x for x in warned if "no depth stream for its camera" not in x]


def _rgb() -> np.ndarray:
    img = np.full((H, W, 3), 60, np.uint8)
    img[100:160, 140:180] = (255, 100, 0)  # the orange profile's colour
    return img


def _map_odom(k: int) -> tuple[np.ndarray, np.ndarray]:
    """map -> odom published at step k (a multiple of MAP_EVERY): it drifts."""
    return np.array([1.0 + 0.01 * k, 2.0, 0.0]), rot_to_quat(rot_z(math.pi / 2))


def _odom_base(k: int) -> tuple[np.ndarray, np.ndarray]:
    return np.array([0.1 * k, 0.0, 0.0]), rot_to_quat(rot_z(0.1 * k))


P_STATIC = np.array([0.0, 0.0, 0.5])
"""base_footprint -> base_link, on /tf_static."""


def expected_pose(k: int) -> tuple[np.ndarray, np.ndarray]:
    """base_link in map after step k's odom -> base_footprint and the latest map -> odom."""
    p1, q1 = _map_odom(MAP_EVERY * (k // MAP_EVERY))
    p2, q2 = _odom_base(k)
    R1, R2 = quat_to_rot(q1), quat_to_rot(q2)
    return p1 + R1 @ (p2 + R2 @ P_STATIC), rot_to_quat(R1 @ R2)


def expected_pose_at(t_ns: int) -> np.ndarray:
    """base_link in map at stamp t_ns, as a tf2 lookup at that time, computed here with scipy:
    odom -> base_footprint interpolated between the two around t_ns (linear position, scipy's
    Slerp), map -> odom the latest at or before t_ns. After the last body transform: the last pose."""
    from scipy.spatial.transform import Rotation, Slerp

    stamps = [T0 + k * DT + 1 for k in range(N)]
    k = int(np.searchsorted(stamps, t_ns, side="right")) - 1
    if k == N - 1:
        return expected_pose(N - 1)[0]
    w = (t_ns - stamps[k]) / DT
    (pa, qa), (pb, qb) = _odom_base(k), _odom_base(k + 1)
    R2 = Slerp([0.0, 1.0], Rotation.from_quat([qa, qb]))([w]).as_matrix()[0]
    p2 = pa + w * (pb - pa)
    j = max(m for m in range(0, N, MAP_EVERY) if T0 + m * DT <= t_ns)
    p1, q1 = _map_odom(j)
    return p1 + quat_to_rot(q1) @ (p2 + R2 @ P_STATIC)


def _tf(links: list[tuple[str, str, int, Any, Any]]) -> Any:
    return rm.tf_msg(links)


def tf_content(ns: str = "", image_topic: str = "/camera/image_raw", image_after_ns: int = 20) -> Content:
    """map -> odom -> base_footprint on /tf, base_footprint -> base_link on /tf_static (logged
    after the first /tf: static transforms hold whenever they are logged), a camera whose
    images are stamped (and logged) `image_after_ns` after each map -> odom time."""
    f = (lambda name: f"{ns}/{name}") if ns else (lambda name: name)
    out: Content = []
    for k in range(N):
        t = T0 + k * DT
        if k % MAP_EVERY == 0:
            p, q = _map_odom(k)
            out.append(("/tf", t, _tf([("map", f("odom"), t, p, q)])))
        p, q = _odom_base(k)
        out.append(("/tf", t + 1, _tf([(f("odom"), f("base_footprint"), t + 1, p, q)])))
        t_img = t + image_after_ns
        out.append((image_topic, t_img, rm.image_msg(t_img, _rgb(), "rgb8", frame_id="cam")))
    t_static = T0 + 5 * DT + 3
    out.append(
        ("/tf_static", t_static, _tf([(f("base_footprint"), f("base_link"), t_static, P_STATIC, Q_ID)]))
    )
    return out


def _to_ros1(msg: Any, msgtype: str | None = None) -> Any:
    """A ROS 2 message as the ROS 1 Noetic type of the same name (Header gets seq)."""
    cls: Any = NOETIC.types[msgtype or msg.__msgtype__]
    kwargs: dict[str, Any] = {}
    for fld in dataclasses.fields(cls):
        if fld.name == "__msgtype__":
            continue
        v = getattr(msg, fld.name, 0 if fld.name == "seq" else None)
        if hasattr(v, "__msgtype__"):
            v = _to_ros1(v)
        elif isinstance(v, list):
            v = [_to_ros1(x) if hasattr(x, "__msgtype__") else x for x in v]
        kwargs[fld.name] = v
    return cls(**kwargs)


def write_ros1(path: Path, content: Content) -> Path:
    """ROS 1 bag; tf as the old tf/tfMessage."""
    with Writer1(path) as w:
        conns: dict[str, Any] = {}
        for topic, t, msg in sorted(content, key=lambda x: x[1]):
            msgtype = "tf/msg/tfMessage" if msg.__msgtype__ == "tf2_msgs/msg/TFMessage" else msg.__msgtype__
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=NOETIC)
            w.write(conns[topic], t, bytes(NOETIC.serialize_ros1(_to_ros1(msg, msgtype), msgtype)))
    return path


def write_ros2_mcap(path: Path, content: Content) -> Path:
    return write_ros2(path, content, storage=StoragePlugin.MCAP)


def _odom_messages(run_mcap: Path, topic: str) -> list[tuple[int, Any]]:
    from dvnfc_cli.io.bag_reader import Decoded, open_log

    with open_log(run_mcap) as r:
        return [(d.t_ns, d.msg) for d in r.decoded([topic]) if isinstance(d, Decoded)]


# ------------------------------------------------------------------ discovery and composition


@pytest.mark.parametrize(
    ("fmt", "ns", "image_topic", "uav"),
    [
        ("ros1", "", "/camera/image_raw", "camera"),  # one robot: bare base_link, named after its camera
        ("ros2-mcap", "uav1", "/uav1/camera/image_raw", "uav1"),  # uav1/base_link below uav1/odom
    ],
)
def test_pose_from_a_tf_chain_through_a_static_transform(
    tmp_path: Path, fmt: str, ns: str, image_topic: str, uav: str
) -> None:
    content = tf_content(ns, image_topic)
    bag = (
        write_ros1(tmp_path / "tf.bag", content)
        if fmt == "ros1"
        else write_ros2_mcap(tmp_path / "tf", content)
    )
    result, summary, lines = replay_traced(bag, tmp_path / "o", "--json")
    f = (lambda name: f"{ns}/{name}") if ns else (lambda name: name)
    chain = ["map", f("odom"), f("base_footprint"), f("base_link")]
    got = summary["streams"]["uavs"][uav]
    assert got["odom_tf"]["chain"] == chain and got["odom"]["topic"] == "/tf"
    picked = [x for x in result.stderr.splitlines() if "streams (discovered)" in x]
    assert len(picked) == 1 and f"odom from tf {' -> '.join(chain)} [/tf, /tf_static]" in picked[0]
    assert warnings_but_no_depth(result.stderr) == []
    # one pose per /tf message once the chain is complete: every odom -> base_footprint, and
    # every map -> odom after the first odom -> base_footprint
    n_map_after = len([k for k in range(1, N) if k % MAP_EVERY == 0])
    assert summary["counters"]["odometry"] == N + n_map_after
    assert summary["metrics"]["frames"] == N and summary["counters"]["frames_without_odometry"] == 0
    for line in lines:  # each frame went with the pose looked up at its stamp
        np.testing.assert_allclose(line["odom_p_world_m"], expected_pose_at(line["t_ns"]), atol=1e-9)
    assert all(line["blob_centroid_px"] is not None for line in lines)  # the detector ran on each

    # the run directory: what the stack consumed on /K/odom (simulate's format), K.tum
    run = tmp_path / "o"
    odoms = _odom_messages(run / "run.mcap", f"/{uav}/odom")
    assert len(odoms) == summary["counters"]["odometry"]
    body = [(t, m) for t, m in odoms if (t - T0) % DT == 1]  # the odom -> base_footprint ticks
    assert len(body) == N
    for k, (t, msg) in enumerate(body):
        o = rm.odometry_from_msg(msg)
        p, q = expected_pose(k)
        assert o.t_ns == t == T0 + k * DT + 1  # stamped by the body's link
        np.testing.assert_allclose(o.p_world_m, p, atol=1e-12)
        np.testing.assert_allclose(abs(float(np.dot(o.q_xyzw, q))), 1.0, atol=1e-12)
        np.testing.assert_array_equal(o.v_world_mps, np.zeros(3))
        np.testing.assert_allclose(o.cov_p_m2, np.eye(3) * 1e-4)
    tum = np.loadtxt(run / "trajectories" / f"{uav}.tum")
    assert tum.shape == (N, 8)  # a map -> odom correction replaces the pose of the same stamp
    for k in range(N):
        if (k + 1) % MAP_EVERY == 0 and k + 1 < N:
            # the next map -> odom came before the next body tf: it corrected this stamp's pose
            p1, q1 = _map_odom(k + 1)
            p2, q2 = _odom_base(k)
            want = p1 + quat_to_rot(q1) @ (p2 + quat_to_rot(q2) @ P_STATIC)
        else:
            want = expected_pose(k)[0]
        np.testing.assert_allclose(tum[k, 1:4], want, atol=1e-8)


def test_an_image_goes_with_the_tf_pose_at_its_stamp(tmp_path: Path) -> None:
    """Images half-way between two body transforms (turning 0.1 rad and moving 0.1 m per step):
    each waits for the next body transform and gets the pose interpolated to its stamp, not the
    pose of the transform before it (5 cm and 0.05 rad off)."""
    bag = write_ros2_mcap(tmp_path / "mid", tf_content(image_after_ns=DT // 2))
    result, summary, lines = replay_traced(bag, tmp_path / "o")
    assert warnings_but_no_depth(result.stderr) == [] and summary["metrics"]["frames"] == N
    for k, line in enumerate(lines):
        assert line["t_ns"] == T0 + k * DT + DT // 2
        np.testing.assert_allclose(line["odom_p_world_m"], expected_pose_at(line["t_ns"]), atol=1e-9)
    for line in lines[:-1]:  # half a step of the body's own motion from the transform before it
        k = (line["t_ns"] - T0) // DT
        off = np.linalg.norm(np.subtract(line["odom_p_world_m"], expected_pose(k)[0]))
        assert 0.04 < off < 0.06
    # the last image has no body transform after it: the pose of the last one
    np.testing.assert_allclose(lines[-1]["odom_p_world_m"], expected_pose(N - 1)[0], atol=1e-12)


def test_tf_buffer_looks_a_chain_up_at_a_stamp() -> None:
    buf = TfBuffer()
    q0, q90 = Q_ID, rot_to_quat(rot_z(math.pi / 2))
    buf.add(("map", "odom", 100, np.array([5.0, 0.0, 0.0]), q0))
    buf.add(("odom", "base", 100, np.zeros(3), q0))
    buf.add(("odom", "base", 200, np.array([2.0, 0.0, 0.0]), q90))
    buf.add(("base", "cam", 0, np.array([1.0, 0.0, 0.0]), q0), static=True)
    chain = ("map", "odom", "base", "cam")
    assert buf.moving_link(chain) == "base" and buf.newest_stamp(chain) == 200
    pose = buf.compose_at(chain, 150, max_gap_ns=1000)
    assert pose is not None  # half-way: base at x = 1 turned 45 degrees, cam 1 m ahead of it
    c = math.sqrt(0.5)
    np.testing.assert_allclose(pose[0], [5.0 + 1.0 + c, c, 0.0], atol=1e-12)
    np.testing.assert_allclose(quat_to_rot(pose[1]), rot_z(math.pi / 4), atol=1e-12)
    exact = buf.compose_at(chain, 200, max_gap_ns=1000)
    assert exact is not None and np.allclose(exact[0], [7.0, 1.0, 0.0])
    assert buf.compose_at(chain, 250, max_gap_ns=1000) is None  # after the body's newest: wait
    assert buf.compose_at(chain, 50, max_gap_ns=1000) is None  # before its oldest
    assert buf.compose_at(chain, 150, max_gap_ns=50) is None  # a gap too long to interpolate across
    buf.add(("map", "odom", 300, np.array([9.0, 0.0, 0.0]), q0))  # a correction after the stamp
    again = buf.compose_at(chain, 150, max_gap_ns=1000)
    assert again is not None and np.allclose(again[0], pose[0])  # map -> odom: the one at or before
    buf.add(("odom", "base", 200, np.array([4.0, 0.0, 0.0]), q90))  # a re-sent stamp replaces
    assert len(buf.history["base"]) == 2 and np.allclose(buf.history["base"][-1][1], [4.0, 0.0, 0.0])
    buf.add(("odom", "base", 200 + 11_000_000_000, np.zeros(3), q0))  # 11 s later: tf2's cache
    assert [t for t, _p, _q in buf.history["base"]] == [200 + 11_000_000_000]


def test_bad_tf_data_is_a_warning_per_message(tmp_path: Path) -> None:
    content = tf_content()
    t_bad = T0 + 4 * DT + 10
    nan = float("nan")
    bad = [
        [("odom", "base_footprint", t_bad, [nan, 0.0, 0.0], Q_ID)],  # NaN translation
        [("map", "odom", t_bad + 1, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])],  # zero quaternion
        [("base_link", "map", t_bad + 2, [0.0, 0.0, 0.0], Q_ID)],  # a loop: map is above base_link
        [("world", "odom", t_bad + 3, [0.0, 0.0, 0.0], Q_ID)],  # odom's second parent
        # a good transform next to a bad one: the good one is used
        [
            ("odom", "base_footprint", t_bad + 4, [9.0, 0.0, 0.0], Q_ID),
            ("map", "odom", t_bad + 4, [0.0, nan, 0.0], Q_ID),
        ],
    ]
    content += [("/tf", links[0][2], _tf(links)) for links in bad]
    bag = write_ros1(tmp_path / "bad.bag", content)
    result, summary, lines = replay_traced(bag, tmp_path / "o")
    assert summary["counters"]["warnings"] == {"/tf": len(bad)}
    err = result.stderr
    assert "non-finite translation" in err and "unusable rotation" in err
    assert "would close a loop" in err and "odom has two parents (map and world)" in err
    assert "Traceback" not in err
    assert summary["metrics"]["frames"] == N and summary["counters"]["frames_without_odometry"] == 0
    # the frame after the mixed message saw its good transform (x = 9 in odom, then map -> odom;
    # the frame's stamp is 6 ns after it, of the 33 ms to the next body transform at x = 0.5)
    p1, q1 = _map_odom(3)
    want = p1 + quat_to_rot(q1) @ (np.array([9.0, 0.0, 0.0]) + P_STATIC)
    np.testing.assert_allclose(lines[4]["odom_p_world_m"], want, atol=1e-5)
    np.testing.assert_allclose(lines[5]["odom_p_world_m"], expected_pose_at(lines[5]["t_ns"]), atol=1e-9)


# ------------------------------------------------------------------ --topics tf:


def test_topic_map_asks_for_odometry_from_tf(tmp_path: Path) -> None:
    bag = write_ros1(tmp_path / "tf.bag", tf_content())
    topics = tmp_path / "map.yaml"
    topics.write_text("uavs:\n  uav7:\n    image: /camera/image_raw\n    odom: tf:/map -> base_link\n")
    result, summary, lines = replay_traced(bag, tmp_path / "o", "--topics", str(topics))
    assert summary["streams"]["uavs"]["uav7"]["odom_tf"]["chain"] == [
        "map",
        "odom",
        "base_footprint",
        "base_link",
    ]
    assert "map.yaml): uav7: image /camera/image_raw [Image]" in result.stderr
    assert "odom from tf map -> odom -> base_footprint -> base_link" in result.stderr
    np.testing.assert_allclose(lines[-1]["odom_p_world_m"], expected_pose(N - 1)[0], atol=1e-12)
    # the pose of an intermediate frame: odom -> base_footprint alone, no static link
    topics.write_text("uavs:\n  uav7:\n    image: /camera/image_raw\n    odom: tf:odom->base_footprint\n")
    _r, _s, lines = replay_traced(bag, tmp_path / "o2", "--topics", str(topics))
    p2a, p2b = _odom_base(2)[0], _odom_base(3)[0]  # the frame 19 ns after the transform of step 2
    np.testing.assert_allclose(lines[2]["odom_p_world_m"], p2a + (p2b - p2a) * 19 / DT, atol=1e-15)


def test_a_listed_uav_without_odom_gets_it_from_tf_and_its_mount_from_its_body_frame(tmp_path: Path) -> None:
    """A map that names a UAV's camera but not its odometry: its pose from tf, as discovery
    does; a map whose `odom: tf:` body frame is not named after the UAV (drone_a's frames for
    uav1): the camera mount from that body frame's tf, not the configured camera."""
    content = tf_content(ns="uav1")
    bag = write_ros1(tmp_path / "tf.bag", content)
    topics = tmp_path / "map.yaml"
    topics.write_text("uavs:\n  uav1:\n    image: /camera/image_raw\n")
    result, summary, _lines = replay_traced(bag, tmp_path / "o", "--topics", str(topics))
    assert "odom from tf map -> uav1/odom -> uav1/base_footprint -> uav1/base_link" in result.stderr
    assert summary["streams"]["uavs"]["uav1"]["odom_tf"]["chain"][-1] == "uav1/base_link"
    t = T0 + 3
    content = [
        *tf_content(ns="drone_a"),
        ("/tf_static", t, _tf([("drone_a/base_link", "cam", t, np.array([0.1, 0.0, -0.05]), Q_ID)])),
    ]
    bag = write_ros1(tmp_path / "tf2.bag", content)
    topics.write_text("uavs:\n  uav1:\n    image: /camera/image_raw\n    odom: tf:map->drone_a/base_link\n")
    result, _summary, _lines = replay_traced(bag, tmp_path / "o2", "--topics", str(topics))
    assert "uav1: camera mount from tf drone_a/base_link -> cam" in result.stderr


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("tf:map->nowhere", "uavs.uav1.odom: no tf chain from map down to nowhere in /tf, /tf_static"),
        ("tf:base_link->map", "uavs.uav1.odom: no tf chain from base_link down to map"),
        ("tf:map", "uavs.uav1.odom: expected tf:PARENT->CHILD"),
        ("tf:map->map", "uavs.uav1.odom: expected tf:PARENT->CHILD"),
    ],
)
def test_a_bad_tf_odometry_in_a_topic_map_is_one_error_line(tmp_path: Path, value: str, message: str) -> None:
    bag = write_ros1(tmp_path / "tf.bag", tf_content())
    topics = tmp_path / "map.yaml"
    topics.write_text(f"uavs:\n  uav1:\n    image: /camera/image_raw\n    odom: '{value}'\n")
    result = runner.invoke(
        app, ["replay", "bag", str(bag), "--topics", str(topics), "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1 and f"map.yaml: {message}" in result.stderr


def test_tf_odometry_in_a_map_needs_tf_in_the_log(tmp_path: Path) -> None:
    content = [x for x in tf_content() if not x[0].startswith("/tf")]
    bag = write_ros2_mcap(tmp_path / "notf", content)
    topics = tmp_path / "map.yaml"
    topics.write_text("uavs:\n  uav1:\n    image: /camera/image_raw\n    odom: tf:map->base_link\n")
    result = runner.invoke(
        app, ["replay", "bag", str(bag), "--topics", str(topics), "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == 2 and "uavs.uav1.odom: 'tf:map->base_link' needs tf" in result.stderr


# ------------------------------------------------------------------ the pieces


def test_tf_buffer_keeps_a_tree_and_composes_its_chains() -> None:
    buf = TfBuffer()
    q90 = rot_to_quat(rot_z(math.pi / 2))
    assert buf.add(("map", "odom", 1, np.array([1.0, 0.0, 0.0]), q90)) is None
    assert buf.add(("odom", "base_link", 2, np.array([1.0, 0.0, 0.0]), Q_ID)) is None
    assert buf.add(("base_link", "cam", 0, np.array([0.0, 0.0, 1.0]), Q_ID), static=True) is None
    assert buf.chain("map", "cam") == ("map", "odom", "base_link", "cam")
    assert buf.chain("cam", "map") is None and buf.chain("map", "map") is None
    pose = buf.compose(("map", "odom", "base_link", "cam"))
    assert pose is not None
    np.testing.assert_allclose(pose[0], [1.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(quat_to_rot(pose[1]), rot_z(math.pi / 2), atol=1e-12)
    assert buf.body_stamp(("map", "odom", "base_link", "cam")) == 2  # the static link has no time
    assert "two parents" in (buf.add(("world", "odom", 3, np.zeros(3), Q_ID)) or "")
    assert "loop" in (buf.add(("cam", "map", 3, np.zeros(3), Q_ID)) or "")
    assert buf.ancestors("cam") == ["cam", "base_link", "odom", "map"]  # neither was kept
    assert buf.compose(("map", "nowhere")) is None


def test_tf_links_from_msg_says_what_it_skipped() -> None:
    nan = float("nan")
    msg = rm.tf_msg(
        [
            ("/map", "/odom", 5, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 2.0]),  # normalised
            ("map", "", 5, [0.0, 0.0, 0.0], Q_ID),
            ("a", "a", 5, [0.0, 0.0, 0.0], Q_ID),
            ("a", "b", 5, [0.0, 0.0, math.inf], Q_ID),
            ("a", "c", 5, [0.0, 0.0, 0.0], [nan, 0.0, 0.0, 1.0]),
        ]
    )
    links, problems = rm.tf_links_from_msg(msg)
    assert [(p, c, t) for p, c, t, _p, _q in links] == [("map", "odom", 5)]
    np.testing.assert_array_equal(links[0][4], Q_ID)
    assert len(problems) == 4
    assert "empty frame id" in problems[0] and "its own parent" in problems[1]
    assert "non-finite translation" in problems[2] and "unusable rotation" in problems[3]


# ------------------------------------------------------------------ real tf recordings


def _real(rel: str) -> Path:
    path = REALDATA / rel
    if not path.exists():
        pytest.skip(f"{rel} is not in {REALDATA} (real recordings not available)")
    return path


@pytest.mark.parametrize("rel", ["evo_pose_tf/tf_example.bag", "evo_pose_tf/tf_example"])
def test_real_tf_recordings_replay_with_their_pose_from_tf(tmp_path: Path, rel: str) -> None:
    bag = _real(rel)
    listing = runner.invoke(app, ["replay", "bag", str(bag), "--list"])
    assert listing.exit_code == 0, listing.stderr
    result, summary, _lines = replay_traced(bag, tmp_path / "o")
    assert "odom from tf odom -> base_footprint -> base_link [/tf, /tf_static]" in result.stderr
    assert summary["counters"]["odometry"] == 517 and not summary["counters"]["warnings"]
    tum = np.loadtxt(tmp_path / "o" / "trajectories" / "uav1.tum")
    assert tum.shape == (517, 8) and np.ptp(tum[:, 1:3], axis=0).max() > 0.1  # it moved


def test_real_map_odom_chain_matches_the_localiser_pose(tmp_path: Path) -> None:
    """nav2: map -> odom (amcl, post-dated) -> base_link (odometry) composes to /amcl_pose."""
    from dvnfc_cli.io.bag_reader import open_log, read_pose_samples

    bag = _real("evo_pose_tf/nav2_turtlebot.mcap")
    topics = tmp_path / "map.yaml"
    topics.write_text("uavs:\n  uav1:\n    odom: tf:map->base_link\n")
    _result, summary, _lines = replay_traced(bag, tmp_path / "o", "--topics", str(topics))
    assert summary["streams"]["uavs"]["uav1"]["odom_tf"]["chain"] == ["map", "odom", "base_link"]
    tum = np.loadtxt(tmp_path / "o" / "trajectories" / "uav1.tum")
    with open_log(bag) as r:
        amcl, _w = read_pose_samples(r, "/amcl_pose")
    errors = []
    for s in amcl[5:]:  # after the localiser has settled
        j = int(np.argmin(np.abs(tum[:, 0] - s.t_ns * 1e-9)))
        if abs(tum[j, 0] - s.t_ns * 1e-9) < 0.05:
            errors.append(float(np.linalg.norm(tum[j, 1:4] - s.p_world_m)))
    assert len(errors) > 100 and float(np.median(errors)) < 0.02


def test_discovery_says_when_tf_has_no_chain_for_a_uav(tmp_path: Path) -> None:
    from dvnfc_cli.io.bag_reader import open_log
    from dvnfc_cli.io.discovery import StreamKind, discover_streams

    content = [x for x in tf_content("uav1", "/uav1/camera/image_raw") if x[0] != "/tf"]
    content.append(("/tf", T0, _tf([("uav1/base_link", "uav1/camera", T0, P_STATIC, Q_ID)])))  # no world
    bag = write_ros2_mcap(tmp_path / "nochain", content)
    with open_log(bag) as r:
        without = discover_streams(r.topics())  # from the topic list alone: tf is not read
        smap = discover_streams(r.topics(), reader=r)
    assert without.warnings == () and StreamKind.ODOM not in without.uavs["uav1"].streams
    assert StreamKind.ODOM not in smap.uavs["uav1"].streams
    assert any("uav1: no odometry, and tf has no chain" in w for w in smap.warnings)


def test_tf_is_preferred_over_a_discovered_transform_stamped_topic(tmp_path: Path) -> None:
    """A TransformStamped topic under the UAV's namespace may be a motion-capture pose or any
    other transform (an extrinsic, say): with a tf chain of the UAV's body at hand, discovery
    takes tf and says which topic it passed over; a map that names the topic as odom gets it."""
    content = tf_content("uav1", "/uav1/camera/image_raw")
    for k in range(N):
        t = T0 + k * DT
        extrinsic = rm.TransformStamped(
            header=rm.header(t, "uav1/base_link"),
            child_frame_id="uav1/gimbal",
            transform=rm.Transform(
                translation=rm.Vector3(x=0.0, y=0.0, z=-0.1),
                rotation=rm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        content.append(("/uav1/gimbal_transform", t, extrinsic))
    bag = write_ros2_mcap(tmp_path / "tf", content)
    _result, summary, lines = replay_traced(bag, tmp_path / "o")
    odom = summary["streams"]["uavs"]["uav1"]["odom"]
    assert (
        odom["topic"] == "/tf"
        and "preferred over the TransformStamped stream /uav1/gimbal_transform" in odom["reason"]
    )
    np.testing.assert_allclose(lines[-1]["odom_p_world_m"], expected_pose(N - 1)[0], atol=1e-9)
    topics = tmp_path / "map.yaml"
    topics.write_text("uavs:\n  uav1:\n    image: /uav1/camera/image_raw\n    odom: /uav1/gimbal_transform\n")
    _r, mapped, lines = replay_traced(bag, tmp_path / "o2", "--topics", str(topics))
    assert mapped["streams"]["uavs"]["uav1"]["odom"]["topic"] == "/uav1/gimbal_transform"
    np.testing.assert_allclose(lines[-1]["odom_p_world_m"], [0.0, 0.0, -0.1], atol=1e-12)
