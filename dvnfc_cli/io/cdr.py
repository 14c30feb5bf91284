"""Byte-exact CDR of the run log's fixed-layout messages, packed without message objects.

The run log writes about 1,500 messages per simulated second; building a rosbags message and
serialising it costs ~40 us each, most of the log writer's time. Every message here has a fixed
layout once its frame names are known (strings of a topic never change), so one
`struct.Struct` per (type, frames) packs it in one call. The bytes are those of
`rosmsg.serialize` of the message `rosmsg`'s builders make (little-endian CDR as rosbag2
writes it: a 4-byte encapsulation header, then every field aligned to its size relative to
the end of that header); tests check them against rosbags for each type.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import cache, lru_cache
from typing import Final

import numpy as np

from dvnfc_cli import records
from dvnfc_cli.io import rosmsg
from dvnfc_cli.records import Estimate, Intrinsics

ENCAPSULATION: Final = b"\x00\x01\x00\x00"
"""CDR little-endian, no options."""
_NS_PER_S: Final = 1_000_000_000


def _cdr_string(text: str) -> bytes:
    """A CDR string (uint32 length counting the NUL, the UTF-8 bytes, NUL) at a 4-aligned offset."""
    data = text.encode()
    return struct.pack("<I", len(data) + 1) + data + b"\x00"


def _pad(offset: int, align: int) -> bytes:
    return b"\x00" * (-offset % align)


def _strings_then_doubles(frames: Sequence[str]) -> bytes:
    """The constant bytes after the stamp: each string 4-aligned, then padding to 8 for doubles.
    Offsets are relative to the end of the encapsulation header; the stamp took 8 bytes."""
    out = b""
    offset = 8
    for f in frames:
        out += _pad(offset, 4)
        offset += len(_pad(offset, 4))
        s = _cdr_string(f)
        out += s
        offset += len(s)
    return out + _pad(offset, 8)


@cache
def _stamped(frames: tuple[str, ...], n_doubles: int) -> tuple[struct.Struct, bytes]:
    """Encapsulation, stamp (int32 sec, uint32 nanosec), the constant strings, n doubles."""
    const = _strings_then_doubles(frames)
    return struct.Struct(f"<4siI{len(const)}s{n_doubles}d"), const


def _pack_stamped(frames: tuple[str, ...], t_ns: int, values: Sequence[float]) -> bytes:
    s, const = _stamped(frames, len(values))
    t = int(t_ns)
    return s.pack(ENCAPSULATION, t // _NS_PER_S, t % _NS_PER_S, const, *values)


_IDENTITY_Q: Final = (0.0, 0.0, 0.0, 1.0)


def cov6_from3(cov3: Sequence[Sequence[float]]) -> tuple[float, ...]:
    """A 3x3 position covariance as the 36 row-major floats of a 6x6 pose covariance."""
    (a, b, c), (d, e, f), (g, h, i) = cov3
    z = (0.0, 0.0, 0.0)
    return (a, b, c, *z, d, e, f, *z, g, h, i, *z, *(0.0,) * 18)


_COV6_FROM3: Final = "3d24x3d24x3d168x"
"""A 3x3 covariance's rows in a 6x6 one: each row's 3 trailing zeros and the last 3 rows as padding."""


@cache
def _odometry_layout(uav_id: str) -> tuple[struct.Struct, bytes]:
    """Odometry's Struct: the stamp, the frame strings, position, quaternion, the 3x3 covariance
    rows in the 6x6 (each row's 3 trailing zeros and the last 3 rows as zero padding), the body
    velocity, then the zero angular twist and twist covariance (zero padding too)."""
    const = _strings_then_doubles((rosmsg.WORLD_FRAME, rosmsg.UavTopics(uav_id).base_frame))
    return struct.Struct(f"<4siI{len(const)}s3d4d{_COV6_FROM3}3d{(3 + 36) * 8}x"), const


def odometry(
    t_ns: int,
    p_world_m: Sequence[float],
    q_xyzw: Sequence[float],
    v_body_mps: Sequence[float],
    cov_p_m2: Sequence[Sequence[float]],
    *,
    uav_id: str,
) -> bytes:
    """= serialize(rosmsg.odometry_msg_body(...)): pose, 6x6 covariance, body twist, zero twist cov."""
    if len(p_world_m) != 3 or len(q_xyzw) != 4 or len(v_body_mps) != 3 or len(cov_p_m2) != 3:
        raise ValueError(f"odometry of {uav_id}: position 3, quaternion 4, velocity 3 and a 3x3 covariance")
    (a, b, c), (d, e, f), (g, h, i) = cov_p_m2  # a row of another length: ValueError too
    s, const = _odometry_layout(uav_id)
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    p, q, v = p_world_m, q_xyzw, v_body_mps
    return s.pack(ENCAPSULATION, sec, nsec, const, *p, *q, a, b, c, d, e, f, g, h, i, *v)


def pose_stamped(t_ns: int, p_world_m: Sequence[float], q_xyzw: Sequence[float]) -> bytes:
    """= serialize(rosmsg.pose_stamped_msg(t_ns, p, q)) in the world frame."""
    if len(p_world_m) != 3 or len(q_xyzw) != 4:
        raise ValueError("pose: position 3 and quaternion 4")
    s, const = _stamped((rosmsg.WORLD_FRAME,), 7)
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return s.pack(ENCAPSULATION, sec, nsec, const, *p_world_m, *q_xyzw)


@cache
def _tf_layout(parent: str, child: str) -> tuple[struct.Struct, bytes]:
    """A TFMessage of one TransformStamped: encapsulation, the sequence's length, the stamp, the
    constant frame strings (each 4-aligned), padding to 8, translation and rotation."""
    offset = 4 + 8  # the sequence length, then the stamp
    const = b""
    for frame in (parent, child):
        pad, s = _pad(offset, 4), _cdr_string(frame)
        const += pad + s
        offset += len(pad) + len(s)
    const += _pad(offset, 8)
    return struct.Struct(f"<4sIiI{len(const)}s7d"), const


def tf_message(t_ns: int, parent: str, child: str, p_m: Sequence[float], q_xyzw: Sequence[float]) -> bytes:
    """= serialize(rosmsg.tf_msg([(parent, child, t_ns, p, q)])): one transform, parent -> child."""
    if len(p_m) != 3 or len(q_xyzw) != 4:
        raise ValueError("transform: translation 3 and quaternion 4")
    s, const = _tf_layout(parent, child)
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return s.pack(ENCAPSULATION, 1, sec, nsec, const, *p_m, *q_xyzw)


# -- the same messages from packed little-endian doubles (CDR's own form; the writer process gets
# them so, without a float object per number)


@cache
def _odometry_packed_layout(uav_id: str) -> tuple[struct.Struct, bytes]:
    """`_odometry_layout` with its doubles as byte strings: position and quaternion, the three
    covariance rows, the body velocity."""
    const = _strings_then_doubles((rosmsg.WORLD_FRAME, rosmsg.UavTopics(uav_id).base_frame))
    return struct.Struct(f"<4siI{len(const)}s56s24s24x24s24x24s168x24s{(3 + 36) * 8}x"), const


def odometry_packed(t_ns: int, doubles: bytes, *, uav_id: str) -> bytes:
    """= odometry(t_ns, p, q, v, cov, uav_id=...) of the 19 packed doubles p (3), q (4), the
    3x3 covariance row by row (9), v (3)."""
    if len(doubles) != 19 * 8:
        raise ValueError(f"odometry of {uav_id}: position 3, quaternion 4, a 3x3 covariance and velocity 3")
    s, const = _odometry_packed_layout(uav_id)
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    d = doubles
    return s.pack(ENCAPSULATION, sec, nsec, const, d[:56], d[56:80], d[80:104], d[104:128], d[128:])


@cache
def _pose_packed_layout() -> tuple[struct.Struct, bytes]:
    const = _strings_then_doubles((rosmsg.WORLD_FRAME,))
    return struct.Struct(f"<4siI{len(const)}s56s"), const


def pose_stamped_packed(t_ns: int, doubles: bytes) -> bytes:
    """= pose_stamped(t_ns, p, q) of the 7 packed doubles p (3), q (4)."""
    if len(doubles) != 7 * 8:
        raise ValueError("pose: position 3 and quaternion 4")
    s, const = _pose_packed_layout()
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return s.pack(ENCAPSULATION, sec, nsec, const, doubles)


@cache
def _tf_packed_layout(parent: str, child: str) -> tuple[struct.Struct, bytes]:
    const = _tf_layout(parent, child)[1]
    return struct.Struct(f"<4sIiI{len(const)}s56s"), const


def tf_message_packed(t_ns: int, parent: str, child: str, doubles: bytes) -> bytes:
    """= tf_message(t_ns, parent, child, p, q) of the 7 packed doubles p (3), q (4)."""
    if len(doubles) != 7 * 8:
        raise ValueError("transform: translation 3 and quaternion 4")
    s, const = _tf_packed_layout(parent, child)
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return s.pack(ENCAPSULATION, 1, sec, nsec, const, doubles)


def point_stamped(t_ns: int, p_world_m: Sequence[float]) -> bytes:
    """= serialize(rosmsg.point_stamped_msg(t_ns, p)) in the world frame."""
    if len(p_world_m) != 3:
        raise ValueError("point: 3 coordinates")
    return _pack_stamped((rosmsg.WORLD_FRAME,), t_ns, p_world_m)


@cache
def _pose_cov_layout() -> tuple[struct.Struct, bytes]:
    const = _strings_then_doubles((rosmsg.WORLD_FRAME,))
    return struct.Struct(f"<4siI{len(const)}s3d4d{_COV6_FROM3}"), const


def pose_cov(t_ns: int, p_world_m: Sequence[float], cov_p_m2: Sequence[Sequence[float]]) -> bytes:
    """= serialize(rosmsg.pose_cov_msg(t_ns, p, cov)): identity orientation, 3x3 in the 6x6."""
    if len(p_world_m) != 3:
        raise ValueError("pose with covariance: 3 coordinates")
    (a, b, c), (d, e, f), (g, h, i) = cov_p_m2
    s, const = _pose_cov_layout()
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return s.pack(ENCAPSULATION, sec, nsec, const, *p_world_m, *_IDENTITY_Q, a, b, c, d, e, f, g, h, i)


_ZERO_COV3: Final = ((0.0, 0.0, 0.0),) * 3


def detection(det: records.Detection) -> tuple[bytes, bytes] | None:
    """= serialize of both `rosmsg.detection_msgs(det)` (point, and point with covariance; zeros
    without one); None when nothing was found."""
    if det.p_world_m is None:
        return None
    p = np.asarray(det.p_world_m, dtype=np.float64).tolist()
    cov = _ZERO_COV3 if det.cov_world_m2 is None else np.asarray(det.cov_world_m2, dtype=np.float64).tolist()
    return point_stamped(det.t_ns, p), pose_cov(det.t_ns, p, cov)


def human_estimate(est: records.Estimate) -> tuple[bytes, bytes]:
    """= serialize of `rosmsg.human_estimate_msg(est)` (x[:3], P[:3, :3]) and of
    `rosmsg.human_estimate_state_msg(est)` (the lossless 7x6 [x; P])."""
    x, P = rosmsg.state_and_cov(est)
    x_list, P_rows = x.tolist(), P.tolist()
    return pose_cov(est.t_ns, x_list[:3], [r[:3] for r in P_rows[:3]]), estimate_state(x_list, P_rows)


@lru_cache(maxsize=1)
def _state_layout() -> bytes:
    """The constant bytes of `/K/human_estimate/state` before its 42 doubles."""
    zero = Estimate(t_ns=0, uav_id="", x=np.zeros(6), P=np.zeros((6, 6)))
    sample = rosmsg.serialize(rosmsg.human_estimate_state_msg(zero))
    return sample[: len(sample) - 42 * 8]


_STATE_DATA: Final = struct.Struct("<42d")


def estimate_state(x: Sequence[float], P_rows: Sequence[Sequence[float]]) -> bytes:
    """= serialize(rosmsg.human_estimate_state_msg(est)): the 7x6 [x; P] Float64MultiArray."""
    values = (*x, *(v for row in P_rows for v in row))
    return _state_layout() + _STATE_DATA.pack(*values)


@lru_cache(maxsize=64)
def _camera_info_tail(key: tuple[int, int, float, float, float, float], frame_id: str) -> bytes:
    w, h, fx, fy, cx, cy = key
    K = Intrinsics(width_px=w, height_px=h, fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy)
    return rosmsg.serialize(rosmsg.camera_info_msg(0, K, frame_id=frame_id))[12:]


_STAMP: Final = struct.Struct("<4siI")


def stamp(t_ns: int) -> bytes:
    """The encapsulation header and a header stamp: the first 12 bytes of a message that starts
    with its std_msgs/Header (camera_info's, which is constant after them)."""
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return _STAMP.pack(ENCAPSULATION, sec, nsec)


def camera_info(t_ns: int, intrinsics: Intrinsics, *, frame_id: str) -> bytes:
    """= serialize(rosmsg.camera_info_msg(...)): the constant message with this stamp."""
    k = intrinsics  # a value key: the writer process gets a new Intrinsics object with every batch
    key = (int(k.width_px), int(k.height_px), float(k.fx_px), float(k.fy_px), float(k.cx_px), float(k.cy_px))
    return stamp(t_ns) + _camera_info_tail(key, frame_id)


def string(text: str) -> bytes:
    """= serialize(std_msgs/String(data=text))."""
    return ENCAPSULATION + _cdr_string(text)


def json(payload: object) -> bytes:
    """= serialize(rosmsg.json_msg(payload)): canonical JSON in a std_msgs/String."""
    return string(rosmsg.dumps_canonical(payload))
