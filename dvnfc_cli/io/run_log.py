"""The run log sink: every SPEC topic of a closed-loop run into `run.mcap` as ROS 2 messages.

Rates: odometry and ground truth at the control rate, camera topics at the camera rate, the
stack's outputs when they are produced, teammates' messages when they were received.
The camera mount (exact 3x3 rotation and offset) and the resolved scenario go into the MCAP
metadata, so the log alone is enough to replay or re-simulate the run.

`RunLogEncoder` turns sink calls into messages, synchronously. `McapRunSink` is the SimSink in
front of it: it hands every call, in order, to the encoder running either on a writer thread
of this process (`writer="thread"`: replay, which copies arbitrary bag messages) or in a
writer process of its own (`writer="process"`, simulate): message building, CDR encoding, image
compression and MCAP chunking then run on the other core, clear of the loop's GIL. Either way
the encoder sees the same calls in the same order, so the file is the same.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import struct
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from dvnfc_cli import __version__, records
from dvnfc_cli.core.geometry import all_finite, rot_to_quat
from dvnfc_cli.errors import BagError, OutputError
from dvnfc_cli.io import cdr, rosmsg
from dvnfc_cli.io.mcap_log import McapLogWriter
from dvnfc_cli.io.rosmsg import HUMAN_GT_TOPIC, UavTopics
from dvnfc_cli.io.writer_process import WriterProcess, process_writer_available
from dvnfc_cli.records import FloatArray, Odometry, TeammateMessage
from dvnfc_cli.sim.sinks import CameraTick, UavTick

if TYPE_CHECKING:  # not imported at run time: the writer process has no use for the log readers
    from dvnfc_cli.io.bag_reader import LogReader

STATUS_TOPIC = "/dvnfc/status"
"""Per control tick with a clearance sample: clearance per UAV and current collisions (JSON)."""
CAMERA_TICK_TOPIC = "/dvnfc/camera_tick"
"""Per camera tick of a UAV: detected, ground-truth visibility, dropout (JSON). Wall-clock
timings are never logged (payloads are deterministic); they go to summary.json."""


PackedArray = tuple[bytes, tuple[int, ...]]
"""A float64 array as its bytes and shape: pickles in a fraction of an array's reduce."""


def _pack_array(a: FloatArray) -> PackedArray:
    arr = np.asarray(a, dtype=np.float64)
    return arr.tobytes(), arr.shape


def _unpack_array(packed: PackedArray) -> FloatArray:
    """The array `_pack_array` packed, bit for bit (writable, C order)."""
    data, shape = packed
    return np.frombuffer(bytearray(data), dtype=np.float64).reshape(shape)


def _pack_optional(a: FloatArray | None) -> PackedArray | None:
    return None if a is None else _pack_array(a)


def _unpack_optional(packed: PackedArray | None) -> FloatArray | None:
    return None if packed is None else _unpack_array(packed)


PackedEstimate = tuple[int, str, PackedArray, PackedArray]
"""(t_ns, uav_id, x, P) of a records.Estimate."""


PackedBroadcast = tuple[PackedEstimate, PackedArray, PackedArray | None]
"""(estimate, sender_p_world_m, sender_desired_world_m) of a packed TeammateMessage."""


def _pack_estimate(est: records.Estimate) -> PackedEstimate:
    return int(est.t_ns), est.uav_id, _pack_array(est.x), _pack_array(est.P)


def _unpack_estimate(packed: PackedEstimate) -> records.Estimate:
    t_ns, uav_id, x, P = packed
    return records.Estimate(t_ns, uav_id, _unpack_array(x), _unpack_array(P))


IntrinsicsValues = tuple[int, int, float, float, float, float]
"""(width_px, height_px, fx_px, fy_px, cx_px, cy_px) of a records.Intrinsics."""


class PackedCameraTick(NamedTuple):
    """What the run log needs of a CameraTick, in plain values: a camera tick's records (the
    stack's step, its detection's blob and contour, its local estimate) pickled as they are
    cost the loop ~18 us a tick; this form about a fifth of it."""

    t_ns: int
    uav_id: str
    rgb: np.ndarray | None
    depth_mm: np.ndarray | None
    rgb_compressed: tuple[str, bytes] | None
    intrinsics: IntrinsicsValues
    mount: tuple[PackedArray, PackedArray] | None
    """(R_body_cam, p_body_cam_m) with the UAV's first camera tick, None after it."""
    detection: tuple[int, PackedArray | None, PackedArray | None]
    """(t_ns, p_world_m, cov_world_m2) of the detection."""
    blob_seen: bool
    """The detector found a colour blob (placed or not); a detection read back from a log
    (replay) has lost its blob, not had none."""
    fused: PackedEstimate | None
    desired: tuple[int, str, PackedArray, float, float, int] | None
    """(t_ns, uav_id, p_world_m, yaw_rad, cost, iterations) of the desired pose."""
    gated: bool
    gt_visible: bool
    dropped: bool


