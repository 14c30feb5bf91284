"""The windowed formation controller (core.formation): cadence, Imax switch, variants, and the
DVNFC formation's shape (standoff, bearings, obstacle clearance, line of sight)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dvnfc_cli import config, records
from dvnfc_cli.core import cost as C
from dvnfc_cli.core.formation import FormationController, facing_yaw_rad
from dvnfc_cli.core.obstacles import Box, WorldGeometry, world_geometry
from dvnfc_cli.errors import InputError

CAM = config.CameraConfig()
IDS = ("uav1", "uav2", "uav3")


def _est(t: int, p: np.ndarray, v: np.ndarray | None = None, sigma: float = 0.05) -> records.Estimate:
    x = np.concatenate([p, np.zeros(3) if v is None else v])
    return records.Estimate(t_ns=t, uav_id="uav1", x=x, P=np.eye(6) * sigma**2)


def _odom(t: int, p: np.ndarray) -> records.Odometry:
    return records.Odometry(
        t_ns=t,
        p_world_m=np.asarray(p, float),
        q_xyzw=np.array([0, 0, 0, 1.0]),
        v_world_mps=np.zeros(3),
        cov_p_m2=np.eye(3) * 1e-4,
    )


def _controller(
    cfg: config.ControllerConfig, geometry: WorldGeometry | None = None, index: int = 0
) -> FormationController:
    return FormationController(
        IDS[index], index, 3, cfg, CAM, WorldGeometry(()) if geometry is None else geometry
    )


# ------------------------------------------------------------------------------ cadence and window
def test_window_keep_cadence_22_12() -> None:
    ctl = _controller(config.ControllerConfig(imax_stopped=3, imax_moving=3))
    fired = []
    for k in range(1, 63):
        out = ctl.on_estimate(_est(k, np.array([0.0, 0.0, 1.0])), _odom(k, np.array([-5.0, 0, 3])), {})
        if out is not None:
            fired.append(k)
            assert out.t_ns == k
    assert fired == [22, 32, 42, 52, 62]


@pytest.mark.parametrize(
    ("variant", "lead_s", "speed"),
    [(config.Variant.DVNFC, 1.0, 0.8), (config.Variant.DVNFC, 0.0, 0.8), (config.Variant.DVNFC, None, 0.8),
     (config.Variant.DVNFC, 1.0, 0.15), (config.Variant.PAPER, 1.0, 0.8), (config.Variant.RIGID, 1.0, 0.8)],
)  # fmt: skip
def test_dvnfc_leads_a_walking_worker(variant: config.Variant, lead_s: float | None, speed: float) -> None:
    """A worker walking at constant velocity: the window mean lies at the window's mean stamp;
    dvnfc builds its cost around where he is at the newest stamp plus lead_s (exactly, for a
    constant velocity); slower than moving_speed_mps (0.2), the paper and rigid variants and
    lead_s None: around the plain mean."""
    cfg = config.ControllerConfig(variant=variant, lead_s=lead_s, imax_moving=2, imax_stopped=2)
    ctl = _controller(cfg)
    v = np.array([0.8, -0.3, 0.1]) * speed / 0.8
    dt_ns = 33_333_333

    def p(t_ns: int) -> np.ndarray:
        return np.array([1.0, 2.0, 1.0]) + v * t_ns * 1e-9

    out = None
    for k in range(cfg.window):
        out = ctl.on_estimate(_est(k * dt_ns, p(k * dt_ns), v), _odom(k * dt_ns, np.array([-5.0, 0, 3])), {})
    assert out is not None
    t_last = (cfg.window - 1) * dt_ns
    mean = np.mean([p(k * dt_ns) for k in range(cfg.window)], axis=0)
    if variant == config.Variant.DVNFC and lead_s is not None and np.linalg.norm(v) > cfg.moving_speed_mps:
        np.testing.assert_allclose(ctl.last_worker_m, p(t_last) + v * lead_s, atol=1e-9)
    elif variant == config.Variant.RIGID:
        np.testing.assert_allclose(out.p_world_m, mean + C.rigid_offset_m(cfg, 0, 3), atol=1e-9)
    else:
        np.testing.assert_allclose(ctl.last_worker_m, mean, atol=1e-9)


def test_window_one_keep_zero_runs_on_every_estimate() -> None:
    ctl = _controller(config.ControllerConfig(window=1, keep=0, imax_stopped=2))
    outs = [ctl.on_estimate(_est(k, np.zeros(3)), _odom(k, np.array([-5.0, 0, 3])), {}) for k in range(5)]
    assert all(o is not None for o in outs)


def test_the_window_mean_is_what_the_controller_acts_on() -> None:
    """RIGID makes the mean visible: desired = mean of the last `window` positions + offset."""
    cfg = config.ControllerConfig(variant=config.Variant.RIGID, window=4, keep=2)
    ctl = _controller(cfg)
    offset = C.rigid_offset_m(cfg, 0, 3)
    outs = {}
    for k in range(1, 9):
        out = ctl.on_estimate(_est(k, np.array([float(k), 0.0, 1.0])), _odom(k, np.zeros(3)), {})
        if out is not None:
            outs[k] = out
    assert sorted(outs) == [4, 6, 8]
    for k, mean_x in [(4, 2.5), (6, 4.5), (8, 6.5)]:  # (1..4), (3..6), (5..8)
        np.testing.assert_allclose(outs[k].p_world_m, np.array([mean_x, 0.0, 1.0]) + offset)
        assert outs[k].iterations == 0
        assert outs[k].yaw_rad == pytest.approx(facing_yaw_rad(outs[k].p_world_m, np.array([mean_x, 0, 1.0])))
    assert ctl.last_result is None


def test_imax_switches_with_the_worker_moving_or_standing() -> None:
    for variant in (config.Variant.DVNFC, config.Variant.PAPER):
        cfg = config.ControllerConfig(variant=variant, window=3, keep=1)
        ctl = _controller(cfg)
        iters = []
        for k in range(1, 13):
            moving = k > 6
            v = np.array([1.0, 0.0, 0.0]) if moving else np.array([0.05, 0.0, 0.0])
            out = ctl.on_estimate(
                _est(k, np.array([0.0, 0.0, 1.0]), v), _odom(k, np.array([-5.0, 1.0, 3.0])), {}
            )
            if out is not None:
                iters.append(out.iterations)
        # fires on 3, 5, 7, 9, 11: windows (1-3), (3-5), (5-7), (7-9), (9-11); (5-7) mean speed 0.68 > 0.2
        assert iters == [50, 50, 200, 200, 200], variant


def test_desired_pose_faces_the_estimate_and_reports_the_cost() -> None:
    cfg = config.ControllerConfig(window=1, keep=0)
    ctl = _controller(cfg)
    x_h = np.array([2.0, 1.0, 1.0])
    out = ctl.on_estimate(
        _est(1, x_h), _odom(1, np.array([-3.0, -2.0, 3.0])), {"uav2": np.array([6.0, 1.0, 3.0])}
    )
    assert out is not None
    d = x_h[:2] - out.p_world_m[:2]
    assert out.yaw_rad == pytest.approx(math.atan2(d[1], d[0]))
    assert ctl.last_result is not None and out.cost == ctl.last_result.cost
    prev = ctl.previous_desired_m
    assert prev is not None
    np.testing.assert_allclose(prev, out.p_world_m)
    # its own entry in the teammates' map is ignored
    ctl2 = _controller(cfg)
    out2 = ctl2.on_estimate(
        _est(1, x_h),
        _odom(1, np.array([-3.0, -2.0, 3.0])),
        {"uav1": np.array([-3.0, -2.0, 3.0]), "uav2": np.array([6.0, 1.0, 3.0])},
    )
    assert out2 is not None
    np.testing.assert_array_equal(out2.p_world_m, out.p_world_m)


def test_bad_window_settings_are_rejected() -> None:
    with pytest.raises(InputError, match=r"controller\.keep"):
        _controller(config.ControllerConfig(window=10, keep=10))
    with pytest.raises(InputError, match=r"controller\.window"):
        _controller(config.ControllerConfig(window=0, keep=0))


# ------------------------------------------------------------------------------ formation shape
X_H = np.array([0.0, 0.0, 1.0])


def _rounds(
    pos: list[np.ndarray], geometry: WorldGeometry, rounds: int, x_h: np.ndarray = X_H, **over: object
) -> list[np.ndarray]:
    """Coordinate descent over the team: each UAV in turn runs its controller (window 1) with the
    others' current positions and is assumed to reach its desired position."""
    cfg = config.ControllerConfig(window=1, keep=0, **over)  # type: ignore[arg-type]
    ctls = [_controller(cfg, geometry, i) for i in range(3)]
    pos = [p.copy() for p in pos]
    t = 0
    for _ in range(rounds):
        for i, ctl in enumerate(ctls):
            t += 1
            mates = {IDS[j]: pos[j] for j in range(3) if j != i}
            out = ctl.on_estimate(_est(t, x_h), _odom(t, pos[i]), mates)
            assert out is not None
            pos[i] = out.p_world_m
    return pos


