"""Which topics of a log feed which UAV: image, depth, camera_info, odometry, dvnfc's own streams.

`discover_streams(topics, mapping)` works from the topic list alone (names and types), so it is
instant on any log. Rules, in order (`StreamMap.describe()` says which one picked what):

1. UAV namespaces. A first name segment `K` is a UAV if it looks like one (`uav1`, `drone_2`,
   `mav3`, `robot1`, ...), or holds one of dvnfc's own streams (`/K/desired_pose`,
   `/K/human_estimate`, `/K/detection`, `/K/received`, `/K/ground_truth/pose`), or holds both
   `/K/odom` and a `/K/camera/...` image. Below a first segment that is none of these, the
   first segment that looks like a UAV is one (`/robot/uav1/...` -> `uav1`, `/robot/uavA/...`
   -> `uavA`). Without any, first segments that each hold a camera (a colour image with its
   camera_info or a depth image) and a pose stream (odometry or a pose) anywhere below them are
   a UAV each when there are two or more (`/left/camera/color/...` with
   `/left/mavros/local_position/odom`, and `/right/...`); below one wrapper namespace holding
   everything (`/fleet/left/...`, `/fleet/right/...`), the namespaces inside it. Without any, the whole log is
   one UAV, named after the namespace of its camera topic (`/raspicam_node/...` ->
   `raspicam_node`) or `uav1`.
2. Per UAV, among its topics (names compared with a leading slash, so ROS 1's
   `raspicam_node/camera/image/compressed` counts):
   - image: sensor_msgs/Image or CompressedImage that is not depth, disparity, infrared or a
     compressedDepth stream (judged by the topic's last two segments, which name the stream:
     `/uav1/depth_cam/color/image_raw` is colour); preferring a name that says rgb/color, then a
     raw Image over a compressed one, then the most messages;
   - depth: an Image with `depth` in its last two segments, or a CompressedImage with
     `compressedDepth`;
     preferring aligned/registered depth, then raw, then the most messages;
   - camera_info: sensor_msgs/CameraInfo sharing the longest name prefix with the image (not a
     depth camera's unless it is the only one);
   - odom: nav_msgs/Odometry, else PoseWithCovarianceStamped, else PoseStamped, else a
     motion-capture TransformStamped (a "pose stream": no velocity), never dvnfc's ground
     truth, estimates, detections or set points;
     preferring a name ending in `odom`, then the most messages;
   - a topic without messages only when no candidate has any;
   - dvnfc's streams by their exact names (`/K/received`, `/K/detection`, ...).
3. Global streams by exact name: `/human/ground_truth/pose`, `/dvnfc/camera_tick`,
   `/dvnfc/events`, `/dvnfc/status`; tf topics by type (tf2_msgs/TFMessage, ROS 1 tf/tfMessage).
4. Odometry from tf (only with `reader=`: it reads `/tf_static` and the first
   `max_tf_messages` of `/tf`). A UAV without an odom stream, or whose only one is a
   TransformStamped topic (discovered, not named in a map), gets its pose from tf when a chain
   of transforms leads from a world, map or odom frame (last name segment `world`, `map`,
   `odom` or `earth`; the farthest such ancestor) down to its body frame: `K/base_link`, `K`,
   `K/base_footprint`, and for a log of one UAV also `base_link`, `base_footprint`. A log
   where rules 1-2 find no UAV gets one per tf frame namespace that looks like a UAV
   (`uav1/base_link`, `uav2`), else one `uav1` whose body is `base_link` or `base_footprint`.
   The replayer composes the chain (map -> odom -> base_link) at every tf message that moves
   one of its links, from the latest transform of each link and the static ones, and looks it
   up at each image's stamp (`TfBuffer.compose_at`).

A `--topics MAP.yaml` file replaces rule 1-2 for the UAVs it lists:
`{uavs: {uav1: {image: /a/b, depth: ..., camera_info: ..., odom: ...}}}` (any `StreamKind`
name as a key, `null` for "none"; optional top-level `human_ground_truth`, `camera_tick`,
`events`, `status`). A listed UAV without an odometry (no `odom:`, or `null`) gets one from tf
by rule 4, as a discovered one does. An unknown key, a topic that is not in the log, one of the wrong type or
one already given to another stream is an InputError naming the file and the field
(`MAP.yaml: uavs.uav1.image: ...`). `odom: tf:PARENT->CHILD` (`odom: tf:map->uav1/base_link`)
takes the UAV's odometry from tf instead of a topic: the pose of frame CHILD in frame PARENT,
composed through whatever frames lie between them; with `reader=` the chain must be in the
log's tf (the static transforms and the first `max_tf_messages` of /tf).

`find_camera_mounts(reader, stream_map)` reads `/tf_static` (and the start of `/tf`) for the
transform from each UAV's body frame to its camera's frame (the image header's frame_id).
"""

from __future__ import annotations

import bisect
import itertools
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml
from numpy.typing import NDArray

from dvnfc_cli.core.geometry import R_BODY_OPT0, quat_to_rot, rot_to_quat
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg, text_files
from dvnfc_cli.io.align import pose_between
from dvnfc_cli.io.bag_reader import Decoded, LogReader, TopicInfo
from dvnfc_cli.io.yaml_text import load_yaml, yaml_error_text

FloatArray = NDArray[np.float64]


class StreamKind(StrEnum):
    IMAGE = "image"
    DEPTH = "depth"
    CAMERA_INFO = "camera_info"
    ODOM = "odom"
    GROUND_TRUTH_POSE = "ground_truth_pose"
    RECEIVED = "received"
    DETECTION = "detection"
    DETECTION_COVARIANCE = "detection_covariance"
    HUMAN_ESTIMATE = "human_estimate"
    HUMAN_ESTIMATE_STATE = "human_estimate_state"
    DESIRED_POSE = "desired_pose"


class GlobalKind(StrEnum):
    HUMAN_GROUND_TRUTH = "human_ground_truth"
    CAMERA_TICK = "camera_tick"
    EVENTS = "events"
    STATUS = "status"


SENSOR_KINDS: Final = (StreamKind.IMAGE, StreamKind.DEPTH, StreamKind.CAMERA_INFO, StreamKind.ODOM)

IMAGE_TYPES: Final = frozenset({rosmsg.IMAGE, rosmsg.COMPRESSED_IMAGE})
BELOW_TF_TYPES: Final = frozenset({rosmsg.TRANSFORM_STAMPED})
"""Discovered pose streams that a tf chain of the UAV's body frame replaces: a TransformStamped
topic is a motion-capture pose (vicon_bridge) as often as some other transform."""
POSE_STREAM_TYPES: Final = (
    rosmsg.ODOMETRY,
    rosmsg.POSE_COV_STAMPED,
    rosmsg.POSE_STAMPED,
    rosmsg.TRANSFORM_STAMPED,
)
"""Accepted for `odom`, best first (a motion-capture TransformStamped stream last)."""
TF_TYPES: Final = frozenset({"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"})
TF_WORLD_FRAMES: Final = frozenset({"world", "map", "odom", "earth"})
"""Last name segments of the frames a tf pose is taken in (`map`, `uav1/odom`)."""
TF_PREFIX: Final = "tf:"
"""`odom: tf:map->uav1/base_link` in a --topics map."""
MAX_TF_MESSAGES: Final = 2000
"""Messages of each /tf topic discovery reads for the frame tree (all of /tf_static)."""

