"""A simulation sink that records a run to a rerun `.rrd` file (no viewer, no network).

Entity layout (world ENU, z up; timeline `sim_time` from the records' `t_ns`):

```
world/tower, world/obstacles, world/distractors   static boxes (the tower as `obstacles.tower_boxes`)
world/human/plan                                  static: the worker's keyframe path (feet)
world/human/position, world/human/path            ground-truth torso centre and its accumulated path
world/<uav>/position, world/<uav>/odom            true position and what the stack sees
world/<uav>/path                                  accumulated true path
world/<uav>/camera                                Transform3D world-from-optical + static Pinhole (frustum)
world/<uav>/camera/image                          onboard RGB (every `image_every`-th camera tick, JPEG)
world/<uav>/camera/detection/{bbox,centroid,contour}  the detector's blob on the image
world/<uav>/detection                             detection in the world frame
world/<uav>/estimate                              fused estimate with its `sigma_scale`-sigma ellipsoid
world/<uav>/desired                               formation controller output (every one, not decimated)
plots/{distance_m,estimate_error_m,clearance_m,detected,gt_visible}/<uav>   time series
events                                            text log: faults, collisions
```

Overhead is kept low: 3D state is logged at `state_rate_hz` (10 Hz), camera-derived entities on
every `image_every`-th camera tick, and the accumulated paths are re-logged at `path_rate_hz`.
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dvnfc_cli import config
from dvnfc_cli.core.camera import camera_pose_world
from dvnfc_cli.core.geometry import rot_to_quat
from dvnfc_cli.core.obstacles import platform_boxes, tower_boxes
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import FloatArray, Intrinsics, TeammateMessage
from dvnfc_cli.sim.sinks import CameraTick, UavTick

TIMELINE = "sim_time"
APPLICATION_ID = "dvnfc"
BATCH_BYTES = 2 << 20
"""Rerun chunk batches are flushed every this many bytes (and at `close()`)..."""
FLUSH_EVERY = datetime.timedelta(seconds=3)
"""... and the batcher and the file are flushed this often (wall clock): a simulation killed
outright (SIGKILL: no close) leaves a recording readable up to a few seconds before (it held
nothing, all in the batcher and the file writer's buffer, before)."""

UAV_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (214, 39, 40),
    (23, 190, 207),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
)
"""Per-UAV colours, by index (matplotlib's tab10 without orange, which is the worker's)."""
HUMAN_COLOR = (255, 127, 14)
TOWER_COLOR = (150, 150, 150)
OBSTACLE_COLOR = (110, 110, 130)
DISTRACTOR_COLORS = {"orange": (255, 140, 0), "blue": (30, 80, 220), "gray": (128, 128, 128)}


_EMPTY2 = np.zeros((0, 2))
_EMPTY3 = np.zeros((0, 3))


def uav_color(index: int) -> tuple[int, int, int]:
    return UAV_COLORS[index % len(UAV_COLORS)]


def covariance_ellipsoid(P_pos_m2: FloatArray, *, sigma_scale: float = 3.0) -> tuple[FloatArray, FloatArray]:
    """Half sizes (3,) and orientation quaternion [x, y, z, w] of the `sigma_scale`-sigma ellipsoid
    of a 3x3 covariance: P = R diag((h / sigma_scale)^2) R^T with R a proper rotation."""
    S = np.asarray(P_pos_m2, dtype=np.float64)
    S = 0.5 * (S + S.T)
    w, V = np.linalg.eigh(S)
    if np.linalg.det(V) < 0.0:
        V[:, 2] = -V[:, 2]
    half = sigma_scale * np.sqrt(np.clip(w, 0.0, None))
    return np.asarray(half, dtype=np.float64), rot_to_quat(V)


