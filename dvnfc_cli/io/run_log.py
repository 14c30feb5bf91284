"""The run log sink: every SPEC topic of a closed-loop run into `run.mcap` as ROS 2 messages.

Rates: odometry and ground truth at the control rate, camera topics at the camera rate, the
stack's outputs when they are produced, teammates' messages when they were received.
The camera mount (exact 3x3 rotation and offset) and the resolved scenario go into the MCAP
metadata, so the log alone is enough to replay or re-simulate the run.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from pathlib import Path

from dvnfc_cli import __version__
from dvnfc_cli.io import rosmsg
from dvnfc_cli.io.mcap_log import McapLogWriter
from dvnfc_cli.io.rosmsg import HUMAN_GT_TOPIC, UavTopics
from dvnfc_cli.records import FloatArray, TeammateMessage
from dvnfc_cli.sim.sinks import CameraTick, UavTick

STATUS_TOPIC = "/dvnfc/status"
"""Per control tick with a clearance sample: clearance per UAV and current collisions (JSON)."""
CAMERA_TICK_TOPIC = "/dvnfc/camera_tick"
"""Per camera tick of a UAV: detected, ground-truth visibility, dropout (JSON). Wall-clock
timings are never logged (payloads are deterministic); they go to summary.json."""


class ImageMode:
    PNG = "png"
    JPEG = "jpeg"
    NONE = "none"


QUEUE_DEPTH = 64
"""Camera ticks buffered for the writer thread (bounded: the loop waits rather than grow)."""


class _WriterThread:
    """Runs the log's encoding and writing jobs in order on one background thread.

    Image encoding (cv2) and chunk compression (zstd) release the GIL, so on a multi-core
    machine they overlap with rendering and physics. Jobs run strictly in submission order,
    so the file is the same as if written inline.
    """

    def __init__(self) -> None:
        self._q: queue.Queue[Callable[[], None] | None] = queue.Queue(maxsize=QUEUE_DEPTH)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="dvnfc-log-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            if self._error is None:
                try:
                    job()
                except BaseException as err:  # re-raised on the main thread
                    self._error = err

    def submit(self, job: Callable[[], None]) -> None:
        if self._error is not None:
            raise self._error
        self._q.put(job)

    def finish(self) -> None:
        """Drain every queued job, stop the thread, re-raise a job's error."""
        self._q.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error


class McapRunSink:
    """A SimSink writing the run log (camera ticks encoded and written on a writer thread)."""

    def __init__(
        self,
        path: Path,
        *,
        uav_ids: list[str],
        metadata: dict[str, dict[str, str]],
        images: str = ImageMode.PNG,
    ) -> None:
        meta = {"dvnfc": {"version": __version__}, **metadata}
        self.writer = McapLogWriter(path, metadata=meta)
        self.images = images
        self.topics = {u: UavTopics(u) for u in uav_ids}
        self._mounts_written: set[str] = set()
        self._thread = _WriterThread()
        self._closed = False

    def _w(self, topic: str, t_ns: int, msg: object) -> None:
        self._thread.submit(lambda: self.writer.write_msg(topic, t_ns, msg))

    def on_uav(self, tick: UavTick) -> None:
        tp = self.topics[tick.uav_id]
        msg = (
            tick.odom_msg if tick.odom_msg is not None else rosmsg.odometry_msg(tick.odom, uav_id=tick.uav_id)
        )
        self._w(tp.odom, tick.t_ns, msg)
        self._w(
            tp.ground_truth_pose,
            tick.t_ns,
            rosmsg.pose_stamped_msg(tick.t_ns, tick.p_true_m, tick.q_true_xyzw),
        )

    def on_human(self, t_ns: int, p_world_m: FloatArray, q_xyzw: FloatArray) -> None:
        self._w(HUMAN_GT_TOPIC, t_ns, rosmsg.pose_stamped_msg(t_ns, p_world_m, q_xyzw))

    def on_received(self, uav_id: str, msg: TeammateMessage) -> None:
        self._w(self.topics[uav_id].received, msg.received_ns, rosmsg.received_msg(msg))

    def on_camera(self, tick: CameraTick) -> None:
        self._thread.submit(lambda: self._write_camera(tick))

    def _write_camera(self, tick: CameraTick) -> None:
        tp = self.topics[tick.uav_id]
        t = tick.t_ns
        if tick.uav_id not in self._mounts_written:
            self._mounts_written.add(tick.uav_id)
            self.writer.add_metadata(
                f"camera_mount/{tick.uav_id}",
                {
                    "R_body_cam": rosmsg.dumps_canonical(tick.R_body_cam),
                    "p_body_cam_m": rosmsg.dumps_canonical(tick.p_body_cam_m),
                },
            )
        self.writer.write_msg(
            tp.camera_info, t, rosmsg.camera_info_msg(t, tick.intrinsics, frame_id=tp.camera_frame)
        )
        if tick.rgb is not None and self.images != ImageMode.NONE:
            self.writer.write_msg(
                tp.image_compressed,
                t,
                rosmsg.compressed_image_msg(t, tick.rgb, frame_id=tp.camera_frame, fmt=self.images),
            )
        if tick.depth_mm is not None and self.images != ImageMode.NONE:
            # lossless 16UC1 PNG (image_transport's compressedDepth): a raw depth Image on
            # /K/camera/depth would be 150 kB a frame, 1.8 GB for the default run
            self.writer.write_msg(
                tp.depth_compressed,
                t,
                rosmsg.compressed_depth_msg(t, tick.depth_mm, frame_id=tp.camera_frame),
            )
        step = tick.step
        det_msgs = rosmsg.detection_msgs(step.detection)
        if det_msgs is not None:
            self.writer.write_msg(tp.detection, t, det_msgs[0])
            self.writer.write_msg(tp.detection_covariance, t, det_msgs[1])
        if step.fused is not None:
            self.writer.write_msg(tp.human_estimate, t, rosmsg.human_estimate_msg(step.fused))
            self.writer.write_msg(tp.human_estimate_state, t, rosmsg.human_estimate_state_msg(step.fused))
        if step.desired is not None:
            self.writer.write_msg(tp.desired_pose, t, rosmsg.desired_pose_msg(step.desired))
        self.writer.write_msg(
            CAMERA_TICK_TOPIC,
            t,
            rosmsg.json_msg(
                {
                    "uav": tick.uav_id,
                    "detected": step.detection.found,
                    "blob": step.detection.blob is not None,
                    "gated": step.gated,
                    "gt_visible": tick.gt_visible,
                    "dropped": tick.dropped,
                    "iterations": None if step.desired is None else step.desired.iterations,
                    "cost": None if step.desired is None else step.desired.cost,
                }
            ),
        )

    def on_status(self, t_ns: int, clearance_m: dict[str, float], collisions: list[tuple[str, str]]) -> None:
        if clearance_m or collisions:
            self._w(
                STATUS_TOPIC,
                t_ns,
                rosmsg.json_msg(
                    {
                        "clearance_m": {k: float(v) for k, v in clearance_m.items()},
                        "collisions": [list(c) for c in collisions],
                    }
                ),
            )

    def copy_msg(self, topic: str, t_ns: int, msg: object) -> None:
        """Write a message read from another log (replay keeps its source's ground truth)."""
        self._w(topic, t_ns, msg)

    def on_event(self, t_ns: int, kind: str, data: dict[str, object]) -> None:
        self._w(rosmsg.EVENTS_TOPIC, t_ns, rosmsg.event_msg(t_ns, kind, **data))

    def close(self) -> None:
        """Write everything queued and finalise the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._thread.finish()
        finally:
            self.writer.close()
