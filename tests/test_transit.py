"""Transit round the world geometry (core.transit): the straight way when it is clear, the
shortest way round the boxes' edges when it is not, a take-off stopped under a walkway; in
closed loop, UAVs that start on the far side of the tower from the worker."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from cli_run import geometric_metrics

from dvnfc_cli.core.obstacles import Box, WorldGeometry
from dvnfc_cli.core.transit import GROUND_M, REACHED_M, STRAIGHT_SLACK_M, Roadmap, Transit, takeoff_point

WALL = WorldGeometry((Box((0.0, 0.0, 3.0), (0.5, 4.0, 3.0)),))
"""A wall 1 m thick, 8 m wide and 6 m high across the x axis."""


def _transit(geometry: WorldGeometry) -> Transit:
    """A UAV's transit with 1.5 m clearance and minimum altitude, a 0.35 m collision sphere."""
    return Transit(Roadmap(geometry, 1.5), 1.5, 0.35)


def _fly(transit: Transit, p0: list[float], goal: list[float], speed_mps: float = 1.0) -> FloatArray:
    """A point flying straight at whatever `waypoint` answers, 10 Hz, until it reaches the goal:
    the positions it passed."""
    p, g = np.array(p0, dtype=float), np.array(goal, dtype=float)
    path = [p.copy()]
    for k in range(2000):
        target = transit.waypoint(k * 0.1, p, g)
        step = target - p
        n = float(np.linalg.norm(step))
        p = target.copy() if n <= speed_mps * 0.1 else p + step * (speed_mps * 0.1 / n)
        path.append(p.copy())
        if float(np.linalg.norm(p - g)) < 1e-9:
            break
    return np.array(path)


FloatArray = np.ndarray


def test_a_clear_straight_way_is_the_goal_itself() -> None:
    t = _transit(WALL)
    goal = np.array([-3.0, 6.0, 3.0])  # beside the wall, not through it
    assert t.waypoint(0.0, np.array([-3.0, -6.0, 3.0]), goal) is goal
    assert t.plans == 0 and t.ticks == 0
    assert _transit(WorldGeometry(())).waypoint(0.0, np.zeros(3), goal) is goal


def test_a_uav_already_inside_the_clearance_is_not_let_nearer() -> None:
    """1.0 m from the wall's face (clearance 1.5), to a goal past its end whose straight way cuts
    the corner 0.82 m from it: within the straight way's slack (0.25 m) of the UAV's own 1.0 m,
    but nearer than the UAV already is, so it goes round (the slack taken from the UAV's own
    distance let it creep in by 0.25 m at every test: 1.0 m to 0.49 m in a 3.5 m gap). A straight
    way that keeps its 1.0 m is flown straight."""
    t = _transit(WALL)
    p = np.array([1.5, 3.0, 3.0])  # 1.0 m from the face at x = 0.5
    goal = np.array([1.0, 6.0, 3.0])  # 2.1 m from the wall; the way passes the corner (0.5, 4)
    assert WALL.segment_distance_m(p, goal, 0.2) == pytest.approx(0.82, abs=0.01)
    assert t.waypoint(0.0, p, goal) is not goal and t.plans == 1
    along = np.array([1.5, -2.0, 3.0])
    assert _transit(WALL).waypoint(0.0, p, along) is along


def test_a_way_through_the_wall_goes_round_it_and_keeps_the_clearance() -> None:
    t = _transit(WALL)
    path = _fly(t, [4.0, 0.0, 3.0], [-4.0, 0.0, 3.0])
    np.testing.assert_allclose(path[-1], [-4.0, 0.0, 3.0])  # got there
    d = WALL.distances_m(path)
    assert d.min() >= 1.5 - STRAIGHT_SLACK_M - 1e-6, d.min()  # never much nearer than the clearance
    assert t.plans >= 1 and t.ticks > 0
    # round the nearer side: over the top (6 m + 1.8) or round an end (4 m + 1.8); the straight
    # way is 8 m, the way round an end about 2 * sqrt(4^2 + 5.8^2) = 14.1 m
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert 8.0 < length < 15.5, length


def test_a_straight_way_a_little_inside_the_clearance_round_an_edge_is_flown_straight() -> None:
    """Both ends 1.6 m from the wall, the way between them round its edge at 1.36 m: a way round
    would move the UAV more than the 0.14 m it falls short; at 1.23 m (more than the slack) it
    goes round."""
    p = np.array([2.1, 3.5, 3.0])
    near, nearer = np.array([1.5, 5.3, 3.0]), np.array([1.2, 5.4, 3.0])
    assert _transit(WALL).waypoint(0.0, p, near) is near
    assert _transit(WALL).waypoint(0.0, p, nearer) is not nearer


def test_the_way_round_is_re_planned_as_the_goal_moves() -> None:
    t = _transit(WALL)
    p = np.array([4.0, 0.0, 3.0])
    first = t.waypoint(0.0, p, np.array([-4.0, 0.0, 3.0]))
    assert not np.allclose(first, [-4.0, 0.0, 3.0])
    moved = np.array([4.0, 9.0, 3.0])  # now on this side: straight again, at once
    assert t.waypoint(0.01, p, moved) is moved


def test_a_uav_near_a_box_can_still_leave_and_inside_one_the_goal_stands() -> None:
    t = _transit(WALL)
    near = np.array([0.9, 0.0, 3.0])  # 0.4 m from the wall's face
    away = np.array([5.0, 0.0, 3.0])
    assert t.waypoint(0.0, near, away) is away
    inside = np.array([0.2, 0.0, 3.0])
    goal = np.array([-4.0, 0.0, 3.0])
    assert _transit(WALL).waypoint(0.0, inside, goal) is goal


