"""Transit around the world geometry: a UAV whose straight flight to its goal would pass the
tower, a walkway or an obstacle too near goes by way of waypoints around it.

The MPC tracker flies straight at its goal and knows no obstacles; the formation keeps the
*goals* clear of the geometry (`controller.min_clearance_m`), not the way to them. A UAV that
started on the far side of the tower from the worker flew into the lattice and stuck there, one
taking off under a walkway climbed into it. So whenever the goal has moved by `GOAL_MOVED_M`,
every `REPLAN_S` and near a waypoint, the segment from the UAV to its goal is tested against the
geometry's boxes (core.obstacles) at `clearance_m` (less `STRAIGHT_SLACK_M` but no nearer than
the UAV or its goal already is, never nearer than the UAV's collision radius and `BODY_GAP_M`).
Where it is cut, the shortest way over the edges of the boxes grown by `CORNER_SLACK_M` more
gives the next waypoint, which the tracker flies to instead: an A* search over a visibility
graph whose nodes are the world's `Roadmap` (corners and edge points, shared by every UAV) and
the points on the boxes' vertical edges at the UAV's and its goal's heights, and whose edges are
tested a row at a time as the search expands a node. A plan's waypoints are no lower than
`min_altitude_m`, or the UAV or its goal where that is lower (a UAV before a slab across its
way goes over it or round it, not under it skimming the ground). A UAV (or a goal) already
nearer a box than `clearance_m` is tested with that nearness instead, so it can always leave;
inside a box, or with no way round, the goal stands.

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
REPLAN_S = 0.5
"""Longest time between two tests of the way to an unchanged goal."""
GOAL_MOVED_M = 0.25
"""A goal that moved this far since the last test is tested again at once."""
REACHED_M = 0.75
"""Within this of its waypoint the UAV plans its next leg."""
EDGE_STEP_M = 1.5
"""Spacing of the waypoints along a grown box's edges."""
MAX_EDGE_POINTS = 6
"""Waypoints inside one edge at most (a long box gets them farther apart)."""
GROUND_M = 0.2
"""No waypoint is lower than this."""
BODY_GAP_M = 0.1
"""A straight way keeps at least the UAV's collision radius and this from the geometry."""
SAMPLE_M = 0.2
"""Spacing of the points at which the straight way to the goal is tested."""
STRAIGHT_SLACK_M = 0.25
"""A straight way that comes at most this much nearer than the clearance is flown straight: a
way round for a few centimetres (two points just outside the clearance of a tower's edge, the
way between them just inside) would move the UAV more than the shortfall. Not nearer than the
UAV or its goal already is, though."""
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
    `EDGE_STEP_M` apart (at most MAX_EDGE_POINTS on an edge: a 200 m wire is not 130 points): a
    shortest way round a box bends over an edge, not only at a corner."""
    out = []
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)
    for c, h0 in zip(geometry.centers_m, geometry.half_sizes_m, strict=True):
        h = h0 + grow_m
        corners = c[None, :] + signs * h[None, :]
        out.append(corners)
        for axis in range(3):  # the four edges along this axis
            n = min(math.ceil(2.0 * h[axis] / EDGE_STEP_M), MAX_EDGE_POINTS + 1)
            if n < 2:
                continue
            f = np.linspace(-1.0, 1.0, n + 1)[1:-1]
            for s in corners[corners[:, axis] < c[axis]]:
                pts = np.repeat(s[None, :], len(f), axis=0)
                pts[:, axis] = c[axis] + f * h[axis]
                out.append(pts)
    return np.vstack(out) if out else np.zeros((0, 3))


def _at_heights(geometry: WorldGeometry, grow_m: float, heights_m: tuple[float, ...]) -> FloatArray:
    """Points on the vertical edges of every box grown by `grow_m` at these heights (where the
    grown box reaches them): the way round a box at the UAV's or its goal's own height."""
    c, h = geometry.centers_m, geometry.half_sizes_m + grow_m
    out = []
    for z in heights_m:
        reach = (c[:, 2] - h[:, 2] <= z) & (z <= c[:, 2] + h[:, 2])
        for sx, sy in ((-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)):
            pts = np.column_stack([c[:, 0] + sx * h[:, 0], c[:, 1] + sy * h[:, 1], np.full(len(c), z)])
            out.append(pts[reach])
    return np.vstack(out) if out else np.zeros((0, 3))


class Roadmap:
    """The waypoints round one world's geometry and which of them see each other, shared by
    every UAV's `Transit` (a row of visibility is computed the first time a plan needs it)."""

    def __init__(self, geometry: WorldGeometry, clearance_m: float) -> None:
        self.geometry = geometry
        self.clearance_m = float(clearance_m)
        self.grow_m = self.clearance_m + CORNER_SLACK_M
        points = _waypoints(geometry, self.grow_m) if len(geometry) else np.zeros((0, 3))
        self.waypoints_m: FloatArray = self.usable(points, GROUND_M)
        self._rows: dict[int, np.ndarray] = {}

    def usable(self, points_m: FloatArray, floor_m: float) -> FloatArray:
        """The points at least `floor_m` up and `clearance_m` (per axis) clear of every box."""
        if len(points_m) == 0 or len(self.geometry) == 0:
            return points_m
        keep = (points_m[:, 2] >= floor_m) & (_linf_m(self.geometry, points_m) >= self.clearance_m)
        out: FloatArray = points_m[keep]
        return out

    def row(self, i: int) -> np.ndarray:
        """Which waypoints waypoint i sees, clear of the boxes grown by `clearance_m` (each
        waypoint keeps the clearance itself)."""
        r = self._rows.get(i)
        if r is None:
            w = self.waypoints_m
            r = ~self.geometry.segments_blocked(w[i], w, shrink_m=-self.clearance_m)
            r[i] = False
            self._rows[i] = r
        return r


