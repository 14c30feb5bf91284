"""ROS 2 message builders, CDR round trips and the inverse converters used by replay."""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np
import pytest

from dvnfc_cli import records
from dvnfc_cli.core.geometry import quat_to_rot
from dvnfc_cli.errors import BagError, ImageError
from dvnfc_cli.io import rosmsg as rm

RNG = np.random.default_rng(11)


def _rt(msg: object) -> Any:
    """message -> CDR bytes -> message."""
    return rm.deserialize(rm.serialize(msg), rm.msgtype_of(msg))


def _spd(n: int) -> np.ndarray:
    a = RNG.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def test_stamp_splits_nanoseconds_and_round_trips_negative_times() -> None:
    s = rm.stamp(12_000_000_345)
    assert (s.sec, s.nanosec) == (12, 345)
    s = rm.stamp(-1)
    assert (s.sec, s.nanosec) == (-1, 999_999_999)
    for t in (0, 1, 999_999_999, 1_700_000_000_123_456_789, -5_000_000_001):
        assert rm.t_ns_of(rm.stamp(t)) == t


def test_point_stamped_cdr_bytes_match_the_wire_layout() -> None:
    # CDR little-endian: encapsulation 00 01 00 00, int32 sec, uint32 nanosec, string as
    # uint32 length (with NUL) + bytes + NUL, then alignment to 8 for the three float64
    msg = rm.point_stamped_msg(3_000_000_007, [1.5, -2.0, 0.25])
    body = struct.pack("<iII", 3, 7, 6) + b"world\x00"
    body += b"\x00" * (-len(body) % 8)
    body += struct.pack("<3d", 1.5, -2.0, 0.25)
    assert rm.serialize(msg) == b"\x00\x01\x00\x00" + body


def test_odometry_round_trip_and_twist_in_body_frame() -> None:
    yaw = math.pi / 2  # body x points along world y
    q = np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    cov = _spd(3)
    odom = records.Odometry(
        t_ns=1_234_567_890_123,
        p_world_m=np.array([1.0, -2.5, 3.25]),
        q_xyzw=q,
        v_world_mps=np.array([1.0, 0.0, 0.5]),
        cov_p_m2=cov,
    )
    msg = rm.odometry_msg(odom, uav_id="uav2")
    assert msg.header.frame_id == "world" and msg.child_frame_id == "uav2/base_link"
    lin = msg.twist.twist.linear
    np.testing.assert_allclose([lin.x, lin.y, lin.z], [0.0, -1.0, 0.5], atol=1e-15)  # REP-105
    c36 = np.asarray(msg.pose.covariance).reshape(6, 6)
    np.testing.assert_array_equal(c36[:3, :3], cov)
    assert not c36[3:, :].any() and not c36[:, 3:].any()
    back = rm.odometry_from_msg(_rt(msg))
    assert back.t_ns == odom.t_ns
    np.testing.assert_array_equal(back.p_world_m, odom.p_world_m)
    np.testing.assert_array_equal(back.q_xyzw, odom.q_xyzw)
    np.testing.assert_array_equal(back.cov_p_m2, cov)
    np.testing.assert_allclose(back.v_world_mps, odom.v_world_mps, atol=1e-15)


def test_odometry_with_zero_quaternion_is_a_bag_error() -> None:
    msg = rm.odometry_msg(
        records.Odometry(0, np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3), np.eye(3)), uav_id="u"
    )
    msg.pose.pose.orientation.w = 0.0
    with pytest.raises(BagError, match="unusable orientation"):
        rm.odometry_from_msg(msg)


def test_pose_stamped_round_trip_exact() -> None:
    p, q = RNG.normal(size=3), RNG.normal(size=4)
    t, p2, q2 = rm.pose_from_msg(_rt(rm.pose_stamped_msg(99, p, q)))
    assert t == 99
    assert p2.tobytes() == p.tobytes() and q2.tobytes() == q.tobytes()


@pytest.mark.parametrize("yaw", [0.0, 0.3, -2.0, math.pi - 1e-9, -math.pi + 1e-9])
def test_desired_pose_yaw_round_trip(yaw: float) -> None:
    d = records.DesiredPose(5, "uav3", np.array([1.0, 2.0, 3.0]), yaw, cost=1.5, iterations=4)
    back = rm.desired_pose_from_msg(_rt(rm.desired_pose_msg(d)), uav_id="uav3")
    assert back.t_ns == 5 and back.uav_id == "uav3"
    np.testing.assert_array_equal(back.p_world_m, d.p_world_m)
    assert abs(math.remainder(back.yaw_rad - yaw, 2 * math.pi)) < 1e-12
    assert math.isnan(back.cost) and back.iterations == 0


