"""World obstacle geometry (core.obstacles): signed distances, slab test, tower approximation."""

from __future__ import annotations

import numpy as np
import pytest

from dvnfc_cli import config
from dvnfc_cli.core.obstacles import (
    PLATFORM_THICKNESS_M,
    TOWER_SLABS,
    Box,
    WorldGeometry,
    tower_half_width_m,
    world_geometry,
)
from dvnfc_cli.errors import InputError

UNIT = Box((0.0, 0.0, 0.0), (1.0, 2.0, 0.5))


def _reference_distance(p: np.ndarray, boxes: list[Box]) -> float:
    """Closest point by clipping (outside) / nearest face (inside), box by box."""
    best = np.inf
    for b in boxes:
        c, h = np.array(b.center_m), np.array(b.half_size_m)
        lo, hi = c - h, c + h
        q = np.clip(p, lo, hi)
        d = float(np.linalg.norm(p - q)) if np.any(q != p) else -float(min(np.min(p - lo), np.min(hi - p)))
        best = min(best, d)
    return best


def test_box_validates_its_fields() -> None:
    b = Box([1, 2, 3], np.array([0.5, 0.5, 0.5]))  # type: ignore[arg-type]
    assert b.center_m == (1.0, 2.0, 3.0) and isinstance(b.half_size_m, tuple)
    with pytest.raises(InputError, match="half_size_m"):
        Box((0.0, 0.0, 0.0), (1.0, -1.0, 1.0))
    with pytest.raises(InputError, match="center_m"):
        Box((0.0, np.nan, 0.0), (1.0, 1.0, 1.0))


def test_distance_closed_forms() -> None:
    g = WorldGeometry((UNIT,))
    assert g.distance_m([3.0, 0.0, 0.0]) == pytest.approx(2.0)  # off a face
    assert g.distance_m([2.0, 3.0, 0.5]) == pytest.approx(np.sqrt(2.0))  # off an edge
    assert g.distance_m([2.0, 3.0, 1.5]) == pytest.approx(np.sqrt(3.0))  # off a corner
    assert g.distance_m([0.0, 0.0, 0.0]) == pytest.approx(-0.5)  # centre: nearest face is z
    assert g.distance_m([0.8, 0.0, 0.0]) == pytest.approx(-0.2)
    assert WorldGeometry(()).distance_m([0.0, 0.0, 0.0]) == np.inf


def test_vectorised_distance_matches_reference() -> None:
    rng = np.random.default_rng(1)
    boxes = [Box(tuple(rng.uniform(-3, 3, 3)), tuple(rng.uniform(0.1, 1.5, 3))) for _ in range(5)]
    g = WorldGeometry(tuple(boxes))
    pts = rng.uniform(-5, 5, size=(400, 3))
    ref = np.array([_reference_distance(p, boxes) for p in pts])
    np.testing.assert_allclose(g.distances_m(pts), ref, atol=1e-12)
    assert (ref < 0).any() and (ref > 0).any()


def test_segment_blocked_cases() -> None:
    g = WorldGeometry((UNIT,))
    assert g.segment_blocked([-3, 0, 0], [3, 0, 0])  # straight through
    assert not g.segment_blocked([-3, 0, 1.0], [3, 0, 1.0])  # above it
    assert not g.segment_blocked([-3, 0, 0.5], [3, 0, 0.5])  # grazing the top face
    assert g.segment_blocked([-3, 0, 0], [0.5, 0, 0])  # ends inside
    assert not g.segment_blocked([-3, 0, 0], [-1.5, 0, 0])  # stops short
    assert g.segment_blocked([0.2, 0.1, 0.1], [0.3, 0.2, 0.2])  # wholly inside
    assert g.segment_blocked([0.0, -5.0, 0.0], [0.0, 5.0, 0.0])  # parallel to two axes
    # shrinking the box by 0.3 m frees a ray that passes 0.2 m inside the top face
    assert g.segment_blocked([-3, 0, 0.3], [3, 0, 0.3])
    assert not g.segment_blocked([-3, 0, 0.3], [3, 0, 0.3], shrink_m=0.3)
    assert not WorldGeometry(()).segment_blocked([0, 0, 0], [1, 1, 1])


