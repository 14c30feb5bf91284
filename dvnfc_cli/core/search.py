"""The search of a UAV that has no estimate of the worker: turns in place, one full turn per height.

From `sim.approach_s` on, a UAV without any estimate (none of its own, none from a teammate)
turns its goal's yaw at `controller.search_yaw_rate_dps`. Turning alone misses a worker above or
below the camera's view: on a walkway over a UAV at take-off height, or under a steeply pitched
camera farther away than its view reaches the ground. So after each full turn without him the
goal moves to the next of `controller.search_heights_m` (metres above the UAV's take-off hold
point), in order and round again. A height whose climb or descent from the goal would pass
within `clearance_m` of the tower, a walkway or an obstacle is skipped. Any estimate ends the
search; the next one starts where the UAV then is, looking ahead first (below).

A UAV that faces where the worker should be (the default yaw faces his first keyframe; a UAV
that lost him faces its last estimate) first looks ahead: it climbs (or descends) through the
heights in order without turning, on to the next one as soon as it is within `AHEAD_REACHED_M`
of a height (or after `AHEAD_TIMEOUT_S`), and turns only from the last of them on. Turning first
found a worker on a walkway above the view only after a whole turn, 12 s, at the first height.

A flight behaviour of the closed loop, like the yaw toward the estimate in transit: the stack's
outputs do not depend on it.
"""

from __future__ import annotations

import math

import numpy as np

from dvnfc_cli.core.obstacles import WorldGeometry
from dvnfc_cli.records import FloatArray

FULL_TURN_RAD = 2.0 * math.pi
PATH_SAMPLE_M = 0.25
"""Spacing of the points at which a climb or descent is checked against the world geometry."""
AHEAD_REACHED_M = 0.3
"""Looking ahead, a height counts as reached within this."""
AHEAD_TIMEOUT_S = 6.0
"""Looking ahead, the longest wait for a height before the next (a climb the tracker cannot finish)."""


class HeightSearch:
    """One UAV's search heights: `ahead(...)` after each search step while `looking_ahead`, then
    `turned(...)`; `reset()` once it has an estimate."""

    def __init__(
        self,
        heights_m: tuple[float, ...],
        hold_z_m: float,
        geometry: WorldGeometry,
        clearance_m: float,
        look_ahead: bool = False,
    ) -> None:
        self.heights_m = tuple(float(h) for h in heights_m)
        self.hold_z_m = float(hold_z_m)
        self.geometry = geometry
        self.clearance_m = float(clearance_m)
        self._level = 0
        """Index of the height the last move went to (the take-off hold point's: the first)."""
        self._turned_rad = 0.0
        """Yaw turned since the search (re)started or last changed height."""
        self.moves = 0
        """Changes of height so far."""
        self._ahead = look_ahead and len(self.heights_m) > 1
        """Still looking ahead (module docstring): the first search of a UAV that faces the worker's
        first keyframe, and every search after an estimate."""
        self._ahead_next = 0
        """Looking ahead: index of the next height to go to."""
        self._ahead_since_s: float | None = None
        """Looking ahead: when the UAV set off to the height it is going to (None: not yet)."""

    def reset(self) -> None:
        """The UAV has an estimate: a later search begins by looking ahead (it faces the estimate),
        then a whole turn."""
        self._turned_rad = 0.0
        self._ahead = len(self.heights_m) > 1
        self._ahead_next = 0
        self._ahead_since_s = None

    @property
    def looking_ahead(self) -> bool:
        """Still climbing through the heights without turning (`ahead`), not turning yet."""
        return self._ahead

    def ahead(self, t_s: float, goal_p_world_m: FloatArray, z_now_m: float) -> FloatArray | None:
        """One search step while `looking_ahead`: the goal at the next height once the UAV is at
        (or has waited long enough for) the one it is going to; None: keep the goal. After the
        last height `looking_ahead` is False and `turned` takes over, from that height."""
        goal = np.asarray(goal_p_world_m, dtype=float)
        if self._ahead_since_s is not None:
            target_z = self.hold_z_m + self.heights_m[self._level]
            arrived = abs(float(z_now_m) - target_z) < AHEAD_REACHED_M
            if not arrived and t_s - self._ahead_since_s < AHEAD_TIMEOUT_S:
                return None
        while self._ahead_next < len(self.heights_m):
            level = self._ahead_next
            self._ahead_next += 1
            target = goal.copy()
            target[2] = self.hold_z_m + self.heights_m[level]
            moves = bool(target[2] != goal[2])
            if moves and not self._clear(goal, target):
                continue
            self._level = level
            self._ahead_since_s = t_s
            if moves:
                self.moves += 1
                return target
            return None
        self._ahead = False
        self._turned_rad = 0.0
        return None

    def turned(self, yaw_step_rad: float, goal_p_world_m: FloatArray) -> FloatArray | None:
        """Count one search step; after a whole turn, the goal at the next reachable height (None:
        keep the goal)."""
        self._turned_rad += abs(float(yaw_step_rad))
        if self._turned_rad < FULL_TURN_RAD:
            return None
        self._turned_rad -= FULL_TURN_RAD  # the next turn counts from where this one ended
        n = len(self.heights_m)
        goal = np.asarray(goal_p_world_m, dtype=float)
        for k in range(1, n):
            level = (self._level + k) % n
            target = goal.copy()
            target[2] = self.hold_z_m + self.heights_m[level]
            if self._clear(goal, target):
                self._level = level
                self.moves += 1
                return target
        return None

    def _clear(self, a: FloatArray, b: FloatArray) -> bool:
        """Is every point of the segment a -> b at least `clearance_m` from the world geometry?"""
        if len(self.geometry) == 0:
            return True
        return self.geometry.segment_distance_m(a, b, PATH_SAMPLE_M) >= self.clearance_m
