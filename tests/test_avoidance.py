"""Reactive separation in transit (core.avoidance): closest approach from broadcast positions,
a detour away from it, reciprocal for the two UAVs of a pair; and in closed loop, five UAVs
whose straight paths cross."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_run import dvnfc, geometric_metrics

from dvnfc_cli.core.avoidance import STALE_S, Avoidance


def _heard_moving(a: Avoidance, uid: str, p0: list[float], v: list[float], t_end_s: float) -> None:
    """Broadcasts of a teammate moving at constant velocity, 30 Hz for 0.5 s up to t_end_s."""
    for k in range(16):
        t = t_end_s - (15 - k) / 30.0
        a.heard(uid, t, np.array(p0) + np.array(v) * (t - t_end_s))


def test_no_teammate_or_no_conflict_keeps_the_goal_itself() -> None:
    a = Avoidance(2.0, 2.0, 1.5)
    goal = np.array([10.0, 0.0, 3.0])
    assert a.goal(1.0, np.array([0.0, 0.0, 3.0]), np.array([2.0, 0, 0]), goal) is goal
    _heard_moving(a, "uav2", [0.0, 5.0, 3.0], [2.0, 0.0, 0.0], 1.0)  # abreast, 5 m apart: parallel
    assert a.goal(1.0, np.array([0.0, 0.0, 3.0]), np.array([2.0, 0, 0]), goal) is goal
    _heard_moving(a, "uav3", [-6.0, 0.0, 3.0], [-2.0, 0.0, 0.0], 1.0)  # behind, going away
    assert a.goal(1.0, np.array([0.0, 0.0, 3.0]), np.array([2.0, 0, 0]), goal) is goal
    assert a.detours == 0
    off = Avoidance(0.0, 2.0, 1.5)  # radius 0: off
    _heard_moving(off, "uav2", [0.5, 0.0, 3.0], [0.0, 0.0, 0.0], 1.0)
    assert off.goal(1.0, np.array([0.0, 0.0, 3.0]), np.zeros(3), goal) is goal


def test_a_teammate_standing_on_the_path_is_passed_on_the_far_side() -> None:
    """Flying +x at 2 m/s toward a teammate hovering 2 m ahead, 0.3 m to the left: the closest
    approach (in 1 s) is 0.3 m; the detour goes right (-y), ahead toward the goal."""
    a = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(a, "uav2", [2.0, 0.3, 3.0], [0.0, 0.0, 0.0], 1.0)
    p, goal = np.array([0.0, 0.0, 3.0]), np.array([10.0, 0.0, 3.0])
    d = a.goal(1.0, p, np.array([2.0, 0.0, 0.0]), goal)
    assert d is not goal and a.detours == 1
    # 2 m ahead toward the goal, pushed 4 x (2.0 - 0.3) = 6.8 m to the right: at most 2 radii
    np.testing.assert_allclose(
        d, np.array([2.0, -6.8, 0.0]) * 4.0 / np.hypot(2.0, 6.8) + [0, 0, 3.0], atol=1e-9
    )


def test_the_way_across_the_worker_goes_round_him() -> None:
    """A lone UAV (no teammate) at 3 m flying +x at 2 m/s to a goal beyond the worker, whose
    torso centre is 3 m ahead and 1.8 m below: the closest approach (1.8 m) is under the 2.5 m
    keep-out, so the goal moves up and away from him, 2.5 m ahead toward the goal; the same with
    the keep-out off, or flying away from him, keeps the goal itself."""
    p, v, goal = np.array([0.0, 0.0, 3.0]), np.array([2.0, 0.0, 0.0]), np.array([10.0, 0.0, 3.0])
    worker = np.array([3.0, 0.0, 1.2, 0.0, 0.0, 0.0])
    a = Avoidance(2.0, 2.0, 1.5, worker_radius_m=2.5)
    d = a.goal(1.0, p, v, goal, worker)
    assert d is not goal and a.detours == 1
    # 2.5 m ahead, pushed up by 4 x (2.5 - 1.8) = 2.8 m: 3.75 m from the UAV, within 2 radii
    np.testing.assert_allclose(d, [2.5, 0.0, 3.0 + 2.8], atol=1e-9)
    assert Avoidance(2.0, 2.0, 1.5).goal(1.0, p, v, goal, worker) is goal
    assert a.goal(1.0, p, -v, goal, worker) is goal  # going away from him
    # his estimated velocity counts: walking away from the UAV as fast as it flies, no conflict
    walking = worker.copy()
    walking[3] = 2.0
    assert a.goal(1.0, p, v, goal, walking) is goal


def test_a_detour_whose_way_cuts_a_corner_is_not_taken() -> None:
    """1.0 m from a wall's face (clearance 1.5), a detour whose end is clear of the wall (1.58 m)
    but whose straight way passes over its corner: not taken (neither are its shortenings, which
    end nearer than the goal is); the goal stands. Its end alone was all that was checked: three
    UAVs pushing apart in a 3.5 m gap between buildings were pushed at a wall."""
    from dvnfc_cli.core.obstacles import Box, WorldGeometry

    wall = WorldGeometry((Box((0.0, 0.0, 3.0), (0.5, 4.0, 3.0)),))
    a = Avoidance(2.0, 2.0, 1.5, wall, 1.5)
    p, goal = np.array([1.5, 3.0, 3.0]), np.array([1.5, 3.5, 3.0])
    detour = np.array([-1.0, 5.5, 3.0])
    assert wall.distance_m(detour) > 1.5 and wall.segment_distance_m(p, detour, 0.1) < 0.1
    assert a._clear_of_geometry(p, goal, detour, goal) is goal
    clear = np.array([2.5, 5.5, 3.0])  # out and round, away from the face
    np.testing.assert_array_equal(a._clear_of_geometry(p, goal, clear, goal), clear)


def test_single_file_in_a_corridor_stops_behind_the_teammate() -> None:
    """Flying +x at 2 m/s down a corridor 3.5 m wide (walls 1.5 m clearance) at a teammate
    hovering 2 m ahead: no detour, nor any shortening of one, is clear of the walls, so the UAV
    stops where it is (it flew on into the teammate: two collisions in a 12 m long gap); in the
    open the same conflict detours. The one ahead flies on."""
    from dvnfc_cli.core.obstacles import Box, WorldGeometry

    walls = WorldGeometry((Box((0.0, 8.75, 7.0), (6.0, 7.0, 7.0)), Box((0.0, -8.75, 7.0), (6.0, 7.0, 7.0))))
    p, v, goal = np.array([-2.0, 0.0, 3.0]), np.array([2.0, 0.0, 0.0]), np.array([12.0, 0.0, 3.0])
    a = Avoidance(2.0, 2.0, 1.5, walls, 1.5)
    _heard_moving(a, "uav2", [0.0, 0.1, 3.0], [0.0, 0.0, 0.0], 1.0)
    held = a.goal(1.0, p, v, goal)
    np.testing.assert_array_equal(held, p)
    assert a.detours == 1
    free = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(free, "uav2", [0.0, 0.1, 3.0], [0.0, 0.0, 0.0], 1.0)
    d = free.goal(1.0, p, v, goal)
    assert abs(d[1]) > 1.0  # sideways round it
    # not closing in (flying away from it): the goal itself
    assert a.goal(1.0, p, -v, goal) is goal
    # the teammate comes up from behind at 3 m/s while this UAV flies on at 2 m/s: no stop (it
    # would only make this UAV the one flown into)
    ahead = Avoidance(2.0, 2.0, 1.5, walls, 1.5)
    _heard_moving(ahead, "uav2", [-4.0, 0.1, 3.0], [3.0, 0.0, 0.0], 1.0)
    assert ahead.goal(1.0, p, v, goal) is goal


def test_head_on_pair_push_apart_reciprocally() -> None:
    """Two UAVs flying at each other on one line: each sees the other's broadcasts, and the
    detours go to opposite sides (each to the right of the other's motion relative to it), so
    they do not dodge into each other."""
    p1, v1 = np.array([0.0, 0.0, 3.0]), np.array([2.0, 0.0, 0.0])
    p2, v2 = np.array([6.0, 0.0, 3.0]), np.array([-2.0, 0.0, 0.0])
    a1, a2 = Avoidance(2.0, 2.0, 1.5), Avoidance(2.0, 2.0, 1.5)
    _heard_moving(a1, "uav2", list(p2), list(v2), 1.0)
    _heard_moving(a2, "uav1", list(p1), list(v1), 1.0)
    d1 = a1.goal(1.0, p1, v1, np.array([20.0, 0.0, 3.0]))
    d2 = a2.goal(1.0, p2, v2, np.array([-14.0, 0.0, 3.0]))
    assert d1[1] > 1.0 and d2[1] < -1.0  # uav2 comes at uav1 along -x: its right is +y
    assert d1[0] > p1[0] and d2[0] < p2[0]  # still heading on toward their goals


def test_velocity_from_broadcasts_and_stale_teammates() -> None:
    """A teammate crossing the path is extrapolated from its broadcasts: a conflict now; the same
    teammate silent for longer than STALE_S stands where it was last heard (no conflict)."""
    p, v, goal = np.array([0.0, 0.0, 3.0]), np.array([2.0, 0.0, 0.0]), np.array([10.0, 0.0, 3.0])
    a = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(a, "uav2", [2.0, -2.0, 3.0], [0.0, 2.0, 0.0], 1.0)  # will be at (2, 0) in 1 s
    assert a.goal(1.0, p, v, goal) is not goal
    b = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(b, "uav2", [2.0, -6.0, 3.0], [0.0, 2.0, 0.0], 1.0)  # heard last 6 m to the side
    assert b.goal(1.0 + STALE_S + 0.1, p, v, goal) is goal  # stale: standing still, 6 m off
    assert b.goal(1.0, p, v, goal) is goal  # fresh, it passes (2, 0) at 3 s, 2 s after this UAV


def test_detour_keeps_the_minimum_altitude() -> None:
    a = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(a, "uav2", [0.0, 0.0, 2.5], [0.0, 0.0, 0.0], 1.0)  # hovering just above
    d = a.goal(1.0, np.array([0.0, 0.0, 1.6]), np.zeros(3), np.array([0.0, 0.0, 1.6]))
    assert d[2] == 1.5  # pushed down, but not below min_altitude_m


FIVE_IN_A_LINE = """\
name: five_in_a_line
duration_s: 14.0
human:
  path:
    - {t_s: 0.0, position_m: [4.0, 6.0, 0.0]}
uavs:
  - {id: uav1, start_m: [-6.0, -8.0, 0.2]}
  - {id: uav2, start_m: [-6.0, -4.0, 0.2]}
  - {id: uav3, start_m: [-6.0, 0.0, 0.2]}
  - {id: uav4, start_m: [-6.0, 4.0, 0.2]}
  - {id: uav5, start_m: [-6.0, 8.0, 0.2]}
"""


@pytest.mark.slow  # two 14 s closed-loop runs of five UAVs
def test_five_uavs_crossing_paths_keep_apart(tmp_path: Path) -> None:
    """Five UAVs 4 m apart fly over to the far side of the worker; uav4's straight path crosses
    uav5's: without the detour they pass within half a metre of touching (0.35 m spheres: 0.7 m
    apart; how close exactly is the noise's: under 1.0 m before the random streams became per link
    and per camera, 1.05 m after), with it they stay well apart."""
    scn = tmp_path / "five.yaml"
    scn.write_text(FIVE_IN_A_LINE)
    metrics = {
        r: geometric_metrics(scn, tmp_path / r, f"controller.avoid_radius_m={r}") for r in ("0", "2.0")
    }
    assert metrics["0"]["min_uav_separation_m"] < 1.2  # the case: straight paths that cross
    assert metrics["2.0"]["collisions"] == 0 and metrics["2.0"]["min_uav_separation_m"] > 1.4
    assert metrics["2.0"]["visibility_any"] > 0.99


def test_a_teammate_holding_its_goal_is_not_made_to_move_by_its_odometry_noise() -> None:
    """A hovering teammate 2.4 m off whose broadcast positions jitter by 0.3 m (noise that reads
    as metres per second): while its intent is where it is, it stands still, so nothing detours;
    without an intent the same noise reads as closing in."""
    rng = np.random.default_rng(1)
    p, goal = np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 3.0])
    here = np.array([2.4, 0.0, 3.0])
    held, guessed = Avoidance(2.0, 2.0, 1.5), Avoidance(2.0, 2.0, 1.5)
    steered = {"held": 0, "guessed": 0}
    for k in range(300):
        t = k / 30.0
        noisy = here + rng.normal(0.0, 0.3, 3)
        held.heard("uav2", t, noisy, here)
        guessed.heard("uav2", t, noisy)
        steered["held"] += held.goal(t, p, np.zeros(3), goal) is not goal
        steered["guessed"] += guessed.goal(t, p, np.zeros(3), goal) is not goal
    assert steered["held"] == 0 and steered["guessed"] > 0, steered


def test_a_slow_drift_toward_a_teammate_is_left_to_the_formation() -> None:
    """Closing in at 0.3 m/s (under CLOSING_MPS) is no conflict; at 1 m/s it is."""
    p, goal = np.array([0.0, 0.0, 3.0]), np.array([10.0, 0.0, 3.0])
    slow, fast = Avoidance(2.0, 2.0, 1.5), Avoidance(2.0, 2.0, 1.5)
    _heard_moving(slow, "uav2", [2.5, 0.2, 3.0], [-0.3, 0.0, 0.0], 1.0)
    _heard_moving(fast, "uav2", [2.5, 0.2, 3.0], [-1.0, 0.0, 0.0], 1.0)
    assert slow.goal(1.0, p, np.zeros(3), goal) is goal
    assert fast.goal(1.0, p, np.zeros(3), goal) is not goal


def test_a_way_through_a_teammate_this_near_is_steered_round_before_setting_off() -> None:
    """At rest 1.8 m from a hovering teammate (inside the 2 m radius), with the goal 8 m beyond
    it, 0.3 m off the line: no one closes in yet, but the way runs into it, so the goal moves off
    that way, to the side away from it. A teammate beside the way or behind it, one outside the
    radius, or a goal held (nearer than PATH_MIN_M) changes nothing."""
    p = np.array([0.0, 0.0, 3.0])
    goal = np.array([10.0, 0.0, 3.0])
    a = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(a, "uav2", [1.8, 0.3, 3.0], [0.0, 0.0, 0.0], 1.0)
    d = a.goal(1.0, p, np.zeros(3), goal)
    assert d is not goal and a.detours == 1
    # 2 m ahead toward the goal, pushed 4 x (2.0 - 0.3) = 6.8 m to the right: at most 2 radii
    np.testing.assert_allclose(
        d, np.array([2.0, -6.8, 0.0]) * 4.0 / np.hypot(2.0, 6.8) + [0, 0, 3.0], atol=1e-9
    )
    for where in ([0.2, 1.8, 3.0], [-1.8, 0.3, 3.0], [2.5, 0.3, 3.0]):  # beside, behind, outside
        b = Avoidance(2.0, 2.0, 1.5)
        _heard_moving(b, "uav2", where, [0.0, 0.0, 0.0], 1.0)
        assert b.goal(1.0, p, np.zeros(3), goal) is goal, where
    held = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(held, "uav2", [0.0, 1.9, 3.0], [0.0, 0.0, 0.0], 1.0)
    near_goal = p + np.array([0.0, -0.3, 0.0])  # held, and out of the teammate's disk
    assert held.goal(1.0, p, np.zeros(3), near_goal) is near_goal


def test_a_way_round_a_teammate_never_turns_toward_the_worker() -> None:
    """The same teammate in the way, the worker off to the right (-y) where the push would go:
    the push keeps only its part that does not close on him, here none, and the goal stays (the
    closing-in rule takes over once the UAV moves); with him to the left the push is whole."""
    p = np.array([0.0, 0.0, 3.0])
    goal = np.array([10.0, 0.0, 3.0])
    right = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(right, "uav2", [1.8, 0.3, 3.0], [0.0, 0.0, 0.0], 1.0)
    assert right.goal(1.0, p, np.zeros(3), goal, np.array([0.0, -6.0, 3.0, 0.0, 0.0, 0.0])) is goal
    slanted = Avoidance(2.0, 2.0, 1.5)  # him ahead and to the right: the push's part across
    _heard_moving(slanted, "uav2", [1.8, 0.3, 3.0], [0.0, 0.0, 0.0], 1.0)
    to_him = np.array([6.0, -6.0, 0.0])
    d = slanted.goal(1.0, p, np.zeros(3), goal, np.array([*(p + to_him), 0.0, 0.0, 0.0]))
    ahead = p + np.array([2.0, 0.0, 0.0])  # where the detour starts from, 2 m toward the goal
    assert d is not goal and not np.allclose(d, ahead)
    assert abs(float(np.dot(d - ahead, to_him))) < 1e-9  # pushed across his direction, not at him
    left = Avoidance(2.0, 2.0, 1.5)
    _heard_moving(left, "uav2", [1.8, 0.3, 3.0], [0.0, 0.0, 0.0], 1.0)
    d = left.goal(1.0, p, np.zeros(3), goal, np.array([0.0, 6.0, 3.0, 0.0, 0.0, 0.0]))
    assert d[1] < -3.0


def _circling_worker(duration_s: float) -> str:
    """The worker walking a 5 m circle round the UAVs' take-off spot at 1 m/s from t = 0."""
    keys = "\n".join(
        f"    - {{t_s: {t:.4f}, position_m: [{5 * np.cos(t / 5):.4f}, {5 * np.sin(t / 5):.4f}, 0.0]}}"
        for t in np.arange(0.0, duration_s + 1e-9, np.pi / 2)
    )
    return f"""\
name: circling_worker
duration_s: {duration_s}
human:
  path:
{keys}
uavs:
  - {{id: uav1, start_m: [0.0, -1.5, 0.2]}}
  - {{id: uav2, start_m: [0.0, 2.0, 0.2]}}
  - {{id: uav3, start_m: [-2.5, 0.0, 0.2]}}
"""