def test_segments_blocked_agrees_with_dense_sampling() -> None:
    rng = np.random.default_rng(2)
    boxes = [Box(tuple(rng.uniform(-2, 2, 3)), tuple(rng.uniform(0.2, 1.0, 3))) for _ in range(3)]
    g = WorldGeometry(tuple(boxes))
    a = rng.uniform(-4, 4, size=(300, 3))
    b = rng.uniform(-4, 4, size=(300, 3))
    t = np.linspace(0.0, 1.0, 4001)
    blocked = g.segments_blocked(a, b)
    blocked_small = g.segments_blocked(a, b, shrink_m=0.01)
    for i in range(len(a)):
        samples = a[i] + t[:, None] * (b[i] - a[i])
        sampled = bool(np.any(g.distances_m(samples) < 0.0))
        # sampling finds an inside point => the slab test does; a hit on the shrunk boxes => a
        # sample lies inside (chords of >= ~0.02 m are seen by 4000 samples)
        assert (not sampled) or blocked[i]
        assert (not blocked_small[i]) or sampled
    assert 20 < blocked.sum() < 280


def test_tower_is_covered_conservatively() -> None:
    tower = config.TowerConfig(position_m=(10.0, -2.0, 0.5), height_m=12.0, platform_heights_m=(6.0, 9.0))
    g = world_geometry(config.WorldConfig(tower=tower))
    assert len(g) == TOWER_SLABS + 2
    slabs = g.boxes[:TOWER_SLABS]
    # the slabs stack from the base to the top without gaps
    bottoms = sorted(b.center_m[2] - b.half_size_m[2] for b in slabs)
    tops = sorted(b.center_m[2] + b.half_size_m[2] for b in slabs)
    assert bottoms[0] == pytest.approx(0.5) and tops[-1] == pytest.approx(12.5)
    np.testing.assert_allclose(bottoms[1:], tops[:-1])
    # every point of the true tapering faces is inside or on the boxes
    rng = np.random.default_rng(0)
    z = rng.uniform(0.0, 12.0, 500)
    hw = np.array([tower_half_width_m(tower, float(zz)) for zz in z])
    s = rng.uniform(-1.0, 1.0, 500)
    face = np.stack([10.0 + hw, -2.0 + s * hw, 0.5 + z], axis=1)
    corner = np.stack([10.0 - hw, -2.0 - hw, 0.5 + z], axis=1)
    assert np.all(g.distances_m(face) <= 1e-12)
    assert np.all(g.distances_m(corner) <= 1e-12)
    # ... and not oversized: a box overshoots the true face by at most one slab's taper
    bare = world_geometry(
        config.WorldConfig(tower=config.TowerConfig(position_m=(10.0, -2.0, 0.5), platform_heights_m=()))
    )
    assert len(bare) == TOWER_SLABS
    taper = (tower.base_half_width_m - tower.top_half_width_m) / TOWER_SLABS
    outside = np.stack([10.0 + hw + taper + 0.01, -2.0 + s * hw, 0.5 + z], axis=1)
    assert np.all(bare.distances_m(outside) > 0.0)
    assert np.all(bare.distances_m(outside) <= taper + 0.01 + 1e-12)


def test_platforms_and_obstacles() -> None:
    tower = config.TowerConfig(
        position_m=(0.0, 0.0, 0.0), height_m=10.0, base_half_width_m=2.0, top_half_width_m=1.0
    )
    obstacle = config.BoxConfig((5.0, 5.0, 1.0), (0.5, 0.5, 1.0))
    g = world_geometry(config.WorldConfig(tower=tower, obstacles=(obstacle,)))
    platform = g.boxes[TOWER_SLABS]
    assert platform.center_m[2] + platform.half_size_m[2] == pytest.approx(6.0)  # walkway surface
    assert 2 * platform.half_size_m[2] == pytest.approx(PLATFORM_THICKNESS_M)
    assert platform.half_size_m[0] == pytest.approx(2.0 - 0.6 + 1.0)  # half width at 6 m + overhang
    assert g.boxes[-1] == Box((5.0, 5.0, 1.0), (0.5, 0.5, 1.0))
    # a worker standing on the walkway's overhang is on top of it, 1.9 m from the tower axis
    assert g.distance_m([1.9, 0.0, 6.0]) == pytest.approx(0.0, abs=1e-12)
    # distractors are not obstacles; no tower gives only the obstacle boxes
    only = world_geometry(config.WorldConfig(obstacles=(obstacle,)))
    assert len(only) == 1
    assert len(world_geometry(config.WorldConfig())) == 0