def test_detection_messages_round_trip_and_missing_detection_publishes_nothing() -> None:
    none = records.Detection(10, "uav1", None, None, None)
    assert rm.detection_msgs(none) is None
    p, cov = RNG.normal(size=3), _spd(3)
    det = records.Detection(10, "uav1", None, p, cov)
    pair = rm.detection_msgs(det)
    assert pair is not None
    point, cov_msg = pair
    assert rm.msgtype_of(point) == "geometry_msgs/msg/PointStamped"
    assert rm.msgtype_of(cov_msg) == "geometry_msgs/msg/PoseWithCovarianceStamped"
    o = cov_msg.pose.pose.orientation
    assert (o.x, o.y, o.z, o.w) == (0.0, 0.0, 0.0, 1.0)
    back = rm.detection_from_msgs(_rt(point), _rt(cov_msg), uav_id="uav1")
    assert back.found and back.t_ns == 10 and back.blob is None
    assert back.p_world_m is not None and back.cov_world_m2 is not None
    assert back.p_world_m.tobytes() == p.tobytes() and back.cov_world_m2.tobytes() == cov.tobytes()
    only_point = rm.detection_from_msgs(point, None, uav_id="uav1")
    assert only_point.cov_world_m2 is None


def test_detection_covariance_with_other_stamp_is_rejected() -> None:
    p = np.zeros(3)
    with pytest.raises(BagError, match="does not match"):
        rm.detection_from_msgs(rm.point_stamped_msg(1, p), rm.pose_cov_msg(2, p, np.eye(3)), uav_id="u")


def test_human_estimate_pose_and_lossless_state_companion() -> None:
    x, P = RNG.normal(size=6), _spd(6)
    est = records.Estimate(t_ns=4_000_000_001, uav_id="uav2", x=x, P=P)
    pose = rm.human_estimate_msg(est)
    state = rm.human_estimate_state_msg(est)
    assert rm.msgtype_of(state) == "std_msgs/msg/Float64MultiArray"
    assert [(d.label, d.size, d.stride) for d in state.layout.dim] == [("row", 7, 42), ("col", 6, 6)]
    c36 = np.asarray(pose.pose.covariance).reshape(6, 6)
    np.testing.assert_array_equal(c36[:3, :3], P[:3, :3])
    full = rm.estimate_from_msgs(_rt(pose), _rt(state), uav_id="uav2")
    assert full.t_ns == est.t_ns and full.uav_id == "uav2"
    assert full.x.tobytes() == x.tobytes() and full.P.tobytes() == P.tobytes()
    partial = rm.estimate_from_msgs(_rt(pose), None, uav_id="uav2")
    np.testing.assert_array_equal(partial.x, np.r_[x[:3], 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(partial.P[:3, :3], P[:3, :3])
    assert not partial.P[3:, :].any()


def test_estimate_with_wrong_shapes_is_refused() -> None:
    with pytest.raises(ValueError, match=r"x \(6,\) and P \(6, 6\)"):
        rm.human_estimate_msg(records.Estimate(0, "u", np.zeros(3), np.eye(3)))


def test_camera_info_from_intrinsics_and_back() -> None:
    intr = records.Intrinsics.from_vfov(320, 240, 60.0)
    msg = _rt(rm.camera_info_msg(17, intr, frame_id="uav1/camera_optical_frame"))
    assert msg.distortion_model == "plumb_bob" and not np.asarray(msg.d).any() and len(msg.d) == 5
    K = intr.matrix()
    np.testing.assert_array_equal(np.asarray(msg.k).reshape(3, 3), K)
    np.testing.assert_array_equal(np.asarray(msg.p).reshape(3, 4), np.c_[K, np.zeros(3)])
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), np.eye(3))
    back = rm.intrinsics_from_camera_info(msg)
    assert (back.width_px, back.height_px) == (320, 240)
    assert (back.fx_px, back.fy_px, back.cx_px, back.cy_px) == (
        intr.fx_px,
        intr.fy_px,
        intr.cx_px,
        intr.cy_px,
    )