def _jpeg(rgb: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover - cv2 encodes any uint8 HxWx3 image
        raise InputError("rerun sink: JPEG encoding of a camera image failed")
    return bytes(buf.tobytes())


class RerunSink:
    """Sim sink writing `path` (.rrd). Call `close()` at the end (also a context manager)."""

    def __init__(
        self,
        path: Path,
        scenario: config.Scenario,
        uav_ids: list[str],
        *,
        image_every: int = 3,
        state_rate_hz: float = 10.0,
        path_rate_hz: float = 2.0,
        sigma_scale: float = 3.0,
        jpeg_quality: int = 80,
        log_depth: bool = False,
        recording_id: str | None = None,
    ) -> None:
        if image_every < 1:
            raise InputError(f"rerun sink: image_every must be >= 1, got {image_every}")
        if state_rate_hz <= 0.0 or path_rate_hz <= 0.0:
            raise InputError("rerun sink: state_rate_hz and path_rate_hz must be > 0")
        self.path = Path(path)
        self.scenario = scenario
        self.uav_ids = list(uav_ids)
        self.image_every = int(image_every)
        self.sigma_scale = float(sigma_scale)
        self.jpeg_quality = int(jpeg_quality)
        self.log_depth = bool(log_depth)
        self._state_dt_ns = max(1, round(1e9 / state_rate_hz))
        self._path_dt_ns = max(1, round(1e9 / path_rate_hz))
        self._index = {u: i for i, u in enumerate(self.uav_ids)}
        # chunks are cut by size (and by `_flush_now` every few seconds): few, large, well compressed
        batcher = rr.ChunkBatcherConfig(
            flush_tick=datetime.timedelta(days=1), flush_num_bytes=BATCH_BYTES, flush_num_rows=1 << 40
        )
        self.rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=recording_id, send_properties=False, batcher_config=batcher
        )
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(self.path, default_blueprint=self._blueprint())
        except (OSError, RuntimeError) as err:
            raise InputError(f"cannot write rerun recording: {err}", path=self.path) from err
        self.rec.send_recording_name(scenario.name)
        self._closed = False
        self._flushed_at = time.monotonic()
        # per-entity rate limiting and accumulated paths
        self._next_state_ns: dict[str, int] = {}
        self._next_path_ns: dict[str, int] = {}
        self._paths: dict[str, list[FloatArray]] = {}
        self._last_uav: dict[str, UavTick] = {}
        self._human_p_m: FloatArray | None = None
        self._cam_count: dict[str, int] = {}
        self._pinhole_logged: set[str] = set()
        self._mount: dict[str, tuple[FloatArray, FloatArray]] = {}
        self._collisions: set[tuple[str, str]] = set()
        self._shown: dict[str, bool] = {}
        self._steps: dict[str, float] = {}
        self._labels: dict[str, str] = {}
        self._last_t_ns: int | None = None
        self._log_static()

    # -- static world ---------------------------------------------------------------------

    def _blueprint(self) -> rrb.Blueprint:
        """3D world and events | one image view per camera | distance, estimate error, clearance."""
        columns: list[rrb.Container | rrb.View] = [
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="world"),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[4, 1],
            )
        ]
        if self.uav_ids:
            columns.append(
                rrb.Vertical(*(rrb.Spatial2DView(origin=f"world/{u}/camera", name=u) for u in self.uav_ids))
            )
        columns.append(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/distance_m", name="distance to worker (m)"),
                rrb.TimeSeriesView(origin="plots/estimate_error_m", name="estimate error (m)"),
                rrb.TimeSeriesView(origin="plots/clearance_m", name="obstacle clearance (m)"),
            )
        )
        return rrb.Blueprint(
            rrb.Horizontal(*columns, column_shares=[3, 2, 2][: len(columns)]), collapse_panels=False
        )

    def _log_static(self) -> None:
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        world = self.scenario.world
        if world.tower is not None:
            boxes = tower_boxes(world.tower) + platform_boxes(world.tower)
            rec.log(
                "world/tower",
                rr.Boxes3D(
                    centers=[b.center_m for b in boxes],
                    half_sizes=[b.half_size_m for b in boxes],
                    colors=[TOWER_COLOR] * len(boxes),
                ),
                static=True,
            )
        if world.obstacles:
            rec.log(
                "world/obstacles",
                rr.Boxes3D(
                    centers=[o.center_m for o in world.obstacles],
                    half_sizes=[o.half_size_m for o in world.obstacles],
                    colors=[OBSTACLE_COLOR] * len(world.obstacles),
                ),
                static=True,
            )
        if world.distractors:
            rec.log(
                "world/distractors",
                rr.Boxes3D(
                    centers=[d.center_m for d in world.distractors],
                    half_sizes=[d.half_size_m for d in world.distractors],
                    colors=[DISTRACTOR_COLORS.get(d.color, (200, 200, 0)) for d in world.distractors],
                    fill_mode="solid",
                ),
                static=True,
            )
        plan = [k.position_m for k in self.scenario.human.path]
        if len(plan) >= 2:
            rec.log(
                "world/human/plan",
                rr.LineStrips3D([plan], colors=[(255, 200, 150)], radii=[0.02]),
                static=True,
            )
        # styles are static; the time-varying logs carry only the data (rerun partial updates),
        # which makes each log call several times cheaper
        rec.log(
            "world/human/position",
            rr.Points3D.from_fields(colors=[HUMAN_COLOR], radii=[0.2], labels=["worker"]),
            static=True,
        )
        rec.log(
            "world/human/path", rr.LineStrips3D.from_fields(colors=[HUMAN_COLOR], radii=[0.03]), static=True
        )
        step = rr.SeriesLines(interpolation_mode="StepAfter")
        for u in self.uav_ids:
            c = uav_color(self._index[u])
            b = f"world/{u}"
            rec.log(f"{b}/position", rr.Points3D.from_fields(colors=[c], radii=[0.25]), static=True)
            rec.log(f"{b}/odom", rr.Points3D.from_fields(colors=[(90, 90, 90)], radii=[0.08]), static=True)
            rec.log(f"{b}/path", rr.LineStrips3D.from_fields(colors=[c], radii=[0.03]), static=True)
            rec.log(
                f"{b}/detection", rr.Points3D.from_fields(colors=[(255, 0, 0)], radii=[0.08]), static=True
            )
            rec.log(
                f"{b}/estimate",
                rr.Ellipsoids3D.from_fields(colors=[c], line_radii=[0.01]),
                static=True,
            )
            rec.log(
                f"{b}/desired",
                rr.Points3D.from_fields(colors=[c], radii=[0.12], labels=[f"{u} desired"]),
                static=True,
            )
            rec.log(f"{b}/camera/detection/bbox", rr.Boxes2D.from_fields(colors=[(0, 255, 0)]), static=True)
            rec.log(
                f"{b}/camera/detection/centroid",
                rr.Points2D.from_fields(colors=[(255, 0, 0)], radii=[2.0]),
                static=True,
            )
            rec.log(
                f"{b}/camera/detection/contour",
                rr.LineStrips2D.from_fields(colors=[(255, 255, 0)]),
                static=True,
            )
            for series in ("distance_m", "estimate_error_m", "clearance_m"):
                rec.log(f"plots/{series}/{u}", rr.SeriesLines(colors=[c], names=[u]), static=True)
            for series in ("detected", "gt_visible"):
                rec.log(f"plots/{series}/{u}", step, rr.SeriesLines(colors=[c], names=[u]), static=True)

    # -- helpers --------------------------------------------------------------------------

    def _time(self, t_ns: int) -> None:
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(t_ns), "ns"))

    def _due(self, key: str, t_ns: int) -> bool:
        """True once per state period for `key` (phase kept, restarted after a gap)."""
        nxt = self._next_state_ns.get(key)
        if nxt is not None and t_ns < nxt:
            return False
        nxt = t_ns + self._state_dt_ns if nxt is None else nxt + self._state_dt_ns
        self._next_state_ns[key] = nxt if nxt > t_ns else t_ns + self._state_dt_ns
        return True

    def _hide(self, entity: str, empty: rr.AsComponents) -> None:
        """Log `empty` (no instances) once when an entity goes from shown to hidden."""
        if self._shown.get(entity, False):
            self.rec.log(entity, empty)
            self._shown[entity] = False

    def _show(self, entity: str, data: rr.AsComponents) -> None:
        self.rec.log(entity, data)
        self._shown[entity] = True

    def _append_path(self, key: str, entity: str, t_ns: int, p: FloatArray) -> None:
        pts = self._paths.setdefault(entity, [])
        pts.append(np.asarray(p, dtype=np.float64).copy())
        nxt = self._next_path_ns.get(key)
        if nxt is None or t_ns >= nxt:
            self._next_path_ns[key] = t_ns + self._path_dt_ns
            self._log_path(entity)

    def _log_path(self, entity: str) -> None:
        pts = self._paths.get(entity)
        if pts and len(pts) >= 2:
            self.rec.log(entity, rr.LineStrips3D.from_fields(strips=[np.array(pts)]))

    def _step_scalar(self, entity: str, value: float) -> None:
        """A step series: logged only when the value changes (the series is drawn StepAfter)."""
        if self._steps.get(entity) != value:
            self._steps[entity] = value
            self.rec.log(entity, rr.Scalars(value))

    # -- SimSink ----------------------------------------------------------------------------

    def on_human(self, t_ns: int, p_world_m: FloatArray, q_xyzw: FloatArray) -> None:
        self._human_p_m = np.asarray(p_world_m, dtype=np.float64)
        self._last_t_ns = t_ns
        if not self._due("human", t_ns):
            return
        self._time(t_ns)
        self.rec.log("world/human/position", rr.Points3D.from_fields(positions=self._human_p_m[None]))
        self._append_path("human", "world/human/path", t_ns, self._human_p_m)

    def on_uav(self, tick: UavTick) -> None:
        u = tick.uav_id
        self._last_uav[u] = tick
        self._last_t_ns = tick.t_ns
        if not self._due(f"uav/{u}", tick.t_ns):
            return
        self._time(tick.t_ns)
        rec = self.rec
        p = np.asarray(tick.p_true_m, dtype=np.float64)
        label = u if tick.active else f"{u} (failed)"
        if self._labels.get(u) != label:
            self._labels[u] = label
            rec.log(f"world/{u}/position", rr.Points3D.from_fields(positions=p[None], labels=[label]))
            if not tick.active:
                self._hide_camera_outputs(f"world/{u}")
                # its camera stops counting (SPEC's visibility): its series end at 0, not at its last view
                self._step_scalar(f"plots/detected/{u}", 0.0)
                self._step_scalar(f"plots/gt_visible/{u}", 0.0)
        else:
            rec.log(f"world/{u}/position", rr.Points3D.from_fields(positions=p[None]))
        mount = self._mount.get(u)
        if not tick.active and mount is not None:
            # a failed UAV's camera no longer ticks: its frustum goes on following the airframe
            R_wc, p_wc = camera_pose_world(p, tick.q_true_xyzw, mount[0], mount[1])
            rec.log(f"world/{u}/camera", rr.Transform3D.from_fields(translation=p_wc, mat3x3=R_wc))
        rec.log(f"world/{u}/odom", rr.Points3D.from_fields(positions=np.asarray(tick.odom.p_world_m)[None]))
        self._append_path(f"uav/{u}", f"world/{u}/path", tick.t_ns, p)
        if self._human_p_m is not None:
            rec.log(f"plots/distance_m/{u}", rr.Scalars(float(np.linalg.norm(p - self._human_p_m))))

    def on_received(self, uav_id: str, msg: TeammateMessage) -> None:
        pass

    def _flush_now(self) -> None:
        """Flush what is logged to the file every FLUSH_EVERY of wall-clock time."""
        now = time.monotonic()
        if now - self._flushed_at >= FLUSH_EVERY.total_seconds():
            self._flushed_at = now
            self.rec.flush()

    def on_camera(self, tick: CameraTick) -> None:
        self._flush_now()
        u = tick.uav_id
        n = self._cam_count.get(u, 0)
        self._cam_count[u] = n + 1
        base = f"world/{u}"
        self._mount[u] = (np.asarray(tick.R_body_cam), np.asarray(tick.p_body_cam_m))
        if n % self.image_every:
            # the controller's output is sparse (not on every camera tick): none is decimated away
            if tick.step.desired is not None:
                self._time(tick.t_ns)
                self._show(
                    f"{base}/desired",
                    rr.Points3D.from_fields(positions=np.asarray(tick.step.desired.p_world_m)[None]),
                )
            return
        rec = self.rec
        self._time(tick.t_ns)
        if u not in self._pinhole_logged:
            self._pinhole_logged.add(u)
            rec.log(f"{base}/camera", self._pinhole(tick.intrinsics), static=True)
        last = self._last_uav.get(u)
        if last is not None:
            R_wc, p_wc = camera_pose_world(
                last.p_true_m, last.q_true_xyzw, tick.R_body_cam, tick.p_body_cam_m
            )
            rec.log(f"{base}/camera", rr.Transform3D.from_fields(translation=p_wc, mat3x3=R_wc))
        if tick.rgb is not None:
            self._show(
                f"{base}/camera/image",
                rr.EncodedImage(contents=_jpeg(tick.rgb, self.jpeg_quality), media_type="image/jpeg"),
            )
        else:
            self._hide(f"{base}/camera/image", rr.Clear(recursive=False))
        if self.log_depth and tick.depth_mm is not None:
            rec.log(f"{base}/camera/depth", rr.DepthImage(tick.depth_mm, meter=1000.0))
        self._log_detection(base, tick)
        step = tick.step
        if step.fused is not None and np.all(np.isfinite(step.fused.P[:3, :3])):
            half, q = covariance_ellipsoid(np.asarray(step.fused.P)[:3, :3], sigma_scale=self.sigma_scale)
            self._show(
                f"{base}/estimate",
                rr.Ellipsoids3D.from_fields(
                    centers=np.asarray(step.fused.x[:3])[None],
                    half_sizes=half[None],
                    quaternions=[rr.Quaternion(xyzw=q)],
                ),
            )
            if self._human_p_m is not None:
                err = float(np.linalg.norm(np.asarray(step.fused.x[:3]) - self._human_p_m))
                rec.log(f"plots/estimate_error_m/{u}", rr.Scalars(err))
        else:
            self._hide(f"{base}/estimate", rr.Ellipsoids3D.from_fields(centers=_EMPTY3, half_sizes=_EMPTY3))
        if step.desired is not None:
            self._show(
                f"{base}/desired",
                rr.Points3D.from_fields(positions=np.asarray(step.desired.p_world_m)[None]),
            )
        self._step_scalar(f"plots/detected/{u}", 1.0 if step.detection.found else 0.0)
        self._step_scalar(f"plots/gt_visible/{u}", 1.0 if tick.gt_visible else 0.0)

    def _pinhole(self, K: Intrinsics) -> rr.Pinhole:
        return rr.Pinhole(
            image_from_camera=K.matrix(),
            resolution=[K.width_px, K.height_px],
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=1.0,
        )

    def _hide_camera_outputs(self, base: str) -> None:
        """A UAV that failed: its image, overlays, detection, estimate and intent are no longer live."""
        self._hide(f"{base}/camera/image", rr.Clear(recursive=False))
        d = f"{base}/camera/detection"
        self._hide(f"{d}/bbox", rr.Boxes2D.from_fields(centers=_EMPTY2, half_sizes=_EMPTY2))
        self._hide(f"{d}/centroid", rr.Points2D.from_fields(positions=_EMPTY2))
        self._hide(f"{d}/contour", rr.LineStrips2D.from_fields(strips=[]))
        self._hide(f"{base}/detection", rr.Points3D.from_fields(positions=_EMPTY3))
        self._hide(f"{base}/estimate", rr.Ellipsoids3D.from_fields(centers=_EMPTY3, half_sizes=_EMPTY3))
        self._hide(f"{base}/desired", rr.Points3D.from_fields(positions=_EMPTY3))

    def _log_detection(self, base: str, tick: CameraTick) -> None:
        det = tick.step.detection
        blob = det.blob
        d = f"{base}/camera/detection"
        if blob is None:
            self._hide(f"{d}/bbox", rr.Boxes2D.from_fields(centers=_EMPTY2, half_sizes=_EMPTY2))
            self._hide(f"{d}/centroid", rr.Points2D.from_fields(positions=_EMPTY2))
            self._hide(f"{d}/contour", rr.LineStrips2D.from_fields(strips=[]))
        else:
            x, y, w, h = (float(v) for v in blob.bbox_px)
            self._show(
                f"{d}/bbox",
                rr.Boxes2D.from_fields(centers=[[x + 0.5 * w, y + 0.5 * h]], half_sizes=[[0.5 * w, 0.5 * h]]),
            )
            self._show(f"{d}/centroid", rr.Points2D.from_fields(positions=[blob.centroid_px]))
            contour = np.asarray(blob.contour).reshape(-1, 2)
            if len(contour) >= 2:
                strip = np.vstack([contour, contour[:1]]).astype(np.float32)
                self._show(f"{d}/contour", rr.LineStrips2D.from_fields(strips=[strip]))
            else:
                self._hide(f"{d}/contour", rr.LineStrips2D.from_fields(strips=[]))
        if det.p_world_m is not None:
            self._show(
                f"{base}/detection", rr.Points3D.from_fields(positions=np.asarray(det.p_world_m)[None])
            )
        else:
            self._hide(f"{base}/detection", rr.Points3D.from_fields(positions=_EMPTY3))

    def on_status(self, t_ns: int, clearance_m: dict[str, float], collisions: list[tuple[str, str]]) -> None:
        if clearance_m:
            self._time(t_ns)
            for u, c in clearance_m.items():
                if np.isfinite(c):
                    self.rec.log(f"plots/clearance_m/{u}", rr.Scalars(float(c)))
        now = set(collisions)
        new = sorted(now - self._collisions)
        self._collisions = now
        if new:
            self._time(t_ns)
            for a, b in new:
                self.rec.log("events", rr.TextLog(f"collision: {a} - {b}", level=rr.TextLogLevel.ERROR))

    def on_event(self, t_ns: int, kind: str, data: dict[str, object]) -> None:
        self._time(t_ns)
        warn = kind in ("uav_failure", "camera_dropout", "comm_loss")
        text = f"{kind}: {json.dumps(data, sort_keys=True, default=str)}"
        self.rec.log("events", rr.TextLog(text, level=rr.TextLogLevel.WARN if warn else rr.TextLogLevel.INFO))

    # -- end --------------------------------------------------------------------------------

    def close(self) -> None:
        """Log the final paths, flush and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._last_t_ns is not None:
            self._time(self._last_t_ns)
            self._log_path("world/human/path")
            for u in self.uav_ids:
                self._log_path(f"world/{u}/path")
            for entity, value in self._steps.items():  # extend the step series to the end
                self.rec.log(entity, rr.Scalars(value))
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