def pack_camera_tick(tick: CameraTick, *, with_mount: bool) -> PackedCameraTick:
    step = tick.step
    det, fused, des, K = step.detection, step.fused, step.desired, tick.intrinsics
    return PackedCameraTick(
        t_ns=int(tick.t_ns),
        uav_id=tick.uav_id,
        rgb=tick.rgb,
        depth_mm=tick.depth_mm,
        rgb_compressed=tick.rgb_compressed,
        intrinsics=(K.width_px, K.height_px, K.fx_px, K.fy_px, K.cx_px, K.cy_px),
        mount=(_pack_array(tick.R_body_cam), _pack_array(tick.p_body_cam_m)) if with_mount else None,
        detection=(int(det.t_ns), _pack_optional(det.p_world_m), _pack_optional(det.cov_world_m2)),
        blob_seen=det.blob is not None or det.found,
        fused=None if fused is None else _pack_estimate(fused),
        desired=(
            None
            if des is None
            else (des.t_ns, des.uav_id, _pack_array(des.p_world_m), des.yaw_rad, des.cost, des.iterations)
        ),
        gated=step.gated,
        gt_visible=tick.gt_visible,
        dropped=tick.dropped,
    )


def _floats(packed: PackedArray) -> list[Any]:
    """`_unpack_array(packed).tolist()` (the same floats, bit for bit) without the array."""
    data, shape = packed
    return memoryview(data).cast("d", shape).tolist()


def _detection_msgs(
    uav_id: str, t_ns: int, p: PackedArray | None, cov: PackedArray | None
) -> tuple[bytes, bytes] | None:
    """= cdr.detection of the records.Detection these packed values make."""
    if p is None:
        return None
    if p[1] == (3,) and (cov is None or cov[1] == (3, 3)):
        p_list = _floats(p)
        return cdr.point_stamped(t_ns, p_list), cdr.pose_cov(
            t_ns, p_list, _ZERO_COV3 if cov is None else _floats(cov)
        )
    return cdr.detection(records.Detection(t_ns, uav_id, None, _unpack_array(p), _unpack_optional(cov)))


_ZERO_COV3 = ((0.0, 0.0, 0.0),) * 3


def _desired_pose_msg(packed: tuple[int, str, PackedArray, float, float, int]) -> bytes:
    """= serialize(rosmsg.desired_pose_msg(the records.DesiredPose of `packed`)), without a
    message object (rosbags' serialize costs ~30 us a message)."""
    t_ns, uav_id, p, yaw_rad, cost, iterations = packed
    if p[1] == (3,):
        half = 0.5 * float(yaw_rad)  # desired_pose_msg's quaternion
        return cdr.pose_stamped(t_ns, _floats(p), (0.0, 0.0, math.sin(half), math.cos(half)))
    desired = records.DesiredPose(t_ns, uav_id, _unpack_array(p), yaw_rad, cost, iterations)
    return rosmsg.serialize(rosmsg.desired_pose_msg(desired))  # its shape check and error


def _human_estimate_msgs(packed: PackedEstimate) -> tuple[bytes, bytes]:
    """= cdr.human_estimate of the unpacked estimate."""
    t_ns, _, x, P = packed
    if x[1] == (6,) and P[1] == (6, 6):
        x_list, P_rows = _floats(x), _floats(P)
        return cdr.pose_cov(t_ns, x_list[:3], [r[:3] for r in P_rows[:3]]), cdr.estimate_state(x_list, P_rows)
    return cdr.human_estimate(_unpack_estimate(packed))  # its shape checks and errors


_JSON_BOOL: dict[object, str] = {True: "true", False: "false"}


