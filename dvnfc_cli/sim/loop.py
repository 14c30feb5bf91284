"""The closed loop: world -> cameras -> onboard stacks -> comms -> flight controllers -> world.

Rates (DESIGN 2): physics at `sim.physics_hz`, tracker and SO(3) at `tracker.rate_hz`, cameras
and fusion at `camera.rate_hz` (on the control clock: a camera tick happens at the first control
tick at or after its nominal time), broadcasts at `fusion.comm_rate_hz`.

Within one tick each UAV's stack sees, in this order: its odometry, the teammates' messages
delivered by then, then its camera frame. The log records exactly these inputs, so an open-loop
replay in (stamp, kind) order feeds the stack the same sequence.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dvnfc_cli.config import ControllerConfig, Scenario
from dvnfc_cli.core.avoidance import Avoidance
from dvnfc_cli.core.flight import LOOK_AT_MIN_M, FlightController
from dvnfc_cli.core.geometry import wrap_angle
from dvnfc_cli.core.obstacles import world_geometry
from dvnfc_cli.core.search import FACING_TOL_RAD, HeightSearch
from dvnfc_cli.core.transit import Roadmap, Transit, takeoff_point
from dvnfc_cli.core.warmup import load_kernels
from dvnfc_cli.gil import short_switch_interval
from dvnfc_cli.io.images import decode_compressed, depth_mm_to_m, encode_compressed
from dvnfc_cli.records import CameraFrame, Detection, FloatArray, Intrinsics
from dvnfc_cli.sim.comms import CommsModel
from dvnfc_cli.sim.depth_sensor import depth_to_mm
from dvnfc_cli.sim.faults import FaultSchedule
from dvnfc_cli.sim.geometric_camera import GeometricCamera
from dvnfc_cli.sim.odometry import OdometryNoise
from dvnfc_cli.sim.sinks import CameraTick, SimSink, UavTick
from dvnfc_cli.sim.state_kernels import load_kernels as load_state_kernels
from dvnfc_cli.stack import OnboardStack

if TYPE_CHECKING:  # render.py imports MuJoCo's GL bindings: only the rendered camera loads it
    from dvnfc_cli.sim.render import RenderFuture

ODOM_TAU_S = 2.0
"""Correlation time of the odometry error (GPS/VIO-like drift)."""
APPROACH_STAGGER_S = 3.0
"""Searching UAVs set off toward the worker this long one after the other (core.search)."""
HOLD_FACING_DELAY_S = 1.0
"""From this time into the run on, a UAV holding at its take-off point (before sim.approach_s)
without an estimate of the worker, neither its own nor a teammate's, turns in place to face where
he should be (its search's hint, core.search), if it is more than FACING_TOL_RAD off. A
teammate's estimate comes well before (0.04 s in the default scenario, where only uav1 faces
him at first and the others hold still as they were set)."""
PARTIAL_VIEW_MAX = 0.99
"""The blob fraction of a partial view (`World.body_in_view`) at most: its area is checked
against the detector's min_area_px even with every body point seen (the torso centre hidden)."""


@dataclass(frozen=True)
class SimOptions:
    camera: str = "rendered"
    """rendered | geometric."""
    duration_s: float | None = None
    """None: the scenario's duration."""
    images: str = "png"
    """The run log's image codec (png | jpeg | none). With the lossy jpeg the stack sees the
    decoded JPEG, and the log gets those very bytes: what a replay of the log feeds the stack."""


@dataclass(frozen=True)
class SimProgress:
    t_s: float
    duration_s: float
    wall_s: float
    visible_now: bool


def _approach_m(ctrl: ControllerConfig) -> float | None:
    """From how far off a searching UAV approaches where the worker should be (core.search):
    controller.search_approach_m, at least twice the standoff."""
    if ctrl.search_approach_m is None:
        return None
    return max(ctrl.search_approach_m, 2.0 * ctrl.standoff_m)


