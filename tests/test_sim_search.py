"""A UAV with no estimate of the worker turns in place to look for him (controller.search_yaw_rate_dps),
one full turn at each of controller.search_heights_m, after climbing through them facing ahead
(core.search)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_run import geometric_metrics, geometric_summary

from dvnfc_cli.config import TowerConfig, TrackerConfig, UavModelConfig, WorldConfig
from dvnfc_cli.core.flight import FlightController
from dvnfc_cli.core.obstacles import Box, WorldGeometry, world_geometry
from dvnfc_cli.core.search import FULL_TURN_RAD, STEEP_MARGIN_RAD, HeightSearch
from dvnfc_cli.sim.loop import HOLD_FACING_DELAY_S

# every camera faces away from the worker at the start: nobody sees him
AWAY = """\
name: all_face_away
duration_s: 16.0
human:
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [-6.0, 0.0, 0.2], yaw_deg: 180.0}
  - {id: uav2, start_m: [-5.0, 4.0, 0.2], yaw_deg: 150.0}
  - {id: uav3, start_m: [-4.0, -5.0, 0.2], yaw_deg: -120.0}
"""


def test_turn_rotates_the_goal_in_place() -> None:
    fc = FlightController(UavModelConfig(), TrackerConfig(), np.array([1.0, 2.0, 3.0]), 3.0)
    fc.turn(0.2)
    assert np.array_equal(fc.tracker.goal_p_world_m, [1.0, 2.0, 3.0])
    assert fc.tracker.goal_yaw_rad == pytest.approx(3.2 - 2 * np.pi)  # wrapped into (-pi, pi]


def _estimates(run: Path) -> dict[str, int]:
    out = {}
    for path in sorted((run / "trajectories").glob("*_human_est.tum")):
        lines = path.read_text().splitlines()
        out[path.name.removesuffix("_human_est.tum")] = len([ln for ln in lines if not ln.startswith("#")])
    return out


def _geometric_runs(
    tmp_path: Path, scenario: str, key: str, values: list[str]
) -> list[tuple[dict[str, Any], dict[str, int]]]:
    """(metrics, estimates per UAV) of a geometric closed-loop run of `scenario` per value of `key`."""
    scn = tmp_path / "scenario.yaml"
    scn.write_text(scenario)
    runs = []
    for i, value in enumerate(values):
        out = tmp_path / f"r{i}"
        runs.append((geometric_metrics(scn, out, f"{key}={value}"), _estimates(out)))
    return runs


@pytest.mark.slow  # two 16 s closed-loop runs
def test_uavs_that_start_facing_away_find_the_worker(tmp_path: Path) -> None:
    runs = _geometric_runs(tmp_path, AWAY, "controller.search_yaw_rate_dps", ["0", "30"])
    held, searched = runs[0], runs[1]
    assert held[0]["detections"] == 0 and held[1] == {"uav1": 0, "uav2": 0, "uav3": 0}
    # from approach_s = 6 s a turn of at most 180 deg at 30 deg/s brings him into some view
    m, est = searched
    assert m["detections"] > 100 and m["false_detections"] == 0
    assert all(n > 50 for n in est.values()), est  # every UAV has an estimate (own or a teammate's)
    assert m["human_rmse_m"] < 0.35
    assert m["collisions"] == 0


def _turns(search: HeightSearch, goal: np.ndarray, n_turns: int, step_rad: float = 0.01) -> list[float]:
    """The goal heights the search moves to over n_turns whole turns (one entry per move)."""
    moves = []
    for _ in range(round(n_turns * FULL_TURN_RAD / step_rad) + 1):
        new = search.turned(step_rad, goal)
        if new is not None:
            assert np.array_equal(new[:2], goal[:2])  # straight up or down
            goal = new
            moves.append(float(new[2]))
    return moves


def test_search_changes_height_after_each_full_turn_round_again() -> None:
    search = HeightSearch((0.0, 3.0, 6.0), 3.2, WorldGeometry(()), 1.5)
    goal = np.array([1.0, 2.0, 3.2])
    assert _turns(search, goal, 1) == [6.2]  # the first whole turn at the hold height, then up
    search = HeightSearch((0.0, 3.0, 6.0), 3.2, WorldGeometry(()), 1.5)
    assert _turns(search, goal, 5) == [6.2, 9.2, 3.2, 6.2, 9.2]
    # a negative step (the turn's sense) counts the same; one height: turning in place only
    assert HeightSearch((0.0, 3.0), 3.2, WorldGeometry(()), 1.5).turned(-FULL_TURN_RAD, goal) is not None
    assert _turns(HeightSearch((0.0,), 3.2, WorldGeometry(()), 1.5), goal, 3) == []
    assert _turns(HeightSearch((), 3.2, WorldGeometry(()), 1.5), goal, 3) == []


def test_search_reset_starts_a_whole_turn_again() -> None:
    search = HeightSearch((0.0, 3.0), 3.0, WorldGeometry(()), 1.5)
    goal = np.array([0.0, 0.0, 3.0])
    assert search.turned(0.9 * FULL_TURN_RAD, goal) is None
    search.reset()  # he was found, then lost again: the next move needs a whole new turn
    assert search.turned(0.9 * FULL_TURN_RAD, goal) is None
    assert search.turned(0.1 * FULL_TURN_RAD, goal) is not None


def test_search_skips_a_height_whose_climb_passes_a_walkway() -> None:
    """Under a walkway at 6 m the climb to 6.2 m would hit it: the next height is not reachable
    either (same column), so the goal stays; away from the tower the climb is taken."""
    tower = TowerConfig(
        position_m=(0.0, 0.0, 0.0), height_m=12.0, platform_heights_m=(6.0,), platform_overhang_m=4.0
    )
    geometry = world_geometry(WorldConfig(tower=tower))
    under = np.array([4.0, 0.0, 3.2])  # below the walkway (out to 5 m), 2.8 m from the tower
    assert _turns(HeightSearch((0.0, 3.0, 6.0), 3.2, geometry, 1.5), under, 3) == []
    away = np.array([-8.0, 0.0, 3.2])
    assert _turns(HeightSearch((0.0, 3.0, 6.0), 3.2, geometry, 1.5), away, 2) == [6.2, 9.2]


# the worker stands on the walkway, 3 m above the view of UAVs hovering at take-off height
ON_THE_WALKWAY = """\
name: worker_on_the_walkway
duration_s: 40.0
world:
  tower: {position_m: [0.0, 0.0, 0.0], height_m: 12.0, platform_heights_m: [6.0]}
