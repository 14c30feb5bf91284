"""Reactive separation in transit: a UAV steers its goal away from a teammate it is about to pass.

The formation controller keeps the *goals* apart (its separation term), and the tracker flies
straight to them: two UAVs whose straight paths cross can meet on the way (five UAVs in a line
4 m apart, crossing over to the far side of the worker, came within 0.68 m: their spheres
touched). So at the control rate each UAV predicts, from its own odometry and the positions its
teammates last broadcast, its closest approach to each of them within `horizon_s`. A teammate's
velocity comes from its broadcast positions at least `VELOCITY_BASELINE_S` apart (a shorter
baseline turns centimetres of odometry noise into metres per second). Where the closest approach
is under `radius_m`, the goal becomes a point `radius_m` ahead toward the formation goal, pushed
away from where the teammate would then be by `DETOUR_GAIN` times the shortfall (summed over
teammates), kept at least `min_altitude_m` up. Both UAVs of a pair see the conflict and push
apart: reciprocal, without any agreement. A silent teammate stays where it last announced itself
(standing still once it has been silent for `STALE_S`).

A flight behaviour of the closed loop, like the search and the yaw toward the estimate: the
stack's outputs do not depend on it.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from dvnfc_cli.records import FloatArray

VELOCITY_BASELINE_S = 0.2
"""Shortest time between the two broadcast positions a teammate's velocity is taken from."""
HISTORY_S = 0.6
"""How far back a teammate's broadcast positions are kept."""
DETOUR_GAIN = 4.0
"""Metres of push per metre the predicted closest approach falls short of the radius (2 let
five UAVs crossing paths come within 0.81 m, 4 kept them 1.6 m apart)."""
STALE_S = 1.0
"""A teammate silent for longer counts as standing still where it was last heard."""


class Avoidance:
    """One UAV's view of its teammates' motion; `goal(...)` is the formation goal, or a detour."""

    def __init__(self, radius_m: float, horizon_s: float, min_altitude_m: float) -> None:
        self.radius_m = float(radius_m)
        self.horizon_s = float(horizon_s)
        self.min_altitude_m = float(min_altitude_m)
        self._heard: dict[str, deque[tuple[float, FloatArray]]] = {}
        self.detours = 0
        """Control ticks on which the goal was steered away from a teammate."""

    def heard(self, uav_id: str, t_s: float, p_world_m: FloatArray) -> None:
        """A teammate's broadcast position (stamped with its estimate's time)."""
        track = self._heard.setdefault(uav_id, deque())
        if track and t_s <= track[-1][0]:
            return  # not newer than what is known
        track.append((float(t_s), np.asarray(p_world_m, dtype=float).reshape(3)))
        while track and track[-1][0] - track[0][0] > HISTORY_S:
            track.popleft()

    def forget(self, uav_id: str) -> None:
        self._heard.pop(uav_id, None)

    def _motion(self, track: deque[tuple[float, FloatArray]], t_s: float) -> tuple[FloatArray, FloatArray]:
        """(position now, velocity) of a teammate, extrapolated from its last broadcast."""
        t_last, p_last = track[-1]
        t_old, p_old = track[0]
        age_s = t_s - t_last
        if age_s > STALE_S or t_last - t_old < VELOCITY_BASELINE_S:
            return p_last, np.zeros(3)
        v = (p_last - p_old) / (t_last - t_old)
        return p_last + v * max(age_s, 0.0), v

    def goal(
        self, t_s: float, p_world_m: FloatArray, v_world_mps: FloatArray, goal_m: FloatArray
    ) -> FloatArray:
        """The goal to fly to now: `goal_m` itself unless a teammate's closest approach within the
        horizon is under the radius."""
        if self.radius_m <= 0.0 or not self._heard:
            return goal_m
        p = np.asarray(p_world_m, dtype=float)
        v = np.asarray(v_world_mps, dtype=float)
        push = np.zeros(3)
        for track in self._heard.values():
            p_j, v_j = self._motion(track, t_s)
            r = p_j - p
            w = v_j - v
            ww = float(w @ w)
            tau = 0.0 if ww < 1e-12 else min(max(-float(r @ w) / ww, 0.0), self.horizon_s)
            c = r + w * tau  # where the teammate is, relative to this UAV, at the closest approach
            d = float(np.linalg.norm(c))
            if d >= self.radius_m:
                continue
            away = -c / d if d > 1e-6 else _sideways(r, w)
            push += away * (self.radius_m - d)
        if not push.any():
            return goal_m
        self.detours += 1
        to_goal = np.asarray(goal_m, dtype=float) - p
        dist = float(np.linalg.norm(to_goal))
        ahead = to_goal * (min(dist, self.radius_m) / dist) if dist > 1e-9 else np.zeros(3)
        detour: FloatArray = p + ahead + DETOUR_GAIN * push
        detour[2] = max(detour[2], self.min_altitude_m)
        return detour


def _sideways(r: FloatArray, w: FloatArray) -> FloatArray:
    """A unit direction for a closest approach right on this UAV: to the right of the relative
    motion in the horizontal plane (the teammate, seeing -w, goes the other way); without one,
    away from the teammate; up when they coincide."""
    side = np.array([w[1], -w[0], 0.0])
    for d in (side, -r):
        n = float(np.linalg.norm(d))
        if n > 1e-9:
            return d / n
    return np.array([0.0, 0.0, 1.0])