class Transit:
    """One UAV's way to its goal: `waypoint(...)` is the goal itself, or the next waypoint round
    the geometry in between."""

    def __init__(self, roadmap: Roadmap, min_altitude_m: float, body_radius_m: float = 0.0) -> None:
        self.roadmap = roadmap
        self.min_altitude_m = float(min_altitude_m)
        self.body_floor_m = float(body_radius_m) + BODY_GAP_M
        """No straight way is taken nearer the geometry than this (the UAV's sphere and a gap),
        unless the UAV or its goal already is."""
        self._goal: tuple[float, float, float] | None = None
        """The goal of the last test, and its answer (None: the goal itself) and time."""
        self._via: FloatArray | None = None
        self._t_s = -np.inf
        self.plans = 0
        """Ways planned round the geometry (tests whose straight segment was cut)."""
        self.ticks = 0
        """Calls (control ticks) that answered a waypoint rather than the goal."""

    @property
    def geometry(self) -> WorldGeometry:
        return self.roadmap.geometry

    @property
    def clearance_m(self) -> float:
        return self.roadmap.clearance_m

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
        d_ends = self.geometry.distances_m(ends)
        near = min(float(d_ends[0]), float(d_ends[1])) - _EPS_M  # what the UAV or its goal has
        margin = min(self.clearance_m, near)
        # the slack lets a straight way graze the clearance, not ratchet a UAV already inside
        # it nearer by the slack at every test (a UAV in a 3.5 m gap went from 1.0 m to 0.49 m)
        keep_m = max(min(self.clearance_m - STRAIGHT_SLACK_M, near), min(self.body_floor_m, near))
        if near < 0.0 or self.geometry.segment_distance_m(p, g, SAMPLE_M) >= keep_m:
            return None  # clear; or from inside a box (or to one) there is no way round
        # the way round: segments against the boxes grown by the margin on every side (a fast
        # slab test, a little stricter than the distance near a box's edges and corners)
        margin = min(self.clearance_m, float(_linf_m(self.geometry, ends).min()) - _EPS_M)
        if margin < 0.0:
            return None
        self.plans += 1
        rm = self.roadmap
        # no lower than the minimum altitude, or the UAV or its goal where lower (a UAV that took
        # off under a low roof leaves at its own height)
        floor_m = min(self.min_altitude_m, float(p[2]), float(g[2]))
        # waypoints under the UAV's floor or about reached are left out: the way goes on from here
        static = rm.waypoints_m
        use = (static[:, 2] >= floor_m) & (np.linalg.norm(static - p[None, :], axis=1) >= REACHED_M)
        extra = rm.usable(_at_heights(self.geometry, rm.grow_m, (float(p[2]), float(g[2]))), GROUND_M)
        extra = extra[np.linalg.norm(extra - p[None, :], axis=1) >= REACHED_M]
        planned = np.flatnonzero(use)
        nodes = np.vstack([p[None, :], g[None, :], extra, static[planned]])
        first = _first_step(nodes, 2 + len(extra), planned, rm, margin)
        return None if first is None else nodes[first].copy()


def _first_step(
    nodes: FloatArray, n_own: int, static_ids: np.ndarray, roadmap: Roadmap, margin_m: float
) -> int | None:
    """A* from node 0 (the UAV) to node 1 (its goal) over `nodes`: the plan's own ones first (the
    UAV, its goal, the points at their heights: their edges tested against the boxes grown by
    `margin_m`), then the roadmap's waypoints `static_ids` (edges among them from the roadmap).
    The node after 0 on the shortest way, None if there is none. Edges are tested only from the
    nodes the search expands (a row each), not between every pair."""
    n = len(nodes)
    goal = nodes[1]
    h = np.linalg.norm(nodes - goal[None, :], axis=1)  # straight-line heuristic: admissible
    best = np.full(n, np.inf)
    best[0] = 0.0
    prev = np.full(n, -1)
    done = np.zeros(n, dtype=bool)
    heap = [(float(h[0]), 0)]
    own = nodes[:n_own]
    to_static = np.full(len(roadmap.waypoints_m), -1)
    to_static[static_ids] = np.arange(n_own, n)
    geometry = roadmap.geometry
    while heap:
        _f, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        if i == 1:
            break
        free = np.zeros(n, dtype=bool)
        free[:n_own] = ~geometry.segments_blocked(nodes[i], own, shrink_m=-margin_m)
        if i < n_own:
            free[n_own:] = ~geometry.segments_blocked(nodes[i], nodes[n_own:], shrink_m=-margin_m)
        else:
            seen = roadmap.row(int(static_ids[i - n_own])) & (to_static >= 0)
            free[to_static[seen]] = True
        free[i] = False
        for j in np.flatnonzero(free & ~done):
            nd = best[i] + float(np.linalg.norm(nodes[j] - nodes[i]))
            if nd < best[j]:
                best[j], prev[j] = nd, i
                heapq.heappush(heap, (nd + float(h[j]), int(j)))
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