human:
  path:
    - {t_s: 0.0, position_m: [-1.6, 0.0, 6.0]}
uavs:
  - {id: uav1, start_m: [-8.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-8.0, 3.0, 0.2]}
  - {id: uav3, start_m: [-10.0, 0.0, 0.2]}
"""


@pytest.mark.slow  # two 40 s closed-loop runs
def test_uavs_climb_to_find_a_worker_above_their_view(tmp_path: Path) -> None:
    runs = _geometric_runs(tmp_path, ON_THE_WALKWAY, "controller.search_heights_m", ["[0]", "[0, 3, 6]"])
    (turned_only, _), (climbed, _) = runs
    assert turned_only["detections"] == 0  # turning at 3.2 m never brings him into view
    # the UAVs face him (the default yaw): from approach_s = 6 s they climb before turning and
    # see him on the way up, at about 8 s (turning first, a whole turn at 3.2 m came before the
    # climb: in view after about 29 s, visibility 0.27)
    assert climbed["detections"] > 2000 and climbed["false_detections"] == 0
    assert climbed["visibility_any"] > 0.7 and climbed["human_rmse_m"] < 0.35
    assert climbed["collisions"] == 0 and climbed["min_obstacle_clearance_m"] > 0.5


def test_height_changes_are_counted() -> None:
    search = HeightSearch((0.0, 3.0), 3.0, WorldGeometry(()), 1.5)
    assert _turns(search, np.array([0.0, 0.0, 3.0]), 2) == [6.0, 3.0] and search.moves == 2


def test_looking_ahead_climbs_through_the_heights_before_turning() -> None:
    """A UAV facing where the worker should be goes through the heights without turning, each as
    soon as it is within AHEAD_REACHED_M of the last (or AHEAD_TIMEOUT_S later), then turns from
    the last one; an estimate re-arms it (the UAV then faces the estimate)."""
    from dvnfc_cli.core.search import AHEAD_TIMEOUT_S

    search = HeightSearch((0.0, 3.0, 6.0), 3.2, WorldGeometry(()), 1.5, look_ahead=True)
    goal = np.array([1.0, 2.0, 3.2])
    assert search.looking_ahead
    assert search.ahead(0.0, goal, 3.2) is None  # the first height is the hold point itself
    up = search.ahead(0.01, goal, 3.2)
    assert up is not None and np.array_equal(up, [1.0, 2.0, 6.2])
    assert search.ahead(0.5, up, 4.0) is None  # on the way
    top = search.ahead(1.5, up, 6.0)  # 0.2 m short of 6.2: reached
    assert top is not None and top[2] == pytest.approx(9.2)
    assert search.ahead(1.6 + AHEAD_TIMEOUT_S, top, 7.0) is None  # waited long enough: done
    assert not search.looking_ahead and search.moves == 2
    assert _turns(search, top, 2) == [3.2, 6.2]  # then a whole turn at each, from the top
    search.reset()
    assert search.looking_ahead
    # without look_ahead (a yaw set by hand), or with one height, it turns at once
    assert not HeightSearch((0.0, 3.0), 3.2, WorldGeometry(()), 1.5).looking_ahead
    assert not HeightSearch((0.0,), 3.2, WorldGeometry(()), 1.5, look_ahead=True).looking_ahead


def test_every_search_first_turns_to_face_where_he_should_be() -> None:
    """`facing` is the first phase after the approach: True while the UAV's yaw is more than
    FACING_TOL_RAD off the bearing to him (it is turned toward it), False from the moment it is
    within (or FACING_TIMEOUT_S has passed) until `reset`."""
    from dvnfc_cli.core.search import FACING_TIMEOUT_S, FACING_TOL_RAD

    search = HeightSearch((0.0, 3.0), 3.0, WorldGeometry(()), 1.5, look_ahead=True)
    assert search.facing(10.0, math.pi) and search.facing(10.5, -1.0)
    assert search.facing(11.0, FACING_TOL_RAD * 1.01)
    assert not search.facing(11.1, -FACING_TOL_RAD * 0.99)  # faces him: the search goes on
    assert not search.facing(11.2, math.pi)  # and never turns back to face him again
    search.reset()  # found and lost again: the next search faces his last estimate first
    assert search.facing(20.0, 1.0)
    assert search.facing(20.0 + FACING_TIMEOUT_S * 0.99, 1.0)
    assert not search.facing(20.0 + FACING_TIMEOUT_S, 1.0)  # waited long enough
    already = HeightSearch((0.0, 3.0), 3.0, WorldGeometry(()), 1.5, look_ahead=True)
    assert not already.facing(0.0, 0.0)  # the default yaw faces his first keyframe


ONE_FACING_AWAY = """\
name: one_facing_away
duration_s: 12.0
human:
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [-6.0, 0.0, 0.2], yaw_deg: 150.0}
"""


def _lone_run(tmp_path: Path, *sets: str) -> tuple[float | None, dict[str, Any], list[list[float]]]:
    """ONE_FACING_AWAY in closed loop: (the first estimate's time or None, the metrics, uav1's
    TUM rows [t, x, y, z, ...])."""
    tmp_path.mkdir(exist_ok=True)
    scn = tmp_path / "scenario.yaml"
    scn.write_text(ONE_FACING_AWAY)
    out = tmp_path / "run"
    metrics = geometric_metrics(scn, out, *sets)
    est = (out / "trajectories" / "uav1_human_est.tum").read_text().splitlines()
    rows = [ln for ln in est if not ln.startswith("#")]
    first_s = float(rows[0].split()[0]) if rows else None
    tum = (out / "trajectories" / "uav1.tum").read_text().splitlines()
    poses = [[float(v) for v in ln.split()] for ln in tum if not ln.startswith("#")]
    return first_s, metrics, poses


@pytest.mark.slow  # a 12 s closed-loop run
def test_a_lone_uav_facing_away_turns_the_short_way_to_where_he_should_be(tmp_path: Path) -> None:
    """It faces 150 deg off him: a blind turn at search_yaw_rate_dps (30 deg/s, counter-clockwise)
    took 210 deg, 7 s, before he came into view; turning to face him, the short way at the
    tracker's yaw rate (1.5 rad/s), takes under 2 s. (No take-off hold: the search from t = 0.)"""
    first_s, metrics, _ = _lone_run(tmp_path, "sim.approach_s=0")
    assert first_s is not None and first_s < 3.0
    assert metrics["visibility_any"] > 0.75


