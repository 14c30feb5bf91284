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
teammates, at most `MAX_DETOUR_RADII` radii from the UAV). Only a teammate closing in faster
than `CLOSING_MPS` is steered around, and one that holds its goal (its broadcast intent within
`SETTLED_M` of its recent positions) stands still at its intent: hovering near and odometry
noise detour nobody. A teammate already nearer than `radius_m` keeps the goal out of the disk
of that radius around it, and if nobody closes in yet but it stands in the straight way to the
goal (at least `PATH_AHEAD_M` along it, nearer to it than `radius_m`), pushes the goal off that
way by the shortfall, less any part of the push toward the worker: two UAVs 1.8 m apart whose
new goals lay across each other set off straight at each other and closed in too fast to be
steered apart (0.96 m; pushed toward the worker, crowded teams came within 1.5 m of him).
The goal stays at least `min_altitude_m` up, and a detour that would end nearer the world
geometry than `clearance_m` is shortened; where no shortening is clear either (single file in a
corridor), a UAV whose own flight closes in on the other stops where it is until the way ahead
clears (the one ahead flies on). Both UAVs of a pair see the conflict and push apart:
reciprocal, without any agreement. A silent teammate stays where it last announced itself
(standing still once it has been silent for `STALE_S`).

The worker is kept out of the way the same: from this UAV's estimate of his torso centre and
velocity, a closest approach under `worker_radius_m` pushes the goal away from him (a UAV whose
place in the formation is across him flew over his head, 1.6 m from his torso). His disk does
not bound the goal itself: the formation's standoff places it round him; only a UAV still
holding at its take-off point (`holding`, before the formation starts) is kept out of his disk,
and it ignores its teammates, which hold where they were placed.

A flight behaviour of the closed loop, like the search and the yaw toward the estimate: the
stack's outputs do not depend on it.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from dvnfc_cli.core.obstacles import WorldGeometry
from dvnfc_cli.records import FloatArray

VELOCITY_BASELINE_S = 0.2
"""Shortest time between the two broadcast positions a teammate's velocity is taken from."""
HISTORY_S = 0.6
"""How far back a teammate's broadcast positions are kept."""
DETOUR_GAIN = 4.0
"""Metres of push per metre the predicted closest approach falls short of the radius (2 let
five UAVs crossing paths come within 0.81 m, 4 kept them 1.6 m apart)."""
CLOSING_MPS = 0.5
"""A teammate is steered around only while it closes in faster than this: slower is hovering
near or drifting (velocity noise), which the formation's own separation handles, and where a
push makes the pair bounce."""
MAX_DETOUR_RADII = 2.0
"""A detour's point is at most this many radii from the UAV (pushes from several teammates add up)."""
SETTLED_M = 0.5
"""A teammate whose broadcast intent is this near the mean of its recent broadcast positions
holds its goal: it stands still at its intent (its positions' odometry noise is no motion)."""
_WAY_STEP_M = 0.2
"""Spacing of the points at which the way to a detour is tested against the geometry."""
_WAY_EPS_M = 0.05
"""How much nearer than the UAV's own distance to the geometry the way to a detour may come."""
PATH_MIN_M = 0.5
"""A goal nearer than this is held, not flown to: its way is no one's concern (hovering near)."""
PATH_AHEAD_M = 0.5
"""A teammate counts as in the way to the goal at least this far along it (not beside it)."""
STALE_S = 1.0
"""A teammate silent for longer counts as standing still where it was last heard."""


class _Motion(NamedTuple):
    """A teammate's motion as of its last broadcast (`t_s`): position and velocity, world frame."""

    t_s: float
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float