def test_no_waypoint_is_below_the_ground_margin_and_a_long_edge_has_few() -> None:
    rm = Roadmap(WALL, 1.5)
    assert rm.waypoints_m[:, 2].min() >= GROUND_M
    wire = WorldGeometry((Box((0.0, 0.0, 10.0), (100.0, 0.05, 0.05)),))  # a 200 m power line
    assert len(Roadmap(wire, 1.5).waypoints_m) <= 8 + 4 * 6 + 8 * 2


def test_a_waypoint_about_reached_is_passed() -> None:
    t = _transit(WALL)
    goal = np.array([-4.0, 0.0, 3.0])
    wp = t.waypoint(0.0, np.array([4.0, 0.0, 3.0]), goal).copy()
    there = wp + np.array([0.0, 0.0, 0.5 * REACHED_M])
    nxt = t.waypoint(0.1, there, goal)
    assert float(np.linalg.norm(nxt - wp)) > REACHED_M


def test_takeoff_stops_under_a_walkway_overhead_only() -> None:
    walkway = WorldGeometry((Box((0.0, 0.0, 2.45), (2.0, 2.0, 0.05)),))  # bottom at 2.4 m
    under = takeoff_point(walkway, np.array([1.0, 1.0, 0.2]), 3.0, 1.5)
    np.testing.assert_allclose(under, [1.0, 1.0, 2.4 - 1.5])
    beside = takeoff_point(walkway, np.array([5.0, 0.0, 0.2]), 3.0, 1.5)
    np.testing.assert_allclose(beside, [5.0, 0.0, 3.2])
    above = takeoff_point(walkway, np.array([1.0, 1.0, 2.6]), 3.0, 1.5)  # starts on it
    np.testing.assert_allclose(above, [1.0, 1.0, 5.6])
    low = takeoff_point(WorldGeometry((Box((0.0, 0.0, 1.0), (2.0, 2.0, 0.2)),)), np.zeros(3), 3.0, 1.5)
    assert low[2] == 0.0  # an obstacle 0.8 m up: no climb at all, never below the start
    assert math.isclose(takeoff_point(WorldGeometry(()), np.zeros(3), 3.0, 1.5)[2], 3.0)


BEHIND_THE_TOWER = """
name: behind_the_tower
description: The UAVs take off east of the tower, the worker stands west of it.
duration_s: 20.0
seed: 0
world:
  tower: {position_m: [10.0, 0.0, 0.0], height_m: 12.0, platform_heights_m: [6.0]}
human:
  path:
    - {t_s: 0.0, position_m: [3.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [14.0, 0.0, 0.2]}
  - {id: uav2, start_m: [14.0, 2.6, 0.2]}
  - {id: uav3, start_m: [16.6, 0.0, 0.2]}
"""


@pytest.mark.slow  # two 20 s closed-loop runs
def test_uavs_behind_the_tower_fly_round_it(tmp_path: Path) -> None:
    """Straight at their formation goals west of the tower, uav1 and uav3 flew into the lattice
    and uav1 stuck there; by way of the transit's waypoints none comes near it."""
    scn = tmp_path / "behind.yaml"
    scn.write_text(BEHIND_THE_TOWER)
    metrics = {
        v: geometric_metrics(scn, tmp_path / v, f"controller.plan_transit={v}") for v in ("false", "true")
    }
    assert metrics["false"]["collisions"] > 0 and metrics["false"]["min_obstacle_clearance_m"] < 0.1
    assert metrics["true"]["collisions"] == 0 and metrics["true"]["min_obstacle_clearance_m"] > 1.0
    assert metrics["true"]["visibility_any"] > 0.99


def test_a_uav_under_a_low_roof_leaves_at_its_own_height() -> None:
    """A roof 1.8 m up over a UAV that took off to 0.3 m: every corner round it is under the
    floor, but the way out at the UAV's own height is not; it comes no nearer the roof than it
    started, less the straight way's slack."""
    roof = WorldGeometry((Box((0.0, 0.0, 2.0), (3.0, 3.0, 0.2)),))
    t = _transit(roof)
    path = _fly(t, [0.0, 0.0, 0.3], [0.0, 9.0, 3.0])
    np.testing.assert_allclose(path[-1], [0.0, 9.0, 3.0])
    assert roof.distances_m(path).min() >= 1.5 - 0.05 - STRAIGHT_SLACK_M - 1e-6
    assert t.plans >= 1


def test_a_slab_across_the_way_is_passed_over_or_round_not_under_the_minimum_altitude() -> None:
    """A slab 0.6 m thick whose underside is 2.5 m up, 16 m wide, across the way: under it the
    clearance leaves only 1.0 m of height, below the 1.5 m minimum altitude, so the way goes over
    or round it (every waypoint at least 1.5 m up); a single UAV flew under it at 0.8 m, past the
    worker's knees. A UAV already lower than the minimum altitude may stay as low."""
    slab = WorldGeometry((Box((10.0, 0.0, 2.8), (2.0, 8.0, 0.3)),))
    path = _fly(_transit(slab), [5.0, 0.0, 1.6], [16.0, 0.0, 3.0])
    assert np.linalg.norm(path[-1] - [16.0, 0.0, 3.0]) < 1e-9
    assert path[:, 2].min() >= 1.5 - 1e-9
    assert slab.distances_m(path).min() >= 1.5 - STRAIGHT_SLACK_M
    low = _transit(slab)
    via = low.waypoint(0.0, np.array([5.0, 0.0, 1.0]), np.array([16.0, 0.0, 3.0]))
    assert via[2] >= 1.0 - 1e-9
