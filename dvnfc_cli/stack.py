"""One UAV's onboard pipeline (paper Fig. 3): detector -> local KF -> fusion -> formation controller.

The same object runs in `simulate` (fed by the world) and in `replay` (fed by a bag). It holds
only this UAV's own state and what reached it through the comms model: no object is shared
between UAVs. No I/O and no clocks: a clock may be injected to time the controller step.
The MPC tracker and SO(3) controller sit below it, in the flight controller (`flight.py`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from dvnfc_cli.config import HsvRange, StackConfig
from dvnfc_cli.core import association
from dvnfc_cli.core.detector import Detector
from dvnfc_cli.core.finite import all_finite
from dvnfc_cli.core.formation import FormationController
from dvnfc_cli.core.fusion import Fusion
from dvnfc_cli.core.kalman import LocalKF
from dvnfc_cli.core.obstacles import WorldGeometry
from dvnfc_cli.records import (
    CameraFrame,
    DesiredPose,
    Detection,
    Estimate,
    FloatArray,
    Odometry,
    StackStep,
    TeammateMessage,
)

ODOM_VARIANCE_CAP_M2 = 1.0
"""An odometry position variance counts as at most this in a detection's covariance: a bag's
placeholder for an axis its robot does not estimate (1e6 for z, say) is no error of that size."""
ANNOUNCED_SUFFIX = "@announced"
"""Key suffix of a silent teammate's announced position beside its moved one (`teammates_now`)."""