class Avoidance:
    """One UAV's view of its teammates' motion; `goal(...)` is the formation goal, or a detour."""

    def __init__(
        self,
        radius_m: float,
        horizon_s: float,
        min_altitude_m: float,
        geometry: WorldGeometry | None = None,
        clearance_m: float = 0.0,
        worker_radius_m: float = 0.0,
    ) -> None:
        self.radius_m = float(radius_m)
        self.worker_radius_m = float(worker_radius_m)
        """The worker's keep-out: a predicted closest approach to him under this is steered
        around as one to a teammate is (0: not at all)."""
        self.horizon_s = float(horizon_s)
        self.min_altitude_m = float(min_altitude_m)
        self.geometry = geometry if geometry is not None else WorldGeometry(())
        self.clearance_m = float(clearance_m)
        """A detour is shortened (halved, twice) rather than end nearer than this to the tower,
        a walkway or an obstacle than the goal itself is, and dropped if that does not do."""
        self._heard: dict[str, deque[tuple[float, float, float, float]]] = {}
        """Each teammate's recent broadcasts: (t_s, x, y, z), world frame."""
        self._intent: dict[str, tuple[float, float, float]] = {}
        """Each teammate's last broadcast desired position (its intent), where it sent one."""
        self._motions: dict[str, _Motion] = {}
        """Each teammate's motion as of its last broadcast (recomputed per broadcast, 30 Hz, not
        per control tick)."""
        self.detours = 0
        """Calls (control ticks) whose goal was steered away from a teammate."""

    def heard(
        self, uav_id: str, t_s: float, p_world_m: FloatArray, desired_world_m: FloatArray | None = None
    ) -> None:
        """A teammate's broadcast position (stamped with its estimate's time) and intent."""
        track = self._heard.setdefault(uav_id, deque())
        if track and t_s <= track[-1][0]:
            return  # not newer than what is known
        track.append((float(t_s), float(p_world_m[0]), float(p_world_m[1]), float(p_world_m[2])))
        if desired_world_m is not None:
            self._intent[uav_id] = (
                float(desired_world_m[0]),
                float(desired_world_m[1]),
                float(desired_world_m[2]),
            )
        while track and track[-1][0] - track[0][0] > HISTORY_S:
            track.popleft()
        self._motions[uav_id] = self._motion(uav_id)

    def _motion(self, uav_id: str) -> _Motion:
        """A teammate's motion from its broadcasts: at its intent and still while it holds its
        goal (SETTLED_M), else its last position and the velocity over the kept broadcasts (none
        over less than VELOCITY_BASELINE_S). Plain floats: it runs for every broadcast heard."""
        track = self._heard[uav_id]
        t_last, x, y, z = track[-1]
        t_old, x0, y0, z0 = track[0]
        intent = self._intent.get(uav_id)
        if intent is not None:  # holding its goal: it is there (its intent has no odometry noise)
            n = len(track)  # the recent broadcasts' noise averaged
            mx = my = mz = 0.0
            for _t, qx, qy, qz in track:
                mx, my, mz = mx + qx, my + qy, mz + qz
            dx, dy, dz = intent[0] - mx / n, intent[1] - my / n, intent[2] - mz / n
            if math.sqrt(dx * dx + dy * dy + dz * dz) < SETTLED_M:
                return _Motion(t_last, intent[0], intent[1], intent[2], 0.0, 0.0, 0.0)
        dt = t_last - t_old
        if dt < VELOCITY_BASELINE_S:
            return _Motion(t_last, x, y, z, 0.0, 0.0, 0.0)
        return _Motion(t_last, x, y, z, (x - x0) / dt, (y - y0) / dt, (z - z0) / dt)

    def goal(
        self,
        t_s: float,
        p_world_m: FloatArray,
        v_world_mps: FloatArray,
        goal_m: FloatArray,
        worker: FloatArray | None = None,
        *,
        holding: bool = False,
    ) -> FloatArray:
        """The goal to fly to now: `goal_m` itself unless a teammate's closest approach within the
        horizon is under the radius, or the worker's (`worker`: this UAV's estimate of his torso
        centre and velocity, x[:6], now) under `worker_radius_m`. `holding`: `held_goal` instead.
        (Plain floats: it runs for every UAV at every control tick.)"""
        if holding:
            return self.held_goal(p_world_m, goal_m, worker)
        near: list[tuple[_Motion, float, bool]] = []
        """(motion, radius, a teammate?) of everyone to keep apart from."""
        if self.radius_m > 0.0:
            near = [(m, self.radius_m, True) for m in self._motions.values()]
        if worker is not None and self.worker_radius_m > 0.0:
            w = [float(c) for c in worker[:6]]
            near.append((_Motion(t_s, *w), self.worker_radius_m, False))
        if not near:
            return goal_m
        px, py, pz = float(p_world_m[0]), float(p_world_m[1]), float(p_world_m[2])
        vx, vy, vz = float(v_world_mps[0]), float(v_world_mps[1]), float(v_world_mps[2])
        sx = sy = sz = 0.0  # the push
        inside: list[FloatArray] = []
        """Teammates already within the radius: the goal is kept out of their disks (not the
        worker's: the formation's standoff places the goal round him)."""
        reach = 0.0  # the largest radius pushed from: how far ahead a detour looks
        approaching = False
        gx, gy, gz = float(goal_m[0]) - px, float(goal_m[1]) - py, float(goal_m[2]) - pz
        g_len = math.sqrt(gx * gx + gy * gy + gz * gz)
        for m, R, teammate in near:
            age_s = t_s - m.t_s
            if age_s > STALE_S:  # silent: standing where it was last heard
                wx, wy, wz = -vx, -vy, -vz
                rx, ry, rz = m.x - px, m.y - py, m.z - pz
            else:
                k = max(age_s, 0.0)
                wx, wy, wz = m.vx - vx, m.vy - vy, m.vz - vz
                rx, ry, rz = m.x + m.vx * k - px, m.y + m.vy * k - py, m.z + m.vz * k - pz
            dist_now = math.sqrt(rx * rx + ry * ry + rz * rz)
            if dist_now < R and teammate:
                inside.append(np.array([rx + px, ry + py, rz + pz]))
            rw = rx * wx + ry * wy + rz * wz
            if -rw < CLOSING_MPS * dist_now:  # not closing in (hovering near, drifting)
                if teammate and dist_now < R and g_len > PATH_MIN_M:
                    # the way to the goal runs into a teammate this near: round it before setting off
                    u = (gx / g_len, gy / g_len, gz / g_len)
                    a = _off_path((rx, ry, rz), u, min(g_len, 2.0 * R), R)
                    if a is not None:
                        if worker is not None:  # never round it toward the worker
                            a = _not_toward(
                                a, (float(worker[0]) - px, float(worker[1]) - py, float(worker[2]) - pz)
                            )
                        sx, sy, sz = sx + a[0], sy + a[1], sz + a[2]
                        reach = max(reach, R)
                continue
            ww = wx * wx + wy * wy + wz * wz
            tau = 0.0 if ww < 1e-12 else min(max(-rw / ww, 0.0), self.horizon_s)
            cx, cy, cz = rx + wx * tau, ry + wy * tau, rz + wz * tau  # the teammate at the closest approach
            d = math.sqrt(cx * cx + cy * cy + cz * cz)
            if d >= R:
                continue
            if d > 1e-6:
                ax, ay, az = -cx / d, -cy / d, -cz / d
            else:
                ax, ay, az = _sideways((rx, ry, rz), (wx, wy, wz))
            sx, sy, sz = sx + ax * (R - d), sy + ay * (R - d), sz + az * (R - d)
            reach = max(reach, R)
            # this UAV's own flight closes in on it (not only the other coming up behind)
            approaching = approaching or vx * rx + vy * ry + vz * rz > CLOSING_MPS * dist_now
        pushed = sx != 0.0 or sy != 0.0 or sz != 0.0
        if not pushed and not inside:
            return goal_m
        push = np.array([sx, sy, sz])
        p = np.array([px, py, pz])
        detour: FloatArray = np.array(goal_m, dtype=float)
        moved = False
        if pushed:  # closing in on one: steer around where it will be
            to_goal = detour - p
            dist = float(np.linalg.norm(to_goal))
            ahead = to_goal * (min(dist, reach) / dist) if dist > 1e-9 else np.zeros(3)
            offset = ahead + DETOUR_GAIN * push
            size = float(np.linalg.norm(offset))
            limit = MAX_DETOUR_RADII * reach
            detour = p + (offset * (limit / size) if size > limit else offset)
            moved = True
        for p_j in inside:  # too close already (two goals that near, say): no nearer than the radius
            kept_out = _outside(detour, p_j, p, self.radius_m)
            moved = moved or kept_out is not detour
            detour = kept_out
        if not moved:  # the goal is already out of every disk, and nobody closes in
            return goal_m
        detour[2] = max(detour[2], self.min_altitude_m)
        steered = self._clear_of_geometry(p, np.asarray(goal_m, dtype=float), detour, goal_m)
        if steered is goal_m and approaching:
            # flying at it with no way round clear of the geometry (single file in a corridor):
            # stop here rather than fly on into the teammate (or the worker); one that comes up
            # from behind does not stop this UAV, which would only make it the one flown into
            steered = p
        if steered is not goal_m:
            self.detours += 1
        return steered

    def held_goal(self, p_world_m: FloatArray, goal_m: FloatArray, worker: FloatArray | None) -> FloatArray:
        """The goal of a UAV holding at its take-off point (before the formation starts) at
        `p_world_m`: `goal_m` kept out of the worker's disk (`worker_radius_m`) round where he is
        and round where he will be nearest it within the horizon (his estimate's velocity), so a
        worker who walks up to it pushes it back ahead of him and, stopped, keeps it at the
        radius. Its teammates hold where they were placed: not steered around. (The relative
        motion `goal` steers by lets a UAV backing off at his speed see nobody closing in, fly
        back, and be pushed again: it came within 1.6 m of him.)"""
        R = self.worker_radius_m
        if worker is None or R <= 0.0:
            return goal_m
        w = np.asarray(worker[:6], dtype=float)
        g = np.asarray(goal_m, dtype=float)
        p = np.asarray(p_world_m, dtype=float)
        v = w[3:6]
        vv = float(v @ v)
        tau = 0.0 if vv < 1e-12 else min(max(float((g - w[:3]) @ v) / vv, 0.0), self.horizon_s)
        detour = g.copy()
        moved = False
        centres = (w[:3], w[:3] + v * tau)  # where he is, where he will be nearest the goal
        for _ in range(2):  # out of one disk may be into the other: twice round
            for centre in centres:
                kept_out = _outside(detour, centre, p, R)
                moved = moved or kept_out is not detour
                detour = kept_out
        if not moved:
            return goal_m
        detour[2] = max(detour[2], self.min_altitude_m)
        steered = self._clear_of_geometry(p, g, detour, goal_m)
        if steered is not goal_m:
            self.detours += 1
        return steered

    def _clear_of_geometry(
        self, p: FloatArray, goal: FloatArray, detour: FloatArray, goal_m: FloatArray
    ) -> FloatArray:
        """The detour, shortened toward the goal until it is no nearer to the world geometry than
        `clearance_m` (or than the goal itself is), and the straight way to it from the UAV at
        `p` no nearer than that or than the UAV already is; the goal itself if no shortening
        does. (Three UAVs pushing apart in a 3.5 m gap between two buildings were pushed
        sideways at a wall: the detours' ends were clear, the ways to them were not.)"""
        if len(self.geometry) == 0:
            return detour
        floor = min(self.clearance_m, self.geometry.distance_m(goal))
        way_floor = min(floor, self.geometry.distance_m(p) - _WAY_EPS_M)
        for f in (1.0, 0.5, 0.25):
            d = goal + (detour - goal) * f
            if (
                self.geometry.distance_m(d) >= floor
                and self.geometry.segment_distance_m(p, d, _WAY_STEP_M) >= way_floor
            ):
                return d
        return goal_m


