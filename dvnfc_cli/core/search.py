"""The search of a UAV that has no estimate of the worker: turns in place, one full turn per height.

From `sim.approach_s` on, a UAV without any estimate (none of its own, none from a teammate)
turns its goal's yaw at `controller.search_yaw_rate_dps`. Turning alone misses a worker above or
below the camera's view: on a walkway over a UAV at take-off height, or under a steeply pitched
camera farther away than its view reaches the ground. So after each full turn without him the
goal moves to the next of `controller.search_heights_m` (metres above the UAV's take-off hold
point), in order and round again. A height whose climb or descent from the goal would pass
within `clearance_m` of the tower, a walkway or an obstacle is skipped. Any estimate ends the
search; the next one starts where the UAV then is, looking ahead first (below).

Every search first turns the UAV to face where the worker should be (`facing`), the short way
and at the tracker's yaw rate (a UAV that lost him, or one with the default yaw, already faces
it): a yaw set by hand that faces away from him made a lone UAV turn blind, up to a whole turn,
before it saw him. Facing him, it looks ahead: it climbs (or descends) through the
heights in order without turning, on to the next one as soon as it is within `AHEAD_REACHED_M`
of a height (or after `AHEAD_TIMEOUT_S`), and turns only from the last of them on. Turning first
found a worker on a walkway above the view only after a whole turn, 12 s, at the first height.

A UAV far from where the worker should be first approaches (`approach`): farther than
`controller.search_approach_m` (horizontally) from his last estimate, or before any from his
first keyframe (the briefed place of the mission), it flies toward it, facing it, to
`approach_radius_m` from it on the nearest bearing with a clear view of him, and searches there.
So does one that is near but so high over that place that it lies below the camera's lowest ray
(`view_down_rad`: a UAV started 50 m up, 5 m off him, climbed through its heights and never saw
him); it comes down to where the camera takes him in.
Searching UAVs have no estimate to broadcast, only where they are (`sim.comms.Presence`), which
the teammates' avoidance steers round; the loop also gives each its own radius and a delay
(`approach_delay_s`), so that UAVs on one way there follow one another and stop before the one
ahead. Searching in place from afar found nobody
beyond the camera's range or behind a wall.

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
HINT_MOVED_M = 1.0
"""Approaching, a new target is chosen once the place it approaches has moved this far."""
APPROACH_STEP_M = 0.5
"""Approaching, a target within clearance of the geometry moves out along its bearing in these steps."""
APPROACH_REACHED_M = 1.0
"""Approaching, the target counts as reached within this: the search goes on from there."""
APPROACH_BEARINGS = 16
"""Approaching, the bearings round the hint tried for a clear view, nearest the UAV's first."""
STEEP_MARGIN_RAD = math.radians(5.0)
"""A hint counts as under the camera's view when it lies more steeply below the UAV than the
camera's lowest ray less this (`view_down_rad`)."""
FACING_TOL_RAD = math.radians(10.0)
"""Turning to face where the worker should be, the UAV faces it within this yaw error."""
FACING_TIMEOUT_S = 6.0
"""Turning to face where the worker should be, the longest wait before the search goes on."""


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
        approach_m: float | None = None,
        approach_radius_m: float = 0.0,
        approach_delay_s: float = 0.0,
        view_down_rad: float | None = None,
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
        self.approach_m = None if approach_m is None else float(approach_m)
        self.approach_radius_m = float(approach_radius_m)
        self.approach_delay_s = float(approach_delay_s)
        steepest = None if view_down_rad is None else float(view_down_rad) - STEEP_MARGIN_RAD
        self._steep_slope = (
            math.tan(steepest) if steepest is not None and 0.0 < steepest < math.pi / 2 else None
        )
        """Height over horizontal distance of the camera's lowest ray (`view_down_rad`, the
        camera's pitch plus half its vertical field of view, less STEEP_MARGIN_RAD); None when
        not given or when the camera sees straight down or only up."""
        self._since_s: float | None = None
        """When the search (the first `approach` call since a reset) began."""
        self._target: tuple[FloatArray, FloatArray | None] | None = None
        """Approaching: (the place approached, the goal flown to or None if there is none), None
        before the first approach since a reset."""
        self.approaches = 0
        """Approaches so far (targets chosen)."""
        self._facing_since_s: float | None = None
        """When the search began turning to face where the worker should be (None: not yet)."""
        self._faced = False
        """This search has turned to face him (or waited FACING_TIMEOUT_S for it)."""

    def reset(self) -> None:
        """The UAV has an estimate: a later search begins by looking ahead (it faces the estimate),
        then a whole turn."""
        self._turned_rad = 0.0
        self._ahead = len(self.heights_m) > 1
        self._ahead_next = 0
        self._ahead_since_s = None
        self._target = None
        self._since_s = None
        self._facing_since_s = None
        self._faced = False

    def facing(self, t_s: float, yaw_error_rad: float) -> bool:
        """Is the UAV still to turn toward where the worker should be, `yaw_error_rad` off it?
        The first phase of every search after `approach`: True until the error is within
        FACING_TOL_RAD (or FACING_TIMEOUT_S has passed), False from then on until `reset`."""
        if self._faced:
            return False
        if self._facing_since_s is None:
            self._facing_since_s = t_s
        if abs(yaw_error_rad) <= FACING_TOL_RAD or t_s - self._facing_since_s >= FACING_TIMEOUT_S:
            self._faced = True
            return False
        return True

    def approach(self, t_s: float, p_now_m: FloatArray, hint_m: FloatArray) -> FloatArray | None:
        """The goal of a UAV at `p_now_m` that cannot see `hint_m`, where the worker should be,
        from where it is: farther than `approach_m` from it (horizontally), with the world
        geometry in the way, or with it below the camera's lowest ray. None: search here (or
        approaching is off, or no place found).

        Not before `approach_delay_s` into the search. The goal is at the take-off hold point's
        height (lower if the hint would lie below the camera's lowest ray from there),
        `approach_radius_m` from the hint (moved out while within
        `clearance_m` of the geometry, to at most `approach_m`), on the bearing nearest the UAV's
        own (in steps of APPROACH_BEARINGS) from which nothing blocks the view of the hint. The
        same goal while the hint stays within HINT_MOVED_M of the one it was chosen for, and
        none once the UAV has come within APPROACH_REACHED_M of it (a view grazing an edge does
        not send it back and forth between approaching and searching)."""
        if self.approach_m is None:
            return None
        if self._since_s is None:
            self._since_s = t_s
        if t_s - self._since_s < self.approach_delay_s:
            return None
        p = np.asarray(p_now_m, dtype=float).reshape(3)
        hint = np.asarray(hint_m, dtype=float).reshape(3)
        away = p[:2] - hint[:2]
        dist = float(np.hypot(away[0], away[1]))
        steep = self._steep_slope is not None and float(p[2] - hint[2]) > dist * self._steep_slope
        if (
            dist <= self.approach_m
            and not steep
            and not (len(self.geometry) and self.geometry.segments_blocked(p, hint)[0])
        ):
            return None  # near, with a clear view that the camera can take in
        if self._target is None or float(np.linalg.norm(self._target[0] - hint)) >= HINT_MOVED_M:
            place = self._place(hint, math.atan2(away[1], away[0]), self.approach_m)
            self._target = (hint.copy(), place)
            self.approaches += place is not None
        target = self._target[1]
        if target is not None and float(np.linalg.norm(p - target)) < APPROACH_REACHED_M:
            self._target = (self._target[0], None)  # there: search from here on
            return None
        return target

    def _place(self, hint: FloatArray, bearing_rad: float, out_to_m: float) -> FloatArray | None:
        """Where `approach` flies (see there), at most `out_to_m` from the hint. None if no
        bearing gives a clear view."""
        step_rad = FULL_TURN_RAD / APPROACH_BEARINGS
        for i in range(APPROACH_BEARINGS):  # offsets 0, +1, -1, +2, -2, ... steps
            angle = bearing_rad + step_rad * ((i + 1) // 2) * (1 if i % 2 else -1)
            unit = np.array([math.cos(angle), math.sin(angle)])
            r = self.approach_radius_m
            while r <= out_to_m:
                target = np.array([hint[0] + r * unit[0], hint[1] + r * unit[1], self._place_z_m(hint, r)])
                if len(self.geometry) == 0:
                    return target
                if self.geometry.distance_m(target) >= self.clearance_m:
                    if not self.geometry.segments_blocked(target, hint)[0]:
                        return target
                    break  # farther out, the view passes the same geometry: the next bearing
                r += APPROACH_STEP_M
        return None

    def _place_z_m(self, hint: FloatArray, r_m: float) -> float:
        """The height of an approach's goal `r_m` from the hint: the take-off hold point's, or
        lower where the hint would lie under the camera's view from there."""
        if self._steep_slope is None:
            return self.hold_z_m
        return min(self.hold_z_m, float(hint[2]) + r_m * self._steep_slope)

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
