"""World obstacle geometry for the formation cost: axis-aligned boxes.

The lattice tower of a scenario is approximated conservatively by a stack of axis-aligned
slabs (each as wide as the wider end of its height range), every walkway by a thin box whose
top surface is at the platform height, plus the scenario's obstacle boxes. The MuJoCo world
puts the real lattice inside these boxes, so a point clear of them is clear of the tower.

Distances are signed (negative inside a box) and exact for boxes (the Euclidean distance to
the nearest box surface).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvnfc_cli import config
from dvnfc_cli.core.geometry import all_finite
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import FloatArray

NDArrayBool = NDArray[np.bool_]

TOWER_SLABS = 6
"""Number of axis-aligned slabs that approximate the tapering tower."""
PLATFORM_THICKNESS_M = 0.1
"""Thickness of a walkway box; its top surface is at the platform height."""

# The lattice the world builds (sim/world.py) inside this model's tower: its dimensions live here,
# with the model it must stay inside, so that scenario validation knows them without MuJoCo.
TOWER_LEG_RADIUS_M = 0.07
TOWER_LEG_INSET_M = TOWER_LEG_RADIUS_M * 1.01 + 1e-3
"""The legs' axes run this far inside the tower's faces (the lattice stays inside the frustum
above). A half width at or below it leaves no room for the lattice (MuJoCo refuses its
zero-length braces): scenario validation requires `base_half_width_m` and `top_half_width_m` at
least 1 mm above it."""
TOWER_BRACE_RADIUS_M = 0.035


def _vec3(values: Sequence[float] | FloatArray, what: str) -> tuple[float, float, float]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (3,) or not all_finite(arr):
        raise InputError(f"{what}: expected three finite numbers, got {values!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the world frame."""

    center_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", _vec3(self.center_m, "box center_m"))
        half = _vec3(self.half_size_m, "box half_size_m")
        if min(half) < 0.0:
            raise InputError(f"box half_size_m: must not be negative, got {half!r}")
        object.__setattr__(self, "half_size_m", half)


@dataclass(frozen=True, eq=False)
class WorldGeometry:
    """A set of boxes with vectorised signed distances and segment (line of sight) tests."""

    boxes: tuple[Box, ...] = ()
    _centers: FloatArray = field(init=False, repr=False)
    _halves: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "boxes", tuple(self.boxes))
        c = np.array([b.center_m for b in self.boxes], dtype=float).reshape(-1, 3)
        h = np.array([b.half_size_m for b in self.boxes], dtype=float).reshape(-1, 3)
        c.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "_centers", c)
        object.__setattr__(self, "_halves", h)

    @property
    def centers_m(self) -> FloatArray:
        """(n, 3) box centres (read-only)."""
        return self._centers

    @property
    def half_sizes_m(self) -> FloatArray:
        """(n, 3) box half sizes (read-only)."""
        return self._halves

    @cached_property
    def box_rows(self) -> tuple[tuple[float, float, float, float, float, float], ...]:
        """(cx, cy, cz, hx, hy, hz) per box as Python floats (for scalar inner loops)."""
        return tuple((*b.center_m, *b.half_size_m) for b in self.boxes)

    def __len__(self) -> int:
        return len(self.boxes)

    def distances_m(self, points_m: ArrayLike) -> FloatArray:
        """Signed distance from each point of (m, 3) to the nearest box (inf without boxes)."""
        p = np.asarray(points_m, dtype=float).reshape(-1, 3)
        if not self.boxes:
            return np.full(p.shape[0], np.inf)
        q = np.abs(p[:, None, :] - self._centers[None, :, :]) - self._halves[None, :, :]  # (m, n, 3)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=2)
        inside = np.minimum(q.max(axis=2), 0.0)
        result: FloatArray = (outside + inside).min(axis=1)
        return result

    def distance_m(self, p_m: ArrayLike) -> float:
        """Signed distance from one point to the nearest box: negative inside, inf without boxes."""
        return float(self.distances_m(np.asarray(p_m, dtype=float).reshape(1, 3))[0])

    def segment_distance_m(self, a_m: ArrayLike, b_m: ArrayLike, step_m: float) -> float:
        """Smallest signed distance to the nearest box of the segment a -> b, sampled at most
        `step_m` apart, ends included (inf without boxes)."""
        a = np.asarray(a_m, dtype=float).reshape(3)
        b = np.asarray(b_m, dtype=float).reshape(3)
        n = max(2, math.ceil(float(np.linalg.norm(b - a)) / step_m) + 1)
        points = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
        return float(self.distances_m(points).min())

    def segments_blocked(self, a_m: ArrayLike, b_m: ArrayLike, *, shrink_m: float = 0.0) -> NDArrayBool:
        """For segments a[i] -> b[i] ((m, 3) each, or one of them (3,)): does any box cut it?

        Slab test against every box shrunk by `shrink_m` on every side (a box that shrinks to
        nothing blocks nothing). A segment blocks only with a positive length inside a box:
        grazing a face or an edge does not count.
        """
        a = np.atleast_2d(np.asarray(a_m, dtype=float))
        b = np.atleast_2d(np.asarray(b_m, dtype=float))
        a, b = np.broadcast_arrays(a, b)
        m = a.shape[0]
        if not self.boxes:
            return np.zeros(m, dtype=bool)
        halves = self._halves - float(shrink_m)
        keep = np.all(halves > 0.0, axis=1)
        if not np.any(keep):
            return np.zeros(m, dtype=bool)
        lo = (self._centers - halves)[keep][None, :, :]  # (1, n, 3)
        hi = (self._centers + halves)[keep][None, :, :]
        o = a[:, None, :]
        d = (b - a)[:, None, :]
        parallel = np.abs(d) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - o) / d
            t2 = (hi - o) / d
        inside_slab = (o > lo) & (o < hi)
        t_near = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
        t_far = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
        t_in = np.maximum(t_near.max(axis=2), 0.0)
        t_out = np.minimum(t_far.min(axis=2), 1.0)
        hit = t_out - t_in > 1e-12
        blocked: NDArrayBool = np.any(hit, axis=1)
        return blocked

    def segment_blocked(self, a_m: ArrayLike, b_m: ArrayLike, *, shrink_m: float = 0.0) -> bool:
        """Does any box (shrunk by `shrink_m`) cut the segment from a to b? See `segments_blocked`."""
        a = np.reshape(np.asarray(a_m, dtype=float), (1, 3))
        b = np.reshape(np.asarray(b_m, dtype=float), (1, 3))
        return bool(self.segments_blocked(a, b, shrink_m=shrink_m)[0])