def _approach_radius_m(ctrl: ControllerConfig, index: int, n_uavs: int) -> float:
    """How near the place where the worker should be the `index`-th of `n_uavs` searching UAVs
    approaches (core.search): standoff_m, plus index / n_uavs of the way out to `_approach_m`,
    so that UAVs coming from one side stop apart."""
    approach_m = _approach_m(ctrl)
    if approach_m is None:
        return ctrl.standoff_m
    return ctrl.standoff_m + (approach_m - ctrl.standoff_m) * index / n_uavs


class Ticks:
    """A rate's ticks on the control clock: due on the first control tick at or after each
    multiple k / rate_hz (k = 0, 1, ...). k is counted, not a float period summed: at 30 Hz the
    sum passed 0.8 s and 1.0 s by a hair, so the camera fired a control tick late there (543 of
    a 130 s run's 3901 ticks) and missed the tick at the end of a run."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.k = 0

    def due(self, t_ns: int) -> bool:
        if t_ns < self.k * 1e9 / self.rate_hz:
            return False
        self.k += 1
        return True


class Simulation:
    """One closed-loop run of a scenario. `run()` drives it; sinks receive everything."""

    def __init__(self, scenario: Scenario, options: SimOptions, sinks: Sequence[SimSink]) -> None:
        from dvnfc_cli.sim.human import HumanMotion
        from dvnfc_cli.sim.world import World

        self.scenario = scenario
        self.options = options
        self.sinks = list(sinks)
        self.duration_s = options.duration_s if options.duration_s is not None else scenario.duration_s
        self.uav_ids = [u.id for u in scenario.uavs]
        self.faults = FaultSchedule(scenario.faults)
        cfg = scenario.stack_config()
        self.cfg = cfg
        n = len(self.uav_ids)
        seeds = np.random.SeedSequence(scenario.seed).spawn(4 + 2 * n)
        rngs = [np.random.default_rng(s) for s in seeds]
        self.comms = CommsModel(scenario.fusion, self.faults, seeds[0])
        # one noise stream per camera: a dark or failed camera does not shift its teammates'
        self.geo_cams = {
            uid: GeometricCamera(scenario.camera, scenario.detector, np.random.default_rng(child))
            for uid, child in zip(self.uav_ids, seeds[1].spawn(n), strict=True)
        }
        self.world = World(scenario)
        self.world.reset()
        self.human = HumanMotion(scenario.human, scenario.world.tower)
        self.renderer = None
        if options.camera == "rendered":
            from dvnfc_cli.sim.render import Renderer

            self.renderer = Renderer(
                self.world, scenario.camera.width_px, scenario.camera.height_px, threaded=True
            )
        self.K = Intrinsics.from_vfov(
            scenario.camera.width_px, scenario.camera.height_px, scenario.camera.vfov_deg
        )
        geometry = world_geometry(scenario.world)
        from dvnfc_cli.io.profiles import load_profile

        ranges = load_profile(scenario.detector.profile)
        n = len(self.uav_ids)
        self.stacks = {
            uid: OnboardStack(
                uid,
                index=i,
                n_uavs=n,
                cfg=cfg,
                geometry=geometry,
                hsv_ranges=ranges,
                clock_s=time.perf_counter,
            )
            for i, uid in enumerate(self.uav_ids)
        }
        self.flight: dict[str, FlightController] = {}
        self.odom_noise: dict[str, OdometryNoise] = {}
        self.hold_goal: dict[str, tuple[FloatArray, float]] = {}
        self.search: dict[str, HeightSearch] = {}
        ctrl = scenario.controller
        self.avoid = {
            u.id: Avoidance(
                ctrl.avoid_radius_m,
                ctrl.avoid_horizon_s,
                ctrl.min_altitude_m,
                geometry,
                ctrl.min_clearance_m,
                min(ctrl.avoid_worker_radius_m, ctrl.standoff_m),
            )
            for u in scenario.uavs
        }
        roadmap = Roadmap(geometry, ctrl.min_clearance_m) if ctrl.plan_transit else None
        self.transit = {
            u.id: Transit(roadmap, ctrl.min_altitude_m, scenario.uav_model.collision_radius_m)
            for u in scenario.uavs
            if roadmap is not None
        }
        briefed_m = np.asarray(scenario.human.path[0].position_m, dtype=float) + np.array(
            [0.0, 0.0, scenario.human.torso_height_m]
        )
        self.search_hint_m = {u.id: briefed_m for u in scenario.uavs}
        """Where each UAV's search looks for the worker (core.search): his torso at his first
        keyframe, the briefed place of the mission, until the UAV has an estimate; then its last
        estimate."""
        self.detour_from: dict[str, FloatArray] = {}
        """The goal a UAV flying by a waypoint round the geometry (core.transit) or steering
        around a teammate (core.avoidance) returns to."""
        for i, spec in enumerate(scenario.uavs):
            st = self.world.uav_state(spec.id)
            yaw0 = float(np.arctan2(st.R_world_body[1, 0], st.R_world_body[0, 0]))
            self.flight[spec.id] = FlightController(scenario.uav_model, scenario.tracker, st.p_world_m, yaw0)
            climb_m = scenario.sim.takeoff_altitude_m
            if ctrl.plan_transit:  # not up into a walkway overhead
                takeoff = takeoff_point(geometry, st.p_world_m, climb_m, ctrl.min_clearance_m)
            else:
                takeoff = st.p_world_m + np.array([0.0, 0.0, climb_m])
            self.hold_goal[spec.id] = (takeoff, yaw0)
            self.search[spec.id] = HeightSearch(
                ctrl.search_heights_m,
                float(takeoff[2]),
                geometry,
                ctrl.min_clearance_m,
                # every search turns to face him first (HeightSearch.facing): then it looks ahead
                look_ahead=True,
                approach_m=_approach_m(ctrl),
                approach_radius_m=_approach_radius_m(ctrl, i, len(scenario.uavs)),
                approach_delay_s=i * APPROACH_STAGGER_S,
                view_down_rad=math.radians(scenario.camera.pitch_deg + scenario.camera.vfov_deg / 2.0),
            )
            self.flight[spec.id].set_goal(takeoff, yaw0)
            sigma = self.faults.odom_sigma_m(spec.id, scenario.sim.odom_sigma_m)
            self.odom_noise[spec.id] = OdometryNoise(
                sigma_m=sigma,
                vel_sigma_mps=scenario.sim.odom_vel_sigma_mps,
                tau_s=ODOM_TAU_S,
                rng=rngs[3 + 2 * i],
            )
        load_kernels()  # compiled kernels now (a first run compiles them), not in the timed loop
        load_state_kernels()
        self.failed: set[str] = set()
        self.ctrl_dt_ns = round(1e9 / scenario.tracker.rate_hz)
        self.phys_per_ctrl = max(1, round(scenario.sim.physics_hz / scenario.tracker.rate_hz))
        self.search_step_rad = math.radians(scenario.controller.search_yaw_rate_dps) * self.ctrl_dt_ns * 1e-9
        """Yaw turned per control tick by a UAV that has no estimate of the worker yet."""
        self.stats = {"render_s": 0.0, "physics_s": 0.0, "stack_s": 0.0, "control_s": 0.0, "sinks_s": 0.0}
        self.stop_requested = False
        """Set from a signal handler: the run ends cleanly after the current tick."""
        self.last_t_s = 0.0

    # -- one camera tick of one UAV ---------------------------------------------------------

    def _camera(self, t_ns: int, uid: str, odom_p: UavTick, frame_future: RenderFuture | None) -> None:
        """One UAV's camera tick; `frame_future` is its frame being rendered (rendered camera,
        camera not dropped), None otherwise."""
        t_s = t_ns * 1e-9
        stack = self.stacks[uid]
        mount_R, mount_p = self.world.camera_mount(uid)
        dropped = self.faults.camera_dropped(uid, t_s)
        in_view, p_cam = self.world.torso_in_view(uid)
        gt_visible = bool(in_view) and not dropped
        rgb = depth_mm = None
        rgb_compressed: tuple[str, bytes] | None = None
        t0 = time.perf_counter()
        if dropped:
            if self.renderer is None:  # its noise stream stays in step with a camera that was not dark
                self.geo_cams[uid].skip()
            step = stack.on_detection(Detection(t_ns, uid, None, None, None))
        elif frame_future is not None:
            rgb, depth_m = frame_future.result()
            depth_mm = depth_to_mm(depth_m, self.scenario.camera.depth_step_b_per_m)
            t1 = time.perf_counter()
            self.stats["render_s"] += t1 - t0
            t0 = t1
            encoding = "rgb8"
            if self.options.images == "jpeg":
                rgb_compressed = encode_compressed(rgb, "jpeg")
                rgb, encoding = decode_compressed(*rgb_compressed)
            frame = CameraFrame(
                t_ns=t_ns,
                uav_id=uid,
                image=rgb,
                encoding=encoding,
                depth_m=depth_mm_to_m(depth_mm),
                intrinsics=self.K,
                R_body_cam=mount_R,
                p_body_cam_m=mount_p,
            )
            step = stack.on_frame(frame)
        else:
            p_seen, seen_fraction, seen = p_cam, 1.0, gt_visible
            placed, fraction = self.world.body_in_view(uid, torso_seen=gt_visible, torso_cam_m=p_cam)
            if placed is not None:  # he is partly out of view or hidden
                p_seen, seen = placed, True
                seen_fraction = min(fraction, PARTIAL_VIEW_MAX)
            det = self.geo_cams[uid].observe(
                t_ns=t_ns,
                uav_id=uid,
                K=self.K,
                p_cam_m=p_seen,
                R_body_cam=mount_R,
                p_body_cam_m=mount_p,
                visible=seen,
                odom=odom_p.odom,
                seen_fraction=seen_fraction,
            )
            step = stack.on_detection(det)
        self.stats["stack_s"] += time.perf_counter() - t0
        if step.desired is not None and t_s >= self.scenario.sim.approach_s and uid not in self.failed:
            self._set_goal(uid, step.desired.p_world_m, step.desired.yaw_rad)
        tick = CameraTick(
            t_ns, uid, rgb, depth_mm, self.K, mount_R, mount_p, step, gt_visible, dropped, rgb_compressed
        )
        t0 = time.perf_counter()
        for s in self.sinks:
            s.on_camera(tick)
        self.stats["sinks_s"] += time.perf_counter() - t0

    def _search_step(self, uid: str, t_s: float, p_now_m: FloatArray, R_world_body: FloatArray) -> None:
        """One control tick of the search of a UAV without an estimate (core.search)."""
        flight = self.flight[uid]
        search = self.search[uid]
        hint = self.search_hint_m[uid]
        z_now_m = float(p_now_m[2])
        target = search.approach(t_s, p_now_m, hint)
        if target is not None:
            flight.look_at(p_now_m, hint)
            if not np.array_equal(target, self._goal_m(uid)):
                self._set_goal(uid, target, flight.tracker.goal_yaw_rad)
            return
        if search.facing(t_s, self._off_hint_rad(uid, p_now_m, R_world_body)):
            flight.look_at(p_now_m, hint)
            return
        if search.looking_ahead:
            goal = search.ahead(t_s, self._goal_m(uid), z_now_m)
        else:
            flight.turn(self.search_step_rad)
            goal = search.turned(self.search_step_rad, self._goal_m(uid))
        if goal is not None:
            self._set_goal(uid, goal, flight.tracker.goal_yaw_rad)

    def _off_hint_rad(self, uid: str, p_now_m: FloatArray, R_world_body: FloatArray) -> float:
        """How far the UAV's yaw (of its attitude `R_world_body`) is off the bearing to where its
        search looks for the worker (0 within LOOK_AT_MIN_M of it horizontally, where `look_at`
        would not turn either)."""
        hint = self.search_hint_m[uid]
        dx, dy = float(hint[0] - p_now_m[0]), float(hint[1] - p_now_m[1])
        if math.hypot(dx, dy) <= LOOK_AT_MIN_M:
            return 0.0
        return wrap_angle(math.atan2(dy, dx) - math.atan2(R_world_body[1, 0], R_world_body[0, 0]))

    def _goal_m(self, uid: str) -> FloatArray:
        """Where the UAV is meant to go: its tracker's goal, or the one a detour returns to."""
        return self.detour_from.get(uid, self.flight[uid].tracker.goal_p_world_m)

    def _set_goal(self, uid: str, p_world_m: FloatArray, yaw_rad: float) -> None:
        """A new goal (formation, search, failure): it ends a detour; the next tick checks again."""
        self.detour_from.pop(uid, None)
        self.flight[uid].set_goal(p_world_m, yaw_rad)

    def _way_step(
        self, uid: str, t_s: float, p_world_m: FloatArray, v_world_mps: FloatArray, *, holding: bool = False
    ) -> None:
        """Fly by a waypoint round the geometry where the straight way to the goal is cut
        (core.transit), steered around a teammate or the worker the UAV is about to pass too
        close (core.avoidance); straight at the goal again once the way is clear. `holding`
        (before sim.approach_s, at the take-off hold point): out of the worker's way only, and
        out of his disk, the teammates holding where they were placed (a worker who walked up to
        a holding UAV came within 1.8 m of it before it was free to move)."""
        goal = self._goal_m(uid)
        transit = None if holding else self.transit.get(uid)
        via = goal if transit is None else transit.waypoint(t_s, p_world_m, goal)
        est = self.stacks[uid].last_fused
        steered = self.avoid[uid].goal(
            t_s, p_world_m, v_world_mps, via, None if est is None else est.x, holding=holding
        )
        tracker = self.flight[uid].tracker
        if steered is goal:
            if uid in self.detour_from:
                del self.detour_from[uid]
                tracker.set_goal(goal, tracker.goal_yaw_rad)
            return
        self.detour_from[uid] = goal
        tracker.set_goal(steered, tracker.goal_yaw_rad)

    def _fail(self, t_ns: int, uid: str, p_world_m: FloatArray, yaw_rad: float) -> None:
        f = self.faults.failure(uid)
        mode = f.mode if f is not None else "hold"
        goal = p_world_m.copy()
        if mode == "land":
            goal[2] = 0.0
        self.failed.add(uid)
        self.comms.fail(uid)
        self._set_goal(uid, goal, yaw_rad)
        for s in self.sinks:
            s.on_event(t_ns, "uav_failure", {"uav": uid, "mode": mode, "p_world_m": goal.tolist()})

    # -- the run ----------------------------------------------------------------------------

    def run(self, progress: Callable[[SimProgress], None] | None = None) -> float:
        """Run to the end (or until KeyboardInterrupt propagates). Returns the simulated seconds."""
        with short_switch_interval():  # the render and log threads hand results back promptly
            return self._run(progress)

    def _run(self, progress: Callable[[SimProgress], None] | None) -> float:
        rate_hz = self.scenario.tracker.rate_hz
        n_ctrl = round(self.duration_s * rate_hz)
        cam_ticks = Ticks(self.scenario.camera.rate_hz)
        comm_ticks = Ticks(self.scenario.fusion.comm_rate_hz)
        clear_ticks = Ticks(self.scenario.sim.clearance_rate_hz)
        wall0 = time.perf_counter()
        visible_now = False
        t_ns = 0
        for k in range(n_ctrl + 1):
            if self.stop_requested:
                raise KeyboardInterrupt
            # tick k at k / rate exactly (k * ctrl_dt_ns drifts when the period is not whole
            # nanoseconds: 90 Hz ended a 20 s run at 19.9999998 s); the same for 100 Hz
            t_ns = round(k * 1e9 / rate_hz)
            t_s = t_ns * 1e-9
            self.last_t_s = t_ns / 1e9
            for edge, f in self.faults.transitions(t_s - self.ctrl_dt_ns * 1e-9 if k else -1.0, t_s):
                data: dict[str, object] = {"uav": f.uav, "edge": edge}
                if f.sigma_m is not None:
                    data["sigma_m"] = f.sigma_m
                for s in self.sinks:
                    s.on_event(t_ns, f.kind.value, data)
            pose = self.world.set_human(t_s)
            torso = pose.torso_center_m
            t0 = time.perf_counter()
            for s in self.sinks:
                s.on_human(t_ns, torso, pose.orientation_xyzw())
            ticks: dict[str, UavTick] = {}
            R_odom: dict[str, FloatArray] = {}
            rows = self.world.state_rows()  # true states (state_kernels.STATE_FIELDS layout)
            for uid, row in zip(self.uav_ids, rows, strict=True):
                R_true = row[13:22].reshape(3, 3)
                self.odom_noise[uid].set_sigma(
                    self.faults.odom_sigma_m(uid, self.scenario.sim.odom_sigma_m, t_s)
                )
                # what the stack sees is exactly what the log holds (body-frame twist round trip)
                odom, v_body = self.odom_noise[uid].measure(t_ns, self.ctrl_dt_ns * 1e-9, row, R_true)
                R_odom[uid] = R_true  # the odometry's orientation is the true one
                p_true = row[0:3]
                if uid not in self.failed and self.faults.failed(uid, t_s):
                    self._fail(t_ns, uid, p_true, float(np.arctan2(R_true[1, 0], R_true[0, 0])))
                active = uid not in self.failed
                tick = UavTick(t_ns, uid, odom, p_true, row[3:7], active, v_body)
                ticks[uid] = tick
                if active:
                    self.stacks[uid].on_odometry(odom)
                for s in self.sinks:
                    s.on_uav(tick)
            self.stats["sinks_s"] += time.perf_counter() - t0

            if cam_ticks.due(t_ns):
                for rid, msg in self.comms.deliver(t_ns):  # none to a failed UAV (comms.fail)
                    self.stacks[rid].on_teammate(msg)
                    self.avoid[rid].heard(
                        msg.estimate.uav_id,
                        msg.estimate.t_ns * 1e-9,
                        msg.sender_p_world_m,
                        msg.sender_desired_world_m,
                    )
                    for s in self.sinks:
                        s.on_received(rid, msg)
                for rid, presence in self.comms.deliver_presence(t_ns):
                    self.avoid[rid].heard(presence.uav_id, presence.t_ns * 1e-9, presence.p_world_m)
                cams = [u for u in self.uav_ids if u not in self.failed]
                # every frame of this tick is queued on the render thread first, so one UAV's
                # stack runs while the next camera renders (the world does not move meanwhile)
                frames: dict[str, RenderFuture] = {}
                if self.renderer is not None:
                    for uid in cams:
                        if not self.faults.camera_dropped(uid, t_s):
                            frames[uid] = self.renderer.submit(uid)
                try:
                    for uid in cams:
                        self._camera(t_ns, uid, ticks[uid], frames.get(uid))
                finally:
                    for fut in frames.values():  # never leave a render running past this tick
                        if not fut.cancel():
                            wait_futures([fut])
                visible_now = any(
                    self.stacks[u].kf.last_measurement_ns == t_ns
                    for u in self.uav_ids
                    if u not in self.failed
                )
            if comm_ticks.due(t_ns):
                active_ids = [u for u in self.uav_ids if u not in self.failed]
                for uid in active_ids:
                    est = self.stacks[uid].outgoing()
                    if est is None:  # still looking for him: it says where it is, for avoidance
                        self.comms.broadcast_presence(t_ns, uid, ticks[uid].odom.p_world_m, active_ids)
                        continue
                    des = self.stacks[uid].last_desired
                    self.comms.broadcast(
                        t_ns,
                        est,
                        ticks[uid].odom.p_world_m,
                        active_ids,
                        None if des is None else des.p_world_m,
                    )

            if k == n_ctrl:
                break
            # flight control at the control rate, physics in between
            t0 = time.perf_counter()
            cmds = {}
            for uid, row in zip(self.uav_ids, rows, strict=True):
                odom = ticks[uid].odom
                est = self.stacks[uid].last_fused
                if uid not in self.failed and t_s >= self.scenario.sim.approach_s:
                    if est is not None:
                        self.flight[uid].look_at(odom.p_world_m, est.x[:3])
                        self.search[uid].reset()
                        self.search_hint_m[uid] = est.x[:3].copy()
                    elif self.search_step_rad:
                        self._search_step(uid, t_s, odom.p_world_m, R_odom[uid])
                    self._way_step(uid, t_s, odom.p_world_m, odom.v_world_mps)
                elif uid not in self.failed and est is not None:  # holding after take-off
                    self._way_step(uid, t_s, odom.p_world_m, odom.v_world_mps, holding=True)
                elif uid not in self.failed and self.search_step_rad and t_s >= HOLD_FACING_DELAY_S:
                    # holding, and neither it nor a teammate has seen him: turn in place to face
                    # where he should be
                    off_rad = self._off_hint_rad(uid, odom.p_world_m, R_odom[uid])
                    if abs(off_rad) > FACING_TOL_RAD:
                        self.flight[uid].look_at(odom.p_world_m, self.search_hint_m[uid])
                cmds[uid] = self.flight[uid].step(
                    t_ns, odom.p_world_m, odom.v_world_mps, R_odom[uid], row[10:13]
                )
            t1 = time.perf_counter()
            self.stats["control_s"] += t1 - t0
            t0 = t1
            self.world.step(cmds, n_steps=self.phys_per_ctrl)
            self.stats["physics_s"] += time.perf_counter() - t0
            collisions = self.world.collisions()
            clearance: dict[str, float] = {}
            if clear_ticks.due(t_ns):
                # a world with nothing to hit has no clearance to log (inf is not JSON)
                clearance = {
                    u: c for u in self.uav_ids if math.isfinite(c := float(self.world.min_clearance_m(u)))
                }
            for s in self.sinks:
                s.on_status(t_ns, clearance, collisions)
            if progress is not None and k % 10 == 0:
                progress(SimProgress(t_s, self.duration_s, time.perf_counter() - wall0, visible_now))
        return t_ns / 1e9  # exact for whole milliseconds (t_ns * 1e-9 gives 15.000000000000002)

    def counters(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {
            "comms": self.comms.counters(),
            "comms/presence": self.comms.presence_counters(),
        }
        for uid, st in self.stacks.items():
            out[f"{uid}/kalman"] = st.kf.counters()
            out[f"{uid}/fusion"] = st.fusion.counters()
            out[f"{uid}/association"] = st.counters()
            out[f"{uid}/formation"] = {
                "restarts": st.formation.restarts,
                "restarts_taken": st.formation.restarts_taken,
            }
            transit = self.transit.get(uid)
            out[f"{uid}/flight"] = {
                "detour_ticks": self.avoid[uid].detours,
                "search_approaches": self.search[uid].approaches,
                "search_height_changes": self.search[uid].moves,
                "transit_plans": 0 if transit is None else transit.plans,
                "transit_ticks": 0 if transit is None else transit.ticks,
            }
        return out

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