def _outside(g: FloatArray, center: FloatArray, p: FloatArray, radius_m: float) -> FloatArray:
    """`g`, or the nearest point to it at `radius_m` from `center` when it is nearer (straight
    away from `center` through this UAV `p` when `g` is at the centre)."""
    off = g - center
    n = float(np.linalg.norm(off))
    if n >= radius_m:
        return g
    if n < 1e-6:
        off, n = p - center, float(np.linalg.norm(p - center))
        if n < 1e-6:
            off, n = np.array([0.0, 0.0, 1.0]), 1.0
    out: FloatArray = center + off * (radius_m / n)
    return out


def _off_path(
    r: tuple[float, float, float], u: tuple[float, float, float], length_m: float, radius_m: float
) -> tuple[float, float, float] | None:
    """The push off a straight way (unit direction `u`, `length_m` long, from this UAV) that
    passes a teammate at `r` (relative to this UAV) nearer than `radius_m`, at least PATH_AHEAD_M
    ahead: away from the way's nearest point to it, by the shortfall. None: the way is clear."""
    along = r[0] * u[0] + r[1] * u[1] + r[2] * u[2]
    if along < PATH_AHEAD_M:  # beside or behind: not in the way
        return None
    t = min(along, length_m)
    cx, cy, cz = r[0] - u[0] * t, r[1] - u[1] * t, r[2] - u[2] * t  # the teammate from that point
    d = math.sqrt(cx * cx + cy * cy + cz * cz)
    if d >= radius_m:
        return None
    if d > 1e-6:
        ax, ay, az = -cx / d, -cy / d, -cz / d
    else:
        ax, ay, az = _sideways(r, (-u[0], -u[1], -u[2]))
    k = radius_m - d
    return ax * k, ay * k, az * k


def _not_toward(a: tuple[float, float, float], to: tuple[float, float, float]) -> tuple[float, float, float]:
    """`a` without its component along `to` if it has one toward it."""
    n2 = to[0] * to[0] + to[1] * to[1] + to[2] * to[2]
    dot = a[0] * to[0] + a[1] * to[1] + a[2] * to[2]
    if n2 < 1e-12 or dot <= 0.0:
        return a
    k = dot / n2
    return a[0] - k * to[0], a[1] - k * to[1], a[2] - k * to[2]


def _sideways(r: tuple[float, float, float], w: tuple[float, float, float]) -> tuple[float, float, float]:
    """A unit direction for a closest approach right on this UAV: to the right of the relative
    motion in the horizontal plane (the teammate, seeing -w, goes the other way); without one,
    away from the teammate; up when they coincide."""
    for dx, dy, dz in ((w[1], -w[0], 0.0), (-r[0], -r[1], -r[2])):
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n > 1e-9:
            return dx / n, dy / n, dz / n
    return 0.0, 0.0, 1.0