def tower_half_width_m(tower: config.TowerConfig, z_m: float) -> float:
    """Half width of the tower's square cross-section at height `z_m` above its base (clamped)."""
    s = min(max(z_m / tower.height_m, 0.0), 1.0) if tower.height_m > 0 else 0.0
    return tower.base_half_width_m + (tower.top_half_width_m - tower.base_half_width_m) * s


def tower_boxes(tower: config.TowerConfig, *, slabs: int = TOWER_SLABS) -> tuple[Box, ...]:
    """The tower as `slabs` stacked boxes, each with the larger half width of its height range."""
    px, py, pz = tower.position_m
    if tower.height_m <= 0.0:
        return ()
    edges = np.linspace(0.0, tower.height_m, slabs + 1)
    boxes = []
    for z0, z1 in itertools.pairwise(edges.tolist()):
        hw = max(tower_half_width_m(tower, z0), tower_half_width_m(tower, z1))
        boxes.append(Box((px, py, pz + 0.5 * (z0 + z1)), (hw, hw, 0.5 * (z1 - z0))))
    return tuple(boxes)


def platform_boxes(tower: config.TowerConfig) -> tuple[Box, ...]:
    """One thin box per walkway: top surface at the platform height, reaching `platform_overhang_m`
    beyond the tower faces at that height."""
    px, py, pz = tower.position_m
    boxes = []
    for h in tower.platform_heights_m:
        hw = tower_half_width_m(tower, h) + tower.platform_overhang_m
        boxes.append(Box((px, py, pz + h - 0.5 * PLATFORM_THICKNESS_M), (hw, hw, 0.5 * PLATFORM_THICKNESS_M)))
    return tuple(boxes)


def world_geometry(world: config.WorldConfig) -> WorldGeometry:
    """Boxes of the tower (slabs and walkways) and of the scenario's obstacles.

    Distractors are not obstacles (they are flat props on the ground for the detector).
    """
    boxes: list[Box] = []
    if world.tower is not None:
        boxes.extend(tower_boxes(world.tower))
        boxes.extend(platform_boxes(world.tower))
    boxes.extend(Box(o.center_m, o.half_size_m) for o in world.obstacles)
    return WorldGeometry(tuple(boxes))