def _bearing_gaps_deg(pos: list[np.ndarray], x_h: np.ndarray = X_H) -> np.ndarray:
    b = np.sort([math.degrees(math.atan2(p[1] - x_h[1], p[0] - x_h[0])) % 360 for p in pos])
    return np.diff(np.append(b, b[0] + 360))


def _start() -> list[np.ndarray]:
    # all three start on one side of the worker, close together (as after the paper's take-off)
    return [
        X_H + np.array([5 * math.cos(a), 5 * math.sin(a), 1.5]) for a in np.deg2rad([170.0, 185.0, 200.0])
    ]


@pytest.fixture(scope="module")
def converged() -> list[np.ndarray]:
    return _rounds(_start(), WorldGeometry(()), 40)


def test_dvnfc_formation_keeps_the_standoff_and_spreads_to_120_degrees(converged: list[np.ndarray]) -> None:
    cfg = config.ControllerConfig()
    assert _bearing_gaps_deg(_start()).min() < 20  # they really started bunched up
    for p in converged:
        assert abs(float(np.linalg.norm(p - X_H)) - cfg.standoff_m) < 0.3
        assert p[2] > cfg.min_altitude_m
        dep = math.degrees(math.atan2(p[2] - X_H[2], float(np.linalg.norm(p[:2] - X_H[:2]))))
        assert (
            CAM.pitch_deg - CAM.vfov_deg / 2 + cfg.fov_margin_deg
            <= dep
            <= CAM.pitch_deg + CAM.vfov_deg / 2 - cfg.fov_margin_deg
        )
    np.testing.assert_allclose(_bearing_gaps_deg(converged), 120.0, atol=15.0)
    seps = [np.linalg.norm(converged[i] - converged[j]) for i in range(3) for j in range(i)]
    assert min(seps) > cfg.min_separation_m


