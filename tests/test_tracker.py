"""MPC tracker: limits on every output sample, reaching goals without overshoot, yaw, the QP itself."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from dvnfc_cli.config import TrackerConfig
from dvnfc_cli.core import tracker as trk
from dvnfc_cli.core.tracker import CondensedMpc, MpcTracker, safe_next_accel
from dvnfc_cli.errors import InputError

CFG = TrackerConfig()
DT = 1.0 / CFG.rate_hz
TOL = 1e-9  # relative slack for floating point


def fly(
    tracker: MpcTracker, seconds: float, *, events: dict[int, np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """Step the tracker, returning every output sample (and the initial state as sample 0)."""
    n = round(seconds / DT)
    P = [tracker.p_world_m.copy()]
    V = [tracker.v_world_mps.copy()]
    A = [tracker.a_world_mps2.copy()]
    Y = [tracker.yaw_rad]
    W = [tracker.yaw_rate_radps]
    for k in range(n):
        if events and k in events:
            tracker.set_goal(events[k], tracker.goal_yaw_rad)
        ref = tracker.step((k + 1) * 10_000_000)
        assert ref.t_ns == (k + 1) * 10_000_000
        P.append(ref.p_world_m)
        V.append(ref.v_world_mps)
        A.append(ref.a_world_mps2)
        Y.append(ref.yaw_rad)
        W.append(ref.yaw_rate_radps)
    return {"p": np.array(P), "v": np.array(V), "a": np.array(A), "yaw": np.array(Y), "yaw_rate": np.array(W)}


def assert_within_limits(out: dict[str, np.ndarray], cfg: TrackerConfig = CFG) -> None:
    v, a = out["v"], out["a"]
    j = np.diff(a, axis=0) / DT
    assert np.hypot(v[:, 0], v[:, 1]).max() <= cfg.max_speed_xy_mps * (1 + TOL)
    assert np.abs(v[:, 2]).max() <= cfg.max_speed_z_mps * (1 + TOL)
    assert np.hypot(a[:, 0], a[:, 1]).max() <= cfg.max_accel_xy_mps2 * (1 + TOL)
    assert np.abs(a[:, 2]).max() <= cfg.max_accel_z_mps2 * (1 + TOL)
    assert np.hypot(j[:, 0], j[:, 1]).max() <= cfg.max_jerk_mps3 * (1 + TOL)
    assert np.abs(j[:, 2]).max() <= cfg.max_jerk_mps3 * (1 + TOL)
    # The samples are one jerk-limited trajectory: velocity and position integrate exactly.
    np.testing.assert_allclose(np.diff(v, axis=0), (a[1:] + a[:-1]) * DT / 2, atol=1e-12)
    p_pred = out["p"][:-1] + v[:-1] * DT + a[:-1] * DT**2 / 2 + j * DT**3 / 6
    np.testing.assert_allclose(out["p"][1:], p_pred, atol=1e-12)


def settle_time(p: np.ndarray, goal: np.ndarray, tol: float) -> float:
    err = np.linalg.norm(p - goal, axis=1)
    outside = np.nonzero(err > tol)[0]
    return 0.0 if len(outside) == 0 else (outside[-1] + 1) * DT


def test_step_20m_reaches_goal_straight_within_limits_without_overshoot() -> None:
    goal = np.array([12.0, -16.0, 3.0])  # 20 m horizontally
    start = np.array([0.0, 0.0, 3.0])
    tr = MpcTracker(CFG, start, 0.0)
    tr.set_goal(goal, 0.0)
    out = fly(tr, 14.0)
    assert_within_limits(out)
    p = out["p"]
    # Reaches it: within 10 cm after 8.5 s (the jerk/acc/speed-limited minimum is ~7.1 s), 1 cm after 11 s.
    assert settle_time(p, goal, 0.10) < 8.5
    assert settle_time(p, goal, 0.01) < 11.0
    # It uses the speed limit (the horizontal norm, not per axis).
    assert np.hypot(out["v"][:, 0], out["v"][:, 1]).max() > 0.999 * CFG.max_speed_xy_mps
    # Straight line from start to goal (the QP is homogeneous), no overshoot past the goal.
    d = (goal - start) / np.linalg.norm(goal - start)
    along = (p - start) @ d
    perp = (p - start) - np.outer(along, d)
    assert np.abs(perp).max() < 1e-6
    assert along.max() <= np.linalg.norm(goal - start) + 0.005
    assert np.all(np.diff(along) >= -1e-9)  # monotone progress


def test_vertical_step_uses_z_limits() -> None:
    tr = MpcTracker(CFG, np.array([1.0, 2.0, 1.0]), 0.0)
    goal = np.array([1.0, 2.0, 9.0])
    tr.set_goal(goal, 0.0)
    out = fly(tr, 12.0)
    assert_within_limits(out)
    assert np.abs(out["v"][:, 2]).max() > 0.999 * CFG.max_speed_z_mps
    assert np.abs(out["p"][:, :2] - [1.0, 2.0]).max() < 1e-12
    assert out["p"][:, 2].max() <= 9.0 + 0.005
    assert settle_time(out["p"], goal, 0.01) < 11.0


@pytest.mark.parametrize("distance_m", [0.05, 0.3, 2.0, 6.0])
def test_short_steps_have_no_overshoot(distance_m: float) -> None:
    tr = MpcTracker(CFG, np.zeros(3), 0.0)
    goal = np.array([distance_m, 0.0, 0.0])
    tr.set_goal(goal, 0.0)
    out = fly(tr, 8.0)
    assert_within_limits(out)
    assert out["p"][:, 0].max() <= distance_m * 1.005 + 1e-4
    assert abs(out["p"][-1, 0] - distance_m) < 0.01 * distance_m + 1e-4


def test_goal_change_mid_flight_honours_limits_and_reaches_new_goal() -> None:
    tr = MpcTracker(CFG, np.zeros(3), 0.0)
    tr.set_goal(np.array([20.0, 0.0, 0.0]), 0.0)
    new_goal = np.array([5.0, 10.0, 2.0])
    out = fly(tr, 16.0, events={300: new_goal})  # at 3 s, flying +x at full speed
    assert_within_limits(out)
    v_at_change = out["v"][300]
    assert np.hypot(*v_at_change[:2]) > 3.5  # it really was at speed when the goal moved
    p = out["p"]
    assert settle_time(p, new_goal, 0.01) < 15.0
    # No overshoot of the final approach: once within 1 m, no axis passes its goal by > 2 cm.
    first = int(np.nonzero(np.linalg.norm(p - new_goal, axis=1) < 1.0)[0][0])
    side = np.sign(p[first] - new_goal)
    past = -(p[first:] - new_goal) * side
    assert past.max() < 0.02


def test_goal_jitter_stays_smooth_and_limited() -> None:
    """The formation controller's goals jump a little every ~0.3 s: the reference stays limited."""
    rng = np.random.default_rng(3)
    tr = MpcTracker(CFG, np.zeros(3), 0.0)
    events = {k: np.array([5.0, 0.0, 1.0]) + rng.normal(0.0, 0.3, 3) for k in range(0, 1000, 33)}
    out = fly(tr, 15.0, events=events)
    assert_within_limits(out)
    assert np.linalg.norm(out["p"][-1] - events[max(events)]) < 0.01


