"""Transit around the world geometry: a UAV whose straight flight to its goal would pass the
tower, a walkway or an obstacle too near goes by way of waypoints around it.

The MPC tracker flies straight at its goal and knows no obstacles; the formation keeps the
*goals* clear of the geometry (`controller.min_clearance_m`), not the way to them. A UAV that
started on the far side of the tower from the worker flew into the lattice and stuck there, one
taking off under a walkway climbed into it. So whenever the goal has moved by `GOAL_MOVED_M`,
every `REPLAN_S` and near a waypoint, the segment from the UAV to its goal is tested against the
geometry's boxes (core.obstacles) grown by `clearance_m`. Where it is cut, the shortest path
over the edges of the boxes grown by `CORNER_SLACK_M` more (a visibility graph; Dijkstra)
gives the next waypoint, which the tracker flies to instead. Waypoints lower than `FLOOR_M` are
not used. A UAV (or a goal) already nearer a box than `clearance_m` is tested with that
nearness instead, so it can always leave; inside a box, or with no way round, the goal stands.

`takeoff_point` caps a take-off climb under a walkway or an obstacle `clearance_m` below it.

A flight behaviour of the closed loop, like the avoidance of teammates (core.avoidance): the
stack's outputs do not depend on it.
"""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np

from dvnfc_cli.core.obstacles import WorldGeometry
from dvnfc_cli.records import FloatArray

CORNER_SLACK_M = 0.3
"""Waypoints sit on the edges of the boxes grown by the clearance plus this (the tracker cuts
a corner a little)."""
FLOOR_M = 0.5
"""Waypoints are no lower than this (or `min_altitude_m`, if lower): out from under a walkway."""
REPLAN_S = 0.5
"""Longest time between two tests of the way to an unchanged goal."""
GOAL_MOVED_M = 0.25
"""A goal that moved this far since the last test is tested again at once."""
REACHED_M = 0.75
"""Within this of its waypoint the UAV plans its next leg."""
EDGE_STEP_M = 1.5
"""Spacing of the waypoints along a grown box's edges."""
SAMPLE_M = 0.2
STRAIGHT_SLACK_M = 0.25
"""A straight way that comes at most this much nearer than the clearance is flown straight: a
way round for a few centimetres (two points just outside the clearance of a tower's edge, the
way between them just inside) would move the UAV more than the shortfall."""
"""Spacing of the points at which the straight way to the goal is tested."""
_EPS_M = 0.05
"""How much nearer than a UAV's (or goal's) own distance to the geometry its segments may come."""


def _linf_m(geometry: WorldGeometry, points_m: FloatArray) -> FloatArray:
    """Per point, its largest per-axis distance outside the nearest box: a point is outside a box
    grown by m on every side (the segment test's boxes) exactly when this exceeds m."""
    q = np.abs(points_m[:, None, :] - geometry.centers_m[None, :, :]) - geometry.half_sizes_m[None, :, :]
    out: FloatArray = q.max(axis=2).min(axis=1)
    return out


def _waypoints(geometry: WorldGeometry, grow_m: float) -> FloatArray:
    """The corners of every box grown by `grow_m`, and points along its twelve edges at most
    `EDGE_STEP_M` apart: a shortest way round a box bends over an edge, not only at a corner."""
    out = []
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)
    for c, h0 in zip(geometry.centers_m, geometry.half_sizes_m, strict=True):
        h = h0 + grow_m
        corners = c[None, :] + signs * h[None, :]
        out.append(corners)
        for axis in range(3):  # the four edges along this axis
            n = math.ceil(2.0 * h[axis] / EDGE_STEP_M)
            if n < 2:
                continue
            f = np.linspace(-1.0, 1.0, n + 1)[1:-1]
            for s in corners[corners[:, axis] < c[axis]]:
                pts = np.repeat(s[None, :], len(f), axis=0)
                pts[:, axis] = c[axis] + f * h[axis]
                out.append(pts)
    return np.vstack(out) if out else np.zeros((0, 3))


