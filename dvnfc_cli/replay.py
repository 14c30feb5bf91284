"""Open-loop replay: a recorded log through the same onboard stack as `simulate`, step by step.

`Replayer` is the Python API (a notebook can call `step()`); `dvnfc replay bag` drives it and
writes a run directory. For dvnfc's own logs every input of every UAV's stack is in the log
(odometry, teammates' messages as received, camera frames or detections, the camera mount in
the metadata), in the order the stack consumed them, so replay reproduces the recorded
detections, estimates and desired poses exactly. Other bags: images and depth are paired per
UAV by header stamp (log time where a stamp is zero) within DEPTH_TOL_NS, whatever their log
order, a repeated image stamp is dropped, camera_info is the latest one, and the pose is the
odometry interpolated to the image's header stamp, when the camera took it (else the latest
the stack has). The frame's stack step (its detection, estimate and desired pose) is stamped
with the image's log time, when the recorder had it, by which the stack's other inputs
(odometry, teammates' messages) are ordered. Depth is metres: 16UC1 and mono16 are
taken as millimetres (REP 118), 32FC1 as metres, any other encoding on a depth stream is skipped
with a warning.

Odometry from tf (discovery rule 4, or `odom: tf:PARENT->CHILD` in --topics): the static
transforms are read first; then at every /tf message that moves a link of a UAV's chain the
chain is composed from the latest transform of each link and fed to the stack as a pose
stream (no velocity, covariance POSE_COV_M2), stamped with the stamp of the chain's link nearest
the body that is not static (a map -> odom correction moves the pose, not its time; stamps
repeat then). An image goes with the chain looked up at its stamp, as tf2 does it: it waits
for the body's link to have a transform after the stamp, and that link is interpolated
there (`TfBuffer.compose_at`; the links above it, such as a slow map -> odom, hold their
latest transform at or before the stamp). A transform that is not usable (non-finite, zero
quaternion, a frame with a second parent, a loop) is a warning for its message; the rest of it
is used.

`on_odometry(uav, log_ns, odom, v_body)` and `on_received(uav, log_ns, msg)` see every input
as the stack consumes it (the replay's run directory logs them as /K/odom and /K/received).
"""

from __future__ import annotations

import bisect
import math
import queue
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dvnfc_cli.config import Scenario, StackConfig
from dvnfc_cli.core.geometry import R_body_cam, all_finite
from dvnfc_cli.core.obstacles import world_geometry
from dvnfc_cli.core.warmup import load_kernels
from dvnfc_cli.errors import BagError, DvnfcError, ImageError, InputError, OutputError
from dvnfc_cli.gil import short_switch_interval
from dvnfc_cli.io import rosmsg
from dvnfc_cli.io.align import pose_between
from dvnfc_cli.io.bag_reader import LogReader, open_log, pose_sample_from_msg, stamp_ns
from dvnfc_cli.io.discovery import (
    StreamMap,
    TfBuffer,
    TfOdometry,
    discover_streams,
    find_camera_mounts,
    load_topic_map,
)
from dvnfc_cli.io.images import depth_mm_to_m
from dvnfc_cli.io.run_log import recorded_camera_mounts
from dvnfc_cli.records import (
    CameraFrame,
    Detection,
    Estimate,
    FloatArray,
    Intrinsics,
    Odometry,
    StackStep,
    TeammateMessage,
)
from dvnfc_cli.scenario import scenario_from_yaml
from dvnfc_cli.sim.comms import CommsModel
from dvnfc_cli.sim.faults import FaultSchedule
from dvnfc_cli.stack import OnboardStack

CAMERA_TICK_TOPIC = "/dvnfc/camera_tick"
PREFETCH_DEPTH = 64
"""Log items decoded ahead of the stack by the reader thread."""
DEPTH_TOL_NS = 20_000_000
"""Image and depth of another bag belong together when their stamps are this close."""
CLOCK_GAP_NS = 60_000_000_000
"""A header stamp this far from its message's log time is on another clock (a recorder's
latency is milliseconds, a second at worst; sim time against wall time is years)."""
MAX_WAITING = 16
"""Images of another bag kept waiting for their depth (and depths kept to pair with images)."""
POSE_COV_M2 = 1e-4
"""Position variance (per axis) given to a pose stream's or tf's poses, which carry none."""


def _pose_odometry(t_ns: int, p_world_m: FloatArray, q_xyzw: FloatArray) -> Odometry:
    """A pose of a pose stream or of tf as odometry: no velocity, covariance POSE_COV_M2."""
    return Odometry(t_ns, p_world_m, q_xyzw, np.zeros(3), np.eye(3) * POSE_COV_M2)


@dataclass
class _Pending:
    """Parts of the current camera frame of one UAV as they arrive."""

    K: Intrinsics | None = None
    image: tuple[int, np.ndarray, str] | None = None
    depth: tuple[int, np.ndarray] | None = None
    point: tuple[int, FloatArray] | None = None
    cov: tuple[int, FloatArray] | None = None
    waiting: list[tuple[int, int, np.ndarray, str, Odometry | None]] = field(default_factory=list)
    """Another bag: images (stamp, log time, array, encoding, the odometry the stack had when
    the image came) waiting for their depth."""
    depths: list[tuple[int, np.ndarray]] = field(default_factory=list)
    """Another bag: the latest depth images (stamp, metres), oldest first."""
    last_stamp: int | None = None
    """Another bag: stamp of the last image that went to the stack."""
    odoms: list[Odometry] = field(default_factory=list)
    """Another bag: the latest ODOM_HISTORY samples of an odometry or pose stream, by stamp
    (poses at image stamps; a UAV whose pose comes from tf has none: the tf buffer keeps its links')."""


ODOM_HISTORY = 256
"""Odometry samples kept per UAV of another bag, to interpolate the pose at an image's stamp."""
MAX_INTERP_GAP_NS = 500_000_000
"""Largest gap between two odometry samples interpolated across; an image also waits for an
odometry sample after its stamp only while the latest one is at most this much older."""

PREROLL_S = 2.0
"""With --from, the last odometry within this long before the window is fed first."""

WARNINGS_PRINTED = 5
"""Per-message warnings printed per topic; the rest are counted (a bad stream of a long bag would
print one line per message)."""


@dataclass
class ReplayCounters:
    frames: int = 0
    detections: int = 0
    """Frames whose detector output was placed in the world (a `/K/detection` message)."""
    blobs: int = 0
    """Frames with a colour blob, placed or not (no depth there, no pose), or with a recorded
    detection (a dvnfc log without images)."""
    odometry: int = 0
    received: int = 0
    frames_without_depth: int = 0
    frames_without_odometry: int = 0
    duplicate_frames: int = 0
    """Images dropped because the image before them had the same stamp."""
    warnings: dict[str, int] = field(default_factory=dict)
    first_warnings: dict[str, str] = field(default_factory=dict)
    """The first warning of each topic in `warnings`, as printed."""
    frames_by_uav: dict[str, int] = field(default_factory=dict)


HEARD_KEPT = 256
"""Teammates' messages a step's `teammates` holds at most (the latest): a UAV whose camera is
silent keeps no unbounded list."""


@dataclass(frozen=True, eq=False)
class ReplayStep:
    """One stack step of one UAV, with the inputs it had."""

    step: StackStep
    odom: Odometry | None
    tick: dict[str, Any] | None
    """The log's camera-tick record (dvnfc logs): gt_visible, dropped."""
    teammates: tuple[TeammateMessage, ...] = ()
    """The teammates' messages this UAV's stack took in since its previous step."""