def test_yaw_wraps_the_short_way_with_limited_rate() -> None:
    tr = MpcTracker(CFG, np.zeros(3), math.radians(170.0))
    tr.set_goal(np.zeros(3), math.radians(-170.0))
    out = fly(tr, 2.0)
    yaw = np.unwrap(out["yaw"])
    assert np.all(np.diff(yaw) >= -1e-12)  # increases through 180 deg: 20 deg, not 340
    assert yaw.max() <= math.radians(190.0) + 1e-9
    assert abs(math.remainder(out["yaw"][-1] - math.radians(-170.0), 2 * math.pi)) < 1e-9
    assert np.all(np.abs(out["yaw"]) <= math.pi)
    rate = out["yaw_rate"]
    assert np.abs(rate).max() <= CFG.max_yaw_rate_radps + 1e-12
    assert np.abs(np.diff(rate)).max() <= CFG.max_yaw_accel_radps2 * DT + 1e-12
    np.testing.assert_allclose(np.diff(yaw), rate[1:] * DT, atol=1e-12)


@pytest.mark.parametrize("goal_deg, sign", [(120.0, 1.0), (-120.0, -1.0), (179.0, 1.0)])
def test_yaw_large_turns_reach_goal_at_rate_limit(goal_deg: float, sign: float) -> None:
    tr = MpcTracker(CFG, np.zeros(3), 0.0)
    tr.set_goal(np.zeros(3), math.radians(goal_deg))
    out = fly(tr, 4.0)
    assert np.sign(out["yaw_rate"][1]) == sign
    assert np.abs(out["yaw_rate"]).max() == pytest.approx(CFG.max_yaw_rate_radps)
    assert abs(math.remainder(out["yaw"][-1] - math.radians(goal_deg), 2 * math.pi)) < 1e-9