def test_uncalibrated_camera_info_is_an_image_error() -> None:
    msg = rm.camera_info_msg(0, records.Intrinsics(4, 3, 1.0, 1.0, 1.0, 1.0), frame_id="c")
    msg.k = np.zeros(9)
    with pytest.raises(ImageError, match="not a calibrated pinhole"):
        rm.intrinsics_from_camera_info(msg)


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "mono8", "32FC1", "16UC1"])
def test_image_message_round_trip(enc: str) -> None:
    if enc in ("rgb8", "bgr8"):
        src = RNG.integers(0, 256, (6, 9, 3), dtype=np.uint8)
    elif enc == "mono8":
        src = RNG.integers(0, 256, (6, 9), dtype=np.uint8)
    else:
        src = np.round(RNG.uniform(0.2, 30.0, (6, 9)), 3).astype(np.float32)
    msg = rm.image_msg(123, src, enc, frame_id="uav1/camera_optical_frame")
    t, out, enc_out = rm.image_from_msg(_rt(msg))
    assert t == 123 and enc_out == enc
    if enc == "16UC1":
        np.testing.assert_allclose(out, src, atol=5e-4 + 1e-6)
    else:
        np.testing.assert_array_equal(out, src)


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_image_round_trip_and_identical_bytes(fmt: str) -> None:
    yy, xx = np.mgrid[0:24, 0:32]
    src = np.stack([xx * 8, yy * 10, np.full_like(xx, 100)], axis=-1).astype(np.uint8)
    a = rm.compressed_image_msg(5, src, frame_id="c", fmt=fmt, quality=95)
    b = rm.compressed_image_msg(5, src, frame_id="c", fmt=fmt, quality=95)
    assert rm.serialize(a) == rm.serialize(b)
    t, out, enc = rm.image_from_msg(_rt(a))
    assert t == 5 and enc == "rgb8"
    if fmt == "png":
        np.testing.assert_array_equal(out, src)
    else:
        assert float(np.abs(out.astype(float) - src).mean()) < 2.0


def test_teammate_message_json_round_trip_is_bit_exact() -> None:
    est = records.Estimate(t_ns=3, uav_id="uav3", x=RNG.normal(size=6), P=_spd(6))
    tm = records.TeammateMessage(
        received_ns=9,
        estimate=est,
        sender_p_world_m=RNG.normal(size=3),
        sender_desired_world_m=RNG.normal(size=3),
    )
    msg = rm.received_msg(tm)
    assert rm.msgtype_of(msg) == "std_msgs/msg/String"
    payload = json.loads(msg.data)
    assert sorted(payload) == [
        "P",
        "received_ns",
        "sender",
        "sender_desired_world_m",
        "sender_p_world_m",
        "t_ns",
        "x",
    ]
    back = rm.teammate_message_from_msg(_rt(msg))
    assert back.sender_desired_world_m is not None
    assert back.sender_desired_world_m.tobytes() == tm.sender_desired_world_m.tobytes()
    assert back.received_ns == 9 and back.estimate.t_ns == 3 and back.estimate.uav_id == "uav3"
    assert back.estimate.x.tobytes() == est.x.tobytes()
    assert back.estimate.P.tobytes() == est.P.tobytes()
    assert back.sender_p_world_m.tobytes() == tm.sender_p_world_m.tobytes()


@pytest.mark.parametrize("sender", ["uav3", 'q"uote\\back', "ünï €"])
@pytest.mark.parametrize("desired", [True, False])
def test_received_json_is_dumps_canonical_of_the_message(sender: str, desired: bool) -> None:
    """The hand-assembled JSON (with and without its fragment cache, which serves the second
    receiver of an estimate) is exactly dumps_canonical of the message's dict."""
    est = records.Estimate(t_ns=12345, uav_id=sender, x=RNG.normal(size=6) * 1e-7, P=_spd(6))
    cache: rm.ReceivedFragments = {}
    sender_p = RNG.normal(size=3)  # one broadcast: the same for every receiver
    sender_desired = RNG.normal(size=3) if desired else None
    for received_ns in (20_000, 30_000):  # the second one hits the cache
        tm = records.TeammateMessage(
            received_ns=received_ns,
            estimate=est,
            sender_p_world_m=sender_p,
            sender_desired_world_m=sender_desired,
        )
        want = rm.dumps_canonical(
            {
                "sender": sender,
                "t_ns": 12345,
                "received_ns": received_ns,
                "x": est.x,
                "P": est.P,
                "sender_p_world_m": tm.sender_p_world_m,
                "sender_desired_world_m": tm.sender_desired_world_m,
            }
        )
        assert rm.received_json(tm) == want
        assert rm.received_json(tm, cache) == want
    assert len(cache) == 1
    other = records.Estimate(t_ns=12345, uav_id=sender, x=est.x + 1.0, P=est.P)  # same stamp, other values
    tm2 = records.TeammateMessage(received_ns=1, estimate=other, sender_p_world_m=np.zeros(3))
    assert json.loads(rm.received_json(tm2, cache))["x"] == other.x.tolist()
    moved = records.TeammateMessage(received_ns=2, estimate=est, sender_p_world_m=sender_p + 1.0)
    assert json.loads(rm.received_json(moved, cache))["sender_p_world_m"] == (sender_p + 1.0).tolist()
    bad = records.Estimate(t_ns=1, uav_id=sender, x=np.full(6, np.nan), P=est.P)
    with pytest.raises(ValueError, match="non-finite"):
        rm.received_json(
            records.TeammateMessage(received_ns=1, estimate=bad, sender_p_world_m=np.zeros(3)), cache
        )


