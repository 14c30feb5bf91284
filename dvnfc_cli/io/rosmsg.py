"""ROS 2 messages of the run log: builders from dvnfc records, CDR (de)serialisation, inverses.

Everything is standard ROS 2 Humble types from `rosbags.typesys` (so Foxglove, evo and rosbags
read the log without custom definitions). Choices the SPEC leaves open:

- Stamps: `header.stamp` = t_ns (sec = floor(t_ns / 1e9), nanosec = the rest); the MCAP log
  time of a message is the same t_ns.
- Frames: world quantities in `world` (ENU); a UAV's body `K/base_link`; its camera
  `K/camera_optical_frame` (z forward, x right, y down).
- `/K/odom` (nav_msgs/Odometry): pose in `world`, child `K/base_link`; the twist is in the
  child (body) frame as REP-105 says (the world velocity is rotated by the pose's q^-1);
  pose covariance = cov_p_m2 in the position block, zeros elsewhere (zeros = not provided).
- `/K/detection` (geometry_msgs/PointStamped) + `/K/detection/covariance`
  (geometry_msgs/PoseWithCovarianceStamped: same point, identity orientation, covariance =
  cov_world_m2 in the position block, zeros elsewhere) so Foxglove draws the ellipsoid.
  A frame without a detection publishes nothing on either topic.
- `/K/human_estimate` (PoseWithCovarianceStamped): position x[:3], identity orientation,
  P[:3,:3] in the position block. `/K/human_estimate/state` (std_msgs/Float64MultiArray) is
  the lossless companion: a 7 x 6 row-major matrix, row 0 = x, rows 1..6 = P (layout dims
  `row` 7 / stride 42 and `col` 6 / stride 6); it has no header: its stamp is the MCAP log
  time, equal to the PoseWithCovarianceStamped's stamp on `/K/human_estimate`.
- `/K/desired_pose`, `/K/ground_truth/pose`, `/human/ground_truth/pose`: PoseStamped in `world`.
- dvnfc's internal streams are canonical JSON (sorted keys, lossless float repr) in
  std_msgs/String: `/K/received` (a TeammateMessage as it reached K), `/dvnfc/events`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.stores import ros2_humble as _h

from dvnfc_cli import records
from dvnfc_cli.core.geometry import all_finite, norm, quat_to_rot, yaw_of
from dvnfc_cli.errors import BagError, ImageError
from dvnfc_cli.io import images

FloatArray = NDArray[np.float64]

Time = _h.builtin_interfaces__msg__Time
Point = _h.geometry_msgs__msg__Point
PointStamped = _h.geometry_msgs__msg__PointStamped
Pose = _h.geometry_msgs__msg__Pose
PoseStamped = _h.geometry_msgs__msg__PoseStamped
PoseWithCovariance = _h.geometry_msgs__msg__PoseWithCovariance
PoseWithCovarianceStamped = _h.geometry_msgs__msg__PoseWithCovarianceStamped
TransformStamped = _h.geometry_msgs__msg__TransformStamped
Transform = _h.geometry_msgs__msg__Transform
Quaternion = _h.geometry_msgs__msg__Quaternion
Twist = _h.geometry_msgs__msg__Twist
TwistWithCovariance = _h.geometry_msgs__msg__TwistWithCovariance
Vector3 = _h.geometry_msgs__msg__Vector3
OdometryMsg = _h.nav_msgs__msg__Odometry
CameraInfo = _h.sensor_msgs__msg__CameraInfo
CompressedImage = _h.sensor_msgs__msg__CompressedImage
Image = _h.sensor_msgs__msg__Image
RegionOfInterest = _h.sensor_msgs__msg__RegionOfInterest
Float64MultiArray = _h.std_msgs__msg__Float64MultiArray
Header = _h.std_msgs__msg__Header
MultiArrayDimension = _h.std_msgs__msg__MultiArrayDimension
MultiArrayLayout = _h.std_msgs__msg__MultiArrayLayout
String = _h.std_msgs__msg__String

TYPESTORE: Final = get_typestore(Stores.ROS2_HUMBLE)
"""The one typestore of the run log (ROS 2 Humble standard messages)."""

WORLD_FRAME: Final = "world"
HUMAN_GT_TOPIC: Final = "/human/ground_truth/pose"
EVENTS_TOPIC: Final = "/dvnfc/events"
TF_TOPIC: Final = "/tf"
TF_STATIC_TOPIC: Final = "/tf_static"
TF_MESSAGE: Final = "tf2_msgs/msg/TFMessage"

ODOMETRY: Final = OdometryMsg.__msgtype__
POSE_STAMPED: Final = PoseStamped.__msgtype__
POINT_STAMPED: Final = PointStamped.__msgtype__
POSE_COV_STAMPED: Final = PoseWithCovarianceStamped.__msgtype__
TRANSFORM_STAMPED: Final = TransformStamped.__msgtype__
"""A motion-capture pose stream's type (vicon_bridge publishes one topic of these per body)."""
FLOAT64_MULTI_ARRAY: Final = Float64MultiArray.__msgtype__
CAMERA_INFO: Final = CameraInfo.__msgtype__
IMAGE: Final = Image.__msgtype__
COMPRESSED_IMAGE: Final = CompressedImage.__msgtype__
STRING: Final = String.__msgtype__