@pytest.mark.slow  # two 16 s closed-loop runs
def test_a_uav_crossing_to_the_far_side_of_the_worker_goes_round_him(tmp_path: Path) -> None:
    """Taking over at 6.5 s, uav2's place in the formation is across the worker: straight there
    it flew over his head (measured 1.6 m from his torso); with the keep-out it keeps 2 m."""
    scn = tmp_path / "circle.yaml"
    scn.write_text(_circling_worker(16.0))
    metrics = {
        r: geometric_metrics(scn, tmp_path / r, f"controller.avoid_worker_radius_m={r}") for r in ("0", "2.5")
    }
    assert metrics["0"]["min_human_distance_m"] < 2.0  # the case
    assert metrics["2.5"]["min_human_distance_m"] >= 2.0
    assert metrics["2.5"]["collisions"] == 0
    assert metrics["2.5"]["visibility_any"] >= metrics["0"]["visibility_any"] - 0.01, metrics


def test_a_holding_uav_is_kept_out_of_the_way_of_the_worker_walking_up_to_it() -> None:
    """`holding` (before the formation starts): the goal is kept out of the worker's disk round
    where he is and where he will be nearest it within the horizon, whatever the UAV's own
    motion; teammates are not steered around."""
    a = Avoidance(2.0, 2.0, 1.5, worker_radius_m=2.5)
    p = goal = np.array([6.5, 0.0, 2.0])
    # walking +x at 1 m/s, 3.5 m off: in 2 s (the horizon) he is 1.5 m from the goal, so it goes
    # 2.5 m beyond that, straight back along his way (and so the UAV backs off ahead of him)
    walking = np.array([3.0, 0.0, 2.0, 1.0, 0.0, 0.0])
    d = a.held_goal(p, goal, walking)
    np.testing.assert_allclose(d, [5.0 + 2.5, 0.0, 2.0], atol=1e-9)
    # the UAV backing off at his speed changes nothing (`goal` sees no one closing in there)
    np.testing.assert_allclose(a.goal(1.0, p, np.array([1.0, 0, 0]), goal, walking, holding=True), d)
    # stopped 1 m from the goal: the goal at the radius from him, no lower than min_altitude_m
    stopped = np.array([5.5, 0.0, 1.0, 0.0, 0.0, 0.0])
    d = a.held_goal(p, goal, stopped)
    assert float(np.linalg.norm(d - stopped[:3])) == pytest.approx(2.5) and d[2] >= 1.5
    # far, walking away, without an estimate, or with the keep-out off: the goal itself
    assert a.held_goal(p, goal, np.array([0.0, 0.0, 1.0, -1.0, 0.0, 0.0])) is goal
    assert a.held_goal(p, goal, None) is goal
    assert Avoidance(2.0, 2.0, 1.5, worker_radius_m=0.0).held_goal(p, goal, stopped) is goal
    # a teammate hovering on the hold goal: holding, it is not steered round (it holds too)
    _heard_moving(a, "uav2", [6.5, 0.5, 2.0], [0.0, 0.0, 0.0], 1.0)
    assert a.goal(1.0, p, np.zeros(3), goal, None, holding=True) is goal
    assert a.goal(1.0, p, np.zeros(3), goal, None) is not goal