def _camera_tick_msg(
    tp: UavTopics, uav_json: str, flags: tuple[Any, Any, Any, Any, Any], iterations: Any, cost: Any
) -> bytes:
    """= cdr.json of the /dvnfc/camera_tick payload, its canonical text put together directly
    when every value is a plain bool, int, finite float or None (the sink sends those)."""
    blob, detected, dropped, gated, gt_visible = flags
    if (
        all(type(f) is bool for f in flags)
        and (iterations is None or type(iterations) is int)
        and (cost is None or (type(cost) is float and math.isfinite(cost)))
    ):
        return cdr.string(
            f'{{"blob":{_JSON_BOOL[blob]},"cost":{"null" if cost is None else repr(cost)},'
            f'"detected":{_JSON_BOOL[detected]},"dropped":{_JSON_BOOL[dropped]},'
            f'"gated":{_JSON_BOOL[gated]},"gt_visible":{_JSON_BOOL[gt_visible]},'
            f'"iterations":{"null" if iterations is None else int.__repr__(iterations)},"uav":{uav_json}}}'
        )
    return cdr.json(
        {
            "uav": tp.uav_id,
            "detected": detected,
            "blob": blob,
            "gated": gated,
            "gt_visible": gt_visible,
            "dropped": dropped,
            "iterations": iterations,
            "cost": cost,
        }
    )


_UAV_DOUBLES = struct.Struct("<26d")
"""A control tick of one UAV for the writer: its odometry's position, quaternion, 3x3 position
covariance (row by row) and body velocity, then its true position and quaternion. Packed
doubles are CDR's own form: the writer slices them into the messages, and neither side makes a
float object per number (pickled lists of floats were most of a batch's size and time)."""
_ODOM_BYTES = (3 + 4 + 9 + 3) * 8
_POSE_DOUBLES = struct.Struct("<7d")
"""A position and quaternion (the human's ground truth)."""


class ImageMode:
    PNG = "png"
    JPEG = "jpeg"
    NONE = "none"


RECEIVED_KEPT = 32
"""Broadcasts whose /K/received JSON the encoder keeps for their other receivers."""
QUEUE_DEPTH = 64
"""Batches buffered for the writer thread (bounded: the loop waits rather than grow)."""
BATCH_CALLS = 256
"""Sink calls handed to the writer together: FLUSH_TICKS control ticks' calls (flushed at a
status call) or this many, whichever comes first."""
FLUSH_TICKS = 10
"""Control ticks per batch (0.1 s simulated at 100 Hz): what a SIGKILL can lose at most. One
batch per tick costs the loop a pickle and a pipe write per tick."""