@pytest.mark.slow  # two 12 s closed-loop runs
def test_a_lone_uav_holding_blind_turns_in_place_to_face_him(tmp_path: Path) -> None:
    """Before sim.approach_s (6 s) it holds at its take-off point: still without an estimate
    HOLD_FACING_DELAY_S (1 s) into the run, it turns there to face where he should be, so it sees him before
    the hold ends, without leaving its hold point; the paper's UAVs, which do not turn to search
    (search_yaw_rate_dps 0), hold still and never see him."""
    first_s, metrics, poses = _lone_run(tmp_path / "a")
    assert first_s is not None and HOLD_FACING_DELAY_S < first_s < HOLD_FACING_DELAY_S + 3.0
    assert metrics["visibility_any"] > 0.75
    held = [row[1:4] for row in poses if 4.0 <= row[0] < 6.0]  # climbed by 4 s: holding
    assert held and max(math.dist(p, held[0]) for p in held) < 0.3
    still_s, still, _ = _lone_run(tmp_path / "b", "controller.search_yaw_rate_dps=0")
    assert still_s is None and still["visibility_any"] == 0.0


def test_looking_ahead_skips_a_height_whose_climb_passes_a_walkway() -> None:
    tower = TowerConfig(
        position_m=(0.0, 0.0, 0.0), height_m=12.0, platform_heights_m=(6.0,), platform_overhang_m=4.0
    )
    under = np.array([4.0, 0.0, 3.2])
    search = HeightSearch(
        (0.0, 3.0, 6.0), 3.2, world_geometry(WorldConfig(tower=tower)), 1.5, look_ahead=True
    )
    assert search.ahead(0.0, under, 3.2) is None
    assert search.ahead(0.1, under, 3.2) is None  # 6.2 and 9.2 are both over the walkway
    assert not search.looking_ahead and search.moves == 0