class OnboardStack:
    """Detector, local KF, fusion and formation controller of one UAV."""

    def __init__(
        self,
        uav_id: str,
        *,
        index: int,
        n_uavs: int,
        cfg: StackConfig,
        geometry: WorldGeometry,
        hsv_ranges: tuple[HsvRange, ...],
        clock_s: Callable[[], float] | None = None,
    ) -> None:
        self.uav_id = uav_id
        self.cfg = cfg
        self.detector = Detector(hsv_ranges, cfg.detector)
        self.kf = LocalKF(cfg.kalman, uav_id=uav_id)
        self.fusion = Fusion(uav_id, cfg.fusion)
        self.formation = FormationController(uav_id, index, n_uavs, cfg.controller, cfg.camera, geometry)
        self._clock_s = clock_s
        self.odom: Odometry | None = None
        self.teammates_p_world_m: dict[str, FloatArray] = {}
        """Every teammate's last broadcast intent (or position): separation, however old."""
        self.teammates_heard_ns: dict[str, int] = {}
        """When each teammate's last message arrived: its view counts while it is recent."""
        self._teammates_ref_m: dict[str, FloatArray] = {}
        """Where the worker was (for this UAV) when each teammate's last message came: this UAV's
        fused estimate then, or the sender's own if it had none."""
        self.last_fused: Estimate | None = None
        self.last_desired: DesiredPose | None = None
        self._gated_since_ns: int | None = None
        """Stamp of the first gated-out detection since the last accepted one."""
        self.gated = 0
        self.reacquired = 0

    def on_odometry(self, odom: Odometry) -> None:
        self.odom = odom

    def on_teammate(self, msg: TeammateMessage) -> None:
        if msg.estimate.uav_id == self.uav_id:
            return
        self.fusion.receive(msg)
        p = msg.sender_desired_world_m if msg.sender_desired_world_m is not None else msg.sender_p_world_m
        if all_finite(p):
            ref = self.last_fused if self.last_fused is not None else msg.estimate
            self.teammates_p_world_m[msg.estimate.uav_id] = np.asarray(p, float)
            self.teammates_heard_ns[msg.estimate.uav_id] = int(msg.received_ns)
            self._teammates_ref_m[msg.estimate.uav_id] = np.array(ref.x[:3], dtype=float)

    def teammates_now(
        self, t_ns: int, x_h_world_m: FloatArray
    ) -> tuple[dict[str, FloatArray], set[str] | None]:
        """(every teammate where this UAV takes it to be at `t_ns`, the ids whose views count:
        `viewers`), the worker now at `x_h_world_m`.

        As last announced, until no teammate has been heard for `controller.link_loss_s`. Then
        with several teammates this UAV takes its own link to be down (they did not all fail at
        once): each is moved as the worker has since it spoke, following him as this UAV does.
        A lone teammate's silence is as likely a failure (it holds or lands where it was) as a
        lost link: it is kept from both, moved under its id (its view) and where it announced
        itself under `<id>ANNOUNCED_SUFFIX`."""
        viewers = self.viewers(t_ns)
        silent_s = self.cfg.controller.link_loss_s
        heard = self.teammates_heard_ns
        if silent_s is None or not heard or (t_ns - max(heard.values())) * 1e-9 <= silent_s:
            return self.teammates_p_world_m, viewers
        x_h = np.asarray(x_h_world_m, dtype=float)[:3]
        out = {k: p + (x_h - self._teammates_ref_m[k]) for k, p in self.teammates_p_world_m.items()}
        if len(out) > 1:
            return out, viewers
        ids = set(out)
        out.update({k + ANNOUNCED_SUFFIX: p for k, p in self.teammates_p_world_m.items()})
        return out, ids if viewers is None else viewers & ids

    def viewers(self, t_ns: int) -> set[str] | None:
        """Teammates heard within `controller.viewer_timeout_s` before `t_ns` (None: all)."""
        timeout_s = self.cfg.controller.viewer_timeout_s
        if timeout_s is None:
            return None
        horizon_ns = timeout_s * 1e9
        return {k for k, t in self.teammates_heard_ns.items() if t_ns - t <= horizon_ns}

    def counters(self) -> dict[str, int]:
        """Association counts: detections gated out, and gate openings after a run of them."""
        return {"gated": self.gated, "reacquired": self.reacquired}

    def _gate_reference(self, t_ns: int, odom_cov: FloatArray | None) -> association.GateReference | None:
        """The fused estimate predicted to `t_ns`, its covariance plus `odom_cov` (`_odometry_cov`,
        computed once per detection by the caller); None (gate open) before it exists and once
        detections have been gated out for `kalman.gate_timeout_s` in a row, unless a teammate
        sees him (`team_sees_him`): then what this UAV sees is something else (a cone he walked
        past while he left its view), and re-acquiring it would pull the team's estimate off him."""
        since = self._gated_since_ns
        if (
            since is not None
            and (t_ns - since) * 1e-9 > self.cfg.kalman.gate_timeout_s
            and not self.team_sees_him(t_ns)
        ):
            return None
        ref = association.gate_reference(self.last_fused, t_ns, self.cfg.kalman)
        if ref is None or odom_cov is None:
            return ref
        return association.GateReference(ref.p_world_m, ref.cov_world_m2 + odom_cov)

    def _odometry_cov(self) -> FloatArray | None:
        """What the odometry's position covariance adds to a detection's own
        (`kalman.odometry_in_measurement`): its diagonal, each variance at most
        `ODOM_VARIANCE_CAP_M2`; None when off, without odometry, or with a variance that is
        negative or not finite (a bag's "unknown")."""
        if not self.cfg.kalman.odometry_in_measurement or self.odom is None:
            return None
        cov = np.asarray(self.odom.cov_p_m2, dtype=float)
        if cov.shape != (3, 3):
            return None
        var = [float(cov[i, i]) for i in range(3)]  # plain floats: no kernel signature to compile
        if not all(math.isfinite(v) and v >= 0.0 for v in var):
            return None
        return np.diag([min(v, ODOM_VARIANCE_CAP_M2) for v in var])

    def team_sees_him(self, t_ns: int) -> bool:
        """Does a teammate heard within `fusion.max_age_s` have the worker in sight: a fused
        estimate no less certain than `kalman.gate_floor_sigma_m` in every position axis? (One that
        lost him too grows past it within about 1.5 s, at the default process noise.)"""
        floor2 = self.cfg.kalman.gate_floor_sigma_m**2
        horizon_ns = self.cfg.fusion.max_age_s * 1e9
        for msg in self.fusion.teammate_messages().values():
            P = msg.estimate.P
            if t_ns - msg.received_ns <= horizon_ns and all(0.0 <= P[i][i] <= floor2 for i in range(3)):
                return True
        return False

    def on_frame(self, frame: CameraFrame) -> StackStep:
        """Run the detector on a camera frame, then the rest of the stack."""
        if self.odom is None:  # no pose yet: the blob is found, but cannot be placed in the world
            blob = self.detector.find_blob(frame.image, frame.encoding, frame.depth_m)
            return self.on_detection(Detection(frame.t_ns, self.uav_id, blob, None, None))
        candidates = self.detector.detect_candidates(
            frame, self.odom, self.cfg.camera, self.cfg.detector.max_candidates
        )
        odom_cov = self._odometry_cov()
        ref = self._gate_reference(frame.t_ns, odom_cov)
        K = frame.intrinsics
        chosen = association.choose(
            candidates,
            ref,
            self.cfg.detector.same_object_m,
            self.cfg.detector.max_area_m2 * K.fx_px * K.fy_px,
        )
        return self._after_detector(chosen, ref, odom_cov)

    def on_detection(self, det: Detection) -> StackStep:
        """Everything after the detector: innovation gate, local KF, fusion, formation controller."""
        if not det.found:
            return self._after_detector(det, None, None)
        odom_cov = self._odometry_cov()
        return self._after_detector(det, self._gate_reference(det.t_ns, odom_cov), odom_cov)

    def _after_detector(
        self, det: Detection, ref: association.GateReference | None, odom_cov: FloatArray | None
    ) -> StackStep:
        """`on_detection` with the gate's reference at `det.t_ns` and the odometry's share of the
        detection's covariance (`_odometry_cov`) already computed."""
        z, R = det.p_world_m, det.cov_world_m2
        gated = False
        if det.found:
            if association.accepts(det, ref, self.cfg.kalman.gate_nis):
                if ref is None and self._gated_since_ns is not None:
                    self.reacquired += 1
                self._gated_since_ns = None
            else:
                gated = True
                self.gated += 1
                if self._gated_since_ns is None:
                    self._gated_since_ns = det.t_ns
                z = R = None
        if R is not None and odom_cov is not None:
            R = R + odom_cov
        local = self.kf.step(det.t_ns, z, R)
        # the fusion corrects only with a fresh detection; with fusion off the local filter's
        # prediction is the UAV's estimate between detections
        use_local = z is not None or not self.cfg.fusion.enabled
        fused = self.fusion.step(det.t_ns, local if use_local else None)
        # the fusion's current estimate: None once it is lost, so the UAV stops broadcasting a
        # stale one, the gate opens and the UAV searches again (a stale step keeps the last one)
        self.last_fused = self.fusion.estimate
        desired: DesiredPose | None = None
        controller_ms: float | None = None
        if fused is not None and self.odom is not None:
            t0 = self._clock_s() if self._clock_s is not None else 0.0
            desired = self.formation.on_estimate(fused, self.odom, *self.teammates_now(det.t_ns, fused.x))
            if desired is not None:
                self.last_desired = desired
            if desired is not None and self._clock_s is not None:
                controller_ms = (self._clock_s() - t0) * 1e3
        return StackStep(det.t_ns, self.uav_id, det, local, fused, desired, controller_ms, gated)

    def outgoing(self) -> Estimate | None:
        """The latest fused estimate, which this UAV broadcasts to its teammates."""
        return self.last_fused