class RunLogEncoder:
    """Writes the run log from sink calls; runs wherever the writer is (thread or process)."""

    def __init__(self, path: Path, *, uav_ids: list[str], metadata: dict[str, dict[str, str]], images: str):
        meta = {"dvnfc": {"version": __version__}, **metadata}
        self.path = Path(path)
        self.writer = McapLogWriter(path, metadata=meta)
        self.images = images
        self.topics = {u: UavTopics(u) for u in uav_ids}
        self._uav_json = {u: rosmsg.dumps_canonical(u) for u in uav_ids}
        self._camera_info: dict[tuple[str, IntrinsicsValues], bytes] = {}
        for tp in self.topics.values():  # SPEC's stack outputs exist even for a UAV that never
            for topic, msgtype in (  # detects, so a script finds every topic of the table
                (tp.detection, rosmsg.POINT_STAMPED),
                (tp.detection_covariance, rosmsg.POSE_COV_STAMPED),
                (tp.human_estimate, rosmsg.POSE_COV_STAMPED),
                (tp.human_estimate_state, rosmsg.FLOAT64_MULTI_ARRAY),
                (tp.desired_pose, rosmsg.POSE_STAMPED),
            ):
                self.writer.declare(topic, msgtype)
        self._received_parts: dict[PackedBroadcast, tuple[str, str]] = {}
        """`rosmsg.received_json_parts` of the latest broadcasts, by their packed values."""
        self._sender_json: dict[str, str] = {}

    def odom(
        self,
        uav_id: str,
        t_ns: int,
        p_world_m: list[float],
        q_xyzw: list[float],
        v_body_mps: list[float],
        cov_p_m2: list[list[float]],
    ) -> None:
        self.odom_at(uav_id, t_ns, t_ns, p_world_m, q_xyzw, v_body_mps, cov_p_m2)

    def odom_at(
        self,
        uav_id: str,
        log_ns: int,
        stamp_ns: int,
        p_world_m: list[float],
        q_xyzw: list[float],
        v_body_mps: list[float],
        cov_p_m2: list[list[float]],
    ) -> None:
        """`odom` with a header stamp other than the log time (a replay of another bag)."""
        data = cdr.odometry(stamp_ns, p_world_m, q_xyzw, v_body_mps, cov_p_m2, uav_id=uav_id)
        self.writer.write(self.topics[uav_id].odom, rosmsg.ODOMETRY, log_ns, data)

    def pose(self, topic: str, t_ns: int, p_world_m: list[float], q_xyzw: list[float]) -> None:
        self.writer.write(topic, rosmsg.POSE_STAMPED, t_ns, cdr.pose_stamped(t_ns, p_world_m, q_xyzw))

    def ground_truth(self, uav_id: str, t_ns: int, p_world_m: list[float], q_xyzw: list[float]) -> None:
        tp = self.topics[uav_id]
        self.pose(tp.ground_truth_pose, t_ns, p_world_m, q_xyzw)
        # the same pose as tf (world -> K/base_link): with /tf_static's camera mount, a viewer
        # (Foxglove's 3D panel) places the UAV, its camera and what the camera saw
        data = cdr.tf_message(t_ns, rosmsg.WORLD_FRAME, tp.base_frame, p_world_m, q_xyzw)
        self.writer.write(rosmsg.TF_TOPIC, rosmsg.TF_MESSAGE, t_ns, data)

    def uav(self, uav_id: str, t_ns: int, floats: bytes) -> None:
        """One control tick of a UAV as `on_uav` packed it (`_UAV_DOUBLES`): /K/odom, then its
        ground truth as /K/ground_truth/pose and /tf, as `odom` and `ground_truth` write them."""
        tp = self.topics[uav_id]
        if len(floats) != _UAV_DOUBLES.size:
            raise ValueError(f"{uav_id}: a control tick needs {_UAV_DOUBLES.size} bytes, got {len(floats)}")
        truth = floats[_ODOM_BYTES:]
        write = self.writer.write
        write(tp.odom, rosmsg.ODOMETRY, t_ns, cdr.odometry_packed(t_ns, floats[:_ODOM_BYTES], uav_id=uav_id))
        write(tp.ground_truth_pose, rosmsg.POSE_STAMPED, t_ns, cdr.pose_stamped_packed(t_ns, truth))
        tf = cdr.tf_message_packed(t_ns, rosmsg.WORLD_FRAME, tp.base_frame, truth)
        write(rosmsg.TF_TOPIC, rosmsg.TF_MESSAGE, t_ns, tf)

    def human(self, t_ns: int, floats: bytes) -> None:
        """The human's ground truth as `on_human` packed it (`_POSE_DOUBLES`)."""
        self.writer.write(HUMAN_GT_TOPIC, rosmsg.POSE_STAMPED, t_ns, cdr.pose_stamped_packed(t_ns, floats))

    def received(
        self,
        uav_id: str,
        received_ns: int,
        estimate: PackedEstimate,
        sender_p_world_m: PackedArray,
        sender_desired_world_m: PackedArray | None,
    ) -> None:
        """A teammate's message as `on_received` packed it.

        A broadcast reaches every teammate: its JSON around received_ns (most of the cost: float
        repr) is made once, for the first receiver, and kept by its packed values."""
        key = (estimate, sender_p_world_m, sender_desired_world_m)
        parts = self._received_parts.get(key)
        if parts is None:
            parts = self._received_parts_of(*key)
            if len(self._received_parts) >= RECEIVED_KEPT:
                self._received_parts.clear()
            self._received_parts[key] = parts
        data = cdr.string(f"{parts[0]}{int(received_ns)}{parts[1]}")
        self.writer.write(self.topics[uav_id].received, rosmsg.STRING, received_ns, data)

    def _received_parts_of(
        self, estimate: PackedEstimate, sender_p: PackedArray, desired: PackedArray | None
    ) -> tuple[str, str]:
        """`rosmsg.received_json_parts` of a packed broadcast: from its floats without arrays
        when it has the usual shapes and finite numbers, else by the message itself."""
        t_ns, sender, x, P = estimate
        shapes = (x[1], P[1], sender_p[1], (3,) if desired is None else desired[1])
        if shapes == ((6,), (6, 6), (3,), (3,)):
            sender_json = self._sender_json.get(sender)
            if sender_json is None:
                sender_json = self._sender_json[sender] = rosmsg.dumps_canonical(str(sender))
            parts = rosmsg.received_json_parts_of_lists(
                sender_json,
                t_ns,
                _floats(x),
                _floats(P),
                _floats(sender_p),
                None if desired is None else _floats(desired),
            )
            if parts is not None:
                return parts
        est, p = _unpack_estimate(estimate), _unpack_array(sender_p)
        return rosmsg.received_json_parts(TeammateMessage(0, est, p, _unpack_optional(desired)))

    def camera(self, *fields: Any) -> None:
        """One camera tick: the fields of its `pack_camera_tick`."""
        tick = PackedCameraTick(*fields)
        t, uid = tick.t_ns, tick.uav_id
        tp = self.topics[uid]
        write = self.writer.write
        if tick.mount is not None:  # the UAV's first camera tick
            R_body_cam, p_body_cam_m = (_unpack_array(a) for a in tick.mount)
            self.writer.add_metadata(
                f"{CAMERA_MOUNT_PREFIX}{uid}",
                {
                    "R_body_cam": rosmsg.dumps_canonical(R_body_cam),
                    "p_body_cam_m": rosmsg.dumps_canonical(p_body_cam_m),
                },
            )
            mount = cdr.tf_message(
                t, tp.base_frame, tp.camera_frame, p_body_cam_m.tolist(), rot_to_quat(R_body_cam).tolist()
            )
            write(rosmsg.TF_STATIC_TOPIC, rosmsg.TF_MESSAGE, t, mount)
        info = cdr.stamp(t) + self._camera_info_tail(tp, tick.intrinsics)
        write(tp.camera_info, rosmsg.CAMERA_INFO, t, info)
        if tick.rgb_compressed is not None and self.images != ImageMode.NONE:
            self.writer.write_msg(
                tp.image_compressed,
                t,
                rosmsg.compressed_image_msg_of(t, *tick.rgb_compressed, frame_id=tp.camera_frame),
            )
        elif tick.rgb is not None and self.images != ImageMode.NONE:
            self.writer.write_msg(
                tp.image_compressed,
                t,
                rosmsg.compressed_image_msg(t, tick.rgb, frame_id=tp.camera_frame, fmt=self.images),
            )
        if tick.depth_mm is not None and self.images != ImageMode.NONE:
            # SPEC's raw 16UC1 Image: 150 kB a frame, which the MCAP's zstd chunks hold in
            # about 10 kB thanks to the depth sensor's steps (sim/depth_sensor.py)
            self.writer.write_msg(
                tp.depth, t, rosmsg.image_msg(t, tick.depth_mm, "16UC1", frame_id=tp.camera_frame)
            )
        det_t_ns, det_p, det_cov = tick.detection
        det_msgs = _detection_msgs(uid, det_t_ns, det_p, det_cov)
        if det_msgs is not None:
            write(tp.detection, rosmsg.POINT_STAMPED, t, det_msgs[0])
            write(tp.detection_covariance, rosmsg.POSE_COV_STAMPED, t, det_msgs[1])
        if tick.fused is not None:
            est_msg, state_msg = _human_estimate_msgs(tick.fused)
            write(tp.human_estimate, rosmsg.POSE_COV_STAMPED, t, est_msg)
            write(tp.human_estimate_state, rosmsg.FLOAT64_MULTI_ARRAY, t, state_msg)
        iterations = cost = None
        if tick.desired is not None:
            cost, iterations = tick.desired[4:]
            write(tp.desired_pose, rosmsg.POSE_STAMPED, t, _desired_pose_msg(tick.desired))
        flags = (tick.blob_seen, det_p is not None, tick.dropped, tick.gated, tick.gt_visible)
        write(
            CAMERA_TICK_TOPIC,
            rosmsg.STRING,
            t,
            _camera_tick_msg(tp, self._uav_json[uid], flags, iterations, cost),
        )

    def _camera_info_tail(self, tp: UavTopics, intrinsics: IntrinsicsValues) -> bytes:
        """A UAV's camera_info after its stamp (constant for the same intrinsics)."""
        key = (tp.uav_id, intrinsics)
        tail = self._camera_info.get(key)
        if tail is None:
            tail = cdr.camera_info(0, records.Intrinsics(*intrinsics), frame_id=tp.camera_frame)[12:]
            if len(self._camera_info) >= 64:
                self._camera_info.clear()
            self._camera_info[key] = tail
        return tail

    def status(self, t_ns: int, clearance_m: dict[str, float], collisions: list[tuple[str, str]]) -> None:
        self.writer.write(
            STATUS_TOPIC,
            rosmsg.STRING,
            t_ns,
            cdr.json(
                {
                    "clearance_m": {k: float(v) for k, v in clearance_m.items()},
                    "collisions": [list(c) for c in collisions],
                }
            ),
        )

    def copy(self, topic: str, t_ns: int, msg: object) -> None:
        self.writer.write_msg(topic, t_ns, msg)

    def event(self, t_ns: int, kind: str, data: dict[str, object]) -> None:
        text = rosmsg.event_msg(t_ns, kind, **data).data  # = serialize of the std_msgs/String
        self.writer.write(rosmsg.EVENTS_TOPIC, rosmsg.STRING, t_ns, cdr.string(text))

    def run(self, calls: list[tuple[str, tuple[Any, ...]]]) -> None:
        """Apply a batch of (method name, arguments) in order."""
        for name, args in calls:
            getattr(self, name)(*args)

    def close(self) -> None:
        self.writer.close()