_ZERO_VEC: Final = np.zeros(3)


@dataclass(frozen=True)
class UavTopics:
    """The topic names of one UAV `K` (SPEC "Topics in run.mcap"), each made once."""

    uav_id: str

    def _t(self, suffix: str) -> str:
        return f"/{self.uav_id}/{suffix}"

    @cached_property
    def image_raw(self) -> str:
        return self._t("camera/image_raw")

    @cached_property
    def image_compressed(self) -> str:
        return self._t("camera/image_raw/compressed")

    @cached_property
    def depth(self) -> str:
        return self._t("camera/depth")

    @cached_property
    def depth_compressed(self) -> str:
        """image_transport's name for compressedDepth of `depth` (a CompressedImage)."""
        return self._t("camera/depth/compressedDepth")

    @cached_property
    def camera_info(self) -> str:
        return self._t("camera/camera_info")

    @cached_property
    def odom(self) -> str:
        return self._t("odom")

    @cached_property
    def ground_truth_pose(self) -> str:
        return self._t("ground_truth/pose")

    @cached_property
    def detection(self) -> str:
        return self._t("detection")

    @cached_property
    def detection_covariance(self) -> str:
        return self._t("detection/covariance")

    @cached_property
    def human_estimate(self) -> str:
        return self._t("human_estimate")

    @cached_property
    def human_estimate_state(self) -> str:
        return self._t("human_estimate/state")

    @cached_property
    def desired_pose(self) -> str:
        return self._t("desired_pose")

    @cached_property
    def received(self) -> str:
        return self._t("received")

    @cached_property
    def base_frame(self) -> str:
        return f"{self.uav_id}/base_link"

    @cached_property
    def camera_frame(self) -> str:
        return f"{self.uav_id}/camera_optical_frame"


# ------------------------------------------------------------------ serialisation


def msgtype_of(msg: object) -> str:
    """`sensor_msgs/msg/Image` etc. of a rosbags message object."""
    name = getattr(msg, "__msgtype__", None)
    if not isinstance(name, str):
        raise TypeError(f"{type(msg).__name__} is not a rosbags message")
    return name


