"""Which topics of a log feed which UAV: image, depth, camera_info, odometry, dvnfc's own streams.

`discover_streams(topics, mapping)` works from the topic list alone (names and types), so it is
instant on any log. Rules, in order (`StreamMap.describe()` says which one picked what):

1. UAV namespaces. A first name segment `K` is a UAV if it looks like one (`uav1`, `drone_2`,
   `mav3`, `robot1`, ...), or holds one of dvnfc's own streams (`/K/desired_pose`,
   `/K/human_estimate`, `/K/detection`, `/K/received`, `/K/ground_truth/pose`), or holds both
   `/K/odom` and a `/K/camera/...` image. Below a first segment that is none of these, the
   first segment that looks like a UAV is one (`/robot/uav1/...` -> `uav1`). Without any, the
   whole log is one UAV, named after the namespace of its camera topic (`/raspicam_node/...`
   -> `raspicam_node`) or `uav1`.
2. Per UAV, among its topics (names compared with a leading slash, so ROS 1's
   `raspicam_node/camera/image/compressed` counts):
   - image: sensor_msgs/Image or CompressedImage that is not depth, disparity, infrared or a
     compressedDepth stream; preferring a name that says rgb/color, then a raw Image over a
     compressed one, then the most messages;
   - depth: an Image with `depth` in its name, or a CompressedImage with `compressedDepth`;
     preferring aligned/registered depth, then raw, then the most messages;
   - camera_info: sensor_msgs/CameraInfo sharing the longest name prefix with the image (not a
     depth camera's unless it is the only one);
   - odom: nav_msgs/Odometry, else PoseWithCovarianceStamped, else PoseStamped (a "pose
     stream": no velocity), never dvnfc's ground truth, estimates, detections or set points;
     preferring a name ending in `odom`, then the most messages;
   - a topic without messages only when no candidate has any;
   - dvnfc's streams by their exact names (`/K/received`, `/K/detection`, ...).
3. Global streams by exact name: `/human/ground_truth/pose`, `/dvnfc/camera_tick`,
   `/dvnfc/events`, `/dvnfc/status`; tf topics by type (tf2_msgs/TFMessage, ROS 1 tf/tfMessage).

A `--topics MAP.yaml` file replaces rule 1-2 for the UAVs it lists:
`{uavs: {uav1: {image: /a/b, depth: ..., camera_info: ..., odom: ...}}}` (any `StreamKind`
name as a key, `null` for "none"; optional top-level `human_ground_truth`, `camera_tick`,
`events`, `status`). An unknown key, a topic that is not in the log, one of the wrong type or
one already given to another stream is an InputError naming the file and the field
(`MAP.yaml: uavs.uav1.image: ...`).

`find_camera_mounts(reader, stream_map)` reads `/tf_static` (and the start of `/tf`) for the
transform from each UAV's body frame to its camera's frame (the image header's frame_id).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml
from numpy.typing import NDArray

from dvnfc_cli.core.geometry import quat_to_rot, rot_to_quat
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg
from dvnfc_cli.io.bag_reader import Decoded, LogReader, TopicInfo, yaml_error_text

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
POSE_STREAM_TYPES: Final = (rosmsg.ODOMETRY, rosmsg.POSE_COV_STAMPED, rosmsg.POSE_STAMPED)
"""Accepted for `odom`, best first."""
TF_TYPES: Final = frozenset({"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"})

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
_UAV_NS: Final = re.compile(r"^(uav|uas|drone|mav|quad|quadrotor|copter|robot|agent)_?\d+$", re.IGNORECASE)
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
class UavStreams:
    uav_id: str
    streams: Mapping[StreamKind, Stream]
    why: str
    """How this UAV was identified."""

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
                uid: {"why": u.why, **{k.value: s.to_dict() for k, s in u.streams.items()}}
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


def _is_depth(t: TopicInfo) -> bool:
    low = t.name.lower()
    if t.msgtype == rosmsg.COMPRESSED_IMAGE:
        return "compresseddepth" in low
    return t.msgtype == rosmsg.IMAGE and "depth" in low


def _is_rgb(t: TopicInfo) -> bool:
    return t.msgtype in IMAGE_TYPES and not _NOT_RGB.search(t.name)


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
    rgb_infos = [t for t in infos if "depth" not in t.name.lower()] or infos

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
    return out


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
) -> StreamMap:
    """The streams of every UAV of a log (module docstring); `mapping` is a loaded --topics file."""
    tlist = sorted(topics, key=lambda t: t.name)
    glob, tf, tf_static = _globals_and_tf(tlist)
    log = None if log_path is None else str(log_path)
    if mapping is not None:
        return _from_mapping(tlist, mapping, str(map_file or "<topics map>"), glob, tf, tf_static, log)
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
    return StreamMap(uavs, glob, tf, tf_static, tuple(warnings), "discovered", log)


# ------------------------------------------------------------------ --topics MAP.yaml


def load_topic_map(path: str | Path) -> dict[str, Any]:
    """Read a --topics YAML file (safe loader); InputError naming it if it cannot be read."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as err:
        raise InputError(f"cannot read the topic map: {err.strerror}", path=p) from err
    except UnicodeDecodeError as err:
        raise InputError(f"not a text file: {err.reason} at byte {err.start}", path=p) from err
    except yaml.YAMLError as err:
        raise InputError(f"not valid YAML: {yaml_error_text(err)}", path=p) from err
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
    for uid, entry in uav_map.items():
        if not isinstance(uid, str) or not _UAV_ID.match(uid):
            raise InputError(f"uavs.{uid}: a UAV id is letters, digits and _", path=file)
        if not isinstance(entry, Mapping):
            raise InputError(f"uavs.{uid}: expected a mapping of stream -> topic", path=file)
        streams: dict[StreamKind, Stream] = {}
        for key, value in entry.items():
            where = f"uavs.{uid}.{key}"
            if key not in kind_names:
                raise InputError(f"{where}: unknown key (expected {', '.join(kind_names)})", path=file)
            if value is None:
                continue
            kind = StreamKind(key)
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
        uavs[uid] = UavStreams(uid, streams, f"listed in {Path(file).name}")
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

    def to_dict(self) -> dict[str, Any]:
        return {
            "base_frame": self.base_frame,
            "camera_frame": self.camera_frame,
            "p_body_cam_m": [float(v) for v in self.p_body_cam_m],
            "q_xyzw": [float(v) for v in self.q_xyzw],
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
    `max_tf_messages` of /tf). Base frame: the odometry's child_frame_id, else `K/base_link`,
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
    "UavStreams",
    "discover_streams",
    "find_camera_mounts",
    "load_topic_map",
    "norm_topic",
]