class _WriterThread:
    """Runs the encoder's batches in order on one background thread.

    Image encoding (cv2) and chunk compression (zstd) release the GIL, so on a multi-core
    machine they overlap with rendering and physics; building and CDR-encoding messages does not.
    """

    def __init__(self, encoder: RunLogEncoder) -> None:
        self._encoder = encoder
        self._q: queue.Queue[list[tuple[str, tuple[Any, ...]]] | None] = queue.Queue(maxsize=QUEUE_DEPTH)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="dvnfc-log-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            batch = self._q.get()
            if batch is None:
                return
            if self._error is None:
                try:
                    self._encoder.run(batch)
                except BaseException as err:  # re-raised on the main thread
                    self._error = err

    def submit(self, batch: list[tuple[str, tuple[Any, ...]]]) -> None:
        if self._error is not None:
            raise self._failure()
        self._q.put(batch)

    def _failure(self) -> BaseException:
        """A batch's error as the user should see it: a write that failed (a full disk, a file
        size limit) is one line naming the log (exit 2), as the writer process says it."""
        err = self._error
        assert err is not None
        if isinstance(err, OSError):
            return OutputError(f"writing the log failed: {err.strerror or err}", path=self._encoder.path)
        return err

    def finish(self) -> None:
        """Drain every queued batch, stop the thread, close the log, re-raise a batch's error."""
        self._q.put(None)
        self._thread.join()
        if self._error is None:
            self._encoder.close()
            return
        with contextlib.suppress(Exception):  # what it holds is finalised as far as it can be
            self._encoder.close()
        raise self._failure()


