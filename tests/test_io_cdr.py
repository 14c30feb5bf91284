"""The run log's packed CDR is byte for byte what rosbags serialises for the same message."""

from __future__ import annotations

import numpy as np
import pytest

from dvnfc_cli.io import cdr, rosmsg
from dvnfc_cli.records import Detection, Estimate, Intrinsics

RNG = np.random.default_rng(7)


def _values(n: int) -> list[float]:
    # awkward floats: signs, tiny and huge magnitudes, negative zero
    v = RNG.normal(size=n) * 10.0 ** RNG.integers(-300, 300, size=n)
    v[0] = -0.0
    return v.tolist()


@pytest.mark.parametrize("uav_id", ["uav1", "a", "uav_long_name_17"])
@pytest.mark.parametrize("t_ns", [0, 1, 999_999_999, 1_000_000_000, 130_000_000_007])
def test_odometry_matches_rosbags(uav_id: str, t_ns: int) -> None:
    q = RNG.normal(size=4)
    q = (q / np.linalg.norm(q)).tolist()
    p, v, c = _values(3), _values(3), np.array(_values(9)).reshape(3, 3).tolist()
    want = rosmsg.serialize(rosmsg.odometry_msg_body(t_ns, p, q, v, c, uav_id=uav_id))
    assert cdr.odometry(t_ns, p, q, v, c, uav_id=uav_id) == want
    # and rosbags reads it back to the same floats
    back = rosmsg.odometry_from_msg(rosmsg.deserialize(want, rosmsg.ODOMETRY))
    assert back.p_world_m.tolist() == p


@pytest.mark.parametrize("t_ns", [0, 5, 12_345_678_901])
def test_stamped_geometry_messages_match_rosbags(t_ns: int) -> None:
    p, q, c = _values(3), _values(4), np.array(_values(9)).reshape(3, 3)
    assert cdr.pose_stamped(t_ns, p, q) == rosmsg.serialize(rosmsg.pose_stamped_msg(t_ns, p, q))
    assert cdr.point_stamped(t_ns, p) == rosmsg.serialize(rosmsg.point_stamped_msg(t_ns, p))
    assert cdr.pose_cov(t_ns, p, c.tolist()) == rosmsg.serialize(rosmsg.pose_cov_msg(t_ns, p, c))


@pytest.mark.parametrize(
    ("parent", "child"), [("world", "uav1/base_link"), ("a", "b/c_o"), ("uav10/base_link", "x")]
)
@pytest.mark.parametrize("t_ns", [0, 5, 12_345_678_901])
def test_tf_message_matches_rosbags(parent: str, child: str, t_ns: int) -> None:
    p, q = _values(3), _values(4)
    want = rosmsg.serialize(rosmsg.tf_msg([(parent, child, t_ns, p, q)]))
    assert cdr.tf_message(t_ns, parent, child, p, q) == want


def test_estimate_state_matches_rosbags() -> None:
    est = Estimate(t_ns=3, uav_id="uav2", x=np.array(_values(6)), P=np.array(_values(36)).reshape(6, 6))
    got = cdr.estimate_state(est.x.tolist(), est.P.tolist())
    assert got == rosmsg.serialize(rosmsg.human_estimate_state_msg(est))


@pytest.mark.parametrize("with_cov", [True, False])
def test_detection_messages_match_rosbags(with_cov: bool) -> None:
    p, c = np.array(_values(3)), np.array(_values(9)).reshape(3, 3)
    det = Detection(t_ns=7, uav_id="uav1", blob=None, p_world_m=p, cov_world_m2=c if with_cov else None)
    want = rosmsg.detection_msgs(det)
    assert want is not None
    assert cdr.detection(det) == (rosmsg.serialize(want[0]), rosmsg.serialize(want[1]))
    assert cdr.detection(Detection(7, "uav1", None, None, None)) is None


def test_human_estimate_messages_match_rosbags() -> None:
    est = Estimate(t_ns=9, uav_id="uav3", x=np.array(_values(6)), P=np.array(_values(36)).reshape(6, 6))
    want = (rosmsg.human_estimate_msg(est), rosmsg.human_estimate_state_msg(est))
    assert cdr.human_estimate(est) == tuple(rosmsg.serialize(m) for m in want)


@pytest.mark.parametrize("frame", ["uav1/camera_optical_frame", "c", "camera"])
def test_camera_info_matches_rosbags(frame: str) -> None:
    K = Intrinsics.from_vfov(320, 240, 60.0)
    for t_ns in (0, 33_333_333, 7_000_000_001):
        got = cdr.camera_info(t_ns, K, frame_id=frame)
        assert got == rosmsg.serialize(rosmsg.camera_info_msg(t_ns, K, frame_id=frame))
    other = Intrinsics.from_vfov(640, 480, 45.0)  # a value key: another camera is another message
    assert cdr.camera_info(1, other, frame_id=frame) == rosmsg.serialize(
        rosmsg.camera_info_msg(1, other, frame_id=frame)
    )


@pytest.mark.parametrize("text", ["", "{}", '{"a":1}', "ü-ö 3 bytes €", "x" * 1001])
def test_string_matches_rosbags(text: str) -> None:
    assert cdr.string(text) == rosmsg.serialize(rosmsg.String(data=text))


def test_wrong_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="odometry"):
        cdr.odometry(0, [0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0] * 3, np.eye(3).tolist(), uav_id="u")
    with pytest.raises(ValueError, match="pose"):
        cdr.pose_stamped(0, [0.0] * 3, [0.0] * 3)
    with pytest.raises(ValueError, match="point"):
        cdr.point_stamped(0, [0.0] * 4)


@pytest.mark.parametrize("t_ns", [0, 1_000_000_000, 130_000_000_007])
def test_packed_doubles_give_the_same_messages(t_ns: int) -> None:
    """The writer process's form (little-endian doubles as bytes) packs the bytes the float
    arguments pack, NaN and -0.0 included."""
    import struct

    p, q, v = _values(3), _values(4), _values(3)
    c = np.array(_values(9)).reshape(3, 3).tolist()
    p[1] = float("nan")
    odom = struct.pack("<19d", *p, *q, *c[0], *c[1], *c[2], *v)
    pose = struct.pack("<7d", *p, *q)
    assert cdr.odometry_packed(t_ns, odom, uav_id="uav2") == cdr.odometry(t_ns, p, q, v, c, uav_id="uav2")
    assert cdr.pose_stamped_packed(t_ns, pose) == cdr.pose_stamped(t_ns, p, q)
    assert cdr.tf_message_packed(t_ns, "world", "uav2/base_link", pose) == cdr.tf_message(
        t_ns, "world", "uav2/base_link", p, q
    )
    assert cdr.stamp(t_ns) == cdr.camera_info(t_ns, Intrinsics.from_vfov(16, 12, 60.0), frame_id="c")[:12]
    with pytest.raises(ValueError, match="odometry"):
        cdr.odometry_packed(t_ns, odom[:-8], uav_id="uav2")
    with pytest.raises(ValueError, match="pose"):
        cdr.pose_stamped_packed(t_ns, pose + b"\0" * 8)
    with pytest.raises(ValueError, match="transform"):
        cdr.tf_message_packed(t_ns, "a", "b", pose[:8])