# -- approaching where he should be (controller.search_approach_m) ------------------------------


def _approach(geometry: WorldGeometry | None = None, **kw: Any) -> HeightSearch:
    geometry = WorldGeometry(()) if geometry is None else geometry
    args: dict[str, Any] = {"approach_m": 12.0, "approach_radius_m": 5.0}
    args.update(kw)
    hold_z_m = args.pop("hold_z_m", 3.0)
    return HeightSearch((0.0, 3.0), hold_z_m, geometry, 1.5, look_ahead=True, **args)


def test_a_uav_above_the_cameras_view_of_him_comes_down_to_see_him() -> None:
    """The default camera (pitched 20 deg, 60 deg vfov) looks at most 50 deg down: a UAV 50 m up,
    5 m off the hint, cannot take him in at any yaw or search height. It approaches although
    near: to the approach radius on its bearing, low enough that he lies 45 deg below it (the
    lowest ray less STEEP_MARGIN_RAD); one at the usual hold height near him searches where it is."""
    down = math.radians(20.0 + 30.0)
    hint = np.array([0.0, 0.0, 1.1])
    high = _approach(view_down_rad=down, hold_z_m=53.0)
    target = high.approach(6.0, np.array([-5.0, 0.0, 53.0]), hint)
    assert target is not None
    slope = math.tan(down - STEEP_MARGIN_RAD)
    np.testing.assert_allclose(target, [-5.0, 0.0, 1.1 + 5.0 * slope], atol=1e-12)
    assert high.approaches == 1
    # far off, an approach keeps the hold height where he is in view from it
    far = _approach(view_down_rad=down).approach(6.0, np.array([30.0, 40.0, 3.2]), hint)
    assert far is not None and far[2] == 3.0
    # near at the usual height: in view, no approach
    assert _approach(view_down_rad=down).approach(6.0, np.array([-4.0, 0.0, 3.2]), hint) is None
    # without the camera's reach (or with a camera that looks straight down): as before
    assert _approach(hold_z_m=53.0).approach(6.0, np.array([-5.0, 0.0, 53.0]), hint) is None
    straight_down = _approach(view_down_rad=math.radians(120.0), hold_z_m=53.0)
    assert straight_down.approach(6.0, np.array([-5.0, 0.0, 53.0]), hint) is None