class McapRunSink:
    """A SimSink writing the run log through a writer thread or a writer process."""

    def __init__(
        self,
        path: Path,
        *,
        uav_ids: list[str],
        metadata: dict[str, dict[str, str]],
        images: str = ImageMode.PNG,
        writer: str = "thread",
    ) -> None:
        args = (Path(path), list(uav_ids), dict(metadata), images)
        self._backend: _WriterThread | WriterProcess
        if writer == "process" and process_writer_available():
            self._backend = WriterProcess(args)
        elif writer in ("thread", "process"):
            self._backend = _WriterThread(
                RunLogEncoder(args[0], uav_ids=args[1], metadata=args[2], images=images)
            )
        else:
            raise ValueError(f"writer must be thread or process, not {writer!r}")
        self._pending: list[tuple[str, tuple[Any, ...]]] = []
        self._ticks_pending = 0
        self._mounts_sent: set[str] = set()
        """UAVs whose camera mount went to the log (with their first camera tick)."""
        self._closed = False

    def _call(self, name: str, *args: Any) -> None:
        self._pending.append((name, args))
        if len(self._pending) >= BATCH_CALLS:
            self._flush()

    def _flush(self) -> None:
        self._ticks_pending = 0
        if self._pending:
            batch, self._pending = self._pending, []
            self._backend.submit(batch)

    def on_uav(self, tick: UavTick) -> None:
        o = tick.odom
        v_body = tick.v_body_mps if tick.v_body_mps is not None else rosmsg.body_velocity_mps(o)
        c0, c1, c2 = o.cov_p_m2.tolist()
        floats = _UAV_DOUBLES.pack(
            *o.p_world_m.tolist(),
            *o.q_xyzw.tolist(),
            *c0,
            *c1,
            *c2,
            *v_body.tolist(),
            *tick.p_true_m.tolist(),
            *tick.q_true_xyzw.tolist(),
        )
        self._call("uav", tick.uav_id, tick.t_ns, floats)

    def on_odometry(self, uav_id: str, log_ns: int, odom: Odometry, v_body_mps: FloatArray) -> None:
        """/K/odom alone, at log time `log_ns` (header stamp `odom.t_ns`): the odometry a replayed
        stack consumed, in simulate's message format. `v_body_mps` is the twist the message
        carries (the source message's own, so decoding it gives back `odom` bit for bit)."""
        self._call(
            "odom_at",
            uav_id,
            int(log_ns),
            int(odom.t_ns),
            odom.p_world_m.tolist(),
            odom.q_xyzw.tolist(),
            v_body_mps.tolist(),
            odom.cov_p_m2.tolist(),
        )

    def on_human(self, t_ns: int, p_world_m: FloatArray, q_xyzw: FloatArray) -> None:
        self._call("human", t_ns, _POSE_DOUBLES.pack(*p_world_m.tolist(), *q_xyzw.tolist()))

    def on_received(self, uav_id: str, msg: TeammateMessage) -> None:
        self._call(
            "received",
            uav_id,
            int(msg.received_ns),
            _pack_estimate(msg.estimate),
            _pack_array(msg.sender_p_world_m),
            _pack_optional(msg.sender_desired_world_m),
        )

    def on_camera(self, tick: CameraTick) -> None:
        first = tick.uav_id not in self._mounts_sent
        self._mounts_sent.add(tick.uav_id)
        self._call("camera", *pack_camera_tick(tick, with_mount=first))

    def on_status(self, t_ns: int, clearance_m: dict[str, float], collisions: list[tuple[str, str]]) -> None:
        if clearance_m or collisions:
            self._call("status", t_ns, clearance_m, collisions)
        self._ticks_pending += 1  # the end of a control tick
        if self._ticks_pending >= FLUSH_TICKS:
            self._flush()

    def copy_msg(self, topic: str, t_ns: int, msg: object) -> None:
        """Write a message read from another log (replay keeps its source's ground truth)."""
        self._call("copy", topic, t_ns, msg)

    def on_event(self, t_ns: int, kind: str, data: dict[str, object]) -> None:
        self._call("event", t_ns, kind, data)

    def close(self) -> None:
        """Write everything queued and finalise the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush()
        finally:
            self._backend.finish()

    @property
    def writer_cpu_s(self) -> float | None:
        """CPU seconds of the writer process once closed (None: a writer thread, not measured)."""
        return self._backend.cpu_s if isinstance(self._backend, WriterProcess) else None


CAMERA_MOUNT_PREFIX = "camera_mount/"
"""Metadata record name of a UAV's camera mount, before its id."""