def test_reset_clips_velocity_and_holds_position() -> None:
    tr = MpcTracker(CFG, np.zeros(3), 0.0)
    p = np.array([3.0, -1.0, 4.0])
    tr.reset(p, np.array([6.0, 8.0, -5.0]), 0.5)
    assert np.hypot(*tr.v_world_mps[:2]) == pytest.approx(CFG.max_speed_xy_mps)
    np.testing.assert_allclose(tr.v_world_mps[:2] / np.hypot(*tr.v_world_mps[:2]), [0.6, 0.8])
    assert tr.v_world_mps[2] == pytest.approx(-CFG.max_speed_z_mps)
    np.testing.assert_array_equal(tr.goal_p_world_m, p)
    out = fly(tr, 12.0)
    assert_within_limits(out)
    assert np.linalg.norm(out["p"][-1] - p) < 0.01
    assert out["yaw"][-1] == pytest.approx(0.5)


def test_tighter_config_limits_are_honoured() -> None:
    cfg = dataclasses.replace(
        CFG,
        max_speed_xy_mps=1.0,
        max_accel_xy_mps2=0.5,
        max_speed_z_mps=0.5,
        max_accel_z_mps2=0.3,
        max_jerk_mps3=2.0,
    )
    tr = MpcTracker(cfg, np.zeros(3), 0.0)
    tr.set_goal(np.array([-4.0, 3.0, -2.0]), 0.0)
    out = fly(tr, 20.0)
    assert_within_limits(out, cfg)
    assert np.linalg.norm(out["p"][-1] - [-4.0, 3.0, -2.0]) < 0.02


def test_bad_config_is_an_input_error() -> None:
    with pytest.raises(InputError, match=r"tracker\.max_jerk_mps3"):
        MpcTracker(dataclasses.replace(CFG, max_jerk_mps3=0.0), np.zeros(3), 0.0)


@settings(max_examples=300, deadline=None)
@given(
    s_v=st.floats(-1.0, 1.0),
    s_a=st.floats(-1.0, 1.0),
    j_cmd=st.floats(-1e3, 1e3),
    V=st.floats(0.1, 10.0),
    A=st.floats(0.1, 10.0),
    J=st.floats(0.5, 50.0),
    dt=st.floats(1e-3, 0.05),
)
def test_safety_filter_keeps_the_braking_set_invariant(
    s_v: float, s_a: float, j_cmd: float, V: float, A: float, J: float, dt: float
) -> None:
    """From any state that can still stop within V, the filtered step stays inside every limit."""
    a = s_a * A
    room = V - a * a / (2 * J)  # |v| may use what braking from a leaves
    if room <= 0:
        return
    v = s_v * room
    a1 = safe_next_accel(v, a, j_cmd, V, A, J, dt)
    v1 = v + (a + a1) * dt / 2
    eps = 1e-9 * (V + A + J)
    assert abs(a1 - a) <= J * dt + eps
    assert abs(a1) <= A + eps
    assert v1 + max(a1, 0.0) ** 2 / (2 * J) <= V + eps
    assert v1 - min(a1, 0.0) ** 2 / (2 * J) >= -V - eps
    # It is the command, clipped: when the command is feasible it passes untouched.
    if abs(j_cmd) <= J and abs(a + j_cmd * dt) <= A * 0.5 and abs(v) + 2 * A * dt < 0.5 * room:
        assert a1 == pytest.approx(a + j_cmd * dt)