def test_paper_variant_does_not_spread_the_formation() -> None:
    """The paper's literal cost has nothing that separates the UAVs (DESIGN 1.4): it stays bunched."""
    pos = _rounds(_start(), WorldGeometry(()), 10, variant=config.Variant.PAPER)
    assert _bearing_gaps_deg(pos).min() < 25


def test_dvnfc_formation_clears_an_obstacle_placed_on_the_optimum(converged: list[np.ndarray]) -> None:
    cfg = config.ControllerConfig()
    box = Box(tuple(converged[0]), (0.5, 0.5, 0.5))
    geometry = WorldGeometry((box,))
    assert geometry.distance_m(converged[0]) < 0  # UAV 1 sits inside it
    pos = _rounds(converged, geometry, 15)
    for p in pos:
        assert geometry.distance_m(p) > cfg.min_clearance_m
        assert abs(float(np.linalg.norm(p - X_H)) - cfg.standoff_m) < 0.3
    assert _bearing_gaps_deg(pos).min() > 60


def test_dvnfc_formation_gets_out_of_the_towers_shadow() -> None:
    cfg = config.ControllerConfig()
    tower = world_geometry(config.WorldConfig(tower=config.TowerConfig(position_m=(10.0, 0.0, 0.0))))
    x_h = np.array([8.0, 0.0, 1.0])  # the worker at the foot of the tower's -x face
    start = [np.array([14.0, 0.7, 3.0]), np.array([3.0, -1.0, 3.0]), np.array([4.0, 3.0, 3.0])]
    assert tower.segment_blocked(start[0], x_h)  # UAV 1 starts behind the tower
    pos = _rounds(start, tower, 15, x_h=x_h)
    for p in pos:
        assert not tower.segment_blocked(p, x_h)
        assert tower.distance_m(p) > cfg.min_clearance_m
        assert abs(float(np.linalg.norm(p - x_h)) - cfg.standoff_m) < 0.3
    # without the line-of-sight term UAV 1 stays hidden behind the tower
    hidden = _rounds(start, tower, 15, x_h=x_h, line_of_sight=False)
    assert tower.segment_blocked(hidden[0], x_h)