def test_json_is_canonical_and_refuses_non_finite() -> None:
    a = rm.json_msg({"b": np.float64(0.1), "a": np.arange(3)}).data
    assert a == '{"a":[0,1,2],"b":0.1}'
    with pytest.raises(ValueError, match="non-finite"):
        rm.json_msg({"x": float("nan")})
    ev = rm.event_msg(5, "camera_dropout", uav="uav2", active=True)
    assert rm.json_from_msg(ev) == {"t_ns": 5, "kind": "camera_dropout", "uav": "uav2", "active": True}


def test_malformed_json_and_teammate_payloads_are_bag_errors() -> None:
    with pytest.raises(BagError, match="does not hold JSON"):
        rm.json_from_msg(rm.String(data="{oops"))
    with pytest.raises(BagError, match="not a dvnfc teammate message"):
        rm.teammate_message_from_msg(rm.json_msg({"sender": "u"}))


def test_deserialize_wrong_bytes_is_a_bag_error_naming_the_type() -> None:
    data = rm.serialize(rm.point_stamped_msg(1, [0.0, 0.0, 0.0]))
    with pytest.raises(BagError, match=r"cannot deserialize nav_msgs/msg/Odometry \(\d+ bytes\)"):
        rm.deserialize(data[:12], rm.ODOMETRY)


def test_topics_of_a_uav_follow_the_spec() -> None:
    t = rm.UavTopics("uav1")
    assert t.image_raw == "/uav1/camera/image_raw"
    assert t.image_compressed == "/uav1/camera/image_raw/compressed"
    assert t.depth == "/uav1/camera/depth"
    assert t.camera_info == "/uav1/camera/camera_info"
    assert t.odom == "/uav1/odom"
    assert t.ground_truth_pose == "/uav1/ground_truth/pose"
    assert t.detection == "/uav1/detection"
    assert t.detection_covariance == "/uav1/detection/covariance"
    assert t.human_estimate == "/uav1/human_estimate"
    assert t.desired_pose == "/uav1/desired_pose"
    assert rm.HUMAN_GT_TOPIC == "/human/ground_truth/pose"


def test_compressed_depth_message_is_lossless_for_mm_depth() -> None:
    mm = RNG.integers(0, 65536, (6, 9)).astype(np.uint16)
    mm[0, 0], mm[0, 1] = 0, 65535
    msg = rm.compressed_depth_msg(8, mm, frame_id="uav1/camera_optical_frame")
    assert msg.format == "16UC1; compressedDepth png"
    t, out, enc = rm.image_from_msg(_rt(msg))
    assert t == 8 and enc == "16UC1"
    np.testing.assert_array_equal(out, mm.astype(np.float32) / np.float32(1000.0))
    assert rm.UavTopics("uav1").depth_compressed == "/uav1/camera/depth/compressedDepth"