# dvnfc's own per-UAV streams: name relative to /K/ -> (kind, accepted types)
_DVNFC_RELATIVE: Final[dict[str, tuple[StreamKind, frozenset[str]]]] = {
    "ground_truth/pose": (StreamKind.GROUND_TRUTH_POSE, frozenset({rosmsg.POSE_STAMPED})),
    "received": (StreamKind.RECEIVED, frozenset({rosmsg.STRING})),
    "detection": (StreamKind.DETECTION, frozenset({rosmsg.POINT_STAMPED})),
    "detection/covariance": (StreamKind.DETECTION_COVARIANCE, frozenset({rosmsg.POSE_COV_STAMPED})),
    "human_estimate": (StreamKind.HUMAN_ESTIMATE, frozenset({rosmsg.POSE_COV_STAMPED})),
    "human_estimate/state": (StreamKind.HUMAN_ESTIMATE_STATE, frozenset({rosmsg.FLOAT64_MULTI_ARRAY})),
    "desired_pose": (StreamKind.DESIRED_POSE, frozenset({rosmsg.POSE_STAMPED})),
}
_GLOBAL_NAMES: Final[dict[str, GlobalKind]] = {
    rosmsg.HUMAN_GT_TOPIC: GlobalKind.HUMAN_GROUND_TRUTH,
    "/dvnfc/camera_tick": GlobalKind.CAMERA_TICK,
    rosmsg.EVENTS_TOPIC: GlobalKind.EVENTS,
    "/dvnfc/status": GlobalKind.STATUS,
}
_KIND_TYPES: Final[dict[StreamKind, frozenset[str]]] = {
    StreamKind.IMAGE: IMAGE_TYPES,
    StreamKind.DEPTH: IMAGE_TYPES,
    StreamKind.CAMERA_INFO: frozenset({rosmsg.CAMERA_INFO}),
    StreamKind.ODOM: frozenset(POSE_STREAM_TYPES),
    **{kind: types for kind, types in _DVNFC_RELATIVE.values()},
}
_GLOBAL_TYPES: Final[dict[GlobalKind, frozenset[str] | None]] = {
    GlobalKind.HUMAN_GROUND_TRUTH: frozenset({rosmsg.POSE_STAMPED}),
    GlobalKind.CAMERA_TICK: None,
    GlobalKind.EVENTS: None,
    GlobalKind.STATUS: None,
}
_UAV_NS: Final = re.compile(
    r"^(?i:uav|uas|drone|mav|quad|quadrotor|copter|robot|agent)(_?\d+|_[A-Za-z]|[A-Z])$"
)
"""A UAV-like name segment: a vehicle word and a number or a letter (`uav1`, `drone_2`, `uavA`,
`drone_b`; not `robots`)."""
_UAV_ID: Final = re.compile(r"^[A-Za-z0-9_]+$")
_NOT_RGB: Final = re.compile(
    r"depth|disparity|infra|(^|/)ir(/|$)|compresseddepth|theora|thermal", re.IGNORECASE
)


def norm_topic(name: str) -> str:
    """`raspicam_node/camera/x` -> `/raspicam_node/camera/x` (names compared this way)."""
    return "/" + name.lstrip("/")


def short_type(msgtype: str) -> str:
    """`sensor_msgs/msg/Image` -> `Image`."""
    return msgtype.rsplit("/", 1)[-1]


@dataclass(frozen=True)
class Stream:
    kind: str
    """A StreamKind or GlobalKind value."""
    topic: str
    """The name as recorded (use it to read)."""
    msgtype: str
    count: int
    reason: str

    @property
    def compressed(self) -> bool:
        return self.msgtype == rosmsg.COMPRESSED_IMAGE

    @property
    def pose_only(self) -> bool:
        """An odom stream without velocities (PoseStamped / PoseWithCovarianceStamped)."""
        return self.kind == StreamKind.ODOM and self.msgtype != rosmsg.ODOMETRY

    def to_dict(self) -> dict[str, Any]:
        return {"topic": self.topic, "type": self.msgtype, "count": self.count, "reason": self.reason}


@dataclass(frozen=True)
class TfOdometry:
    """A UAV's odometry from tf: the pose of its body frame `child` in `parent` (a world, map or
    odom frame), composed along `chain`."""

    parent: str
    child: str
    chain: tuple[str, ...]
    """Frames from `parent` down to `child`; empty until resolved against the log's tf."""
    topics: tuple[str, ...]
    """The /tf topics (the dynamic transforms) as recorded."""
    static_topics: tuple[str, ...]

    def frames_text(self) -> str:
        """`map -> odom -> base_link` (or `map -> ... -> base_link` before it is resolved)."""
        return " -> ".join(self.chain) if self.chain else f"{self.parent} -> ... -> {self.child}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "parent": self.parent,
            "child": self.child,
            "chain": list(self.chain),
            "tf": list(self.topics),
            "tf_static": list(self.static_topics),
        }


@dataclass(frozen=True)
class UavStreams:
    uav_id: str
    streams: Mapping[StreamKind, Stream]
    why: str
    """How this UAV was identified."""
    tf_odom: TfOdometry | None = None
    """Set when the `odom` stream is tf (its Stream then names the first /tf topic)."""

    def get(self, kind: StreamKind | str) -> Stream | None:
        return self.streams.get(StreamKind(kind))

    def topic(self, kind: StreamKind | str) -> str | None:
        s = self.get(kind)
        return None if s is None else s.topic