def test_rigid_variant_bypasses_the_optimiser() -> None:
    cfg = dataclasses.replace(config.ControllerConfig(variant=config.Variant.RIGID), window=1, keep=0)
    for i in range(3):
        ctl = _controller(cfg, index=i)
        out = ctl.on_estimate(_est(1, X_H), _odom(1, np.array([-9.0, 0.0, 0.2])), {})
        assert out is not None and out.iterations == 0
        np.testing.assert_allclose(out.p_world_m, X_H + C.rigid_offset_m(cfg, i, 3))
        assert np.linalg.norm(out.p_world_m - X_H) == pytest.approx(cfg.standoff_m)


def _alone(
    start: np.ndarray, geometry: WorldGeometry, x_h: np.ndarray, rounds: int, **over: object
) -> tuple[np.ndarray, FormationController]:
    """One UAV's controller (window 1) run `rounds` times on a standing worker, the UAV assumed
    to reach each desired position."""
    cfg = config.ControllerConfig(window=1, keep=0, **over)  # type: ignore[arg-type]
    ctl = FormationController("uav1", 0, 1, cfg, CAM, geometry)
    p = start.copy()
    for t in range(1, rounds + 1):
        out = ctl.on_estimate(_est(t, x_h), _odom(t, p), {})
        assert out is not None
        p = out.p_world_m
    return p, ctl


def test_dvnfc_restart_gets_the_formation_past_a_bridge_the_worker_walked_under() -> None:
    """A slab across the way (the worker walked under it, the UAV kept its clearance): the descent
    stops against the slab's penalty 13 m from him; the run restarted from the standoff sphere
    puts the UAV on his side of the slab, at the standoff, clear of the slab."""
    cfg = config.ControllerConfig()
    bridge = WorldGeometry((Box((10.0, 0.0, 2.8), (2.0, 8.0, 0.3)),))
    x_h = np.array([20.0, 0.0, 1.0])
    start = np.array([6.4, -0.3, 2.5])
    stuck, one = _alone(start, bridge, x_h, 10, restart_error_m=None)
    assert stuck[0] < 8.0 and np.linalg.norm(stuck - x_h) - cfg.standoff_m > 5.0
    assert one.restarts == 0
    p, ctl = _alone(start, bridge, x_h, 10)
    assert p[0] > 12.0
    assert abs(float(np.linalg.norm(p - x_h)) - cfg.standoff_m) < 0.3
    assert bridge.distance_m(p) > cfg.min_clearance_m
    assert ctl.restarts_taken >= 1


def test_dvnfc_restart_leaves_a_formation_on_the_standoff_sphere_alone(converged: list[np.ndarray]) -> None:
    """A formation already at its standoff never runs a second time: the same desired positions,
    bit for bit, with the restart on or off."""
    on = _rounds(converged, WorldGeometry(()), 3)
    off = _rounds(converged, WorldGeometry(()), 3, restart_error_m=None)
    for a, b in zip(on, off, strict=True):
        np.testing.assert_array_equal(a, b)


def test_dvnfc_restart_from_far_off_in_open_space() -> None:
    """In open space the descent reaches the standoff by itself; from so far off that it does not
    (Imax 2) the run is restarted and the second answer, at the standoff, wins."""
    x_h = np.array([0.0, 0.0, 1.0])
    p, ctl = _alone(np.array([-40.0, 0.0, 3.0]), WorldGeometry(()), x_h, 1, imax_stopped=2)
    assert ctl.restarts == 1 and ctl.restarts_taken == 1
    assert abs(float(np.linalg.norm(p - x_h)) - 5.0) < 1.0


def test_dvnfc_restart_keeps_a_first_answer_that_is_off_the_sphere_on_purpose() -> None:
    """A user's preferred height of 20 m with a heavy weight keeps the UAV 28 m from the worker:
    every run restarts from the sphere, climbs back to the same place and loses; the desired
    positions are those of one run, bit for bit."""
    x_h = np.array([0.0, 0.0, 1.0])
    high = {"preferred_height_m": 20.0, "height_weight": 5.0}
    start = np.array([-12.0, 0.0, 3.0])
    p, ctl = _alone(start, WorldGeometry(()), x_h, 3, **high)
    q, _ = _alone(start, WorldGeometry(()), x_h, 3, restart_error_m=None, **high)
    assert np.linalg.norm(p - x_h) > 25.0
    assert ctl.restarts == 3 and ctl.restarts_taken == 0
    np.testing.assert_array_equal(p, q)