WALK_UP = """\
name: walk_up_to_a_holding_uav
duration_s: 12.0
sim: {approach_s: 10.0, takeoff_altitude_m: 1.0}
human:
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 1.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 6.0, position_m: [6.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [6.5, 0.0, 0.2], yaw_deg: 180.0}
"""


@pytest.mark.slow  # two 12 s closed-loop runs
def test_a_uav_holding_after_take_off_backs_off_from_a_worker_walking_up_to_it(tmp_path: Path) -> None:
    """Before sim.approach_s the UAVs hold at their take-off points; the worker walks up to
    within 0.5 m of one (it held there: 0.52 m from his torso). Now it backs off ahead of him."""
    scn = tmp_path / "walk_up.yaml"
    scn.write_text(WALK_UP)
    metrics = {
        r: geometric_metrics(scn, tmp_path / r, f"controller.avoid_worker_radius_m={r}") for r in ("0", "2.5")
    }
    assert metrics["0"]["min_human_distance_m"] < 1.0  # the case
    assert metrics["2.5"]["min_human_distance_m"] >= 2.0
    assert metrics["2.5"]["collisions"] == 0 and metrics["2.5"]["visibility_any"] > 0.95


IN_LINE = """\
name: in_line
duration_s: 14.0
human:
  path:
    - {t_s: 0.0, position_m: [30.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [0.0, 0.0, 0.2]}
  - {id: uav2, start_m: [3.0, 0.0, 0.2]}
"""


@pytest.mark.slow  # a 14 s closed-loop run
def test_a_searching_uav_steers_round_a_teammate_that_is_still_looking_too(tmp_path: Path) -> None:
    """Neither sees the worker 30 m off (beyond the depth range): both approach where he should
    be, uav1 first, and its way runs through uav2's hold point 3 m ahead. With no estimate to
    broadcast, uav2 said nothing, and uav1 passed it at 1.25 m; now it says where it is
    (sim.comms.Presence) and uav1 steers round it at the avoidance radius."""
    scn = tmp_path / "in_line.yaml"
    scn.write_text(IN_LINE)
    code, stdout, stderr = dvnfc(
        "simulate", str(scn), "--camera", "geometric", "--out", str(tmp_path / "run"), "--json"
    )
    assert code in (0, 1), stderr
    summary = json.loads(stdout)
    m = summary["metrics"]
    assert m["collisions"] == 0 and m["min_uav_separation_m"] >= 1.9
    assert summary["counters"]["comms/presence"]["delivered"] > 0
    assert summary["counters"]["uav1/flight"]["search_approaches"] == 1
    assert summary["counters"]["uav1/flight"]["detour_ticks"] > 0