def test_a_far_uav_approaches_to_its_radius_on_its_own_bearing() -> None:
    search = _approach()
    hint = np.array([0.0, 0.0, 1.0])
    target = search.approach(6.0, np.array([30.0, 40.0, 3.2]), hint)
    assert target is not None
    # 5 m from the hint toward the UAV (bearing 3-4-5), at the take-off hold height
    np.testing.assert_allclose(target, [3.0, 4.0, 3.0], atol=1e-12)
    assert search.approaches == 1
    # held while the hint stays put, though the UAV has moved (a detour bends its bearing)
    assert search.approach(7.0, np.array([20.0, 45.0, 3.2]), hint + 0.5) is target
    # the hint moved: a new goal, on the new bearing
    moved = search.approach(8.0, np.array([20.0, 45.0, 3.2]), np.array([20.0, 0.0, 1.0]))
    assert moved is not None and np.allclose(moved, [20.0, 5.0, 3.0]) and search.approaches == 2
    # within approach_m with a clear view: search there (the goal is the caller's to keep)
    assert search.approach(9.0, np.array([20.0, 11.0, 3.2]), np.array([20.0, 0.0, 1.0])) is None


def test_approach_off_near_or_before_its_delay() -> None:
    hint = np.array([0.0, 0.0, 1.0])
    far = np.array([40.0, 0.0, 3.0])
    assert _approach(approach_m=None).approach(6.0, far, hint) is None
    assert _approach().approach(6.0, np.array([11.9, 0.0, 3.0]), hint) is None
    late = _approach(approach_delay_s=3.0)
    assert late.approach(6.0, far, hint) is None  # the delay counts from its first call
    assert late.approach(8.9, far, hint) is None
    assert late.approach(9.0, far, hint) is not None
    late.reset()  # found and lost: a new search waits again
    assert late.approach(20.0, far, hint) is None


def test_a_uav_behind_a_wall_goes_round_to_a_clear_view() -> None:
    """A wall 8 m tall and 20 m long between the UAV (9 m away) and him: near enough, but with
    no view; it goes to the nearest bearing from which nothing blocks the view of him."""
    wall = WorldGeometry((Box((-1.0, 0.0, 4.0), (0.3, 10.0, 4.0)),))
    search = _approach(wall)
    hint = np.array([3.0, 0.0, 1.0])
    target = search.approach(6.0, np.array([-6.0, 0.0, 3.2]), hint)
    assert target is not None
    assert not wall.segments_blocked(target, hint)[0] and wall.distance_m(target) >= 1.5
    assert abs(float(np.hypot(*(target[:2] - hint[:2]))) - 5.0) < 1e-9
    # the nearest such bearing to the UAV's own (180 deg): 67.5 deg off it, on either side
    bearing = np.degrees(np.arctan2(target[1] - hint[1], target[0] - hint[0]))
    assert abs(abs(bearing) - 112.5) < 1e-9
    # under a roof reaching 12 m round him no place within approach_m has a view: search in place
    roof = WorldGeometry((Box((3.0, 0.0, 4.0), (12.0, 12.0, 0.1)),))
    search = _approach(roof)
    assert search.approach(6.0, np.array([3.0, 0.0, 8.0]), np.array([3.0, 0.0, 1.0])) is None
    assert search.approaches == 0