def _scenario_from_log(reader: LogReader) -> Scenario | None:
    meta = reader.metadata().get("scenario")
    if not meta or "yaml" not in meta:
        return None
    return scenario_from_yaml(meta["yaml"], source=f"{reader.path} (metadata 'scenario')")


def _check_window(from_s: float | None, to_s: float | None) -> None:
    """--from/--to: finite seconds from the start of the log, >= 0, --to after --from."""
    for name, v in (("--from", from_s), ("--to", to_s)):
        if v is not None and not (math.isfinite(v) and v >= 0.0):
            raise InputError(f"{name} must be a finite number of seconds >= 0, got {v}")
    if to_s is not None and to_s == 0.0:
        raise InputError("--to 0 is an empty window: give a time after the log's start")
    if from_s is not None and to_s is not None and not to_s > from_s:
        raise InputError(f"--to ({to_s:g} s) must be after --from ({from_s:g} s)")


class Replayer:
    """Feeds a log's inputs to one OnboardStack per UAV, in log order, one stack step at a time.

    `Replayer(path)` opens a ROS 1 `.bag`, a ROS 2 bag directory or an `.mcap` file (dvnfc's own
    logs bring their scenario; `scenario=` gives one to other bags, `topics_map=` a --topics
    MAP.yaml, `from_s`/`to_s` a window in seconds from the log's start). A path that cannot be
    read, a log without UAV streams or a bad option raises `InputError` (`BagError` for the log
    itself), with the path in the message.

    `step()` returns the next `ReplayStep`, or None once the log is done (and every time after).
    The replayer is also its own iterator: `for rs in rp` goes on from where `step()` left off,
    and a log goes through the stacks once (open a new Replayer to replay it again).
    `rp.streams` are the streams used per UAV, `rp.uav_ids` their ids, `rp.counters` what the
    replay has consumed so far. Use it as a context manager, or call `close()` (again is a
    no-op); stepping a closed replayer raises ValueError.
    """

    def __init__(
        self,
        log_path: Path,
        *,
        scenario: Scenario | None = None,
        topics_map: Path | None = None,
        from_s: float | None = None,
        to_s: float | None = None,
    ) -> None:
        self.path = Path(log_path)
        self._iter: Iterator[ReplayStep] | None = None
        self._closed = False
        _check_window(from_s, to_s)
        mapping = load_topic_map(topics_map) if topics_map is not None else None
        self.reader = open_log(self.path)
        self._release = _Release(self.reader)
        # a Replayer dropped without close() (a notebook's `rp = Replayer(p); rp.step()`) still
        # stops its reader thread and closes its log when it is collected
        self._finalizer = weakref.finalize(self, self._release)
        try:
            self._open(scenario, mapping, topics_map, from_s, to_s)
        except BaseException:
            self._finalizer()
            raise

    def _open(
        self,
        scenario: Scenario | None,
        mapping: Any,
        topics_map: Path | None,
        from_s: float | None,
        to_s: float | None,
    ) -> None:
        embedded = _scenario_from_log(self.reader)
        self.recorded_scenario = embedded
        """The scenario a dvnfc log was recorded with (None for another project's bag)."""
        self.scenario = scenario if scenario is not None else embedded
        self.streams: StreamMap = discover_streams(
            self.reader.topics(), mapping, map_file=topics_map, log_path=self.path, reader=self.reader
        )
        self.uav_ids = sorted(self.streams.uavs)
        if not self.uav_ids:
            if self.reader.damage:  # the cause: what could be read holds no stream
                n = sum(t.count for t in self.reader.topics())
                damage = self.reader.damage.rstrip(". ")
                raise BagError(
                    f"the log is {damage}: the {n} messages before the damage hold no UAV streams "
                    "(images or odometry per UAV)",
                    path=self.path,
                )
            raise BagError("no UAV streams found (images or odometry per UAV)", path=self.path)
        if self.reader.message_count == 0:  # its topics are declared, never published
            n = len(self.reader.topics())
            raise BagError(
                f"the log holds no messages (its {n} topic{'s' if n != 1 else ''}: "
                "declared, never published)",
                path=self.path,
            )
        if embedded is not None and scenario is not None:
            given = sorted(u.id for u in scenario.uavs)
            recorded = sorted(u.id for u in embedded.uavs)
            if given != recorded:  # a run of other UAVs: its summary and score would not add up
                raise InputError(
                    f"the scenario's UAV ids ({', '.join(given)}) are not the log's "
                    f"({', '.join(recorded)}): a dvnfc log replays its own UAVs (--scenario and "
                    "--set change their stack and world, not which UAVs they are)",
                    path=self.path,
                )
        self._has_ticks = CAMERA_TICK_TOPIC in {t.name for t in self.reader.topics()}
        self.stream_warnings: list[str] = []
        """What the replay cannot do with the streams it found (said on stderr)."""
        self._check_streams()
        self.mounts = recorded_camera_mounts(self.reader)
        """Camera mount per UAV: a dvnfc log's recorded one, else the bag's tf (base -> the
        image's frame), else the configured camera (pitched down by camera.pitch_deg, no offset)."""
        self.mount_notes: list[str] = []
        """How the camera mounts and models of a bag that is not a dvnfc log were found (said on
        stderr)."""
        if any(u not in self.mounts for u in self.uav_ids):
            for uid, mount in find_camera_mounts(self.reader, self.streams).items():
                if uid not in self.mounts:
                    self.mounts[uid] = (mount.R_body_optical, mount.p_body_cam_m)
                    kind = (
                        "" if mount.optical else " (a body-style frame: x forward taken as the optical axis)"
                    )
                    self.mount_notes.append(
                        f"{uid}: camera mount from tf {mount.base_frame} -> {mount.camera_frame}{kind}"
                    )
        cfg = self.scenario.stack_config() if self.scenario is not None else StackConfig()
        self.cfg = cfg
        for uid in self.uav_ids:  # what the camera model of a bag without it is taken to be
            u = self.streams.uavs[uid]
            if u.topic("image") is None:
                continue
            if uid not in self.mounts:
                self.mount_notes.append(
                    f"{uid}: no tf from its body to its images' frame: camera mount as configured "
                    f"(pitched down camera.pitch_deg = {cfg.camera.pitch_deg:g} deg, at the body origin)"
                )
            if u.topic("camera_info") is None:
                self.mount_notes.append(
                    f"{uid}: no camera_info: its images are taken as a pinhole of camera.vfov_deg = "
                    f"{cfg.camera.vfov_deg:g} deg at their own size"
                )
        from dvnfc_cli.io.profiles import load_profile

        ranges = load_profile(cfg.detector.profile)
        self._colour_only = not any(r.h_min == 0 and r.s_min == 0 for r in ranges)
        """No range of the profile admits a grey pixel (H = S = 0): mono images cannot match."""
        geometry = (
            world_geometry(self.scenario.world) if self.scenario is not None else world_geometry_empty()
        )
        ids = [u.id for u in self.scenario.uavs] if self.scenario is not None else self.uav_ids
        self.stacks = {
            uid: OnboardStack(
                uid,
                index=ids.index(uid) if uid in ids else i,
                n_uavs=len(ids),
                cfg=cfg,
                geometry=geometry,
                hsv_ranges=ranges,
                clock_s=time.perf_counter,  # times the controller step (summary), not in any output
            )
            for i, uid in enumerate(self.uav_ids)
        }
        load_kernels()  # compiled kernels now (a first run compiles them), not in the first step
        self.counters = ReplayCounters()
        self.consumed_ns: tuple[int, int] | None = None
        """Log times of the first and the latest message read so far (None before any)."""
        self._pending = {u: _Pending() for u in self.uav_ids}
        self._heard: dict[str, deque[TeammateMessage]] = {u: deque(maxlen=HEARD_KEPT) for u in self.uav_ids}
        """Each UAV's teammates' messages since its last step (the step's `teammates`)."""
        self._tf_uavs: dict[str, TfOdometry] = {
            uid: u.tf_odom for uid, u in self.streams.uavs.items() if u.tf_odom is not None
        }
        self._tf = TfBuffer()
        self.comms = self._simulated_comms()
        """The comms model between the replayed stacks of a bag that recorded no teammates'
        messages (another project's multi-UAV bag), None where the log has them (or one UAV)."""
        self._comm_t0_ns: int | None = None
        """The comm clock's origin: the first stack step of any UAV (slot k at t0 + k / rate)."""
        self._next_slot: dict[str, int] = {}
        """Per UAV: the first comm slot it has not broadcast in."""
        self._outbox: list[tuple[int, str, Estimate, FloatArray, FloatArray | None]] = []
        """Broadcasts of the current instant (t_ns, uav, estimate, position, intent), sent in UAV
        order once the log moves past it: the drops' random draws do not follow the file order
        of messages that share a stamp."""
        self.stop_requested = False
        """Set from a signal handler: the next step raises KeyboardInterrupt (between two
        messages, never inside the stack's compiled kernels)."""
        self._tf_topics: frozenset[str] = frozenset()
        if self._tf_uavs:
            self._tf_topics = frozenset(t for src in self._tf_uavs.values() for t in src.topics)
            self._load_tf_static()
        self._route = self._routing()
        rng = self.reader.time_range_ns()
        t0 = rng[0] if rng is not None else 0
        # --from/--to are seconds from the start of the log (dvnfc logs start at 0)
        self.start_ns = None if from_s is None else t0 + _ns(from_s)
        self.stop_ns = None if to_s is None else t0 + _ns(to_s)
        if self.start_ns is not None and rng is not None and self.start_ns > rng[1]:
            raise InputError(
                f"--from {from_s:g} s is past the end of the log ({(rng[1] - t0) * 1e-9:.3f} s long)",
                path=self.path,
            )
        self._range_ns = rng
        self._warned: set[tuple[str, str]] = set()
        self.passthrough_topics: tuple[str, ...] = ()
        """Topics not consumed by the stack but handed to `on_passthrough` (ground truth)."""
        self.on_passthrough: Any = None
        self.on_odometry: Callable[[str, int, Odometry, FloatArray], None] | None = None
        """Called as a UAV's stack consumes odometry: (uav, log time, the odometry, the body-frame
        velocity its /K/odom message carries)."""
        self.on_received: Callable[[str, int, TeammateMessage], None] | None = None
        """Called as a UAV's stack consumes a teammate's message: (uav, log time, message)."""
        self.on_frame: Callable[[CameraFrame], None] | None = None
        """Called with each camera frame as it goes to its UAV's stack (a viewer draws it; the
        steps do not hold their frames, so a caller that keeps steps keeps no images)."""

    # -- routing ------------------------------------------------------------------------------

    def _routing(self) -> dict[str, tuple[str, str]]:
        """topic -> (uav, kind) for the inputs of each UAV's stack. A UAV's recorded detections
        are read only when it has no image stream (a log without images): with images the
        detector recomputes them, and not decoding them keeps the reader thread ahead."""
        route: dict[str, tuple[str, str]] = {}
        for uid, uav in self.streams.uavs.items():
            kinds = ["image", "depth", "camera_info", "odom", "received"]
            if uav.tf_odom is not None:  # its odom stream is tf: see _tf_message
                kinds.remove("odom")
            if uav.topic("image") is None:
                kinds += ["detection", "detection_covariance"]
            for kind in kinds:
                topic = uav.topic(kind)
                if topic is not None:
                    route[topic] = (uid, kind)
        return route

    def _topics(self) -> list[str]:
        topics = list(self._route) + sorted(self._tf_topics - set(self._route))
        if CAMERA_TICK_TOPIC in {t.name for t in self.reader.topics()}:
            topics.append(CAMERA_TICK_TOPIC)
        return topics + list(self.passthrough_topics)

    def _check_streams(self) -> None:
        """A camera without any pose (nothing its stack sees can be placed in the world), or no
        camera at all (the stacks see nothing): in a dvnfc log, where these are SPEC's topics, a
        missing topic and bad input; in another bag, a warning in `stream_warnings` (its frames
        still go through the detector; a bag of poses alone still replays its odometry)."""
        own = "dvnfc" in self.reader.metadata()
        damage = f" (the log is {self.reader.damage})" if self.reader.damage else ""
        ticks = self._has_ticks
        for uid in self.uav_ids:  # picked only for want of another: it gives the stack nothing
            for st in self.streams.uavs[uid].streams.values():
                if st.count == 0:
                    self.stream_warnings.append(
                        f"{self.path}: {uid}: its {st.kind} stream {st.topic} has no messages "
                        "(declared, never published)"
                    )
        if not ticks and not any(u.topic("image") for u in self.streams.uavs.values()):
            text = "no camera: no UAV has an image stream (sensor_msgs/Image or CompressedImage)" + (
                " and the log has no /dvnfc/camera_tick" if own else ""
            )
            if own:
                raise BagError(f"{text}: the stacks would have nothing to see{damage}", path=self.path)
            self.stream_warnings.append(
                f"{self.path}: {text}: the replay feeds the stacks odometry only (no detections, "
                f"estimates or desired poses); name one in --topics MAP.yaml as uavs.{self.uav_ids[0]}.image"
            )
        for uid in self.uav_ids:
            u = self.streams.uavs[uid]
            camera = u.topic("image") or (CAMERA_TICK_TOPIC if ticks else None)
            if camera is None or u.get("odom") is not None:
                continue
            if own:
                typed = {t.name: t.msgtype for t in self.reader.topics()}.get(f"/{uid}/odom")
                what = (
                    f"/{uid}/odom is {typed}, not nav_msgs/msg/Odometry"
                    if typed is not None
                    else f"no /{uid}/odom topic"
                )
                raise BagError(
                    f"{uid}: {what}: the odometry its stack needs for the camera ({camera}) is "
                    f"missing{damage}",
                    path=self.path,
                )
            self.stream_warnings.append(
                f"{self.path}: {uid}: no odometry for its camera ({camera}): no Odometry, PoseStamped "
                "or PoseWithCovarianceStamped topic and no tf chain down to its body frame, so its "
                "frames go through the detector only (blobs, nothing placed in the world); name one "
                f"in --topics MAP.yaml as uavs.{uid}.odom (a topic, or tf:PARENT->CHILD)"
            )
        for uid in self.uav_ids:
            u = self.streams.uavs[uid]
            if u.topic("image") is not None and u.get("depth") is None:
                self.stream_warnings.append(
                    f"{self.path}: {uid}: no depth stream for its camera ({u.topic('image')}): its "
                    "blobs are found but not placed in the world (no detections, estimates or "
                    f"desired poses); name one in --topics MAP.yaml as uavs.{uid}.depth"
                )
        if ticks:  # a log of camera ticks: a UAV's inputs are its images, or its recorded detections
            for uid in self.uav_ids:
                u = self.streams.uavs[uid]
                if u.topic("image") is None and u.topic("detection") is None:
                    self.stream_warnings.append(
                        f"{self.path}: {uid}: neither an image nor a detection stream: its camera "
                        "ticks have nothing to detect in (no detections, estimates or desired poses); "
                        f"name one in --topics MAP.yaml as uavs.{uid}.image or uavs.{uid}.detection"
                    )
        if not ticks and any(u.topic("image") for u in self.streams.uavs.values()):
            for uid in self.uav_ids:  # its teammates see: it gets their messages, never steps
                if self.streams.uavs[uid].topic("image") is None and not own:
                    self.stream_warnings.append(
                        f"{self.path}: {uid}: no camera (no image stream): its stack has nothing to "
                        "detect in, so it publishes no estimate or desired pose; name one in "
                        f"--topics MAP.yaml as uavs.{uid}.image"
                    )

    def _simulated_comms(self) -> CommsModel | None:
        """As on board (DESIGN 2): each UAV broadcasts its fused estimate at
        `fusion.comm_rate_hz`, delivered to its teammates `fusion.comm_latency_s` later with
        `fusion.comm_drop_prob` drops (the scenario's seed), when the log has no teammates'
        messages of any UAV to replay: without them the stacks of a bag with several UAVs would
        never fuse (a teammate that never sees the worker would never have an estimate)."""
        if len(self.uav_ids) < 2 or not self.cfg.fusion.enabled:
            return None
        if any(self.streams.uavs[u].topic("received") is not None for u in self.uav_ids):
            return None
        seed = self.scenario.seed if self.scenario is not None else 0
        faults = FaultSchedule(self.scenario.faults if self.scenario is not None else ())
        return CommsModel(self.cfg.fusion, faults, np.random.SeedSequence(seed))

    def _deliver_teammates(self, t_ns: int) -> None:
        """Before an input at log time t_ns: the broadcasts of earlier instants go out (in UAV
        order), then the messages due before t_ns reach their recipients: as on board, what a
        UAV broadcasts at a camera tick reaches its teammates at a later input, not the frames of
        that same instant (with zero latency too)."""
        assert self.comms is not None
        if self._outbox and self._outbox[0][0] < t_ns:
            sent = sorted((b for b in self._outbox if b[0] < t_ns), key=lambda b: (b[0], b[1]))
            self._outbox = [b for b in self._outbox if b[0] >= t_ns]
            for b_t_ns, _uid, est, p_world_m, desired in sent:
                self.comms.broadcast(b_t_ns, est, p_world_m, self.uav_ids, desired)
        for rid, msg in self.comms.deliver(t_ns, strict=True):
            self._receive(rid, t_ns, msg)

    def _receive(self, uid: str, t_ns: int, msg: TeammateMessage) -> None:
        """A teammate's message reaches this UAV's stack at log time t_ns."""
        self.stacks[uid].on_teammate(msg)
        self._heard[uid].append(msg)
        self.counters.received += 1
        if self.on_received is not None:
            self.on_received(uid, t_ns, msg)

    def _broadcast(self, rs: ReplayStep) -> None:
        """After a UAV's stack step: its broadcast, when one is due on the comm clock. The clock's
        slots are 1 / comm_rate_hz apart from the first step of any UAV, as the simulation's
        are from 0; a step broadcasts when its nearest slot is one the UAV has not broadcast in
        (camera and comm at 30 Hz: every frame, whatever the frames' jitter or a late first
        estimate)."""
        uid, t_ns = rs.step.uav_id, int(rs.step.t_ns)
        stack = self.stacks[uid]
        if self._comm_t0_ns is None:
            self._comm_t0_ns = t_ns
        est = stack.outgoing()
        if est is None or stack.odom is None:
            return
        slot = round((t_ns - self._comm_t0_ns) * self.cfg.fusion.comm_rate_hz / 1e9)
        if slot < self._next_slot.get(uid, 0):
            return
        self._next_slot[uid] = slot + 1
        desired = stack.last_desired
        p = stack.odom.p_world_m.copy()
        self._outbox.append((t_ns, uid, est, p, None if desired is None else desired.p_world_m.copy()))

    # -- stepping -------------------------------------------------------------------------------

    def __iter__(self) -> Iterator[ReplayStep]:
        return self

    def __next__(self) -> ReplayStep:
        rs = self.step()
        if rs is None:
            raise StopIteration
        return rs

    def step(self) -> ReplayStep | None:
        """The next stack step, None at the end of the log (and at every call after it).
        Raises ValueError once the replayer is closed."""
        if self._closed:
            raise ValueError(f"{self.path}: the replayer is closed")
        if self._iter is None:
            self._iter = self._steps()
        return next(self._iter, None)

    def _warn(self, topic: str, t_ns: int, text: str) -> None:
        """A warning about one message: counted per topic (summary `counters.warnings`), printed
        for the first WARNINGS_PRINTED of a topic, then once that the rest are only counted."""
        n = self.counters.warnings.get(topic, 0) + 1
        self.counters.warnings[topic] = n
        self.counters.first_warnings.setdefault(topic, text)
        import sys

        if n <= WARNINGS_PRINTED:
            print(f"dvnfc: warning: {text}", file=sys.stderr)
        elif n == WARNINGS_PRINTED + 1:
            print(
                f"dvnfc: warning: {topic}: more warnings about its messages are counted in the summary "
                "(counters.warnings), not printed",
                file=sys.stderr,
            )

    def _warn_once(self, topic: str, what: str, text: str) -> None:
        """A warning about a whole stream (not one message): printed the first time only."""
        if (topic, what) not in self._warned:
            self._warned.add((topic, what))
            import sys

            print(f"dvnfc: warning: {topic}: {text}", file=sys.stderr)

    def _prefetched(self) -> Iterator[tuple[Any, Any, list[str]]]:
        """The log's items in order, images already decoded on a reader thread.

        PNG/JPEG decoding releases the GIL, so it overlaps with the stack on another core.
        Items are (Decoded | Warn, decoded image tuple | DvnfcError | None, the decoder's
        complaints about an image that still decoded).
        """
        from dvnfc_cli.io.bag_reader import Warn

        q: queue.Queue[tuple[Any, Any, list[str]]] = queue.Queue(maxsize=PREFETCH_DEPTH)
        stop = self._release.stop
        done = object()
        image_topics = {t for t, (_u, k) in self._route.items() if k in ("image", "depth")}
        # the thread holds the log, never the Replayer: one dropped without close() is collected
        reader, topics, start_ns, stop_ns = self.reader, self._topics(), self.start_ns, self.stop_ns

        def put(entry: tuple[Any, Any, list[str]]) -> bool:
            while not stop.is_set():
                try:
                    q.put(entry, timeout=0.1)
                    return True
                except queue.Full:
                    continue
            return False

        def produce() -> None:
            try:
                for item in reader.decoded(topics, start_ns=start_ns, stop_ns=stop_ns):
                    dec: Any = None
                    complaints: list[str] = []
                    if not isinstance(item, Warn) and item.topic in image_topics:
                        try:
                            dec = rosmsg.image_from_msg(item.msg, on_warning=complaints.append)
                        except DvnfcError as err:
                            dec = err
                    if not put((item, dec, complaints)):
                        return
            except BaseException as err:  # handed to the consumer, re-raised there
                put((done, err, []))
                return
            put((done, None, []))

        thread = threading.Thread(target=produce, name="dvnfc-replay-reader", daemon=True)
        self._release.thread = thread
        thread.start()
        try:
            with short_switch_interval():  # the reader hands decoded images back promptly
                while True:
                    item, dec, complaints = q.get()
                    if item is done:
                        if dec is not None:
                            raise dec
                        return
                    yield item, dec, complaints
        finally:
            stop.set()
            thread.join(timeout=5.0)

    def _preroll(self) -> None:
        """With --from: each UAV's last odometry message of the PREROLL_S before the window, so
        the window's first frame has a pose (the odometry that was current then)."""
        if self.start_ns is None:
            return
        from dvnfc_cli.io.bag_reader import Warn

        self._carry_events()
        odom_topics = [t for t, (_u, kind) in self._route.items() if kind == "odom"]
        if not odom_topics:
            return
        last: dict[str, tuple[int, Any]] = {}
        start = self.start_ns - round(PREROLL_S * 1e9)
        for item in self.reader.decoded(odom_topics, start_ns=start, stop_ns=self.start_ns):
            if not isinstance(item, Warn):
                last[item.topic] = (item.t_ns, item.msg)
        for topic, (t_ns, msg) in sorted(last.items(), key=lambda kv: kv[1][0]):
            try:
                self._consume(topic, t_ns, msg)
            except OutputError:  # the replay's own files: not the log's fault
                raise
            except DvnfcError as err:
                self._warn(topic, t_ns, f"{topic} at t={t_ns} ns: {err}")

    def _carry_events(self) -> None:
        """With --from: the run's events before the window (a UAV's failure, a dropout's start)
        go to `on_passthrough` stamped at the window's start, their own times kept in their data,
        so the window's run knows what had happened (a UAV that failed before it is not active)."""
        from dvnfc_cli.io.bag_reader import Warn

        assert self.start_ns is not None
        if rosmsg.EVENTS_TOPIC not in self.passthrough_topics or self.on_passthrough is None:
            return
        for item in self.reader.decoded([rosmsg.EVENTS_TOPIC], start_ns=None, stop_ns=self.start_ns):
            if not isinstance(item, Warn):
                self.on_passthrough(item.topic, self.start_ns, item.msg)

    def _steps(self) -> Iterator[ReplayStep]:
        from dvnfc_cli.io.bag_reader import Warn

        self._preroll()
        inputs = self._prefetched()
        if "dvnfc" not in self.reader.metadata():  # a dvnfc log is in the order its stacks read it
            inputs = self._in_stamp_order(inputs)
        for item, decoded_image, complaints in inputs:
            if self.stop_requested:
                raise KeyboardInterrupt
            if isinstance(item, Warn):
                self._warn(item.topic, item.t_ns, item.text)
                continue
            topic, _msgtype, t_ns, msg = item
            first = self.consumed_ns[0] if self.consumed_ns is not None else t_ns
            self.consumed_ns = (min(first, t_ns), t_ns)
            for text in complaints:  # the image decoded: it is used, and what was wrong is said
                self._warn(topic, t_ns, f"{topic} at t={t_ns} ns: {text}")
            if self.comms is not None:  # teammates' messages due by now, before this input
                self._deliver_teammates(t_ns)
            try:
                if isinstance(decoded_image, DvnfcError):
                    raise decoded_image
                out = self._consume(topic, t_ns, msg, decoded_image)
            except OutputError:  # the replay's own files: not the log's fault
                raise
            except DvnfcError as err:
                self._warn(topic, t_ns, f"{topic} at t={t_ns} ns: {err}")
                continue
            yield from self._with_broadcasts(out)
        for uid in self.uav_ids:  # the log ended before their depth came: they go without
            yield from self._with_broadcasts(self._generic_frames(uid, flush=True))

    def _in_stamp_order(
        self, items: Iterator[tuple[Any, Any, list[str]]]
    ) -> Iterator[tuple[Any, Any, list[str]]]:
        """The inputs that share a log time in the order a stack reads one instant (DESIGN 2):
        poses, teammates' messages, camera_info, depth, then the image, whatever order the
        container gives (a ROS 1 bag's reader gives equal stamps by connection); otherwise as
        they come."""
        from dvnfc_cli.io.bag_reader import Warn

        rank = {"odom": 0, "received": 1, "camera_info": 2, "depth": 3, "image": 4}

        def key(entry: tuple[Any, Any, list[str]]) -> int:
            item = entry[0]
            if isinstance(item, Warn):
                return len(rank)
            if item.topic in self._tf_topics:
                return 0
            route = self._route.get(item.topic)
            return rank.get(route[1], len(rank)) if route is not None else len(rank)

        group: list[tuple[Any, Any, list[str]]] = []
        for entry in items:
            if group and entry[0].t_ns != group[0][0].t_ns:
                yield from sorted(group, key=key)  # stable: one kind keeps its order
                group = []
            group.append(entry)
        yield from sorted(group, key=key)

    def _with_broadcasts(self, steps: Sequence[ReplayStep]) -> Iterator[ReplayStep]:
        for rs in steps:
            if self.comms is not None:
                self._broadcast(rs)
            yield rs

    def intrinsics(self, uid: str) -> Intrinsics:
        """The UAV's latest camera_info, or the configured camera's pinhole model."""
        K = self._pending[uid].K
        if K is not None:
            return K
        c = self.cfg.camera
        return Intrinsics.from_vfov(c.width_px, c.height_px, c.vfov_deg)

    def _mount(self, uid: str) -> tuple[FloatArray, FloatArray]:
        if uid in self.mounts:
            return self.mounts[uid]
        pitch = np.deg2rad(self.cfg.camera.pitch_deg)
        return R_body_cam(float(pitch)), np.zeros(3)

    # -- odometry from tf ---------------------------------------------------------------------

    def _load_tf_static(self) -> None:
        """Every static transform, before the replay starts (they hold at any time)."""
        from dvnfc_cli.io.bag_reader import Warn

        for topic in self.streams.tf_static_topics:
            for item in self.reader.decoded([topic], tolerate_damage=True):
                if isinstance(item, Warn):
                    self._warn(item.topic, item.t_ns, item.text)
                    continue
                self._add_tf(topic, item.t_ns, item.msg, static=True)

    def _add_tf(self, topic: str, t_ns: int, msg: Any, *, static: bool = False) -> dict[str, int]:
        """Keep a tf message's usable transforms; child frame -> stamp of those kept. What is not
        usable is one warning for the message."""
        links, problems = rosmsg.tf_links_from_msg(msg)
        kept: dict[str, int] = {}
        for link in links:
            problem = self._tf.add(link, static=static)
            if problem is None:
                kept[link[1]] = link[2]
            else:
                problems.append(problem)
        if problems:
            self._warn(topic, t_ns, f"{topic} at t={t_ns} ns: {'; '.join(problems)}")
        return kept

    def _tf_message(self, topic: str, t_ns: int, msg: Any) -> None:
        """A /tf message: the composed pose of every UAV whose chain it moved, as odometry."""
        kept = self._add_tf(topic, t_ns, msg)
        for uid, src in self._tf_uavs.items():
            if not any(f in kept for f in src.chain[1:]):
                continue
            pose = self._tf.compose(src.chain)
            if pose is None:  # a link of the chain has not come yet
                continue
            stamp = self._tf.body_stamp(src.chain)
            odom = _pose_odometry(stamp if stamp > 0 else t_ns, pose[0], pose[1])
            self._feed_odometry(uid, t_ns, odom, np.zeros(3))

    def _feed_odometry(self, uid: str, t_ns: int, odom: Odometry, v_body: FloatArray) -> None:
        if not (all_finite(odom.p_world_m) and all_finite(odom.q_xyzw)):
            raise InputError("non-finite pose skipped")
        self.stacks[uid].on_odometry(odom)
        self.counters.odometry += 1
        if not self._has_ticks and uid not in self._tf_uavs:  # a pose from tf: the tf buffer's history
            hist = self._pending[uid].odoms
            if hist and odom.t_ns <= hist[-1].t_ns:  # out of stamp order: start the history anew
                if odom.t_ns < hist[-1].t_ns:
                    self._warn_once(
                        self.streams.uavs[uid].topic("odom") or uid,
                        "backwards",
                        f"header stamps go back ({hist[-1].t_ns} ns, then {odom.t_ns} ns): images are "
                        "paired with the poses from there on only (a clock reset or a merged bag?)",
                    )
                hist.clear()
            hist.append(odom)
            del hist[:-ODOM_HISTORY]
        if self.on_odometry is not None:
            self.on_odometry(uid, t_ns, odom, v_body)

    def _check_clock(self, topic: str, t_ns: int, msg: Any) -> None:
        """Say once (for the first such topic) that header stamps are on another clock than the
        log's times (sim time in the headers of a bag recorded on wall time, say): the stack's
        steps are stamped with log times, its poses with header stamps, so the outputs mix them."""
        gap_ns = stamp_ns(msg, t_ns) - t_ns
        if abs(gap_ns) > CLOCK_GAP_NS and not any(what == "clock" for _t, what in self._warned):
            self._warn_once(
                topic,
                "clock",
                f"header stamps {gap_ns / 1e9:+.6g} s from the log's times (another clock: sim "
                "time recorded on wall time?): images and poses are paired by header stamp, but "
                "the estimates, detections and desired poses are stamped with log times and the "
                "odometry with its header stamps, so they do not line up in the run's outputs",
            )

    def _consume(self, topic: str, t_ns: int, msg: Any, decoded_image: Any = None) -> list[ReplayStep]:
        if topic in self._tf_topics:
            self._tf_message(topic, t_ns, msg)
            return []
        if topic in self.passthrough_topics and topic not in self._route:
            if self.on_passthrough is not None:
                self.on_passthrough(topic, t_ns, msg)
            return []
        if topic == CAMERA_TICK_TOPIC:
            tick = rosmsg.json_from_msg(msg) if hasattr(msg, "data") else None
            if not isinstance(tick, dict) or not isinstance(tick.get("uav"), str):
                raise BagError("not a dvnfc camera tick (a JSON object with a `uav` name)")
            uid = tick["uav"]
            if uid not in self.stacks:
                return []
            return [self._camera_tick(uid, t_ns, tick)]
        uid, kind = self._route[topic]
        stack = self.stacks[uid]
        pend = self._pending[uid]
        if kind in ("odom", "image", "depth"):
            self._check_clock(topic, t_ns, msg)
        if kind == "odom":
            stream = self.streams.uavs[uid].get(kind)
            if hasattr(msg, "twist"):
                odom = rosmsg.odometry_from_msg(msg)
                lin = msg.twist.twist.linear
                v_body = np.array([float(lin.x), float(lin.y), float(lin.z)])
            else:  # PoseStamped or PoseWithCovarianceStamped: a pose stream, no velocity
                try:
                    ps = pose_sample_from_msg(stream.msgtype if stream else "", msg, t_ns)
                except ValueError as err:
                    raise InputError(str(err)) from err
                odom = _pose_odometry(ps.t_ns, ps.p_world_m, ps.q_xyzw)
                v_body = np.zeros(3)
            self._feed_odometry(uid, t_ns, odom, v_body)
            if not self._has_ticks and pend.waiting:  # images waiting for a pose after their stamp
                return self._generic_frames(uid)
        elif kind == "received":
            self._receive(uid, t_ns, rosmsg.teammate_message_from_msg(msg))
        elif kind == "camera_info":
            pend.K = rosmsg.intrinsics_from_camera_info(msg)
            d = [float(v) for v in np.asarray(getattr(msg, "d", getattr(msg, "D", [])), dtype=np.float64)]
            if any(v != 0.0 for v in d):
                model = str(getattr(msg, "distortion_model", "")) or "unnamed"
                self._warn_once(
                    topic,
                    "distortion",
                    f"{model} distortion {d} is not applied: detections assume rectified images",
                )
        elif kind == "image":
            _t, array, encoding = decoded_image if decoded_image is not None else rosmsg.image_from_msg(msg)
            if self._colour_only and getattr(array, "ndim", 3) == 2:
                self._warn_once(
                    topic,
                    "mono",
                    f"{encoding} images have no colour: detector.profile {self.cfg.detector.profile} "
                    "finds nothing in them (only a profile matching grey pixels, such as gray, can)",
                )
            if self._has_ticks:
                pend.image = (t_ns, array, encoding)
            else:
                pend.waiting.append((stamp_ns(msg, t_ns), t_ns, array, encoding, stack.odom))
                return self._generic_frames(uid)
        elif kind == "depth":
            _t, array, enc = decoded_image if decoded_image is not None else rosmsg.image_from_msg(msg)
            depth = self._depth_m(array, enc, str(getattr(msg, "encoding", "") or getattr(msg, "format", "")))
            if self._has_ticks:
                pend.depth = (t_ns, depth)
            else:
                pend.depths = [*pend.depths[-(MAX_WAITING - 1) :], (stamp_ns(msg, t_ns), depth)]
                return self._generic_frames(uid)
        elif kind == "detection":
            pend.point = (t_ns, rosmsg.point_from_msg(msg)[1])
        elif kind == "detection_covariance":
            pend.cov = (t_ns, rosmsg.pose_cov_from_msg(msg)[2])
        return []

    @staticmethod
    def _depth_m(array: np.ndarray, encoding: str, given: str = "") -> np.ndarray:
        """A decoded depth image as float32 metres (the decoder gives 16UC1 / 32FC1 in metres);
        `given`: the message's own encoding or format, which the error names."""
        if encoding in ("16UC1", "32FC1"):
            return np.asarray(array, dtype=np.float32)
        if encoding == "mono16" and array.ndim == 2:  # a 16-bit depth PNG or mono16 Image: millimetres
            return depth_mm_to_m(array)
        what = f"{given} (decoded as {encoding})" if given and given != encoding else encoding
        raise ImageError(f"a {what} image of shape {array.shape} is not depth (16UC1 or mono16 mm, 32FC1 m)")

    def _frame(
        self, uid: str, t_ns: int, image: np.ndarray, encoding: str, depth: np.ndarray | None
    ) -> CameraFrame:
        pend = self._pending[uid]
        K = pend.K
        h, w = image.shape[:2]
        if K is not None and (K.width_px, K.height_px) != (w, h):
            info = self.streams.uavs[uid].topic("camera_info") or uid
            s = w / K.width_px
            scaled = abs(h / K.height_px - s) < 1e-9
            self._warn_once(
                info,
                "size",
                f"camera_info is for {K.width_px}x{K.height_px} images but the images are {w}x{h}: "
                + (
                    f"its K scaled by {s:g} (images resized after calibration)"
                    if scaled
                    else f"using a pinhole of camera.vfov_deg = {self.cfg.camera.vfov_deg:g} instead"
                ),
            )
            if scaled:  # pixel centres: u' + 0.5 = s (u + 0.5)
                K = Intrinsics(
                    w, h, K.fx_px * s, K.fy_px * s, (K.cx_px + 0.5) * s - 0.5, (K.cy_px + 0.5) * s - 0.5
                )
        if K is None or (K.width_px, K.height_px) != (w, h):
            K = Intrinsics.from_vfov(w, h, self.cfg.camera.vfov_deg)
        R, p = self._mount(uid)
        frame = CameraFrame(t_ns, uid, image, encoding, depth, K, R, p)
        if self.on_frame is not None:
            self.on_frame(frame)
        return frame

    def _camera_tick(self, uid: str, t_ns: int, tick: dict[str, Any]) -> ReplayStep:
        """A dvnfc log's camera tick: the frame (or detection) of this UAV at t_ns is complete."""
        stack = self.stacks[uid]
        pend = self._pending[uid]
        self._count_frame(uid)
        if tick.get("dropped"):
            step = stack.on_detection(Detection(t_ns, uid, None, None, None))
        elif pend.image is not None and pend.image[0] == t_ns:
            depth = pend.depth[1] if pend.depth is not None and pend.depth[0] == t_ns else None
            step = stack.on_frame(self._frame(uid, t_ns, pend.image[1], pend.image[2], depth))
        elif (
            pend.point is not None and pend.point[0] == t_ns and pend.cov is not None and pend.cov[0] == t_ns
        ):
            # a log without images (geometric camera, --images none): the recorded detection
            step = stack.on_detection(Detection(t_ns, uid, None, pend.point[1], pend.cov[1]))
        else:
            step = stack.on_detection(Detection(t_ns, uid, None, None, None))
        self._count(step)
        return ReplayStep(step, stack.odom, tick, self._took_heard(uid))

    def _count_frame(self, uid: str) -> None:
        self.counters.frames += 1
        self.counters.frames_by_uav[uid] = self.counters.frames_by_uav.get(uid, 0) + 1

    def void_image_streams(self) -> list[tuple[str, int, str]]:
        """(topic, messages, its first warning) of each UAV image stream with messages of which
        none made a frame (every one rejected: bad data, an unknown encoding): bad input, though
        the rest of the log replayed."""
        counts = {t.name: t.count for t in self.reader.topics()}
        out = []
        for uid in self.uav_ids:
            topic = self.streams.uavs[uid].topic("image")
            if topic is None or self.counters.frames_by_uav.get(uid, 0) or not counts.get(topic):
                continue
            first = self.counters.first_warnings.get(topic)
            if first is not None:
                out.append((topic, counts[topic], first))
        return out

    def _count(self, step: StackStep) -> None:
        if step.detection.found:
            self.counters.detections += 1
        if step.detection.blob is not None or step.detection.found:
            self.counters.blobs += 1

    def _generic_frames(self, uid: str, *, flush: bool = False) -> list[ReplayStep]:
        """Another bag: the waiting images of `uid` that can go to the stack now, oldest first.

        An image waits for an odometry sample at or after its stamp (while the latest is at most
        MAX_INTERP_GAP_NS older), and goes with the pose interpolated to its stamp (`_pose_at`),
        as a tf lookup at `header.stamp` gives it; else with the odometry the stack had when the
        image came. With a depth stream it also waits for the depth of its stamp (within
        DEPTH_TOL_NS), and goes without depth once a depth image newer than that has come. An
        image waits no longer once more than MAX_WAITING wait, or at the end of the log (`flush`).
        """
        pend = self._pending[uid]
        has_depth_stream = self.streams.uavs[uid].topic("depth") is not None
        out: list[ReplayStep] = []
        while pend.waiting:
            stamp, t_log, image, encoding, odom = pend.waiting[0]
            if not flush and len(pend.waiting) <= MAX_WAITING and self._awaits_pose(uid, stamp):
                return out
            depth: np.ndarray | None = None
            if has_depth_stream:
                near = [d for d in pend.depths if abs(d[0] - stamp) <= DEPTH_TOL_NS]
                if near:
                    depth = min(near, key=lambda d: abs(d[0] - stamp))[1]
                elif (
                    flush
                    or len(pend.waiting) > MAX_WAITING
                    or any(d[0] > stamp + DEPTH_TOL_NS for d in pend.depths)
                ):
                    self.counters.frames_without_depth += 1  # its depth never came
                    if not flush:  # (at the end of the log, the last depth may just be cut off)
                        self._warn_once(
                            self.streams.uavs[uid].topic("depth") or uid,
                            "unpaired",
                            f"no depth image within {DEPTH_TOL_NS / 1e6:g} ms of the header stamp of the "
                            f"colour image at {stamp} ns: such frames go without depth (nothing placed in "
                            "the world; counted in counters.frames_without_depth); do the two streams' "
                            "stamps agree?",
                        )
                else:
                    return out  # wait for its depth
            pend.waiting.pop(0)
            odom = self._pose_at(uid, stamp, odom)
            if not has_depth_stream:
                self.counters.frames_without_depth += 1
            if pend.last_stamp is not None and stamp == pend.last_stamp:
                self.counters.duplicate_frames += 1
                self._warn_once(
                    self.streams.uavs[uid].topic("image") or uid,
                    "duplicate",
                    f"an image repeats the stamp {stamp} ns of the one before it: dropped "
                    "(every such image is counted in counters.duplicate_frames)",
                )
                continue
            pend.last_stamp = stamp
            if depth is not None and depth.shape != image.shape[:2]:
                topic = self.streams.uavs[uid].topic("depth") or uid
                self._warn_once(
                    topic,
                    "shape",
                    f"depth images are {depth.shape[1]}x{depth.shape[0]} but the colour images are "
                    f"{image.shape[1]}x{image.shape[0]}: frames go without depth",
                )
                self.counters.frames_without_depth += 1
                depth = None
            try:
                out.append(self._generic_step(uid, t_log, image, encoding, depth, odom))
            except OutputError:  # the replay's own files: not the log's fault
                raise
            except DvnfcError as err:  # about the colour image, whichever message let it go
                topic = self.streams.uavs[uid].topic("image") or uid
                self._warn(topic, t_log, f"{topic} at t={t_log} ns: {err}")
        return out

    def _awaits_pose(self, uid: str, stamp: int) -> bool:
        """Whether odometry after `stamp` can still be expected soon: the latest sample is older
        than the image, by at most MAX_INTERP_GAP_NS, or none has come yet from a pose stream
        the UAV has (the first images of a bag whose odometry is logged later than the camera's
        went without a pose; MAX_WAITING bounds the wait of one that never comes)."""
        src = self._tf_uavs.get(uid)
        if src is not None:
            newest = self._tf.newest_stamp(src.chain)
        else:
            hist = self._pending[uid].odoms
            newest = hist[-1].t_ns if hist else None
            if newest is None:
                stream = self.streams.uavs[uid].get("odom")
                return stream is not None and stream.count > 0
        return newest is not None and newest < stamp <= newest + MAX_INTERP_GAP_NS

    def _pose_at(self, uid: str, stamp: int, held: Odometry | None) -> Odometry | None:
        """The pose at an image's stamp: interpolated between the odometry samples around it
        (position, velocity linearly, orientation by slerp, the covariance of the nearer) when
        they are at most MAX_INTERP_GAP_NS apart, the sample itself at an exact match, the
        latest sample when none came after the stamp (within MAX_INTERP_GAP_NS, and newer than
        `held`), else `held` (the odometry the stack had when the image came). A pose from tf is looked up
        at the stamp (`TfBuffer.compose_at`), else it is `held` too."""
        src = self._tf_uavs.get(uid)
        if src is not None:
            pose = self._tf.compose_at(src.chain, stamp, MAX_INTERP_GAP_NS)
            if pose is None:
                return held
            return _pose_odometry(stamp, pose[0], pose[1])
        hist = self._pending[uid].odoms
        i = bisect.bisect_right([o.t_ns for o in hist], stamp)
        if i == 0:
            return held
        a = hist[i - 1]
        if a.t_ns == stamp:
            return a
        if i == len(hist):  # none after it (the log ended): the latest, if newer than `held`
            newer = held is None or held.t_ns < a.t_ns
            return a if newer and stamp - a.t_ns <= MAX_INTERP_GAP_NS else held
        if hist[i].t_ns - a.t_ns > MAX_INTERP_GAP_NS:
            return held
        b = hist[i]
        p, q = pose_between(stamp, a.t_ns, a.p_world_m, a.q_xyzw, b.t_ns, b.p_world_m, b.q_xyzw)
        w = (stamp - a.t_ns) / (b.t_ns - a.t_ns)
        return Odometry(
            stamp,
            p,
            q,
            a.v_world_mps + w * (b.v_world_mps - a.v_world_mps),
            a.cov_p_m2 if w < 0.5 else b.cov_p_m2,
        )

    def _generic_step(
        self,
        uid: str,
        t_ns: int,
        image: np.ndarray,
        encoding: str,
        depth: np.ndarray | None,
        odom: Odometry | None,
    ) -> ReplayStep:
        stack = self.stacks[uid]
        latest = stack.odom
        self._count_frame(uid)
        if odom is None:
            self.counters.frames_without_odometry += 1
        stack.odom = odom  # the pose when the image came, not one that came while it waited
        try:
            step = stack.on_frame(self._frame(uid, t_ns, image, encoding, depth))
        finally:
            stack.odom = latest
        self._count(step)
        return ReplayStep(step, odom, None, self._took_heard(uid))

    def _took_heard(self, uid: str) -> tuple[TeammateMessage, ...]:
        """The UAV's teammates' messages since its previous step, and the list emptied."""
        heard = self._heard[uid]
        if not heard:
            return ()
        took = tuple(heard)
        heard.clear()
        return took

    def span_ns(self) -> tuple[int, int] | None:
        """Log times the replay runs from and to (`--from`/`--to` within the log); None for an
        empty log."""
        if self._range_ns is None:
            return None
        lo, hi = self._range_ns
        start = lo if self.start_ns is None else max(lo, self.start_ns)
        stop = hi if self.stop_ns is None else min(hi, self.stop_ns)
        return start, max(start, stop)

    def close(self) -> None:
        """Stop the reader thread and close the log; closing again does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._iter is not None:
                close = getattr(self._iter, "close", None)
                if close is not None:
                    close()  # the generator's finally stops and joins the reader thread
        finally:
            self._finalizer()

    def __enter__(self) -> Replayer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Release:
    """What a Replayer holds outside Python's reach: the prefetching reader thread (its stop flag
    and the thread, once started) and the open log. Called once, by `close()` or when the
    Replayer is collected unclosed; it holds no reference to the Replayer."""

    def __init__(self, reader: LogReader) -> None:
        self.reader = reader
        self.stop = threading.Event()
        self.thread: threading.Thread | None = None

    def __call__(self) -> None:
        self.stop.set()
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join(timeout=5.0)
        self.reader.close()


def world_geometry_empty() -> Any:
    from dvnfc_cli.config import WorldConfig

    return world_geometry(WorldConfig())


def _json_floats(values: Any) -> list[float | None]:
    """Numbers for a trace line, a non-finite one as null (a teammate's message in a foreign or
    damaged log may hold NaN, which the stack ignores but strict JSON cannot write)."""
    return [v if math.isfinite(v) else None for v in np.asarray(values, dtype=float).reshape(-1).tolist()]


def trace_record(rs: ReplayStep) -> dict[str, Any]:
    """One line of `--trace`: inputs, whether the detection was gated out, the local filter's and
    the fused estimate, covariance, cost, iterations, command."""
    s = rs.step
    det = s.detection
    rec: dict[str, Any] = {
        "t_ns": s.t_ns,
        "uav": s.uav_id,
        "odom_p_world_m": None if rs.odom is None else rs.odom.p_world_m.tolist(),
        "blob_centroid_px": None if det.blob is None else list(det.blob.centroid_px),
        "blob_depth_m": None if det.blob is None else det.blob.depth_m,
        "detection_p_world_m": None if det.p_world_m is None else det.p_world_m.tolist(),
        "gated": s.gated,
        "local_estimate_x": None if s.local is None else s.local.x.tolist(),
        "estimate_x": None if s.fused is None else s.fused.x.tolist(),
        "estimate_P": None if s.fused is None else s.fused.P.tolist(),
        "desired_p_world_m": None if s.desired is None else s.desired.p_world_m.tolist(),
        "desired_yaw_rad": None if s.desired is None else s.desired.yaw_rad,
        "cost": None if s.desired is None else s.desired.cost,
        "iterations": None if s.desired is None else s.desired.iterations,
        "teammates": [
            {
                "sender": m.estimate.uav_id,
                "received_ns": int(m.received_ns),
                "estimate_t_ns": int(m.estimate.t_ns),
                "estimate_x": _json_floats(m.estimate.x),
                "sender_p_world_m": _json_floats(m.sender_p_world_m),
            }
            for m in rs.teammates
        ],
    }
    return rec


def replay_topics_for_copy(reader: LogReader) -> Sequence[str]:
    """Ground-truth topics a replay run directory keeps from its source (for scoring), and a
    dvnfc log's tf tree (its frames are the replay's; another bag's are not)."""
    names = {t.name for t in reader.topics()}
    kept = {"/dvnfc/status", "/dvnfc/events"}
    if "dvnfc" in reader.metadata():
        kept.add(rosmsg.TF_TOPIC)  # not /tf_static: the replay writes its own (the mounts it used)
    keep = [n for n in names if n.endswith("/ground_truth/pose") or n in kept]
    return sorted(keep)


_MAX_OFFSET_S = 1e9
"""--from/--to beyond this (31 years) mean "past the end of any log": held there, so that their
nanoseconds fit the readers' 64-bit integers (1e12 s made a healthy sqlite3 bag look corrupt,
1e308 s overflowed)."""


def _ns(offset_s: float) -> int:
    """Nanoseconds of a --from/--to offset (seconds from the log's start), at most _MAX_OFFSET_S."""
    return round(min(offset_s, _MAX_OFFSET_S) * 1e9)