def _reference_qp(x0: np.ndarray, V: float, A: float, J: float) -> np.ndarray:
    """The MPC problem written out by simulation and solved by SLSQP (independent of the condensing)."""
    n, h = CFG.horizon_steps, CFG.horizon_s / CFG.horizon_steps
    Ad = np.array([[1, h, h * h / 2], [0, 1, h], [0, 0, 1]])
    Bd = np.array([h**3 / 6, h * h / 2, h])
    Q = np.diag([trk.Q_POS, trk.Q_VEL, trk.Q_ACC])
    P = scipy.linalg.solve_discrete_are(Ad, Bd[:, None], Q, np.array([[trk.R_JERK]]))

    def rollout(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        xs = []
        for uk in u:
            x = Ad @ x + Bd * uk
            xs.append(x)
        return np.array(xs).ravel()

    # The trajectory is affine in the jerks: X = X0 + S u, built column by column from rollouts.
    X0 = rollout(x0, np.zeros(n))
    S = np.stack([rollout(np.zeros(3), np.eye(n)[i]) for i in range(n)], axis=1)
    W = np.kron(np.eye(n), Q)
    W[-3:, -3:] += P
    Hq = S.T @ W @ S + trk.R_JERK * np.eye(n)
    g = S.T @ W @ X0
    Sv, Sa = S[1::3], S[2::3]
    G = np.vstack([-Sv, Sv, -Sa, Sa])
    hb = np.concatenate([V - X0[1::3], V + X0[1::3], A - X0[2::3], A + X0[2::3]])

    def cost(u: np.ndarray) -> float:
        return float(0.5 * u @ Hq @ u + g @ u)

    def slack(u: np.ndarray) -> np.ndarray:
        return np.asarray(hb + G @ u)

    res = minimize(
        cost,
        np.zeros(n),
        jac=lambda u: Hq @ u + g,
        bounds=[(-J, J)] * n,
        constraints=[{"type": "ineq", "fun": slack, "jac": lambda u: G}],
        method="SLSQP",
        options={"maxiter": 1000, "ftol": 1e-14},
    )
    assert slack(res.x).min() > -1e-8
    return np.asarray(res.x)


@pytest.mark.parametrize(
    "x0, limits",
    [
        ([-1.5, 0.0, 0.0], (1.0, 1.0, 5.0)),  # speed and acceleration limits active
        ([0.8, 0.6, -0.3], (1.0, 2.0, 10.0)),  # moving away from the goal
        ([-0.2, 0.1, 0.0], (4.0, 2.0, 20.0)),  # unconstrained
    ],
)
def test_condensed_qp_matches_an_independent_solution(
    x0: list[float], limits: tuple[float, float, float]
) -> None:
    V, A, J = limits
    mpc = CondensedMpc(CFG.horizon_steps, CFG.horizon_s, v_ref=4.0, a_ref=2.0, j_ref=20.0)
    x = np.array(x0)[:, None]
    u = mpc.solve(x, np.array([V]), np.array([A]), np.array([J]), iterations=4000)[:, 0]
    u_ref = _reference_qp(np.array(x0), V, A, J)
    np.testing.assert_allclose(u, u_ref, atol=1e-4 * J)


@pytest.mark.parametrize(
    ("first_goal", "switch_s", "bound_m"), [((10.0, 3.0), 1.5, 0.8), ((20.0, 6.0), 2.0, 1.4)]
)
def test_sideways_speed_is_braked_when_the_goal_moves_to_the_side(
    first_goal: tuple[float, float], switch_s: float, bound_m: float
) -> None:
    """Flying diagonally (0.8 / 1.1 m/s sideways) when the goal moves 20 m straight ahead of the
    UAV: the sideways motion stops within `bound_m` (with only the least budget it needs, 2.18 /
    2.75 m: a UAV carried that far past a corner or into a gap's wall), and the limits hold."""
    tr = MpcTracker(CFG, np.zeros(3), 0.0)
    tr.set_goal(np.array([*first_goal, 0.0]), 0.0)
    fly(tr, switch_s)
    y0 = tr.p_world_m[1]
    assert tr.v_world_mps[1] > 0.7
    tr.set_goal(np.array([tr.p_world_m[0] + 20.0, y0, 0.0]), 0.0)
    out = fly(tr, 6.0)
    assert_within_limits(out)
    assert out["p"][:, 1].max() - y0 < bound_m


@pytest.mark.parametrize("v_xy", [(-3.8, -1.0), (-2.8, -2.8), (-1.0, -3.7), (-3.5, 0.5), (0.3, -3.9)])
def test_the_braking_budget_never_falls_below_what_an_axis_needs(v_xy: tuple[float, float]) -> None:
    """Whichever axes move away from the goal (here at (10, 10), the UAV at the origin), each
    axis's budget holds at least the least its motion needs (its braking set), within the norm."""
    lim = np.array(
        [
            CFG.max_speed_xy_mps,
            CFG.max_accel_xy_mps2,
            CFG.max_speed_z_mps,
            CFG.max_accel_z_mps2,
            CFG.max_jerk_mps3,
        ]
    )
    v, a = np.array([*v_xy, 0.0]), np.zeros(3)
    bx, by, px, py, _, _ = trk._xy_scales(v, a, np.array([10.0, 10.0, 0.0]), np.zeros(3), (0.7, 0.7), lim)
    least = [trk._scale_needed(v[i], 0.0, lim[0], lim[1], lim[4]) for i in (0, 1)]
    assert bx >= least[0] - 1e-12 and by >= least[1] - 1e-12
    assert math.hypot(bx, by) <= 1.0 + 1e-12
    assert px <= bx and py <= by