def test_odometry_as_logged_is_the_message_round_trip_bit_for_bit() -> None:
    """The closed loop skips building the message: what it feeds the stack must still be exactly
    what a replay of /K/odom decodes."""
    rng = np.random.default_rng(11)
    for k in range(200):
        q = rng.normal(size=4) * (10.0 ** rng.uniform(-3, 3))  # unnormalised on purpose
        odom = records.Odometry(
            t_ns=int(rng.integers(0, 10**12)),
            p_world_m=rng.normal(size=3) * 50.0,
            q_xyzw=q,
            v_world_mps=rng.normal(size=3) * 3.0,
            cov_p_m2=np.diag(rng.uniform(1e-4, 1.0, 3)),
        )
        msg = rm.odometry_msg(odom, uav_id="uav1")
        want = rm.odometry_from_msg(msg)
        got, v_body, R_world_body = rm.odometry_as_logged(odom)
        assert got.t_ns == want.t_ns
        assert np.array_equal(R_world_body, quat_to_rot(want.q_xyzw))
        for name in ("p_world_m", "q_xyzw", "v_world_mps", "cov_p_m2"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), (k, name)
        lin = msg.twist.twist.linear
        assert v_body.tolist() == [lin.x, lin.y, lin.z]
        # and the log's message built from the logged fields is the same bytes
        again = rm.odometry_msg_body(got.t_ns, got.p_world_m, got.q_xyzw, v_body, got.cov_p_m2, uav_id="uav1")
        assert rm.serialize(again) == rm.serialize(msg)


def test_floats_json_is_dumps_canonical() -> None:
    rng = np.random.default_rng(3)
    cases = [
        rng.normal(size=6) * 10.0 ** rng.integers(-300, 300, 6),
        rng.normal(size=(6, 6)),
        np.array([-0.0, 0.0, 5e-324, 1e308, 1.0, 0.1]),
        np.zeros((0,)),
        np.zeros((2, 0)),
        np.arange(4.0).reshape(2, 2).T,  # not contiguous
        np.array([1e16, 1e-5, 1e-4, 1e22, 123456789012345680.0, -2.5e-7, 9007199254740993.0]),
        np.arange(3, dtype=np.float32) / 3,  # not float64: dumps_canonical's way
        np.arange(3),
    ]
    for a in cases:
        assert rm.floats_json(a) == rm.dumps_canonical(a)
    for bad in (np.array([1.0, np.nan]), np.array([[np.inf]]), np.array([-np.inf])):
        with pytest.raises(ValueError, match="non-finite"):
            rm.floats_json(bad)


@pytest.mark.parametrize("desired", [True, False])
def test_received_json_parts_of_plain_floats_are_those_of_the_message(desired: bool) -> None:
    """The writer process's way (the floats of the packed arrays, the sender as JSON) gives the
    text of received_json around received_ns; a non-finite number gives None."""
    est = records.Estimate(t_ns=77, uav_id='u"2', x=RNG.normal(size=6) * 1e-9, P=_spd(6))
    est.P[0, 1] = -0.0
    sender_p = RNG.normal(size=3) * 1e20
    sender_desired = RNG.normal(size=3) if desired else None
    tm = records.TeammateMessage(4242, est, sender_p, sender_desired)
    parts = rm.received_json_parts_of_lists(
        rm.dumps_canonical(est.uav_id),
        est.t_ns,
        est.x.tolist(),
        est.P.tolist(),
        sender_p.tolist(),
        None if sender_desired is None else sender_desired.tolist(),
    )
    assert parts == rm.received_json_parts(tm)
    assert parts is not None and f"{parts[0]}4242{parts[1]}" == rm.received_json(tm)
    nan_x = [float("nan"), *est.x.tolist()[1:]]
    assert rm.received_json_parts_of_lists("1", 1, nan_x, est.P.tolist(), [0.0] * 3, None) is None


def test_camera_info_of_a_binning_and_cropping_camera_gives_its_images_intrinsics() -> None:
    """K is for the full 640x480 sensor (REP 104): with 2x2 binning the images are 320x240 and
    fx, cx halve; with a 320x240 ROI at (100, 50) the principal point moves by the offset. The
    size mismatch sent the replay to the configured pinhole model instead."""
    import dataclasses

    full = records.Intrinsics(640, 480, 400.0, 410.0, 319.5, 239.5)
    msg = rm.camera_info_msg(0, full, frame_id="cam")

    def of(m: Any) -> tuple[float, ...]:
        return dataclasses.astuple(rm.intrinsics_from_camera_info(m))

    assert of(msg) == dataclasses.astuple(full)
    assert of(dataclasses.replace(msg, binning_x=2, binning_y=2)) == (320, 240, 200.0, 205.0, 159.75, 119.75)
    roi = dataclasses.replace(msg.roi, x_offset=100, y_offset=50, width=320, height=240)
    assert of(dataclasses.replace(msg, roi=roi)) == (320, 240, 400.0, 410.0, 219.5, 189.5)
    both = dataclasses.replace(msg, roi=roi, binning_x=2, binning_y=2)
    assert of(both) == (160, 120, 200.0, 205.0, 109.75, 94.75)
