"""SO(3) controller, rotor allocation and the rigid-body quadrotor: closed forms and closed loops."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from dvnfc_cli.config import TrackerConfig, UavModelConfig
from dvnfc_cli.core.geometry import hat, rot_x, rot_y, rot_z, yaw_of
from dvnfc_cli.core.quadrotor import RigidBodyQuad, so3_exp
from dvnfc_cli.core.so3 import (
    GRAVITY_MPS2,
    So3Controller,
    Wrench,
    allocate,
    allocation_matrix,
    attitude_errors,
    desired_rotation,
    rotor_layout,
)
from dvnfc_cli.core.tracker import MpcTracker
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import TrackerReference

UAV = UavModelConfig()
PHYSICS_HZ = 500
CONTROL_HZ = 100


def hold(p: list[float], yaw: float = 0.0) -> TrackerReference:
    return TrackerReference(0, np.array(p, dtype=float), np.zeros(3), np.zeros(3), yaw, 0.0)


def tilt_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, float(R[2, 2])))))


def fly(
    quad: RigidBodyQuad,
    reference: Callable[[int], TrackerReference],
    seconds: float,
    *,
    uav: UavModelConfig = UAV,
    force_world_n: np.ndarray | None = None,
) -> list[dict[str, np.ndarray | float]]:
    """500 Hz physics, 100 Hz control; one log row per control tick (state before the tick)."""
    ctrl = So3Controller(uav)
    sub = PHYSICS_HZ // CONTROL_HZ
    cmd = np.zeros(4)
    log: list[dict[str, np.ndarray | float]] = []
    for k in range(round(seconds * PHYSICS_HZ)):
        if k % sub == 0:
            ref = reference(k // sub)
            log.append(
                {"t": k / PHYSICS_HZ, "p": quad.p.copy(), "R": quad.R.copy(), "W": quad.W.copy(), "ref": ref}
            )
            cmd = allocate(ctrl.compute(ref, quad.p, quad.v, quad.R, quad.W, 1.0 / CONTROL_HZ), uav)
        quad.step(cmd, 1.0 / PHYSICS_HZ, force_world_n=force_world_n)
    return log


def position_errors(log: list[dict]) -> np.ndarray:
    return np.array([np.linalg.norm(r["p"] - r["ref"].p_world_m) for r in log])


# --- rotors ----------------------------------------------------------------------------------


def test_rotor_layout_is_an_x_frame_with_alternating_spins() -> None:
    pos, spin = rotor_layout(UAV)
    assert pos.shape == (4, 3) and spin.shape == (4,)
    np.testing.assert_allclose(np.linalg.norm(pos, axis=1), UAV.arm_m)
    np.testing.assert_allclose(pos[:, 2], 0.0)
    angles = np.degrees(np.arctan2(pos[:, 1], pos[:, 0]))
    np.testing.assert_allclose(sorted(angles), [-135.0, -45.0, 45.0, 135.0])
    # Neighbours spin opposite ways, diagonal rotors the same way: no net yaw at equal thrust.
    order = np.argsort(np.mod(angles, 360.0))
    assert np.all(spin[order] * np.roll(spin[order], 1) == -1.0)
    assert spin.sum() == 0.0


def test_allocation_matrix_is_the_rotor_physics() -> None:
    rng = np.random.default_rng(1)
    pos, spin = rotor_layout(UAV)
    B = allocation_matrix(UAV)
    for _ in range(20):
        T = rng.uniform(0.0, UAV.max_rotor_thrust_n, 4)
        thrust_z = float(T.sum())  # every rotor pushes along body +z
        moment = np.zeros(3)
        for i in range(4):
            moment += np.cross(pos[i], np.array([0.0, 0.0, T[i]]))  # lever arm
            moment[2] += spin[i] * UAV.yaw_moment_coeff_m * T[i]  # drag torque
        np.testing.assert_allclose(B @ T, [thrust_z, *moment], atol=1e-12)


def test_allocate_round_trip_when_unsaturated() -> None:
    rng = np.random.default_rng(2)
    B = allocation_matrix(UAV)
    for _ in range(200):
        T = rng.uniform(0.01, UAV.max_rotor_thrust_n - 0.01, 4)
        w = B @ T
        out = allocate(Wrench(float(w[0]), w[1:]), UAV)
        np.testing.assert_allclose(out, T, atol=1e-10)
        np.testing.assert_allclose(B @ out, w, atol=1e-10)


def test_allocate_gives_up_yaw_before_thrust_and_roll_pitch() -> None:
    B = allocation_matrix(UAV)
    f = UAV.mass_kg * GRAVITY_MPS2
    want = np.array([0.4, -0.3, 2.0])  # 2 N m of yaw is far beyond what 0.016 m * thrust can give
    out = allocate(Wrench(f, want), UAV)
    got = B @ out
    assert np.all(out >= 0.0) and np.all(out <= UAV.max_rotor_thrust_n)
    np.testing.assert_allclose(got[:3], [f, 0.4, -0.3], atol=1e-9)
    assert 0.0 < got[3] < 2.0
    assert np.isclose(out, 0.0).any() or np.isclose(out, UAV.max_rotor_thrust_n).any()  # all yaw it can


def test_allocate_saturated_thrust_and_roll_pitch_stay_within_bounds() -> None:
    B = allocation_matrix(UAV)
    # Too much thrust: roll/pitch kept, collective as high as they leave room for.
    out = allocate(Wrench(60.0, np.array([0.5, 0.2, 0.0])), UAV)
    got = B @ out
    assert np.all(out >= 0.0) and np.all(out <= UAV.max_rotor_thrust_n + 1e-12)
    np.testing.assert_allclose(got[1:3], [0.5, 0.2], atol=1e-9)
    assert out.max() == pytest.approx(UAV.max_rotor_thrust_n)  # as much collective as fits
    assert 40.0 < got[0] < 4 * UAV.max_rotor_thrust_n
    # Roll/pitch beyond authority: scaled down along the same direction.
    out = allocate(Wrench(16.0, np.array([20.0, -10.0, 0.0])), UAV)
    got = B @ out
    assert np.all(out >= 0.0) and np.all(out <= UAV.max_rotor_thrust_n + 1e-12)
    assert got[1] > 0 and got[2] < 0 and got[1] / got[2] == pytest.approx(-2.0)


# --- attitude errors and the desired frame ------------------------------------------------------


@pytest.mark.parametrize("theta", [1e-3, 0.3, 1.2, 2.5])
def test_attitude_errors_closed_form(theta: float) -> None:
    """R = Rd exp(theta n^): eR = sin(theta) n and eW = W - exp(-theta n^) Wd, exactly."""
    rng = np.random.default_rng(int(theta * 1000))
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    Rd = rot_z(0.7) @ rot_y(-0.4) @ rot_x(0.2)
    R = Rd @ so3_exp(theta * n)
    W, Wd = rng.normal(size=3), rng.normal(size=3)
    eR, eW = attitude_errors(R, Rd, W, Wd)
    np.testing.assert_allclose(eR, math.sin(theta) * n, atol=1e-12)
    np.testing.assert_allclose(eW, W - so3_exp(-theta * n) @ Wd, atol=1e-12)
    if theta < 0.01:
        np.testing.assert_allclose(eR, theta * n, atol=theta**3)
    eR0, eW0 = attitude_errors(Rd, Rd, W, Wd)
    np.testing.assert_allclose(eR0, 0.0, atol=1e-15)
    np.testing.assert_allclose(eW0, W - Wd, atol=1e-15)


def test_so3_exp_is_rodrigues() -> None:
    np.testing.assert_allclose(so3_exp(np.array([0.0, 0.0, 0.9])), rot_z(0.9), atol=1e-15)
    phi = np.array([0.3, -0.2, 0.5])
    np.testing.assert_allclose(so3_exp(phi) @ phi, phi, atol=1e-15)  # axis is fixed
    np.testing.assert_allclose(so3_exp(phi) @ so3_exp(-phi), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(so3_exp(1e-10 * phi), np.eye(3) + hat(1e-10 * phi), atol=1e-18)


def test_desired_rotation_points_b3_and_keeps_heading() -> None:
    for yaw in (-2.8, -0.5, 0.0, 1.3, 3.1):
        Rd = desired_rotation(np.array([0.0, 0.0, 5.0]), yaw)
        np.testing.assert_allclose(Rd, rot_z(yaw), atol=1e-12)
        b3 = np.array([0.3, -0.2, 1.0])
        Rd = desired_rotation(b3, yaw)
        np.testing.assert_allclose(Rd.T @ Rd, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rd) == pytest.approx(1.0)
        np.testing.assert_allclose(Rd[:, 2], b3 / np.linalg.norm(b3), atol=1e-12)
        assert abs(math.remainder(yaw_of(Rd) - yaw, 2 * math.pi)) < 0.25  # close to the heading, tilted
        assert Rd[:, 0] @ np.cross(Rd[:, 2], [math.cos(yaw), math.sin(yaw), 0.0]) == pytest.approx(
            0.0, abs=1e-12
        )


def test_hover_feedforward_is_exact() -> None:
    ctrl = So3Controller(UAV)
    w = ctrl.compute(
        hold([1.0, 2.0, 3.0], 0.4), np.array([1.0, 2.0, 3.0]), np.zeros(3), rot_z(0.4), np.zeros(3), 0.01
    )
    assert w.thrust_n == pytest.approx(UAV.mass_kg * GRAVITY_MPS2)
    np.testing.assert_allclose(w.moment_body_nm, 0.0, atol=1e-12)
    np.testing.assert_allclose(allocate(w, UAV), UAV.mass_kg * GRAVITY_MPS2 / 4)


def test_tilt_is_limited_and_vertical_force_kept() -> None:
    ctrl = So3Controller(UAV)
    ref = TrackerReference(0, np.zeros(3), np.zeros(3), np.array([30.0, 10.0, 0.0]), 0.0, 0.0)
    ctrl.compute(ref, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), 0.01)
    F = ctrl.last_force_world_n
    tilt = math.degrees(math.atan2(math.hypot(F[0], F[1]), F[2]))
    assert tilt == pytest.approx(UAV.max_tilt_deg)
    assert F[2] == pytest.approx(UAV.mass_kg * GRAVITY_MPS2)
    assert F[1] / F[0] == pytest.approx(10.0 / 30.0)
    assert tilt_deg(ctrl.last_Rd) == pytest.approx(UAV.max_tilt_deg)


# --- closed loop on the rigid body ----------------------------------------------------------------


def test_holds_hover_at_a_set_point() -> None:
    target = [1.0, -2.0, 3.0]
    quad = RigidBodyQuad(UAV, p_world_m=np.array([1.2, -2.15, 2.9]), R_world_body=rot_z(0.3))
    log = fly(quad, lambda k: hold(target, 0.3), 10.0)
    err = position_errors(log)
    assert err[-200:].max() < 0.02  # within 2 cm over the last 2 s
    assert max(tilt_deg(r["R"]) for r in log[-200:]) < 0.5
    assert abs(yaw_of(log[-1]["R"]) - 0.3) < 1e-3
    # Started at the set point it does not move at all.
    quad = RigidBodyQuad(UAV, p_world_m=np.array(target))
    assert position_errors(fly(quad, lambda k: hold(target), 3.0)).max() < 1e-6


def test_recovers_from_a_tilted_spinning_start() -> None:
    R0 = rot_x(math.radians(40.0)) @ rot_y(math.radians(30.0))
    quad = RigidBodyQuad(
        UAV, p_world_m=np.array([0.0, 0.0, 2.0]), R_world_body=R0, omega_body_radps=np.array([2.0, -1.5, 1.0])
    )
    assert tilt_deg(quad.R) > 45.0
    log = fly(quad, lambda k: hold([0.0, 0.0, 2.0]), 10.0)
    t = np.array([r["t"] for r in log])
    late = t >= 2.0
    assert max(tilt_deg(r["R"]) for r, keep in zip(log, late, strict=True) if keep) < 3.0
    assert max(np.linalg.norm(r["W"]) for r, keep in zip(log, late, strict=True) if keep) < 0.2
    assert min(float(r["p"][2]) for r in log) > 1.5  # lost < 0.5 m of height: nowhere near the ground
    assert position_errors(log)[-100:].max() < 0.02


def test_tracks_the_mpc_tracker_reference() -> None:
    tracker = MpcTracker(TrackerConfig(), np.array([0.0, 0.0, 2.0]), 0.0)
    goal = np.array([12.0, -16.0, 4.0])
    tracker.set_goal(goal, 2.5)
    refs: list[TrackerReference] = []

    def reference(k: int) -> TrackerReference:
        refs.append(tracker.step(k * 10_000_000))
        return refs[-1]

    quad = RigidBodyQuad(UAV, p_world_m=np.array([0.0, 0.0, 2.0]))
    log = fly(quad, reference, 14.0)
    err = position_errors(log)
    speed = max(np.linalg.norm(r.v_world_mps) for r in refs)
    assert speed > 3.9  # a real moving reference
    assert err.max() < 0.10  # follows it within 10 cm at up to 4 m/s
    assert np.linalg.norm(log[-1]["p"] - goal) < 0.02
    assert abs(math.remainder(yaw_of(log[-1]["R"]) - 2.5, 2 * math.pi)) < 0.01


def test_integral_removes_a_constant_disturbance() -> None:
    wind = np.array([1.5, -0.8, 0.0])
    target = [0.0, 0.0, 3.0]
    # Without the integral the steady error is the closed form F / (m kx).
    no_i = dataclasses.replace(UAV, ki=0.0)
    quad = RigidBodyQuad(no_i, p_world_m=np.array(target))
    log = fly(quad, lambda k: hold(target), 6.0, uav=no_i, force_world_n=wind)
    steady = log[-1]["p"] - np.array(target)
    np.testing.assert_allclose(steady, np.append(wind[:2], 0.0) / (UAV.mass_kg * UAV.kx), atol=2e-3)
    # With it (defaults) the error goes away.
    quad = RigidBodyQuad(UAV, p_world_m=np.array(target))
    log = fly(quad, lambda k: hold(target), 15.0, force_world_n=wind)
    assert position_errors(log)[-100:].max() < 0.005


# --- the rigid body itself ---------------------------------------------------------------------------


def test_free_fall_and_terminal_velocity() -> None:
    still = dataclasses.replace(UAV, drag_coeff_nspm=0.0)
    quad = RigidBodyQuad(still, p_world_m=np.array([0.0, 0.0, 100.0]), hover_rotors=False)
    for _ in range(500):
        quad.step(np.zeros(4), 0.002)
    assert quad.p[2] == pytest.approx(100.0 - GRAVITY_MPS2 / 2, abs=1e-9)
    assert quad.v[2] == pytest.approx(-GRAVITY_MPS2, abs=1e-9)
    quad = RigidBodyQuad(UAV, hover_rotors=False)
    for _ in range(20000):
        quad.step(np.zeros(4), 0.002)
    assert quad.v[2] == pytest.approx(-UAV.mass_kg * GRAVITY_MPS2 / UAV.drag_coeff_nspm, rel=1e-3)


def test_motor_lag_is_first_order() -> None:
    quad = RigidBodyQuad(UAV, hover_rotors=False)
    tau = UAV.motor_time_constant_s
    n = 15
    dt = tau / n
    for _ in range(n):
        quad.step(np.full(4, 8.0), dt)
    np.testing.assert_allclose(quad.rotor_thrust_n, 8.0 * (1 - math.exp(-1.0)), rtol=1e-12)
    quad.step(np.full(4, 50.0), 1.0)  # commands clip at the rotor limit
    np.testing.assert_allclose(quad.rotor_thrust_n, UAV.max_rotor_thrust_n, rtol=1e-9)


def test_rotation_stays_orthonormal_and_momentum_is_conserved() -> None:
    no_motor = dataclasses.replace(UAV, motor_time_constant_s=0.0)
    quad = RigidBodyQuad(
        no_motor, p_world_m=np.zeros(3), omega_body_radps=np.array([3.0, 0.5, 1.0]), hover_rotors=False
    )
    J = np.array(UAV.inertia_kgm2)
    L0 = quad.R @ (J * quad.W)
    for _ in range(5000):
        quad.step(np.zeros(4), 0.002)  # torque free (falling)
    np.testing.assert_allclose(quad.R.T @ quad.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(quad.R @ (J * quad.W), L0, rtol=2e-2, atol=2e-3)
    # A pure yaw moment spins it up at Mz / Jz.
    quad = RigidBodyQuad(no_motor, hover_rotors=False)
    B = allocation_matrix(no_motor)
    cmd = np.linalg.solve(B, [16.0, 0.0, 0.0, 0.1])
    quad.step(cmd, 0.01)
    assert quad.W[2] == pytest.approx(0.1 / J[2] * 0.01)
    np.testing.assert_allclose(quad.W[:2], 0.0, atol=1e-15)


@pytest.mark.parametrize(
    "change, field",
    [({"max_tilt_deg": 95.0}, "max_tilt_deg"), ({"mass_kg": 0.0}, "mass_kg"), ({"kv": -1.0}, "kv")],
)
def test_bad_model_is_an_input_error(change: dict[str, float], field: str) -> None:
    with pytest.raises(InputError, match=rf"uav_model\.{field}"):
        So3Controller(dataclasses.replace(UAV, **change))