def serialize(msg: object) -> bytes:
    """Message -> CDR bytes (little-endian, as rosbag2 writes)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype_of(msg)))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """CDR bytes -> message; BagError if the bytes do not hold a `msgtype`."""
    try:
        return TYPESTORE.deserialize_cdr(data, msgtype)
    except (SerdeError, KeyError, ValueError, IndexError, AssertionError) as err:
        raise BagError(f"cannot deserialize {msgtype} ({len(data)} bytes): {err}") from err


def msgdef(msgtype: str) -> str:
    """The ros2msg definition text (with its dependencies) that MCAP schemas carry."""
    return TYPESTORE.generate_msgdef(msgtype, ros_version=2)[0]


# ------------------------------------------------------------------ small pieces


def stamp(t_ns: int) -> Time:
    t = int(t_ns)
    return Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)


def t_ns_of(time: Any) -> int:
    """builtin_interfaces/Time (or a header) -> integer nanoseconds."""
    t = getattr(time, "stamp", time)
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(t_ns: int, frame_id: str) -> Header:
    return Header(stamp=stamp(t_ns), frame_id=frame_id)


def _vec3(v: Any, what: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{what} must have 3 elements, got shape {np.shape(v)}")
    return a


def _point(p: Any) -> Point:
    x, y, z = (float(c) for c in _vec3(p, "position"))
    return Point(x=x, y=y, z=z)


def _quat(q: Any) -> Quaternion:
    a = np.asarray(q, dtype=np.float64).reshape(-1)
    if a.shape != (4,):
        raise ValueError(f"quaternion must have 4 elements [x y z w], got shape {np.shape(q)}")
    return Quaternion(x=float(a[0]), y=float(a[1]), z=float(a[2]), w=float(a[3]))


def _identity() -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _p_of(point: Any) -> FloatArray:
    return np.array([float(point.x), float(point.y), float(point.z)])


def _q_of(q: Any) -> FloatArray:
    return np.array([float(q.x), float(q.y), float(q.z), float(q.w)])


def _mat3(m: Any, what: str) -> NDArray[np.float64]:
    """A 3x3 float64 copy of `m`; ValueError naming `what` otherwise."""
    c = np.array(m, dtype=np.float64)
    if c.shape != (3, 3):
        raise ValueError(f"{what} must be 3x3, got shape {c.shape}")
    return c


def _cov6(cov3: Any, what: str) -> NDArray[np.float64]:
    out = np.zeros((6, 6))
    out[:3, :3] = _mat3(cov3, what)
    return out.reshape(36)


def _cov3_of(cov36: Any) -> FloatArray:
    return np.asarray(cov36, dtype=np.float64).reshape(6, 6)[:3, :3].copy()


# ------------------------------------------------------------------ odometry and poses


def _check_orientation(q: FloatArray, t_ns: int) -> None:
    if not all_finite(q) or norm(q) < 1e-9:
        raise BagError(f"odometry at t={t_ns} ns has an unusable orientation {q.tolist()}")


def _body_velocity(R_world_body: FloatArray, v_world_mps: Any) -> FloatArray:
    """The twist of nav_msgs/Odometry: the world velocity in the body (child) frame."""
    v: FloatArray = R_world_body.T @ _vec3(v_world_mps, "v_world_mps")
    return v


def body_velocity_mps(odom: records.Odometry) -> FloatArray:
    """The body-frame velocity that `odometry_msg(odom)` carries."""
    return _body_velocity(quat_to_rot(np.asarray(odom.q_xyzw, dtype=np.float64)), odom.v_world_mps)


def odometry_msg(odom: records.Odometry, *, uav_id: str) -> OdometryMsg:
    """records.Odometry -> nav_msgs/Odometry (twist in the body frame, REP-105)."""
    v_body = body_velocity_mps(odom)
    return odometry_msg_body(odom.t_ns, odom.p_world_m, odom.q_xyzw, v_body, odom.cov_p_m2, uav_id=uav_id)


def odometry_msg_body(
    t_ns: int, p_world_m: Any, q_xyzw: Any, v_body_mps: Any, cov_p_m2: Any, *, uav_id: str
) -> OdometryMsg:
    """nav_msgs/Odometry from the fields it carries (the twist already in the body frame)."""
    v_body = _vec3(v_body_mps, "v_body_mps")
    return OdometryMsg(
        header=header(t_ns, WORLD_FRAME),
        child_frame_id=UavTopics(uav_id).base_frame,
        pose=PoseWithCovariance(
            pose=Pose(position=_point(p_world_m), orientation=_quat(q_xyzw)),
            covariance=_cov6(cov_p_m2, "cov_p_m2"),
        ),
        twist=TwistWithCovariance(
            twist=Twist(
                linear=Vector3(x=float(v_body[0]), y=float(v_body[1]), z=float(v_body[2])),
                angular=Vector3(x=0.0, y=0.0, z=0.0),
            ),
            covariance=np.zeros(36),
        ),
    )


def odometry_as_logged(odom: records.Odometry) -> tuple[records.Odometry, FloatArray, FloatArray]:
    """`odometry_from_msg(odometry_msg(odom))` without building the message (the closed loop
    calls it every control tick), the body-frame velocity that message carries, and the
    rotation matrix of its orientation.

    Bit for bit the same numbers: the same rotation of the same floats both ways (a test checks
    it against the message round trip).
    """
    q = np.array(odom.q_xyzw, dtype=np.float64).reshape(4)  # the floats the message holds
    _check_orientation(q, odom.t_ns)  # where odometry_from_msg would refuse it
    R_world_body = quat_to_rot(q)
    v_child = _body_velocity(R_world_body, odom.v_world_mps)
    logged = records.Odometry(
        t_ns=int(odom.t_ns),
        p_world_m=_vec3(odom.p_world_m, "position").copy(),
        q_xyzw=q,
        v_world_mps=R_world_body @ v_child,
        cov_p_m2=_mat3(odom.cov_p_m2, "cov_p_m2"),
    )
    return logged, v_child, R_world_body


def odometry_from_msg(msg: Any) -> records.Odometry:
    """nav_msgs/Odometry -> records.Odometry (twist rotated from the child frame to the world)."""
    q = _q_of(msg.pose.pose.orientation)
    _check_orientation(q, t_ns_of(msg.header))
    lin = msg.twist.twist.linear
    v_child = np.array([float(lin.x), float(lin.y), float(lin.z)])
    return records.Odometry(
        t_ns=t_ns_of(msg.header),
        p_world_m=_p_of(msg.pose.pose.position),
        q_xyzw=q,
        v_world_mps=quat_to_rot(q) @ v_child,
        cov_p_m2=_cov3_of(msg.pose.covariance),
    )


def pose_stamped_msg(t_ns: int, p_world_m: Any, q_xyzw: Any, *, frame_id: str = WORLD_FRAME) -> PoseStamped:
    return PoseStamped(
        header=header(t_ns, frame_id), pose=Pose(position=_point(p_world_m), orientation=_quat(q_xyzw))
    )


def pose_from_msg(msg: Any) -> tuple[int, FloatArray, FloatArray]:
    """geometry_msgs/PoseStamped -> (t_ns, p_world_m, q_xyzw)."""
    return t_ns_of(msg.header), _p_of(msg.pose.position), _q_of(msg.pose.orientation)


def desired_pose_msg(desired: records.DesiredPose) -> PoseStamped:
    """records.DesiredPose -> PoseStamped (yaw as a z rotation; cost and iterations go elsewhere)."""
    half = 0.5 * float(desired.yaw_rad)
    return pose_stamped_msg(desired.t_ns, desired.p_world_m, [0.0, 0.0, math.sin(half), math.cos(half)])


def desired_pose_from_msg(msg: Any, *, uav_id: str) -> records.DesiredPose:
    """PoseStamped -> records.DesiredPose; `cost` is NaN and `iterations` 0 (not in the message)."""
    t_ns, p, q = pose_from_msg(msg)
    return records.DesiredPose(
        t_ns=t_ns, uav_id=uav_id, p_world_m=p, yaw_rad=yaw_of(quat_to_rot(q)), cost=math.nan, iterations=0
    )


# ------------------------------------------------------------------ detection and estimates


def point_stamped_msg(t_ns: int, p_world_m: Any, *, frame_id: str = WORLD_FRAME) -> PointStamped:
    return PointStamped(header=header(t_ns, frame_id), point=_point(p_world_m))


def point_from_msg(msg: Any) -> tuple[int, FloatArray]:
    return t_ns_of(msg.header), _p_of(msg.point)


def pose_cov_msg(
    t_ns: int, p_world_m: Any, cov_p_m2: Any, *, frame_id: str = WORLD_FRAME
) -> PoseWithCovarianceStamped:
    """Point with 3x3 covariance as PoseWithCovarianceStamped (identity orientation)."""
    return PoseWithCovarianceStamped(
        header=header(t_ns, frame_id),
        pose=PoseWithCovariance(
            pose=Pose(position=_point(p_world_m), orientation=_identity()),
            covariance=_cov6(cov_p_m2, "covariance"),
        ),
    )


def pose_cov_from_msg(msg: Any) -> tuple[int, FloatArray, FloatArray]:
    """PoseWithCovarianceStamped -> (t_ns, p_world_m, 3x3 position covariance)."""
    return t_ns_of(msg.header), _p_of(msg.pose.pose.position), _cov3_of(msg.pose.covariance)


def detection_msgs(det: records.Detection) -> tuple[PointStamped, PoseWithCovarianceStamped] | None:
    """Detection -> (`/K/detection`, `/K/detection/covariance`) messages; None when not found."""
    if det.p_world_m is None:
        return None
    cov = det.cov_world_m2 if det.cov_world_m2 is not None else np.zeros((3, 3))
    return point_stamped_msg(det.t_ns, det.p_world_m), pose_cov_msg(det.t_ns, det.p_world_m, cov)


def detection_from_msgs(point: Any, covariance: Any | None, *, uav_id: str) -> records.Detection:
    """The two detection messages (covariance may be missing) -> records.Detection without blob."""
    t_ns, p = point_from_msg(point)
    cov = None
    if covariance is not None:
        t_cov, _, cov = pose_cov_from_msg(covariance)
        if t_cov != t_ns:
            raise BagError(f"detection covariance stamp {t_cov} ns does not match the detection's {t_ns} ns")
    return records.Detection(t_ns=t_ns, uav_id=uav_id, blob=None, p_world_m=p, cov_world_m2=cov)


def state_and_cov(est: records.Estimate) -> tuple[FloatArray, FloatArray]:
    x = np.asarray(est.x, dtype=np.float64).reshape(-1)
    P = np.asarray(est.P, dtype=np.float64)
    if x.shape != (6,) or P.shape != (6, 6):
        raise ValueError(f"estimate needs x (6,) and P (6, 6), got {x.shape} and {P.shape}")
    return x, P


def human_estimate_msg(est: records.Estimate) -> PoseWithCovarianceStamped:
    """Estimate -> `/K/human_estimate`: position x[:3], covariance P[:3, :3]."""
    x, P = state_and_cov(est)
    return pose_cov_msg(est.t_ns, x[:3], P[:3, :3])


def human_estimate_state_msg(est: records.Estimate) -> Float64MultiArray:
    """Estimate -> `/K/human_estimate/state`: 7x6 row-major [x; P] (lossless companion)."""
    x, P = state_and_cov(est)
    return Float64MultiArray(
        layout=MultiArrayLayout(
            dim=[
                MultiArrayDimension(label="row", size=7, stride=42),
                MultiArrayDimension(label="col", size=6, stride=6),
            ],
            data_offset=0,
        ),
        data=np.concatenate([x, P.reshape(36)]),
    )


def estimate_from_msgs(pose_cov: Any, state: Any | None = None, *, uav_id: str) -> records.Estimate:
    """`/K/human_estimate` (+ its `/state` companion) -> records.Estimate.

    With the companion, x and P are exact. Without it (a foreign bag), velocity is 0 and P
    holds only the position block (zeros elsewhere).
    """
    t_ns, p, cov = pose_cov_from_msg(pose_cov)
    if state is None:
        P = np.zeros((6, 6))
        P[:3, :3] = cov
        return records.Estimate(t_ns=t_ns, uav_id=uav_id, x=np.concatenate([p, _ZERO_VEC]), P=P)
    data = np.asarray(state.data, dtype=np.float64).reshape(-1)
    if data.size != 42:
        raise BagError(f"human_estimate/state at t={t_ns} ns has {data.size} values, expected 42 (7x6)")
    return records.Estimate(t_ns=t_ns, uav_id=uav_id, x=data[:6].copy(), P=data[6:].reshape(6, 6).copy())


# ------------------------------------------------------------------ camera


def camera_info_msg(t_ns: int, intrinsics: records.Intrinsics, *, frame_id: str) -> CameraInfo:
    """Intrinsics -> CameraInfo (plumb_bob, zero distortion, R = I, P = [K | 0])."""
    K = intrinsics.matrix()
    P = np.zeros((3, 4))
    P[:, :3] = K
    return CameraInfo(
        header=header(t_ns, frame_id),
        height=int(intrinsics.height_px),
        width=int(intrinsics.width_px),
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=K.reshape(9),
        r=np.eye(3).reshape(9),
        p=P.reshape(12),
        binning_x=0,
        binning_y=0,
        roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def intrinsics_from_camera_info(msg: Any) -> records.Intrinsics:
    """CameraInfo -> Intrinsics of the images it describes (ImageError if K is unset or the size
    is zero).

    K is stated for the full sensor (REP 104); the images of a camera that crops (`roi` with a
    size) and bins (`binning_x`, `binning_y` > 1) are smaller: the principal point moves by the
    ROI's offset, then K's first two rows and the size are divided by the binning, as ROS's
    image_geometry does. Distortion is not applied: dvnfc assumes rectified images; check
    `msg.d` if that matters.
    """
    K = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=np.float64).reshape(-1)
    width, height = int(msg.width), int(msg.height)
    if K.size != 9 or K[0] <= 0 or K[4] <= 0 or not all_finite(K):
        raise ImageError(f"camera_info K {K.tolist()} is not a calibrated pinhole matrix")
    if width <= 0 or height <= 0:
        raise ImageError(f"camera_info size {width}x{height} is empty")
    fx, fy, cx, cy = float(K[0]), float(K[4]), float(K[2]), float(K[5])
    roi = getattr(msg, "roi", None)
    if roi is not None and int(roi.width) > 0 and int(roi.height) > 0:
        cx -= int(roi.x_offset)
        cy -= int(roi.y_offset)
        width, height = int(roi.width), int(roi.height)
    bx, by = max(1, int(getattr(msg, "binning_x", 0))), max(1, int(getattr(msg, "binning_y", 0)))
    return records.Intrinsics(width // bx, height // by, fx / bx, fy / by, cx / bx, cy / by)


def image_msg(t_ns: int, array: Any, encoding: str, *, frame_id: str) -> Image:
    """Array -> sensor_msgs/Image (see images.encode_image for dtypes; 16UC1 takes metres)."""
    f = images.encode_image(array, encoding)
    return Image(
        header=header(t_ns, frame_id),
        height=f.height,
        width=f.width,
        encoding=f.encoding,
        is_bigendian=f.is_bigendian,
        step=f.step,
        data=f.data,
    )


def compressed_image_msg(
    t_ns: int,
    array: Any,
    *,
    frame_id: str,
    fmt: str = "png",
    encoding: str = "rgb8",
    quality: int = images.JPEG_QUALITY_DEFAULT,
) -> CompressedImage:
    """Array -> sensor_msgs/CompressedImage (png or jpeg via cv2.imencode; deterministic)."""
    format_str, data = images.encode_compressed(array, fmt, encoding=encoding, quality=quality)
    return compressed_image_msg_of(t_ns, format_str, data, frame_id=frame_id)


def compressed_image_msg_of(t_ns: int, format_str: str, data: bytes, *, frame_id: str) -> CompressedImage:
    """sensor_msgs/CompressedImage of already encoded bytes (`images.encode_compressed`'s pair)."""
    return CompressedImage(
        header=header(t_ns, frame_id), format=format_str, data=np.frombuffer(data, dtype=np.uint8).copy()
    )


def compressed_depth_msg(
    t_ns: int,
    depth: Any,
    *,
    frame_id: str,
    encoding: str = "16UC1",
    method: str = "png",
    depth_max_m: float = 65.535,
) -> CompressedImage:
    """Depth (uint16 mm or float metres, 0 = invalid) -> CompressedImage in the
    compressed_depth_image_transport format (`"16UC1; compressedDepth png"`, 12-byte header).

    image_transport publishes it on `<depth topic>/compressedDepth` (UavTopics.depth_compressed);
    16UC1 png is lossless for mm depth up to `depth_max_m` (beyond reads as 0).
    """
    format_str, data = images.encode_compressed_depth(
        depth, encoding=encoding, method=method, depth_max_m=depth_max_m
    )
    return CompressedImage(
        header=header(t_ns, frame_id), format=format_str, data=np.frombuffer(data, dtype=np.uint8).copy()
    )


def image_from_msg(
    msg: Any, *, on_warning: Callable[[str], None] | None = None
) -> tuple[int, NDArray[Any], str]:
    """Image or CompressedImage -> (t_ns, array, encoding) via images.decode_*; a decoder's
    complaint about a compressed image that still decodes goes to `on_warning`."""
    if hasattr(msg, "format"):
        array, encoding = images.decode_compressed_msg(msg, on_warning=on_warning)
    else:
        array, encoding = images.decode_image_msg(msg)
    return t_ns_of(msg.header), array, encoding


# ------------------------------------------------------------------ JSON streams


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()  # nested lists of Python scalars already
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


def dumps_canonical(payload: Any) -> str:
    """Canonical JSON: sorted keys, no spaces, floats as repr (lossless), NaN/inf refused."""
    try:
        return json.dumps(_jsonable(payload), sort_keys=True, separators=(",", ":"), allow_nan=False)
    except ValueError as err:
        raise ValueError(f"JSON payload has a non-finite number: {err}") from err


def floats_json(a: FloatArray) -> str:
    """`dumps_canonical` of a 1-D or 2-D float64 array, without json's per-element dispatch
    (the run log writes an estimate's x and P into every /K/received message).

    A list's repr writes each float as json does (float.__repr__) with ", " between items;
    finite floats have no space and no "n" in their repr (nan and inf do), so dropping the
    spaces gives json's text, and an "n" sends the array to dumps_canonical and its error."""
    text = _floats_list_json(a.tolist()) if a.dtype == np.float64 and a.ndim in (1, 2) else None
    return dumps_canonical(a) if text is None else text  # its way, and its error for NaN/inf


def json_msg(payload: Any) -> String:
    """Any JSON-able payload (numpy arrays allowed) -> std_msgs/String."""
    return String(data=dumps_canonical(payload))


def json_from_msg(msg: Any) -> Any:
    try:
        return json.loads(str(msg.data))
    except json.JSONDecodeError as err:
        raise BagError(f"std_msgs/String does not hold JSON: {err}") from err


def received_msg(message: records.TeammateMessage) -> String:
    """TeammateMessage as it reached this UAV -> `/K/received` (log it at `received_ns`)."""
    return String(data=received_json(message))


ReceivedFragments = dict[tuple[str, int, bytes, bytes, bytes, bytes | None], tuple[str, str]]
"""`received_json`'s cache: the JSON around received_ns of a broadcast (sender, stamp, x, P,
the sender's position and intent), by those values."""
_FRAGMENTS_KEPT = 32


def received_json(message: records.TeammateMessage, fragments: ReceivedFragments | None = None) -> str:
    """The canonical JSON text of `received_msg`: the keys sorted, as dumps_canonical writes.

    A broadcast reaches every teammate, so the run log gets the same estimate, position and
    intent once per receiver; with a `fragments` cache their JSON (most of the cost: float repr)
    is made once and only received_ns differs.
    """
    est = message.estimate
    x, P = state_and_cov(est)
    sender_p = _vec3(message.sender_p_world_m, "sender_p_world_m")
    desired = message.sender_desired_world_m
    desired_v = None if desired is None else _vec3(desired, "sender_desired_world_m")
    key = (
        str(est.uav_id),
        int(est.t_ns),
        x.tobytes(),
        P.tobytes(),
        sender_p.tobytes(),
        None if desired_v is None else desired_v.tobytes(),
    )
    frag = fragments.get(key) if fragments is not None else None
    if frag is None:
        frag = _received_fragments(key[0], key[1], x, P, sender_p, desired_v)
        if fragments is not None:
            if len(fragments) >= _FRAGMENTS_KEPT:
                fragments.clear()
            fragments[key] = frag
    return f"{frag[0]}{int(message.received_ns)}{frag[1]}"


def received_json_parts(message: records.TeammateMessage) -> tuple[str, str]:
    """`received_json(message)` around its received_ns: (text before, text after)."""
    x, P = state_and_cov(message.estimate)
    sender_p = _vec3(message.sender_p_world_m, "sender_p_world_m")
    desired = message.sender_desired_world_m
    desired_v = None if desired is None else _vec3(desired, "sender_desired_world_m")
    return _received_fragments(
        str(message.estimate.uav_id), int(message.estimate.t_ns), x, P, sender_p, desired_v
    )


def _received_fragments(
    sender: str, t_ns: int, x: FloatArray, P: FloatArray, sender_p: FloatArray, desired_v: FloatArray | None
) -> tuple[str, str]:
    return _received_text(
        dumps_canonical(sender),
        t_ns,
        floats_json(P),
        floats_json(x),
        floats_json(sender_p),
        "null" if desired_v is None else floats_json(desired_v),
    )


def _received_text(
    sender_json: str, t_ns: int, P_json: str, x_json: str, sender_p_json: str, desired_json: str
) -> tuple[str, str]:
    return (
        f'{{"P":{P_json},"received_ns":',
        f',"sender":{sender_json},"sender_desired_world_m":{desired_json},'
        f'"sender_p_world_m":{sender_p_json},"t_ns":{t_ns},"x":{x_json}}}',
    )


def received_json_parts_of_lists(
    sender_json: str,
    t_ns: int,
    x: list[float],
    P_rows: list[list[float]],
    sender_p: list[float],
    desired: list[float] | None,
) -> tuple[str, str] | None:
    """`received_json_parts` of a message given as plain floats (x of 6, P's 6 rows of 6, the
    sender's position and intent of 3 each: the caller checks the shapes) and the sender's id
    as JSON; None if a number is not finite (received_json_parts then says which)."""
    P_json, x_json, p_json = _floats_list_json(P_rows), _floats_list_json(x), _floats_list_json(sender_p)
    d_json = "null" if desired is None else _floats_list_json(desired)
    if P_json is None or x_json is None or p_json is None or d_json is None:
        return None
    return _received_text(sender_json, int(t_ns), P_json, x_json, p_json, d_json)


def _floats_list_json(values: list[Any]) -> str | None:
    """`floats_json` of a (nested) list of floats; None for NaN or inf (see floats_json)."""
    text = repr(values).replace(" ", "")
    return None if "n" in text else text


def teammate_message_from_msg(msg: Any) -> records.TeammateMessage:
    """`/K/received` String -> TeammateMessage (exact: floats round-trip through repr)."""
    d = json_from_msg(msg)
    try:
        x = np.asarray(d["x"], dtype=np.float64)
        P = np.asarray(d["P"], dtype=np.float64)
        sender_p = np.asarray(d["sender_p_world_m"], dtype=np.float64)
        est = records.Estimate(t_ns=int(d["t_ns"]), uav_id=str(d["sender"]), x=x, P=P)
        received = int(d["received_ns"])
        desired_raw = d.get("sender_desired_world_m")
        desired = None if desired_raw is None else np.asarray(desired_raw, dtype=np.float64)
    except (KeyError, TypeError, ValueError) as err:
        raise BagError(f"received message is not a dvnfc teammate message: {err!r}") from err
    if x.shape != (6,) or P.shape != (6, 6) or sender_p.shape != (3,):
        raise BagError(f"received message has x {x.shape}, P {P.shape}, sender_p {sender_p.shape}")
    if desired is not None and desired.shape != (3,):
        raise BagError(f"received message has sender_desired_world_m {desired.shape}")
    return records.TeammateMessage(
        received_ns=received, estimate=est, sender_p_world_m=sender_p, sender_desired_world_m=desired
    )


def event_msg(t_ns: int, kind: str, **fields: Any) -> String:
    """A dvnfc event (fault start/end, UAV failure, ...) -> `/dvnfc/events` JSON String."""
    if "t_ns" in fields or "kind" in fields:
        raise ValueError("event fields must not repeat t_ns or kind")
    return json_msg({"t_ns": int(t_ns), "kind": str(kind), **fields})


# ------------------------------------------------------------------ tf


TfLink = tuple[str, str, int, FloatArray, FloatArray]
"""One transform of a tf message: (parent frame, child frame, stamp ns, p_parent_child_m,
unit q_parent_child_xyzw); frame names without a leading slash."""


def tf_frame(name: Any) -> str:
    """A tf frame id as compared: `/uav1/base_link` (ROS 1 style) -> `uav1/base_link`."""
    return str(name).strip().lstrip("/")


def tf_links_from_msg(msg: Any) -> tuple[list[TfLink], list[str]]:
    """tf2_msgs/TFMessage (ROS 1 tf/tfMessage) -> (its usable transforms, one problem text per
    transform that is not: an empty frame id, a frame its own parent, a non-finite translation or
    rotation, a zero quaternion). Quaternions are normalised."""
    links: list[TfLink] = []
    problems: list[str] = []
    for ts in getattr(msg, "transforms", None) or []:
        try:
            parent, child = tf_frame(ts.header.frame_id), tf_frame(ts.child_frame_id)
            t_ns = t_ns_of(ts.header)
            p = _p_of(ts.transform.translation)
            q = _q_of(ts.transform.rotation)
        except (AttributeError, TypeError, ValueError) as err:
            problems.append(f"a transform that is not a geometry_msgs/TransformStamped: {err}")
            continue
        what = f"transform {parent or '?'} -> {child or '?'}"
        n = norm(q) if all_finite(q) else math.nan
        if not parent or not child:
            problems.append(f"{what}: an empty frame id, skipped")
        elif parent == child:
            problems.append(f"{what}: a frame cannot be its own parent, skipped")
        elif not all_finite(p):
            problems.append(f"{what}: non-finite translation {p.tolist()}, skipped")
        elif not (math.isfinite(n) and n > 1e-9):
            problems.append(f"{what}: unusable rotation {q.tolist()} (non-finite or zero), skipped")
        else:
            links.append((parent, child, t_ns, p, q / n))
    return links, problems


def tf_msg(links: Any) -> Any:
    """[(parent, child, t_ns, p, q_xyzw), ...] -> tf2_msgs/TFMessage (ROS 2)."""
    types = TYPESTORE.types
    return types["tf2_msgs/msg/TFMessage"](
        transforms=[
            types["geometry_msgs/msg/TransformStamped"](
                header=header(int(t_ns), str(parent)),
                child_frame_id=str(child),
                transform=types["geometry_msgs/msg/Transform"](
                    translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
                ),
            )
            for parent, child, t_ns, p, q in links
        ]
    )