@dataclass(frozen=True)
class StreamMap:
    uavs: Mapping[str, UavStreams]
    globals: Mapping[GlobalKind, Stream]
    tf_topics: tuple[str, ...]
    tf_static_topics: tuple[str, ...]
    warnings: tuple[str, ...]
    source: str
    """`discovered` or the map file's name."""
    log: str | None = None

    def uav_ids(self) -> list[str]:
        return list(self.uavs)

    def topics(self) -> set[str]:
        """Every topic this map uses (as recorded)."""
        out = {s.topic for u in self.uavs.values() for s in u.streams.values()}
        out |= {s.topic for s in self.globals.values()}
        return out | set(self.tf_topics) | set(self.tf_static_topics)

    def require(self, kinds: Iterable[StreamKind | str], uav_ids: Iterable[str] | None = None) -> None:
        """BagError `missing required stream(s) for uav2: odom (found: ...)` if any UAV lacks one."""
        want = [StreamKind(k) for k in kinds]
        ids = list(self.uavs) if uav_ids is None else list(uav_ids)
        if not ids:
            raise BagError(f"no UAV streams found ({self.source}); need {', '.join(want)}", path=self.log)
        problems = []
        for uid in ids:
            u = self.uavs.get(uid)
            if u is None:
                problems.append(f"{uid}: not in the log (UAVs: {', '.join(self.uavs) or 'none'})")
                continue
            missing = [k.value for k in want if k not in u.streams]
            if missing:
                found = ", ".join(f"{k.value} {s.topic}" for k, s in u.streams.items()) or "nothing"
                problems.append(f"{uid}: {', '.join(missing)} (found: {found})")
        if problems:
            raise BagError("missing required stream(s) for " + "; ".join(problems), path=self.log)

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "uavs": {
                uid: {
                    "why": u.why,
                    **{k.value: s.to_dict() for k, s in u.streams.items()},
                    **({} if u.tf_odom is None else {"odom_tf": u.tf_odom.to_dict()}),
                }
                for uid, u in self.uavs.items()
            },
            "globals": {k.value: s.to_dict() for k, s in self.globals.items()},
            "tf": list(self.tf_topics),
            "tf_static": list(self.tf_static_topics),
            "warnings": list(self.warnings),
        }

    def brief(self) -> str:
        """One line: each UAV's sensor topics (`uav1: image /a [Image], depth -, ...`)."""
        if not self.uavs:
            return f"streams ({self.source}): no UAV streams found"
        parts = []
        for uid, u in self.uavs.items():
            kinds = []
            for k in SENSOR_KINDS:
                s = u.streams.get(k)
                what = "-" if s is None else f"{s.topic} [{short_type(s.msgtype)}]"
                if s is not None and k is StreamKind.ODOM and u.tf_odom is not None:
                    tf = ", ".join((*u.tf_odom.topics, *u.tf_odom.static_topics))
                    what = f"from tf {u.tf_odom.frames_text()} [{tf}]"
                kinds.append(f"{k.value} {what}")
            parts.append(f"{uid}: {', '.join(kinds)}")
        return f"streams ({self.source}): " + "; ".join(parts)

    def describe(self) -> str:
        lines = [f"streams ({self.source}):"]
        if not self.uavs:
            lines.append("  no UAV streams found")
        for uid, u in self.uavs.items():
            lines.append(f"  {uid}: {u.why}")
            kinds = list(SENSOR_KINDS) + [k for k in u.streams if k not in SENSOR_KINDS]
            for k in kinds:
                s = u.streams.get(k)
                if s is None:
                    lines.append(f"    {k.value:<21} -   (none found)")
                else:
                    lines.append(
                        f"    {k.value:<21} {s.topic}  [{short_type(s.msgtype)}, {s.count}]  {s.reason}"
                    )
        for gk, s in self.globals.items():
            lines.append(f"  {gk.value:<23} {s.topic}  [{short_type(s.msgtype)}, {s.count}]")
        if self.tf_topics or self.tf_static_topics:
            tf = ", ".join(self.tf_topics) or "-"
            static = ", ".join(self.tf_static_topics) or "-"
            lines.append(f"  tf: {tf}; tf_static: {static}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


# ------------------------------------------------------------------ automatic discovery


def _segments(name: str) -> list[str]:
    return [s for s in name.split("/") if s]


def _stream_name(name: str) -> str:
    """The last two segments of a topic (`aligned_depth_to_color/image_raw`, `color/image_raw`,
    `camera/depth`): what names the stream, where the ones before name the device, so a colour
    stream of a camera namespaced `depth_cam` is not taken for depth."""
    return "/".join(_segments(name)[-2:])


def _is_depth(t: TopicInfo) -> bool:
    low = _stream_name(t.name).lower()
    if t.msgtype == rosmsg.COMPRESSED_IMAGE:
        return "compresseddepth" in low
    return t.msgtype == rosmsg.IMAGE and "depth" in low


def _is_rgb(t: TopicInfo) -> bool:
    return t.msgtype in IMAGE_TYPES and not _NOT_RGB.search(_stream_name(t.name))


def _pick(
    kind: StreamKind, cands: list[TopicInfo], score: Any, why: str, count_noun: str = "msgs"
) -> tuple[Stream | None, list[TopicInfo]]:
    if not cands:
        return None, []
    # a topic without messages (declared, never published) only when there is nothing else
    ranked = sorted(cands, key=lambda t: (t.count > 0, score(t), t.count, -len(t.name), t.name), reverse=True)
    best, rest = ranked[0], ranked[1:]
    reason = why if best.count > 0 else f"{why}; it has no messages" if why else "it has no messages"
    if rest:
        others = ", ".join(t.name for t in rest[:3]) + (" ..." if len(rest) > 3 else "")
        reason += f"; preferred over {others}"
    return Stream(kind.value, best.name, best.msgtype, best.count, reason), rest


def _common_prefix(a: str, b: str) -> int:
    n = 0
    for x, y in zip(_segments(a), _segments(b), strict=False):
        if x != y:
            break
        n += 1
    return n


def _pick_sensors(
    topics: list[TopicInfo], rel: dict[str, str], taken: set[str]
) -> tuple[dict[StreamKind, Stream], list[str]]:
    """Image, depth, camera_info, odom (+ dvnfc streams) among one UAV's topics."""
    out: dict[StreamKind, Stream] = {}
    notes: list[str] = []
    for t in topics:
        r = rel[t.name]
        if r in _DVNFC_RELATIVE:
            kind, types = _DVNFC_RELATIVE[r]
            if t.msgtype in types:
                out[kind] = Stream(kind.value, t.name, t.msgtype, t.count, "dvnfc stream name")
    used = {s.topic for s in out.values()} | taken
    free = [t for t in topics if t.name not in used]

    def rgb_score(t: TopicInfo) -> tuple[int, int]:
        low = t.name.lower()
        return (int("rgb" in low or "color" in low), int(t.msgtype == rosmsg.IMAGE))

    img, _ = _pick(
        StreamKind.IMAGE,
        [t for t in free if _is_rgb(t)],
        rgb_score,
        "image type, not depth",
    )
    if img is not None:
        out[StreamKind.IMAGE] = img
        img_name = img.topic
        img_why = "raw Image" if img.msgtype == rosmsg.IMAGE else "CompressedImage"
        out[StreamKind.IMAGE] = Stream(
            img.kind, img.topic, img.msgtype, img.count, f"{img_why}; {img.reason}"
        )
    else:
        img_name = ""

    def depth_score(t: TopicInfo) -> tuple[int, int]:
        low = t.name.lower()
        return (int("aligned" in low or "registered" in low), int(t.msgtype == rosmsg.IMAGE))

    depth, _ = _pick(StreamKind.DEPTH, [t for t in free if _is_depth(t)], depth_score, "depth image name")
    if depth is not None:
        out[StreamKind.DEPTH] = depth

    infos = [t for t in free if t.msgtype == rosmsg.CAMERA_INFO]
    rgb_infos = [t for t in infos if "depth" not in _stream_name(t.name).lower()] or infos

    def info_score(t: TopicInfo) -> int:
        return _common_prefix(norm_topic(t.name), norm_topic(img_name)) if img_name else 0

    info, _ = _pick(
        StreamKind.CAMERA_INFO,
        rgb_infos,
        info_score,
        "CameraInfo" + (" sharing the longest name prefix with the image" if img_name else ""),
    )
    if info is not None:
        out[StreamKind.CAMERA_INFO] = info

    excluded = re.compile(
        r"ground_truth|(^|/)gt(/|$)|desired|human|detection|estimate|goal|initialpose", re.IGNORECASE
    )
    poses = [t for t in free if t.msgtype in POSE_STREAM_TYPES and not excluded.search(t.name)]

    def odom_score(t: TopicInfo) -> tuple[int, int]:
        rank = len(POSE_STREAM_TYPES) - POSE_STREAM_TYPES.index(t.msgtype)
        return (rank, int(_segments(t.name)[-1].lower().startswith("odom")))

    odom, _ = _pick(StreamKind.ODOM, poses, odom_score, "")
    if odom is not None:
        why = (
            "nav_msgs/Odometry"
            if odom.msgtype == rosmsg.ODOMETRY
            else f"pose stream ({short_type(odom.msgtype)}, no velocity)"
        )
        reason = why + (f"{odom.reason}" if odom.reason else "")
        out[StreamKind.ODOM] = Stream(odom.kind, odom.topic, odom.msgtype, odom.count, reason)
    unused_imgs = [
        t.name for t in free if t.msgtype in IMAGE_TYPES and t.name not in {s.topic for s in out.values()}
    ]
    if unused_imgs:
        notes.append(f"image topics not used: {', '.join(unused_imgs)}")
    return out, notes


def _namespaces(topics: list[TopicInfo]) -> dict[tuple[str, ...], str]:
    """UAV namespace (its name segments) -> why it counts as one.

    A first segment counts by the rules of the module docstring; below a first segment that
    does not (`/robot/uav1/...`, `/fleet/drone_2/...`), the first segment that looks like a UAV.
    """
    by_ns: dict[str, dict[str, TopicInfo]] = {}
    for t in topics:
        seg = _segments(t.name)
        if len(seg) >= 2:
            by_ns.setdefault(seg[0], {})["/".join(seg[1:])] = t
    out: dict[tuple[str, ...], str] = {}
    for ns, rel in by_ns.items():
        if ns in ("human", "dvnfc"):
            continue
        if _UAV_NS.match(ns):
            out[(ns,)] = f"namespace /{ns}/ looks like a UAV"
        elif any(r in _DVNFC_RELATIVE and rel[r].msgtype in _DVNFC_RELATIVE[r][1] for r in rel):
            out[(ns,)] = f"namespace /{ns}/ holds dvnfc streams"
        elif "odom" in rel and any(r.startswith("camera/") and rel[r].msgtype in IMAGE_TYPES for r in rel):
            out[(ns,)] = f"namespace /{ns}/ holds odom and a camera"
    top_ids = {ns[0] for ns in out}
    for t in topics:
        seg = _segments(t.name)
        if not seg or seg[0] in top_ids or seg[0] in ("human", "dvnfc"):
            continue
        for i in range(1, len(seg) - 1):
            if _UAV_NS.match(seg[i]):
                if seg[i] not in top_ids:  # /vicon/uav1/pose next to /uav1/...: not a second uav1
                    prefix = tuple(seg[: i + 1])
                    out.setdefault(prefix, f"namespace /{'/'.join(prefix)}/ looks like a UAV")
                break
    if not out:  # parallel namespaces that each hold a camera and an odometry: one UAV each
        out = _rigs(topics, ())
    return out


_RIG_MAX_DEPTH: Final = 3


def _rigs(topics: list[TopicInfo], under: tuple[str, ...]) -> dict[tuple[str, ...], str]:
    """Namespaces just below `under` that each hold a camera (a colour image with its
    camera_info or a depth image) and a pose stream (odometry, else a pose) anywhere below them,
    when there are two or more: one UAV each. Below a single wrapper namespace that holds
    everything (`/robot/left/...`, `/robot/right/...`), the namespaces inside it."""
    depth = len(under)
    by_ns: dict[str, list[TopicInfo]] = {}
    for t in topics:
        seg = _segments(t.name)
        if len(seg) >= depth + 2 and tuple(seg[:depth]) == under and seg[0] not in ("human", "dvnfc"):
            by_ns.setdefault(seg[depth], []).append(t)
    rigs = [
        ns
        for ns, ts in by_ns.items()
        if any(_is_rgb(t) for t in ts)
        # a camera, not an image alone (a tracker's debug image and its target's pose)
        and any(t.msgtype == rosmsg.CAMERA_INFO or _is_depth(t) for t in ts)
        and any(t.msgtype in POSE_STREAM_TYPES for t in ts)
    ]
    if len(rigs) >= 2:
        return {
            (*under, ns): f"namespace /{'/'.join((*under, ns))}/ holds a camera and a pose stream, "
            f"as {len(rigs) - 1} other(s) do"
            for ns in rigs
        }
    if len(by_ns) == 1 and depth + 1 < _RIG_MAX_DEPTH:
        return _rigs(topics, (*under, next(iter(by_ns))))
    return {}


def _uav_id(prefix: tuple[str, ...], spaces: Iterable[tuple[str, ...]]) -> str:
    """`/robot/uav1/` -> `uav1`, or `robot_uav1` if another namespace ends in `uav1` too."""
    if len(prefix) == 1 or sum(1 for p in spaces if p[-1] == prefix[-1]) == 1:
        return prefix[-1]
    return _sanitize_id("_".join(prefix))


def _sanitize_id(name: str) -> str:
    s = re.sub(r"[^a-z0-9_]+", "_", name.lower()).strip("_")
    return s or "uav1"


def _globals_and_tf(
    topics: list[TopicInfo],
) -> tuple[dict[GlobalKind, Stream], tuple[str, ...], tuple[str, ...]]:
    glob: dict[GlobalKind, Stream] = {}
    tf: list[str] = []
    tf_static: list[str] = []
    for t in topics:
        kind = _GLOBAL_NAMES.get(norm_topic(t.name))
        if kind is not None:
            glob[kind] = Stream(kind.value, t.name, t.msgtype, t.count, "dvnfc stream name")
        elif t.msgtype in TF_TYPES:
            (tf_static if norm_topic(t.name).endswith("tf_static") else tf).append(t.name)
    return glob, tuple(tf), tuple(tf_static)


def discover_streams(
    topics: Sequence[TopicInfo],
    mapping: Mapping[str, Any] | None = None,
    *,
    map_file: str | Path | None = None,
    log_path: str | Path | None = None,
    single_uav_id: str | None = None,
    reader: LogReader | None = None,
    max_tf_messages: int = MAX_TF_MESSAGES,
) -> StreamMap:
    """The streams of every UAV of a log (module docstring); `mapping` is a loaded --topics file.

    With `reader` (the open log of `topics`) a UAV without odometry may get it from tf (rule 4),
    and a map's `tf:` odometry is checked against the log's frames.
    """
    tlist = sorted(topics, key=lambda t: t.name)
    glob, tf, tf_static = _globals_and_tf(tlist)
    log = None if log_path is None else str(log_path)

    def tree() -> TfBuffer | None:
        if reader is None or not (tf or tf_static):
            return None
        return scan_tf(reader, tf, tf_static, max_tf_messages=max_tf_messages)

    def lacks_odometry(uavs: Mapping[str, UavStreams], weak: frozenset[str] = frozenset()) -> bool:
        # a dvnfc log's poses are its /K/odom; its /tf is the ground truth a viewer draws, which
        # must never stand in for the odometry the stack saw
        return (
            reader is not None
            and bool(tf or tf_static)
            and (not uavs or any(_odom_type(u) in (None, *weak) for u in uavs.values()))
            and "dvnfc" not in reader.metadata()
        )

    if mapping is not None:
        file = str(map_file or "<topics map>")
        mapped = _from_mapping(tlist, mapping, file, glob, tf, tf_static, log, tree)
        frames = tree() if lacks_odometry(mapped.uavs) else None
        if frames is None:
            return mapped
        # a listed UAV without `odom:` gets it from tf as a discovered one does (rule 4)
        listed = dict(mapped.uavs)
        notes = _add_tf_odometry(listed, frames, tlist, tf, tf_static, None)
        return replace(mapped, uavs=listed, warnings=(*mapped.warnings, *notes))
    taken = {s.topic for s in glob.values()} | set(tf) | set(tf_static)
    warnings: list[str] = []
    ambiguous = [t.name for t in tlist if "|" in t.msgtype]
    if ambiguous:
        warnings.append(f"topics with several message types are ignored: {', '.join(ambiguous)}")
    usable = [t for t in tlist if "|" not in t.msgtype]
    spaces = _namespaces(usable)
    uavs: dict[str, UavStreams] = {}
    if spaces:
        assigned: set[str] = set()
        for ns in sorted(spaces):
            n = len(ns)
            mine = [t for t in usable if tuple(_segments(t.name)[:n]) == ns and len(_segments(t.name)) > n]
            rel = {t.name: "/".join(_segments(t.name)[n:]) for t in mine}
            streams, notes = _pick_sensors(mine, rel, taken)
            uid = _uav_id(ns, spaces)
            warnings += [f"{uid}: {note}" for note in notes]
            uavs[uid] = UavStreams(uid, streams, spaces[ns])
            assigned |= {t.name for t in mine}
        left = [
            t.name
            for t in usable
            if t.name not in assigned
            and t.name not in taken
            and (
                t.msgtype in IMAGE_TYPES or t.msgtype in POSE_STREAM_TYPES or t.msgtype == rosmsg.CAMERA_INFO
            )
        ]
        if left:
            warnings.append(f"sensor topics outside any UAV namespace, not used: {', '.join(left)}")
    else:
        rel = {t.name: "/".join(_segments(t.name)) for t in usable}
        streams, notes = _pick_sensors(usable, rel, taken)
        warnings += notes
        if streams:
            cam = streams.get(StreamKind.IMAGE) or streams.get(StreamKind.CAMERA_INFO)
            seg = _segments(cam.topic) if cam is not None else []
            if single_uav_id is not None:
                uid, why = single_uav_id, "one UAV (no UAV namespace in the log), id given"
            elif len(seg) >= 2:
                uid = _sanitize_id(seg[0])
                why = f"one UAV (no UAV namespace in the log), named after the camera namespace /{seg[0]}/"
            else:
                uid, why = "uav1", "one UAV (no UAV namespace in the log)"
            uavs[uid] = UavStreams(uid, streams, why)
    if lacks_odometry(uavs, BELOW_TF_TYPES):
        frames = tree()
        if frames is not None:
            warnings += _add_tf_odometry(
                uavs, frames, tlist, tf, tf_static, single_uav_id, replaces=BELOW_TF_TYPES
            )
    return StreamMap(uavs, glob, tf, tf_static, tuple(warnings), "discovered", log)


# ------------------------------------------------------------------ --topics MAP.yaml


def load_topic_map(path: str | Path) -> dict[str, Any]:
    """Read a --topics YAML file (safe loader); InputError naming it if it cannot be read."""
    p = Path(path)
    try:
        doc = load_yaml(text_files.read_text(p, max_bytes=text_files.MAX_CONFIG_BYTES))
    except OSError as err:
        raise InputError(f"cannot read the topic map: {err.strerror}", path=p) from err
    except UnicodeDecodeError as err:
        raise InputError(text_files.not_text(err), path=p) from err
    except yaml.YAMLError as err:
        raise InputError(yaml_error_text(err, "not valid YAML"), path=p) from err
    if not isinstance(doc, dict):
        got = "an empty file" if doc is None else type(doc).__name__
        raise InputError(f"a topic map is a mapping with a `uavs` key, got {got}", path=p)
    return doc


def _lookup(topics: dict[str, TopicInfo], value: Any, where: str, file: str) -> TopicInfo:
    if not isinstance(value, str) or not value.strip():
        raise InputError(f"{where}: expected a topic name, got {value!r}", path=file)
    t = topics.get(norm_topic(value.strip()))
    if t is None:
        near = [n for n in topics if _segments(n)[-1:] == _segments(value)[-1:]][:3]
        hint = f" (similar: {', '.join(near)})" if near else ""
        raise InputError(f"{where}: topic {value!r} is not in the log{hint}", path=file)
    return t


def _from_mapping(
    tlist: list[TopicInfo],
    mapping: Mapping[str, Any],
    file: str,
    glob: dict[GlobalKind, Stream],
    tf: tuple[str, ...],
    tf_static: tuple[str, ...],
    log: str | None,
    tree: Callable[[], TfBuffer | None] = lambda: None,
) -> StreamMap:
    if not isinstance(mapping, Mapping):
        raise InputError(
            f"a topic map is a mapping with a `uavs` key, got {type(mapping).__name__}", path=file
        )
    known_top = {"uavs", *(k.value for k in GlobalKind)}
    for key in mapping:
        if key not in known_top:
            raise InputError(f"{key}: unknown key (expected {', '.join(sorted(known_top))})", path=file)
    uav_map = mapping.get("uavs")
    if not isinstance(uav_map, Mapping) or not uav_map:
        raise InputError("uavs: expected a non-empty mapping of UAV id -> streams", path=file)
    by_name = {norm_topic(t.name): t for t in tlist}
    uavs: dict[str, UavStreams] = {}
    kind_names = [k.value for k in StreamKind]
    used: dict[str, str] = {}
    """topic -> the field that already feeds it to a UAV (one topic, one stream)."""
    frames: list[TfBuffer | None] = []
    """The log's tf tree, read at the first `tf:` value."""
    for uid, entry in uav_map.items():
        if not isinstance(uid, str) or not _UAV_ID.match(uid):
            raise InputError(f"uavs.{uid}: a UAV id is letters, digits and _", path=file)
        if not isinstance(entry, Mapping):
            raise InputError(f"uavs.{uid}: expected a mapping of stream -> topic", path=file)
        streams: dict[StreamKind, Stream] = {}
        tf_odom: TfOdometry | None = None
        for key, value in entry.items():
            where = f"uavs.{uid}.{key}"
            if key not in kind_names:
                raise InputError(f"{where}: unknown key (expected {', '.join(kind_names)})", path=file)
            if value is None:
                continue
            kind = StreamKind(key)
            if kind is StreamKind.ODOM and isinstance(value, str) and value.strip().startswith(TF_PREFIX):
                if not frames:
                    frames.append(tree())
                streams[kind], tf_odom = _tf_from_mapping(value, where, file, tlist, tf, tf_static, frames[0])
                continue
            t = _lookup(by_name, value, where, file)
            types = _KIND_TYPES[kind]
            if t.msgtype not in types:
                raise InputError(
                    f"{where}: topic {t.name} is {t.msgtype}, expected {' or '.join(sorted(types))}",
                    path=file,
                )
            if t.name in used:
                raise InputError(f"{where}: topic {t.name} is already {used[t.name]}", path=file)
            used[t.name] = where
            streams[kind] = Stream(kind.value, t.name, t.msgtype, t.count, f"from {Path(file).name}")
        uavs[uid] = UavStreams(uid, streams, f"listed in {Path(file).name}", tf_odom)
    for gk in GlobalKind:
        if gk.value not in mapping:
            continue
        value = mapping[gk.value]
        if value is None:
            glob.pop(gk, None)
            continue
        t = _lookup(by_name, value, gk.value, file)
        gtypes = _GLOBAL_TYPES[gk]
        if gtypes is not None and t.msgtype not in gtypes:
            raise InputError(
                f"{gk.value}: topic {t.name} is {t.msgtype}, expected {' or '.join(sorted(gtypes))}",
                path=file,
            )
        glob[gk] = Stream(gk.value, t.name, t.msgtype, t.count, f"from {Path(file).name}")
    return StreamMap(uavs, glob, tf, tf_static, (), str(file), log)


# ------------------------------------------------------------------ odometry from tf


def _qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product a * b of [x, y, z, w] quaternions."""
    ax, ay, az, aw = a.tolist()
    bx, by, bz, bw = b.tolist()
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


TF_CACHE_NS: Final = 10_000_000_000
"""How far back from its newest transform a moving link's transforms are kept for lookups at a
past stamp (tf2's default cache time)."""


@dataclass
class TfBuffer:
    """The transforms of every tf link (child frame -> its one parent), static or not: the latest
    one of each, and a moving link's last TF_CACHE_NS for lookups at a stamp (`compose_at`).

    `add` refuses what would break the tree -- a second parent for a frame, a loop -- and says
    why, so the caller can warn about that message and go on.
    """

    links: dict[str, tuple[str, int, FloatArray, FloatArray, bool]] = field(default_factory=dict)
    """child -> (parent, stamp ns, p_parent_child_m, unit q_parent_child_xyzw, static)."""
    history: dict[str, list[tuple[int, FloatArray, FloatArray]]] = field(default_factory=dict)
    """child -> its moving link's transforms (stamp ns, p, q) by stamp, one per stamp (the last
    one given), at most TF_CACHE_NS older than the newest."""

    def add(self, link: rosmsg.TfLink, *, static: bool = False) -> str | None:
        """Keep `link` as the latest transform of its child; the problem text if it is refused."""
        parent, child, t_ns, p, q = link
        have = self.links.get(child)
        if have is not None and have[0] != parent:
            return (
                f"frame {child} has two parents ({have[0]} and {parent}): "
                f"transform {parent} -> {child} ignored"
            )
        if have is None and child in self.ancestors(parent):
            return f"transform {parent} -> {child} would close a loop ({child} is above {parent}): ignored"
        self.links[child] = (parent, int(t_ns), p, q, static)
        if not static:
            hist = self.history.setdefault(child, [])
            i = bisect.bisect_left(hist, int(t_ns), key=lambda s: s[0])
            if i < len(hist) and hist[i][0] == int(t_ns):
                hist[i] = (int(t_ns), p, q)  # a re-sent stamp: its latest transform
            else:
                hist.insert(i, (int(t_ns), p, q))
            keep_from = bisect.bisect_left(hist, hist[-1][0] - TF_CACHE_NS, key=lambda s: s[0])
            del hist[:keep_from]
        return None

    def frames(self) -> set[str]:
        return set(self.links) | {v[0] for v in self.links.values()}

    def ancestors(self, frame: str) -> list[str]:
        """`frame`, its parent, its parent's parent, ... up to the root."""
        out = [frame]
        seen = {frame}
        while (link := self.links.get(out[-1])) is not None and link[0] not in seen:
            out.append(link[0])
            seen.add(link[0])
        return out

    def chain(self, parent: str, child: str) -> tuple[str, ...] | None:
        """Frames from `parent` down to `child` if `parent` is an ancestor of `child`."""
        up = self.ancestors(child)
        if parent not in up[1:]:
            return None
        return tuple(reversed(up[: up.index(parent) + 1]))

    def moving_link(self, chain: Sequence[str]) -> str | None:
        """The child frame of the chain's link nearest its end that is not static (the link
        that moves the body); None when every link is static or missing."""
        for child in reversed(chain[1:]):
            link = self.links.get(child)
            if link is not None and not link[4]:
                return child
        return None

    def body_stamp(self, chain: Sequence[str]) -> int:
        """The stamp of the chain's link nearest its end that is not static (the body's latest
        motion), else of its newest link; 0 for a chain not in the buffer."""
        moving = self.moving_link(chain)
        if moving is not None:
            return self.links[moving][1]
        return max((self.links[f][1] for f in chain[1:] if f in self.links), default=0)

    def newest_stamp(self, chain: Sequence[str]) -> int | None:
        """The newest stamp the chain's moving link has a transform for (None: no moving link):
        a lookup at a later stamp has to wait for the next one."""
        moving = self.moving_link(chain)
        return None if moving is None else self.history[moving][-1][0]

    def compose(self, chain: Sequence[str]) -> tuple[FloatArray, FloatArray] | None:
        """(p, q_xyzw) of chain[-1] in chain[0] from the latest links; None while one is missing."""
        return self._compose(chain, lambda child, link: (link[2], link[3]))

    def compose_at(
        self, chain: Sequence[str], t_ns: int, max_gap_ns: int
    ) -> tuple[FloatArray, FloatArray] | None:
        """(p, q_xyzw) of chain[-1] in chain[0] at stamp `t_ns`: the link that moves the body
        (`moving_link`) interpolated between its transforms around `t_ns` (position linearly,
        rotation by slerp) when they are at most `max_gap_ns` apart, as a tf2 lookup at that
        time gives it (None without transforms around `t_ns` or at it); a moving link above it
        (map -> odom: a localiser's corrections, published slowly) as its latest transform at
        or before `t_ns`, so the result does not depend on whether the next correction has come
        yet; static links as they are."""
        body = self.moving_link(chain)

        def at(child: str, link: tuple[str, int, FloatArray, FloatArray, bool]) -> Any:
            if link[4]:
                return link[2], link[3]
            hist = self.history.get(child, [])
            i = bisect.bisect_right(hist, int(t_ns), key=lambda s: s[0])
            if i == 0:
                return None
            t_a, p_a, q_a = hist[i - 1]
            if t_a == t_ns or child != body:
                return p_a, q_a
            if i < len(hist) and hist[i][0] - t_a <= max_gap_ns:
                return pose_between(int(t_ns), t_a, p_a, q_a, *hist[i])
            return None

        return self._compose(chain, at)

    def _compose(
        self,
        chain: Sequence[str],
        link_pose: Callable[[str, tuple[str, int, FloatArray, FloatArray, bool]], Any],
    ) -> tuple[FloatArray, FloatArray] | None:
        """Chain composition with each link's (p, q) from `link_pose(child, link)` (None: the
        chain has no pose)."""
        p: FloatArray | None = None
        q: FloatArray | None = None
        for parent, child in itertools.pairwise(chain):
            link = self.links.get(child)
            if link is None or link[0] != parent:
                return None
            pose = link_pose(child, link)
            if pose is None:
                return None
            if p is None or q is None:
                p, q = pose
            else:
                p = p + quat_to_rot(q) @ pose[0]
                q = _qmul(q, pose[1])
        if p is None or q is None:
            return None
        n = float(np.linalg.norm(q))
        return p, q / n


def scan_tf(
    reader: LogReader,
    tf_topics: Sequence[str],
    tf_static_topics: Sequence[str],
    *,
    max_tf_messages: int = MAX_TF_MESSAGES,
) -> TfBuffer:
    """The frame tree of a log: every /tf_static message and the first `max_tf_messages` of
    each /tf topic (transforms that are not usable are left out quietly)."""
    tree = TfBuffer()
    for topic, limit in [*((t, None) for t in tf_static_topics), *((t, max_tf_messages) for t in tf_topics)]:
        items = reader.decoded([topic], on_warning=lambda *_: None, tolerate_damage=True)
        for n, item in enumerate(items):
            if limit is not None and n >= limit:
                break
            if isinstance(item, Decoded):
                for link in rosmsg.tf_links_from_msg(item.msg)[0]:
                    tree.add(link, static=limit is None)
    return tree


def _tf_world(frame: str) -> bool:
    return frame.rsplit("/", 1)[-1].lower() in TF_WORLD_FRAMES


def _tf_odometry(
    uid: str, tree: TfBuffer, *, single: bool, tf: tuple[str, ...], tf_static: tuple[str, ...]
) -> TfOdometry | None:
    """The chain from the farthest world/map/odom ancestor down to the UAV's body frame."""
    bodies = [f"{uid}/base_link", uid, f"{uid}/base_footprint"]
    if single:
        bodies += ["base_link", "base_footprint"]
    for body in bodies:
        if body not in tree.links:
            continue
        worlds = [f for f in tree.ancestors(body)[1:] if _tf_world(f)]
        if worlds:
            chain = tree.chain(worlds[-1], body)
            if chain is not None:
                return TfOdometry(worlds[-1], body, chain, tf, tf_static)
    return None


def _tf_stream(tlist: Sequence[TopicInfo], src: TfOdometry, why: str) -> Stream:
    """The `odom` Stream of a tf odometry: the first /tf topic, with the count of all of them."""
    by_name = {t.name: t for t in tlist}
    first = by_name[src.topics[0]] if src.topics else by_name[src.static_topics[0]]
    count = sum(by_name[t].count for t in src.topics)
    static = f", static transforms from {', '.join(src.static_topics)}" if src.static_topics else ""
    reason = f"tf {src.frames_text()} ({why}; the latest transform of each link{static})"
    return Stream(StreamKind.ODOM.value, first.name, first.msgtype, count, reason)


def _odom_type(u: UavStreams) -> str | None:
    """The message type of a UAV's pose stream, None without one."""
    odom = u.streams.get(StreamKind.ODOM)
    return None if odom is None else odom.msgtype


def _add_tf_odometry(
    uavs: dict[str, UavStreams],
    tree: TfBuffer,
    tlist: Sequence[TopicInfo],
    tf: tuple[str, ...],
    tf_static: tuple[str, ...],
    single_uav_id: str | None,
    *,
    replaces: frozenset[str] = frozenset(),
) -> list[str]:
    """Rule 4 of the module docstring, in place; returns notes for the map's warnings. A
    discovered pose stream of a type in `replaces` gives way to a tf chain of the UAV's body."""
    notes: list[str] = []
    if uavs:
        for uid, u in list(uavs.items()):
            weak = _odom_type(u) in replaces
            if StreamKind.ODOM in u.streams and not weak:
                continue
            src = _tf_odometry(uid, tree, single=len(uavs) == 1, tf=tf, tf_static=tf_static)
            if src is None:
                if not weak:  # a weak stream stays what the UAV has
                    bodies = f"{uid}/base_link, {uid}, {uid}/base_footprint" + (
                        ", base_link, base_footprint" if len(uavs) == 1 else ""
                    )
                    notes.append(
                        f"{uid}: no odometry, and tf has no chain from a world, map or odom frame "
                        f"down to {bodies} (`odom: tf:PARENT->CHILD` in --topics names one)"
                    )
                continue
            why = (
                f"preferred over the TransformStamped stream {u.streams[StreamKind.ODOM].topic}, "
                "which may be any transform"
                if weak
                else "no odometry or pose stream"
            )
            streams = {**u.streams, StreamKind.ODOM: _tf_stream(tlist, src, why)}
            uavs[uid] = UavStreams(uid, streams, u.why, src)
        return notes
    frames = tree.frames()
    spaces = sorted({f.split("/", 1)[0] for f in frames if _UAV_NS.match(f.split("/", 1)[0])})
    for ns in spaces:
        src = _tf_odometry(ns, tree, single=len(spaces) == 1, tf=tf, tf_static=tf_static)
        if src is not None:
            stream = _tf_stream(tlist, src, "no odometry or pose stream")
            uavs[ns] = UavStreams(
                ns, {StreamKind.ODOM: stream}, f"tf frame {src.child} looks like a UAV", src
            )
    if not spaces:
        uid = single_uav_id or "uav1"
        src = _tf_odometry(uid, tree, single=True, tf=tf, tf_static=tf_static)
        if src is not None:
            stream = _tf_stream(tlist, src, "no odometry or pose stream")
            why = f"one UAV (no UAV namespace in the log), its body frame {src.child} from tf"
            uavs[uid] = UavStreams(uid, {StreamKind.ODOM: stream}, why, src)
    return notes


def _tf_from_mapping(
    value: str,
    where: str,
    file: str,
    tlist: Sequence[TopicInfo],
    tf: tuple[str, ...],
    tf_static: tuple[str, ...],
    tree: TfBuffer | None,
) -> tuple[Stream, TfOdometry]:
    """`odom: tf:PARENT->CHILD` of a --topics map."""
    spec = value.strip()[len(TF_PREFIX) :]
    parts = [rosmsg.tf_frame(x) for x in spec.split("->")]
    if len(parts) != 2 or not all(parts) or parts[0] == parts[1]:
        raise InputError(
            f"{where}: expected tf:PARENT->CHILD (two different frames, e.g. tf:map->uav1/base_link), "
            f"got {value!r}",
            path=file,
        )
    parent, child = parts
    if not tf and not tf_static:
        raise InputError(f"{where}: {value!r} needs tf, but the log has no tf topic", path=file)
    chain: tuple[str, ...] = ()
    if tree is not None:
        found = tree.chain(parent, child)
        if found is None:
            known = sorted(tree.frames())
            shown = ", ".join(known[:8]) + (" ..." if len(known) > 8 else "") if known else "none"
            raise InputError(
                f"{where}: no tf chain from {parent} down to {child} in "
                f"{', '.join((*tf, *tf_static))} (frames: {shown})",
                path=file,
            )
        chain = found
    src = TfOdometry(parent, child, chain, tf, tf_static)
    return _tf_stream(tlist, src, f"from {Path(file).name}"), src


# ------------------------------------------------------------------ camera mounts from tf


@dataclass(frozen=True, eq=False)
class CameraMount:
    """Pose of a UAV camera's frame in its body frame, from tf."""

    uav_id: str
    base_frame: str
    camera_frame: str
    p_body_cam_m: FloatArray
    R_body_cam: FloatArray
    chain: tuple[str, ...]
    """Frames from the base down to the camera."""

    @property
    def q_xyzw(self) -> FloatArray:
        return rot_to_quat(self.R_body_cam)

    @property
    def optical(self) -> bool:
        """Whether the camera frame is an optical frame (z forward, x right, y down: REP-103's
        `*_optical_frame`), or a body-style one (x forward, y left, z up, such as the
        `camera_link` a simulator's camera plugin often stamps its images with). A name with
        `optical` in it is optical; otherwise a frame whose z axis points up in the body
        (more than 60 deg above the horizontal) is body-style: an optical z axis is the view
        direction, which looks ahead or down."""
        if "optical" in self.camera_frame.lower():
            return True
        return not float(self.R_body_cam[2, 2]) > 0.5

    @property
    def R_body_optical(self) -> FloatArray:
        """The optical frame in the body frame: `R_body_cam`, turned from x-forward to
        z-forward when the image's frame is not an optical one."""
        return self.R_body_cam if self.optical else self.R_body_cam @ R_BODY_OPT0

    def to_dict(self) -> dict[str, Any]:
        return {
            "base_frame": self.base_frame,
            "camera_frame": self.camera_frame,
            "p_body_cam_m": [float(v) for v in self.p_body_cam_m],
            "q_xyzw": [float(v) for v in self.q_xyzw],
            "optical": self.optical,
            "chain": list(self.chain),
        }


@dataclass
class _TfTree:
    edges: dict[str, tuple[str, FloatArray, FloatArray]] = field(default_factory=dict)
    """child -> (parent, p_parent_child_m, R_parent_child); the first one seen wins."""

    def add(self, msg: Any) -> None:
        for ts in getattr(msg, "transforms", []):
            child = str(ts.child_frame_id).lstrip("/")
            parent = str(ts.header.frame_id).lstrip("/")
            if not child or not parent or child in self.edges:
                continue
            tr, rot = ts.transform.translation, ts.transform.rotation
            q = np.array([float(rot.x), float(rot.y), float(rot.z), float(rot.w)])
            p = np.array([float(tr.x), float(tr.y), float(tr.z)])
            n = float(np.linalg.norm(q))
            if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 1e-9):
                continue
            self.edges[child] = (parent, p, quat_to_rot(q / n))

    def down_chain(self, base: str, cam: str) -> tuple[list[str], FloatArray, FloatArray] | None:
        """Frames and transform from `base` to `cam` if `base` is an ancestor of (or is) `cam`."""
        path = [cam]
        p, R = np.zeros(3), np.eye(3)
        frame = cam
        seen = {cam}
        while frame != base:
            edge = self.edges.get(frame)
            if edge is None:
                return None
            parent, p_pc, R_pc = edge
            p, R = p_pc + R_pc @ p, R_pc @ R
            frame = parent
            if frame in seen:
                return None
            seen.add(frame)
            path.append(frame)
        return path[::-1], p, R


def _first(reader: LogReader, topic: str) -> Any | None:
    for item in reader.decoded([topic], on_warning=lambda *_: None, tolerate_damage=True):
        if isinstance(item, Decoded):
            return item.msg
    return None


def find_camera_mounts(
    reader: LogReader, stream_map: StreamMap, *, max_tf_messages: int = 2000
) -> dict[str, CameraMount]:
    """Camera mounts of the UAVs whose base -> camera transform is in tf (static, or the first
    `max_tf_messages` of /tf). Base frame: the body frame of its pose from tf, the odometry's
    child_frame_id, else `K/base_link`,
    `base_link`, `K/base_footprint`, `base_footprint`; camera frame: the image's frame_id."""
    tree = _TfTree()
    for topic in stream_map.tf_static_topics:
        for item in reader.decoded([topic], on_warning=lambda *_: None, tolerate_damage=True):
            if isinstance(item, Decoded):
                tree.add(item.msg)
    for topic in stream_map.tf_topics:
        for k, item in enumerate(reader.decoded([topic], on_warning=lambda *_: None, tolerate_damage=True)):
            if k >= max_tf_messages:
                break
            if isinstance(item, Decoded):
                tree.add(item.msg)
    if not tree.edges:
        return {}
    out: dict[str, CameraMount] = {}
    for uid, u in stream_map.uavs.items():
        cam_stream = u.get(StreamKind.IMAGE) or u.get(StreamKind.CAMERA_INFO)
        if cam_stream is None:
            continue
        cam_msg = _first(reader, cam_stream.topic)
        cam_frame = str(getattr(getattr(cam_msg, "header", None), "frame_id", "")).lstrip("/")
        if not cam_frame:
            continue
        bases: list[str] = []
        if u.tf_odom is not None:  # the body frame its pose comes from (`odom: tf:world->drone_a/base_link`)
            bases.append(u.tf_odom.child.lstrip("/"))
        odom = u.get(StreamKind.ODOM)
        if odom is not None and odom.msgtype == rosmsg.ODOMETRY:
            child = str(getattr(_first(reader, odom.topic), "child_frame_id", "")).lstrip("/")
            if child:
                bases.append(child)
        bases += [f"{uid}/base_link", "base_link", f"{uid}/base_footprint", "base_footprint"]
        for base in bases:
            found = tree.down_chain(base, cam_frame)
            if found is not None:
                chain, p, R = found
                out[uid] = CameraMount(uid, base, cam_frame, p, R, tuple(chain))
                break
    return out


__all__ = [
    "IMAGE_TYPES",
    "POSE_STREAM_TYPES",
    "SENSOR_KINDS",
    "TF_TYPES",
    "CameraMount",
    "GlobalKind",
    "Stream",
    "StreamKind",
    "StreamMap",
    "TfBuffer",
    "TfOdometry",
    "UavStreams",
    "discover_streams",
    "find_camera_mounts",
    "load_topic_map",
    "norm_topic",
    "scan_tf",
]