class Transit:
    """One UAV's way to its goal: `waypoint(...)` is the goal itself, or the next waypoint round
    the geometry in between."""

    def __init__(self, geometry: WorldGeometry, clearance_m: float, min_altitude_m: float) -> None:
        self.geometry = geometry
        self.clearance_m = float(clearance_m)
        points = (
            _waypoints(geometry, self.clearance_m + CORNER_SLACK_M) if len(geometry) else np.zeros((0, 3))
        )
        if len(points):  # none under the floor, none inside (or too near) another box
            floor_m = min(float(min_altitude_m), FLOOR_M)
            keep = (points[:, 2] >= floor_m) & (_linf_m(geometry, points) >= self.clearance_m)
            points = points[keep]
        self.waypoints_m: FloatArray = points
        self._waypoints_free: np.ndarray | None = None
        """Waypoint-to-waypoint visibility, once it was needed."""
        self._goal: tuple[float, float, float] | None = None
        """The goal of the last test, and its answer (None: the goal itself) and time."""
        self._via: FloatArray | None = None
        self._t_s = -np.inf
        self.plans = 0
        """Ways planned round the geometry (tests whose straight segment was cut)."""
        self.ticks = 0
        """Calls (control ticks) that answered a waypoint rather than the goal."""

    def waypoint(self, t_s: float, p_world_m: FloatArray, goal_m: FloatArray) -> FloatArray:
        """Where to fly now on the way to `goal_m` from `p_world_m`: `goal_m` itself (the very
        object) when the straight way is clear, else the next waypoint."""
        if len(self.geometry) == 0 or self.clearance_m <= 0.0:
            return goal_m
        last, via = self._goal, self._via
        # plain floats: this runs for every UAV at every control tick
        due = last is None or t_s - self._t_s >= REPLAN_S
        if not due:
            assert last is not None
            dx, dy, dz = float(goal_m[0]) - last[0], float(goal_m[1]) - last[1], float(goal_m[2]) - last[2]
            due = dx * dx + dy * dy + dz * dz >= GOAL_MOVED_M * GOAL_MOVED_M
        if not due and via is not None:
            dx, dy = float(p_world_m[0]) - via[0], float(p_world_m[1]) - via[1]
            dz = float(p_world_m[2]) - via[2]
            due = dx * dx + dy * dy + dz * dz < REACHED_M * REACHED_M
        if due:
            self._goal = (float(goal_m[0]), float(goal_m[1]), float(goal_m[2]))
            self._t_s = t_s
            self._via = self._plan(np.asarray(p_world_m, dtype=float), np.array(self._goal))
        if self._via is None:
            return goal_m
        self.ticks += 1
        return self._via

    def _plan(self, p: FloatArray, g: FloatArray) -> FloatArray | None:
        """None when the segment p -> g is clear (or no way round is), else the next waypoint."""
        ends = np.stack([p, g])
        if self._straight_clear(p, g, self._margin(self.geometry.distances_m(ends))):
            return None
        # the way round: segments against the boxes grown by the margin on every side (a fast
        # slab test, a little stricter than the distance near a box's edges and corners)
        margin = self._margin(_linf_m(self.geometry, ends))
        if margin < 0.0:
            return None
        self.plans += 1
        # waypoints the UAV has about reached are passed: the way goes on from here
        ahead = np.linalg.norm(self.waypoints_m - p[None, :], axis=1) >= REACHED_M
        nodes = np.vstack([p[None, :], g[None, :], self.waypoints_m[ahead]])
        n = len(nodes)
        # visibility: p and g to everything, the waypoints among themselves (computed once)
        cut = self.geometry.segments_blocked(
            np.repeat(nodes[:2], n, axis=0), np.tile(nodes, (2, 1)), shrink_m=-margin
        ).reshape(2, n)
        free = np.zeros((n, n), dtype=bool)
        free[:2, :] = ~cut
        free[:, :2] = ~cut.T
        free[2:, 2:] = self._visibility()[np.ix_(ahead, ahead)]
        np.fill_diagonal(free, False)
        dist = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=2)
        first = _first_step(free, dist)
        return None if first is None else nodes[first].copy()

    def _margin(self, d_ends_m: FloatArray) -> float:
        """The clearance a segment between two points at these distances from the geometry must
        keep: `clearance_m`, or a little less than the nearer of them."""
        return min(self.clearance_m, float(d_ends_m[0]) - _EPS_M, float(d_ends_m[1]) - _EPS_M)

    def _straight_clear(self, p: FloatArray, g: FloatArray, margin: float) -> bool:
        """Does every point of p -> g (sampled every SAMPLE_M) keep `margin` from the geometry,
        less STRAIGHT_SLACK_M?"""
        if margin < 0.0:
            return True  # from inside a box (or to one) there is no way round: the goal stands
        n = max(2, math.ceil(float(np.linalg.norm(g - p)) / SAMPLE_M) + 1)
        points = p[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (g - p)[None, :]
        return bool(self.geometry.distances_m(points).min() >= margin - STRAIGHT_SLACK_M)

    def _visibility(self) -> np.ndarray:
        """Which waypoints see each other, clear of the boxes grown by `clearance_m` (computed once:
        they do not move, and each keeps the clearance itself)."""
        if self._waypoints_free is None:
            c = self.waypoints_m
            m = len(c)
            i, j = np.triu_indices(m, k=1)
            blocked = self.geometry.segments_blocked(c[i], c[j], shrink_m=-self.clearance_m)
            free = np.zeros((m, m), dtype=bool)
            free[i[~blocked], j[~blocked]] = True
            self._waypoints_free = free | free.T
        return self._waypoints_free


def _first_step(free: np.ndarray, dist: FloatArray) -> int | None:
    """Dijkstra from node 0 to node 1 over the `free` edges: the node after 0 on the shortest
    path, None if there is none."""
    n = len(free)
    best = np.full(n, np.inf)
    best[0] = 0.0
    prev = np.full(n, -1)
    heap = [(0.0, 0)]
    done = np.zeros(n, dtype=bool)
    while heap:
        d, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        if i == 1:
            break
        for j in np.flatnonzero(free[i] & ~done):
            nd = d + float(dist[i, j])
            if nd < best[j]:
                best[j], prev[j] = nd, i
                heapq.heappush(heap, (nd, int(j)))
    if not np.isfinite(best[1]):
        return None
    k = 1
    while prev[k] != 0:
        k = int(prev[k])
    return k


def takeoff_point(
    geometry: WorldGeometry, start_m: FloatArray, climb_m: float, clearance_m: float
) -> FloatArray:
    """`start_m` raised by `climb_m`, or less: to `clearance_m` under the lowest box overhead
    (a walkway, an obstacle: one whose bottom is above the start and whose footprint, grown by
    `CORNER_SLACK_M`, holds the start); never below the start."""
    p = np.asarray(start_m, dtype=float).reshape(3)
    top = p[2] + float(climb_m)
    for (cx, cy, cz), (hx, hy, hz) in zip(
        geometry.centers_m.tolist(), geometry.half_sizes_m.tolist(), strict=True
    ):
        bottom = cz - hz
        overhead = abs(p[0] - cx) < hx + CORNER_SLACK_M and abs(p[1] - cy) < hy + CORNER_SLACK_M
        if overhead and bottom > p[2] and bottom - clearance_m < top:
            top = bottom - clearance_m
    out = p.copy()
    out[2] = max(p[2], top)
    return out
