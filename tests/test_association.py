"""Data association: nearest-to-prediction choice among blobs and the innovation gate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from dvnfc_cli.config import (
    CameraConfig,
    ControllerConfig,
    DetectorConfig,
    KalmanConfig,
    StackConfig,
    WorldConfig,
)
from dvnfc_cli.core import association
from dvnfc_cli.core.geometry import R_body_cam, yaw_to_quat
from dvnfc_cli.core.kalman import cv_F, cv_Q
from dvnfc_cli.core.obstacles import world_geometry
from dvnfc_cli.records import CameraFrame, Detection, Estimate, Intrinsics, Odometry, TeammateMessage
from dvnfc_cli.stack import OnboardStack

ORANGE_RGB = (255, 110, 10)


def estimate(t_ns: int, p: list[float], v: list[float], sigma_m: float = 0.1) -> Estimate:
    P = np.diag([sigma_m**2] * 3 + [0.05**2] * 3)
    return Estimate(t_ns=t_ns, uav_id="uav1", x=np.array(p + v, float), P=P)


def det_at(p: list[float], sigma_m: float = 0.1, t_ns: int = 1_000_000_000) -> Detection:
    return Detection(t_ns, "uav1", None, np.array(p, float), np.eye(3) * sigma_m**2)


def test_gate_default_is_the_chi2_quantile() -> None:
    assert KalmanConfig().gate_nis == pytest.approx(chi2.ppf(0.999, 3), abs=0.01)


def test_reference_is_the_constant_velocity_prediction_plus_the_floor() -> None:
    cfg = KalmanConfig()
    est = estimate(0, [1.0, 2.0, 1.0], [0.5, 0.0, 0.0])
    dt = 0.4
    ref = association.gate_reference(est, int(dt * 1e9), cfg)
    assert ref is not None
    F = cv_F(dt)
    P = F @ est.P @ F.T + cv_Q(dt, cfg.accel_sigma_mps2)
    np.testing.assert_allclose(ref.p_world_m, (F @ est.x)[:3], atol=1e-12)
    np.testing.assert_allclose(
        ref.cov_world_m2, P[:3, :3] + cfg.gate_floor_sigma_m**2 * np.eye(3), atol=1e-12
    )
    assert association.gate_reference(None, 0, cfg) is None


def test_nis_closed_form_and_gate() -> None:
    cfg = KalmanConfig(gate_floor_sigma_m=0.0)
    est = estimate(1_000_000_000, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], sigma_m=0.3)
    ref = association.gate_reference(est, 1_000_000_000, cfg)
    assert ref is not None
    # S = (0.3^2 + 0.4^2) I = 0.25 I: a 1.5 m offset has NIS 2.25 / 0.25 = 9
    d = det_at([1.5, 0.0, 1.0], sigma_m=0.4)
    assert association.nis(d, ref) == pytest.approx(9.0, rel=1e-12)
    assert association.accepts(d, ref, 16.27)
    assert not association.accepts(det_at([2.5, 0.0, 1.0], sigma_m=0.4), ref, 16.27)  # NIS 25
    assert association.accepts(det_at([50.0, 0.0, 1.0]), ref, math.inf)  # gate disabled
    assert association.accepts(det_at([50.0, 0.0, 1.0]), None, 16.27)  # no reference


def test_choose_nearest_in_nis_not_in_size() -> None:
    ref = association.gate_reference(estimate(0, [0.0, 0.0, 1.0], [0.0] * 3), 0, KalmanConfig())
    big_far = det_at([3.0, 0.0, 1.0], sigma_m=0.05)
    small_near = det_at([0.2, 0.0, 1.0], sigma_m=0.3)
    no_depth = Detection(0, "uav1", None, None, None)
    assert association.choose([big_far, small_near], ref, 1.0) is small_near
    assert association.choose([big_far, small_near], None, 1.0) is big_far  # no reference: largest
    assert association.choose([no_depth, small_near], ref, 1.0) is small_near
    assert association.choose([no_depth], ref, 1.0) is no_depth


def test_fragments_of_the_nearest_object_give_its_largest_blob() -> None:
    """A worker cut in two by a brace: the larger fragment is used even when the smaller one is
    nearer the prediction; a separate object farther than same_object_m is not a fragment."""
    ref = association.gate_reference(estimate(0, [0.0, 0.0, 1.0], [0.0] * 3), 0, KalmanConfig())
    cone = det_at([2.5, 0.0, 1.0])
    torso = det_at([0.4, 0.0, 1.0])  # larger fragment, 0.4 m off the prediction
    arm = det_at([0.05, 0.0, 1.3])  # smaller fragment, nearer the prediction
    assert association.choose([cone, torso, arm], ref, 1.0) is torso
    assert association.choose([cone, torso, arm], ref, 0.2) is arm  # not fragments at 0.2 m
    assert association.choose([torso, arm, cone], ref, 5.0) is torso


# -- the stack on rendered-like frames: a larger orange cone beside the worker --------------------


def _frame(t_ns: int, cone: bool) -> tuple[CameraFrame, Odometry]:
    """A camera 5 m from the worker on the optical axis; optionally an orange box 3 m away
    on the left that is larger in the image."""
    w, h = 320, 240
    img = np.full((h, w, 3), 100, np.uint8)
    depth = np.full((h, w), 30.0, np.float32)
    img[100:140, 150:170] = ORANGE_RGB  # worker: 20 x 40 px at 5 m
    depth[100:140, 150:170] = 5.0
    if cone:
        img[90:150, 30:90] = ORANGE_RGB  # cone: 60 x 60 px at 3 m
        depth[90:150, 30:90] = 3.0
    frame = CameraFrame(
        t_ns=t_ns,
        uav_id="uav1",
        image=img,
        encoding="rgb8",
        depth_m=depth,
        intrinsics=Intrinsics.from_vfov(w, h, 60.0),
        R_body_cam=R_body_cam(0.0),
        p_body_cam_m=np.zeros(3),
    )
    odom = Odometry(t_ns, np.array([0.0, 0.0, 1.5]), yaw_to_quat(0.0), np.zeros(3), np.eye(3) * 1e-4)
    return frame, odom


def _stack(
    viewer_timeout_s: float | None = None, detector: DetectorConfig | None = None, **kalman: float
) -> OnboardStack:
    cfg = StackConfig(
        camera=CameraConfig(),
        detector=detector or DetectorConfig(),
        kalman=KalmanConfig(**kalman),
        controller=ControllerConfig(viewer_timeout_s=viewer_timeout_s),
    )
    from dvnfc_cli.core.detector import PROFILES

    return OnboardStack(
        "uav1",
        index=0,
        n_uavs=1,
        cfg=cfg,
        geometry=world_geometry(WorldConfig()),
        hsv_ranges=PROFILES["orange"],
    )


@pytest.mark.parametrize("gate", [True, False])
def test_stack_keeps_the_worker_when_a_larger_cone_appears(gate: bool) -> None:
    stack = _stack() if gate else _stack(gate_nis=math.inf)
    dt_ns = 33_333_333
    for k in range(1, 31):  # a second of the worker alone: the track is established
        frame, odom = _frame(k * dt_ns, cone=False)
        stack.on_odometry(odom)
        stack.on_frame(frame)
    worker_x = stack.last_fused.x[0] if stack.last_fused is not None else None
    assert worker_x == pytest.approx(5.12, abs=0.05)
    for k in range(31, 61):  # the cone comes into view, larger than the worker
        frame, odom = _frame(k * dt_ns, cone=True)
        stack.on_odometry(odom)
        step = stack.on_frame(frame)
        assert step.detection.p_world_m is not None
        # the worker (x = 5.12 m on the axis) is chosen, not the cone (3 m ahead, 1.2 m left)
        assert step.detection.p_world_m[0] == pytest.approx(5.12, abs=0.05)
        assert not step.gated
    assert stack.last_fused is not None and abs(stack.last_fused.x[1]) < 0.05


def test_stack_gates_a_lone_distractor_then_reacquires_after_the_timeout() -> None:
    """The worker leaves the view and only the cone is seen: the gate keeps it out for
    `gate_timeout_s`, then opens and the cone is taken (re-acquisition)."""
    stack = _stack(gate_timeout_s=0.5)
    dt_ns = 33_333_333
    for k in range(1, 31):
        frame, odom = _frame(k * dt_ns, cone=False)
        stack.on_odometry(odom)
        stack.on_frame(frame)
    gated_until = None
    for k in range(31, 91):
        frame, odom = _frame(k * dt_ns, cone=True)
        frame.image[100:140, 150:170] = 100  # worker gone
        stack.on_odometry(odom)
        step = stack.on_frame(frame)
        if not step.gated and gated_until is None:
            gated_until = k
    assert gated_until is not None
    assert stack.counters()["gated"] == gated_until - 31
    # gated for the timeout (0.5 s = 15 frames, +1 for the strict inequality), then re-acquired
    assert 0.5 <= (gated_until - 31) * dt_ns * 1e-9 <= 0.5 + 2 * dt_ns * 1e-9
    assert stack.counters()["reacquired"] == 1


def test_stack_counts_only_recently_heard_teammates_as_viewers() -> None:
    """A teammate silent for longer than controller.viewer_timeout_s stops being a viewer but
    keeps its last intent for separation."""
    est = Estimate(0, "uav2", np.zeros(6), np.eye(6))
    msg = TeammateMessage(1_000_000_000, est, np.array([1.0, 2.0, 3.0]))
    default = _stack()
    default.on_teammate(msg)
    assert default.viewers(10**12) is None  # the default: a silent teammate keeps viewing
    stack = _stack(viewer_timeout_s=1.0)
    stack.on_teammate(msg)
    assert stack.viewers(1_900_000_000) == {"uav2"}
    assert stack.viewers(2_000_000_000) == {"uav2"}  # exactly the timeout (1 s): still heard
    assert stack.viewers(2_000_000_001) == set()
    assert stack.teammates_p_world_m["uav2"].tolist() == [1.0, 2.0, 3.0]


def test_compiled_gate_reference_and_nis_are_the_numpy_formulas() -> None:
    """gate_reference bit for bit the numpy expression of the module docstring; nis to rounding,
    inf for a singular innovation covariance."""
    from dvnfc_cli.config import KalmanConfig
    from dvnfc_cli.core import association as a
    from dvnfc_cli.core.kalman import cv_Q
    from dvnfc_cli.records import Detection, Estimate

    cfg = KalmanConfig()
    rng = np.random.default_rng(5)
    for _ in range(200):
        A = rng.normal(size=(6, 6))
        est = Estimate(t_ns=1_000, uav_id="u", x=rng.normal(size=6) * 5, P=A @ A.T)
        t_ns = 1_000 + int(rng.integers(0, 200_000_000))
        dt = (t_ns - est.t_ns) / 1e9
        x, P = est.x, est.P
        P_pos = P[0:3, 0:3] + dt * (P[0:3, 3:6] + P[3:6, 0:3]) + dt * dt * P[3:6, 3:6]
        P_pos = P_pos + cv_Q(dt, cfg.accel_sigma_mps2)[0:3, 0:3] + (cfg.gate_floor_sigma_m**2) * np.eye(3)
        ref = a.gate_reference(est, t_ns, cfg)
        assert ref is not None
        assert np.array_equal(ref.p_world_m, x[0:3] + dt * x[3:6]) and np.array_equal(ref.cov_world_m2, P_pos)
        B = rng.normal(size=(3, 3))
        det = Detection(t_ns, "u", None, rng.normal(size=3) * 5, B @ B.T + 1e-3 * np.eye(3))
        y = det.p_world_m - ref.p_world_m
        want = float(y @ np.linalg.solve(ref.cov_world_m2 + det.cov_world_m2, y))
        assert a.nis(det, ref) == pytest.approx(want, rel=1e-12)
    flat = a.GateReference(np.zeros(3), np.zeros((3, 3)))
    assert a.nis(Detection(0, "u", None, np.ones(3), np.zeros((3, 3))), flat) == float("inf")


def test_a_lost_estimate_is_dropped_not_kept_stale() -> None:
    """Once the fused estimate is lost (its position sigma beyond fusion.lost_pos_sigma_m), the
    stack has none: it stops broadcasting the stale one, its gate opens, and the closed loop's
    search (which runs while `last_fused` is None) turns the UAV to look for the worker."""
    stack = _stack()
    dt_ns = 33_333_333
    for k in range(1, 31):  # a second of the worker in view
        frame, odom = _frame(k * dt_ns, cone=False)
        stack.on_odometry(odom)
        stack.on_frame(frame)
    assert stack.outgoing() is not None
    assert stack._gate_reference(31 * dt_ns, stack._odometry_cov()) is not None
    k, lost_at = 31, None
    while k < 31 + 30 * 60 and lost_at is None:  # then nothing: the prediction's sigma grows
        stack.on_detection(Detection(k * dt_ns, "uav1", None, None, None))
        if stack.fusion.lost:
            lost_at = k
        else:
            assert stack.last_fused is not None  # predicted between detections, not dropped
        k += 1
    assert lost_at is not None, "the estimate was never lost"
    assert stack.last_fused is None and stack.outgoing() is None
    # the next worker seen is taken
    assert stack._gate_reference(lost_at * dt_ns, stack._odometry_cov()) is None
    frame, odom = _frame((lost_at + 1) * dt_ns, cone=False)
    stack.on_odometry(odom)
    step = stack.on_frame(frame)
    assert step.fused is not None and stack.last_fused is step.fused  # re-acquired at once


@pytest.mark.parametrize("max_area_m2", [DetectorConfig().max_area_m2, 0.0])
def test_a_barrier_larger_than_a_worker_is_passed_over_for_him(max_area_m2: float) -> None:
    """An orange barrier 1.5 m x 1 m, 8 m away, is the largest blob in the image (39 x 26 px
    against the worker's 20 x 40 px, as when the worker is cut by the frame at take-off), and
    there is no estimate yet: the gate is open, so the largest blob would be taken. At 1.5 m^2
    (the worker's 0.46 m^2) it is passed over for him; with max_area_m2 0 nothing is of his
    size, and it is taken, as it is when it is all there is in view."""
    stack = _stack(detector=DetectorConfig(max_area_m2=max_area_m2))
    frame, odom = _frame(33_333_333, cone=False)
    frame.image[60:86, 200:239] = ORANGE_RGB
    frame.depth_m[60:86, 200:239] = 8.0
    K = frame.intrinsics
    barrier_m2 = 39 * 26 * 8.0**2 / (K.fx_px * K.fy_px)
    assert barrier_m2 == pytest.approx(1.5, abs=0.02) and barrier_m2 > DetectorConfig().max_area_m2
    stack.on_odometry(odom)
    step = stack.on_frame(frame)
    assert step.detection.blob is not None and step.detection.p_world_m is not None
    if max_area_m2 > 0.0:  # the worker, 5 m ahead on the axis
        assert step.detection.blob.area_px == 20 * 40
        assert step.detection.p_world_m[0] == pytest.approx(5.12, abs=0.05)
    else:
        assert step.detection.blob.area_px == 39 * 26
        assert step.detection.p_world_m[0] > 7.5
    alone = _stack(detector=DetectorConfig(max_area_m2=max_area_m2))
    frame.image[100:140, 150:170] = 100  # the worker out of view
    alone.on_odometry(odom)
    step = alone.on_frame(frame)
    assert step.detection.blob is not None and step.detection.blob.area_px == 39 * 26


def test_size_in_square_metres_times_fx_fy_closed_form() -> None:
    """`size_px_m2` is the blob's pixels times its depth squared (0 without a depth); divided by
    fx fy it is the area in square metres of a plane facing the camera."""
    frame, odom = _frame(33_333_333, cone=False)
    stack = _stack()
    stack.on_odometry(odom)
    det = stack.on_frame(frame).detection
    K = frame.intrinsics
    assert association.size_px_m2(det) == 800 * 25.0
    # 20 x 40 px at 5 m is 5 * 20 / fx by 5 * 40 / fy metres
    assert association.size_px_m2(det) / (K.fx_px * K.fy_px) == pytest.approx(
        (5.0 * 20 / K.fx_px) * (5.0 * 40 / K.fy_px), rel=1e-12
    )
    assert association.size_px_m2(Detection(1, "uav1", None, None, None)) == 0.0


def test_a_track_on_a_barrier_is_given_up_for_the_worker_once_he_is_in_view() -> None:
    """For a second only the barrier (1.5 m^2) is in view, and the stack tracks it; then the
    worker comes into view too: the barrier is no longer a candidate, his detections are gated
    out for `gate_timeout_s`, then the gate opens on him and he is tracked."""
    stack = _stack(gate_timeout_s=0.5)
    dt_ns = 33_333_333
    for k in range(1, 31):
        frame, odom = _frame(k * dt_ns, cone=False)
        frame.image[100:140, 150:170] = 100  # the worker out of view
        frame.image[60:86, 200:239] = ORANGE_RGB
        frame.depth_m[60:86, 200:239] = 8.0
        stack.on_odometry(odom)
        stack.on_frame(frame)
    assert stack.last_fused is not None and stack.last_fused.x[0] > 7.5  # on the barrier
    took = None
    for k in range(31, 91):
        frame, odom = _frame(k * dt_ns, cone=False)
        frame.image[60:86, 200:239] = ORANGE_RGB
        frame.depth_m[60:86, 200:239] = 8.0
        stack.on_odometry(odom)
        step = stack.on_frame(frame)
        assert step.detection.blob is not None and step.detection.blob.area_px == 20 * 40
        if not step.gated and took is None:
            took = k
    assert took is not None and (took - 31) * dt_ns * 1e-9 <= 0.5 + 2 * dt_ns * 1e-9
    assert stack.last_fused is not None and stack.last_fused.x[0] == pytest.approx(5.12, abs=0.1)


@pytest.mark.parametrize("teammate_sigma_m", [0.05, 1.0])
def test_the_gate_stays_shut_on_a_distractor_while_a_teammate_sees_the_worker(
    teammate_sigma_m: float,
) -> None:
    """The worker leaves this UAV's view and only a cone is left in it. A teammate that keeps
    seeing him (its fused estimate to 5 cm) holds the gate shut past `gate_timeout_s`: the cone
    is never taken. One that has lost him too (1 m) does not: the cone is taken."""
    stack = _stack(gate_timeout_s=0.5)
    dt_ns = 33_333_333
    P = np.diag([teammate_sigma_m**2] * 3 + [0.01] * 3)
    for k in range(1, 91):
        t = k * dt_ns
        frame, odom = _frame(t, cone=k > 30)
        if k > 30:
            frame.image[100:140, 150:170] = 100  # worker gone from this view
        worker = np.array([5.12, 0.0, 1.5, 0.0, 0.0, 0.0])
        stack.on_teammate(TeammateMessage(t, Estimate(t, "uav2", worker, P), np.array([0.0, 5.0, 3.0])))
        stack.on_odometry(odom)
        step = stack.on_frame(frame)
        if k > 30:
            assert step.detection.p_world_m is not None and step.detection.p_world_m[0] < 4.0  # the cone
    took_cone = stack.counters()["gated"] < 60
    assert took_cone is (teammate_sigma_m > KalmanConfig().gate_floor_sigma_m)
    assert stack.last_fused is not None
    assert bool(stack.last_fused.x[0] < 4.5) is took_cone  # the cone's point is 3.1 m ahead
    assert stack.team_sees_him(90 * dt_ns) is not took_cone
    assert not stack.team_sees_him(90 * dt_ns + int(1e9))  # its last message is too old by then


def _tracked(stack: OnboardStack, odom_sigma_m: float, n: int = 60) -> None:
    """`n` detections at (5, 0, 1) with 1 cm noise, 30 Hz, the odometry reporting `odom_sigma_m`."""
    dt_ns = 33_333_333
    for k in range(1, n + 1):
        cov = np.eye(3) * odom_sigma_m**2
        stack.on_odometry(Odometry(k * dt_ns, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), cov))
        stack.on_detection(Detection(k * dt_ns, "uav1", None, np.array([5.0, 0.0, 1.0]), np.eye(3) * 1e-4))


def test_the_odometrys_covariance_adds_to_a_detections() -> None:
    """Placed in the world through the odometry, a detection carries its error: the fused
    covariance a UAV with 0.6 m odometry broadcasts is that large, not the 1 cm of the pixels and
    depth alone (so teammates weigh it less), and its gate is as much wider. With
    `odometry_in_measurement` off, or good odometry, the detection's own covariance rules."""
    poor, alone, good = _stack(), _stack(odometry_in_measurement=False), _stack()
    for stack, sigma in ((poor, 0.6), (alone, 0.6), (good, 1e-4)):
        _tracked(stack, sigma)
    var = {k: s.last_fused.P[0, 0] for k, s in (("poor", poor), ("alone", alone), ("good", good))}  # type: ignore[union-attr]
    assert var["poor"] > 100 * var["alone"], var
    assert var["good"] == pytest.approx(var["alone"], rel=1e-3), var
    # a detection 2 m off the track: outside the gate of good odometry, inside that of 0.6 m
    t_ns = 61 * 33_333_333
    far = Detection(t_ns, "uav1", None, np.array([7.0, 0.0, 1.0]), np.eye(3) * 1e-4)
    assert alone.on_detection(far).gated
    assert not poor.on_detection(far).gated


def test_a_bags_placeholder_odometry_covariance_is_capped_or_ignored() -> None:
    """A bag's odometry may say 1e6 for an axis its robot does not estimate, or -1 for unknown:
    the first counts as at most ODOM_VARIANCE_CAP_M2, the second not at all."""
    from dvnfc_cli.stack import ODOM_VARIANCE_CAP_M2

    def tracked(var: list[float]) -> OnboardStack:
        stack = _stack()
        for k in range(1, 61):
            t = k * 33_333_333
            odom = Odometry(t, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.diag(var))
            stack.on_odometry(odom)
            stack.on_detection(Detection(t, "uav1", None, np.array([5.0, 0.0, 1.0]), np.eye(3) * 1e-4))
        return stack

    placeholder = tracked([1e-4, 1e-4, 1e6]).last_fused
    capped = tracked([1e-4, 1e-4, ODOM_VARIANCE_CAP_M2]).last_fused
    unknown = tracked([-1.0, -1.0, -1.0]).last_fused
    alone = _stack(odometry_in_measurement=False)
    _tracked(alone, 0.0)
    assert placeholder is not None and capped is not None and unknown is not None
    np.testing.assert_array_equal(placeholder.P, capped.P)
    assert alone.last_fused is not None
    np.testing.assert_allclose(unknown.P, alone.last_fused.P, rtol=1e-12)