def test_an_approach_ends_at_its_target_though_the_view_from_there_is_cut() -> None:
    """A wall 1.9 m high 2.5 m short of him: from the target (3 m up) the view clears it; from
    0.8 m lower it does not. Once there the search goes on from there, not back to approaching."""
    low_wall = WorldGeometry((Box((2.5, 0.0, 0.95), (0.1, 5.0, 0.95)),))
    search = _approach(low_wall)
    hint = np.array([0.0, 0.0, 1.0])
    target = search.approach(6.0, np.array([20.0, 0.0, 3.0]), hint)
    assert target is not None and np.allclose(target, [5.0, 0.0, 3.0])
    below = np.array([5.0, 0.0, 2.2])
    assert low_wall.segments_blocked(below, hint)[0]
    assert search.approach(7.0, below, hint) is None
    assert search.approach(8.0, below, hint) is None
    # he is somewhere else now, far off: a new approach
    assert search.approach(9.0, below, np.array([0.0, 30.0, 1.0])) is not None and search.approaches == 2


# two UAVs 40 m from the worker, far beyond the camera's range
FAR_AWAY = """\
name: far_away
duration_s: 30.0
human:
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [40.0, 0.0, 0.2]}
  - {id: uav2, start_m: [40.0, 3.0, 0.2]}
"""


@pytest.mark.slow  # two 30 s closed-loop runs
def test_uavs_far_away_approach_and_find_the_worker(tmp_path: Path) -> None:
    runs = _geometric_runs(tmp_path, FAR_AWAY, "controller.search_approach_m", ["null", "12"])
    (in_place, _), (approached, est) = runs
    assert in_place["detections"] == 0  # turning and climbing 40 m away never sees him
    # from approach_s = 6 s they fly at him (the second 3 s later) and see him from about 20 m
    assert approached["visibility_any"] > 0.5 and approached["human_rmse_m"] < 0.35
    assert all(n > 300 for n in est.values()), est
    assert approached["collisions"] == 0 and approached["min_uav_separation_m"] > 2.0


def test_approach_radii_spread_the_team_between_standoff_and_the_approach_distance() -> None:
    from dvnfc_cli.config import ControllerConfig
    from dvnfc_cli.sim.loop import _approach_m, _approach_radius_m

    ctrl = ControllerConfig(standoff_m=5.0, search_approach_m=12.0)
    assert _approach_m(ctrl) == 12.0
    assert [_approach_radius_m(ctrl, i, 3) for i in range(3)] == pytest.approx(
        [5.0, 7.0 + 1 / 3, 9.0 + 2 / 3]
    )
    # a standoff of 10 m: from at least 20 m, so that the radii still spread out
    wide = ControllerConfig(standoff_m=10.0, search_approach_m=12.0)
    assert _approach_m(wide) == 20.0 and _approach_radius_m(wide, 1, 2) == 15.0
    off = ControllerConfig(search_approach_m=None)
    assert _approach_m(off) is None and _approach_radius_m(off, 2, 3) == off.standoff_m


HIGH_START = """\
name: high_start
duration_s: 40.0
human:
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [-5.0, 0.0, 50.0]}
"""


@pytest.mark.slow  # a 40 s closed-loop run
def test_a_uav_started_high_over_him_comes_down_and_finds_him(tmp_path: Path) -> None:
    """It starts 50 m up, 5 m off him: its search climbed from its hold point, and it never
    approached (he is near, horizontally), so it never saw him. Now it comes down to where its
    camera takes him in (2 m/s: 47 m in about 24 s) and sees him."""
    scn = tmp_path / "scenario.yaml"
    scn.write_text(HIGH_START)
    summary = geometric_summary(scn, tmp_path / "run")
    assert summary["counters"]["uav1/flight"]["search_approaches"] == 1
    assert summary["metrics"]["visibility_any"] > 0.15 and summary["metrics"]["collisions"] == 0
    assert summary["metrics"]["human_rmse_m"] < 0.35
