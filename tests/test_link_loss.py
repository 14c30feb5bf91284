"""A UAV whose link is down (no teammate heard for `controller.link_loss_s`) takes its silent
teammates to have moved with the worker; while some teammate is heard, a silent one stays where
it last announced itself (it failed). In closed loop: a 20 s loss of every link while the worker
walks 20 m away, which made two UAVs re-form onto the same bearing and touch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_run import geometric_metrics

from dvnfc_cli.config import CameraConfig, ControllerConfig, StackConfig, WorldConfig
from dvnfc_cli.core.detector import PROFILES
from dvnfc_cli.core.obstacles import world_geometry
from dvnfc_cli.records import Estimate, TeammateMessage
from dvnfc_cli.stack import ANNOUNCED_SUFFIX, OnboardStack

S = 1_000_000_000


def _stack(link_loss_s: float | None = 1.0) -> OnboardStack:
    cfg = StackConfig(camera=CameraConfig(), controller=ControllerConfig(link_loss_s=link_loss_s))
    return OnboardStack(
        "uav1",
        index=0,
        n_uavs=3,
        cfg=cfg,
        geometry=world_geometry(WorldConfig()),
        hsv_ranges=PROFILES["orange"],
    )


def _message(sender: str, t_ns: int, worker_m: list[float], intent_m: list[float]) -> TeammateMessage:
    est = Estimate(t_ns=t_ns, uav_id=sender, x=np.array([*worker_m, 0.8, 0.0, 0.0]), P=np.eye(6) * 0.01)
    return TeammateMessage(t_ns, est, np.array(intent_m) + 0.3, np.array(intent_m))


def test_teammates_stay_where_announced_while_the_link_is_up() -> None:
    st = _stack()
    st.on_teammate(_message("uav2", 1 * S, [0.0, 0.0, 1.0], [5.0, 0.0, 3.0]))
    st.on_teammate(_message("uav3", 1 * S, [0.0, 0.0, 1.0], [0.0, 5.0, 3.0]))
    now, viewers = st.teammates_now(int(1.5 * S), np.array([0.4, 0.0, 1.0]))
    assert now is st.teammates_p_world_m and viewers is None  # as announced: nominal runs unchanged
    np.testing.assert_array_equal(now["uav2"], [5.0, 0.0, 3.0])


def test_with_every_teammate_silent_they_move_with_the_worker() -> None:
    """The worker walked 4 m along x since the messages (as the sender saw him then: this UAV had
    no estimate of its own): both teammates are taken 4 m along x from where they said (they did
    not both fail at once: this UAV's link is down)."""
    st = _stack()
    st.on_teammate(_message("uav2", 1 * S, [0.0, 0.0, 1.0], [5.0, 0.0, 3.0]))
    st.on_teammate(_message("uav3", 1 * S, [0.0, 0.0, 1.0], [0.0, 5.0, 3.0]))
    now, viewers = st.teammates_now(6 * S, np.array([4.0, 0.0, 1.0, 0.8, 0.0, 0.0]))
    np.testing.assert_allclose(now["uav2"], [9.0, 0.0, 3.0])
    np.testing.assert_allclose(now["uav3"], [4.0, 5.0, 3.0])
    assert len(now) == 2 and viewers is None
    np.testing.assert_array_equal(st.teammates_p_world_m["uav2"], [5.0, 0.0, 3.0])  # kept as heard


def test_a_lone_silent_teammate_is_kept_from_where_it_spoke_and_moved_with_the_worker() -> None:
    """One teammate only: failed or cut off, this UAV cannot tell; the separation keeps clear of
    both, and only the moved one counts as its view."""
    st = _stack()
    st.on_teammate(_message("uav2", 1 * S, [0.0, 0.0, 1.0], [5.0, 0.0, 3.0]))
    now, viewers = st.teammates_now(6 * S, np.array([4.0, 0.0, 1.0]))
    np.testing.assert_allclose(now["uav2"], [9.0, 0.0, 3.0])
    np.testing.assert_array_equal(now["uav2" + ANNOUNCED_SUFFIX], [5.0, 0.0, 3.0])
    assert len(now) == 2 and viewers == {"uav2"}


def test_the_reference_is_this_uavs_own_estimate_when_it_had_one() -> None:
    """A teammate's estimate 0.5 m off this UAV's: the displacement is measured on this UAV's own
    estimate (then and now), so the two filters' disagreement does not move the teammate."""
    st = _stack()
    st.last_fused = Estimate(t_ns=1 * S, uav_id="uav1", x=np.array([0.0, 0, 1, 0, 0, 0]), P=np.eye(6))
    st.on_teammate(_message("uav2", 1 * S, [0.5, 0.0, 1.0], [5.0, 0.0, 3.0]))
    now, _viewers = st.teammates_now(4 * S, np.array([2.0, 0.0, 1.0]))
    np.testing.assert_allclose(now["uav2"], [7.0, 0.0, 3.0])


def test_one_silent_teammate_among_heard_ones_stays_put() -> None:
    """uav3 still talks: uav1's link works, so silent uav2 failed (holds or lands) and stays."""
    st = _stack()
    st.on_teammate(_message("uav2", 1 * S, [0.0, 0.0, 1.0], [5.0, 0.0, 3.0]))
    st.on_teammate(_message("uav3", int(5.8 * S), [3.0, 0.0, 1.0], [3.0, 5.0, 3.0]))
    now, _viewers = st.teammates_now(6 * S, np.array([4.0, 0.0, 1.0]))
    np.testing.assert_array_equal(now["uav2"], [5.0, 0.0, 3.0])
    assert len(now) == 2


def test_none_keeps_the_announced_positions_however_old() -> None:
    st = _stack(link_loss_s=None)
    st.on_teammate(_message("uav2", 1 * S, [0.0, 0.0, 1.0], [5.0, 0.0, 3.0]))
    now, _viewers = st.teammates_now(60 * S, np.array([40.0, 0, 1]))
    assert now == {"uav2": now["uav2"]}
    np.testing.assert_array_equal(now["uav2"], [5.0, 0.0, 3.0])


WALK_AWAY_LINK_LOST = """
name: walk_away_link_lost
description: The worker walks 20 m away from the tower foot while every link is down for 20 s.
duration_s: 36.0
seed: 0
world:
  tower: {position_m: [10.0, 0.0, 0.0], height_m: 12.0, platform_heights_m: [6.0]}
human:
  path:
    - {t_s: 0.0, position_m: [8.05, 0.0, 0.0]}
    - {t_s: 8.0, position_m: [8.05, 0.0, 0.0]}
    - {t_s: 20.5, position_m: [-2.0, 0.0, 0.0]}
    - {t_s: 33.0, position_m: [-10.0, -6.0, 0.0]}
    - {t_s: 36.0, position_m: [-10.0, -6.0, 0.0]}
uavs:
  - {id: uav1, start_m: [3.0, -3.0, 0.2]}
  - {id: uav2, start_m: [3.0, 3.0, 0.2]}
  - {id: uav3, start_m: [6.0, -5.0, 0.2]}
faults:
  - {kind: comm_loss, from_s: 10.0, to_s: 30.0}
"""


@pytest.mark.slow  # two 36 s closed-loop runs
def test_a_lost_link_while_the_worker_walks_away_keeps_the_team_apart(tmp_path: Path) -> None:
    """With the silent teammates left where they last spoke (link_loss_s: null), uav1 and uav3
    re-formed onto the same bearing and touched (0.70 m); taken along with the worker, the team
    keeps its bearings."""
    scn = tmp_path / "walk_away.yaml"
    scn.write_text(WALK_AWAY_LINK_LOST)
    metrics = {
        v: geometric_metrics(scn, tmp_path / v, f"controller.link_loss_s={v}") for v in ("null", "1.0")
    }
    assert metrics["null"]["min_uav_separation_m"] < 1.0  # the case: ghosts left behind
    assert metrics["1.0"]["collisions"] == 0 and metrics["1.0"]["min_uav_separation_m"] > 2.0
    assert metrics["1.0"]["visibility_any"] > 0.99


PAIR_ONE_FAILS = """
name: pair_one_fails
description: Two UAVs; uav2 fails (holds) at 12 s, and the worker then walks under it.
duration_s: 40.0
human:
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 14.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 34.0, position_m: [16.0, 0.0, 0.0]}
    - {t_s: 40.0, position_m: [16.0, 0.0, 0.0]}
uavs:
  - {id: uav1, start_m: [-5.0, 0.5, 0.2]}
  - {id: uav2, start_m: [5.0, -0.5, 0.2]}
faults:
  - {kind: uav_failure, uav: uav2, at_s: 12.0, mode: hold}
"""


@pytest.mark.slow  # a 40 s closed-loop run
def test_the_survivor_of_a_pair_keeps_away_from_its_failed_teammate(tmp_path: Path) -> None:
    """A lone teammate's silence may be a failure: kept from where it stopped as well as from
    where it would be had it followed the worker, the survivor (avoidance off, to see the
    formation alone) stays the formation's separation away; moved only, it came within 0.69 m."""
    scn = tmp_path / "pair.yaml"
    scn.write_text(PAIR_ONE_FAILS)
    m = geometric_metrics(scn, tmp_path / "run", "controller.avoid_radius_m=0")
    assert m["collisions"] == 0 and m["min_uav_separation_m"] > 2.0