def _mount_array(reader: LogReader, name: str, rec: dict[str, str], key: str, shape: tuple[int, ...]) -> Any:
    """One array of a log's `camera_mount/K` metadata record; a BagError naming it if it is unusable."""
    try:
        a = np.asarray(json.loads(rec[key]), dtype=np.float64).reshape(shape)
    except KeyError:
        raise BagError(f"metadata {name!r}: no {key!r}", path=reader.path) from None
    except (ValueError, TypeError) as err:  # json's JSONDecodeError is a ValueError
        raise BagError(
            f"metadata {name!r}: {key!r} is not a JSON array of {'x'.join(map(str, shape))} numbers "
            f"({str(err).splitlines()[0] if str(err) else type(err).__name__})",
            path=reader.path,
        ) from err
    if not all_finite(a):
        raise BagError(f"metadata {name!r}: {key!r} has non-finite numbers", path=reader.path)
    return a


def recorded_camera_mounts(reader: LogReader) -> dict[str, tuple[FloatArray, FloatArray]]:
    """(R_body_cam, p_body_cam_m) per UAV, as a dvnfc log recorded them (its `camera_mount/K`
    metadata, written at the UAV's first camera tick); a BagError naming a damaged record."""
    out: dict[str, tuple[FloatArray, FloatArray]] = {}
    for name, rec in reader.metadata().items():
        if name.startswith(CAMERA_MOUNT_PREFIX):
            uid = name.split("/", 1)[1]
            R = _mount_array(reader, name, rec, "R_body_cam", (3, 3))
            p = _mount_array(reader, name, rec, "p_body_cam_m", (3,))
            out[uid] = (R, p)
    return out
