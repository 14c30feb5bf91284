"""Observation-covariance model (core.observation) and the formation cost (core.cost)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from dvnfc_cli import config
from dvnfc_cli.core import cost as C
from dvnfc_cli.core.observation import (
    fused_covariance,
    view_covariance_world,
    view_information_world,
    view_sigmas_m,
)
from dvnfc_cli.core.obstacles import Box, WorldGeometry, world_geometry
from dvnfc_cli.records import Intrinsics

CAM = config.CameraConfig()
F_PX = Intrinsics.from_vfov(CAM.width_px, CAM.height_px, CAM.vfov_deg).fy_px
NOISE = dict(
    f_px=F_PX,
    pixel_sigma_px=CAM.pixel_sigma_px,
    depth_sigma_a_m=CAM.depth_sigma_a_m,
    depth_sigma_b_per_m=CAM.depth_sigma_b_per_m,
)
X_H = np.array([0.0, 0.0, 1.0])


# ------------------------------------------------------------------------------ observation model
def test_view_covariance_closed_form() -> None:
    viewer = np.array([3.0, 4.0, 1.0])  # 5 m away horizontally
    Z = view_covariance_world(viewer, X_H, **NOISE)
    w, V = np.linalg.eigh(Z)
    s_perp = CAM.pixel_sigma_px * 5.0 / F_PX
    s_par = CAM.depth_sigma_a_m + CAM.depth_sigma_b_per_m * 25.0
    np.testing.assert_allclose(sorted(w), sorted([s_perp**2, s_perp**2, s_par**2]), rtol=1e-12)
    ray = (X_H - viewer) / 5.0
    k = int(np.argmin(np.abs(w - s_par**2)))
    assert abs(float(V[:, k] @ ray)) == pytest.approx(1.0)
    np.testing.assert_allclose(Z, Z.T)


def test_perpendicular_sigma_is_the_pinhole_backprojection_of_pixel_noise() -> None:
    K = Intrinsics.from_vfov(CAM.width_px, CAM.height_px, CAM.vfov_deg).matrix()
    d = 7.0
    Kinv = np.linalg.inv(K)
    # camera-frame Jacobian of p = d K^-1 [u, v, 1] w.r.t. the pixel, at the principal point
    J = np.column_stack([d * Kinv @ [1.0, 0.0, 0.0], d * Kinv @ [0.0, 1.0, 0.0]])
    cov_cam = CAM.pixel_sigma_px**2 * J @ J.T
    s_perp, _ = view_sigmas_m(d, **NOISE)
    assert cov_cam[0, 0] == pytest.approx(float(s_perp) ** 2)
    assert cov_cam[1, 1] == pytest.approx(float(s_perp) ** 2)


def test_view_model_is_vectorised_and_information_is_the_inverse() -> None:
    rng = np.random.default_rng(0)
    viewers = rng.uniform(-8, 8, size=(6, 3))
    Zs = view_covariance_world(viewers, X_H, **NOISE)
    Is = view_information_world(viewers, X_H, **NOISE)
    assert Zs.shape == (6, 3, 3)
    for i, v in enumerate(viewers):
        np.testing.assert_allclose(Zs[i], view_covariance_world(v, X_H, **NOISE))
        np.testing.assert_allclose(Is[i] @ Zs[i], np.eye(3), atol=1e-9)


def test_fused_covariance() -> None:
    Z = view_covariance_world(np.array([5.0, 0.0, 1.0]), X_H, **NOISE)
    np.testing.assert_allclose(fused_covariance([Z, Z]), Z / 2.0, rtol=1e-12)
    # two orthogonal horizontal views: each axis gets one depth and one pixel measurement
    Z2 = view_covariance_world(np.array([0.0, 5.0, 1.0]), X_H, **NOISE)
    s_perp, s_par = (float(s) for s in view_sigmas_m(5.0, **NOISE))
    both = 1.0 / (1.0 / s_perp**2 + 1.0 / s_par**2)
    np.testing.assert_allclose(np.diag(fused_covariance(np.stack([Z, Z2]))), [both, both, s_perp**2 / 2.0])


# ------------------------------------------------------------------------------ problems
def _problem(
    variant: config.Variant = config.Variant.DVNFC,
    *,
    r_prev: tuple[float, float, float] = (-4.0, 0.5, 3.0),
    mates: list[tuple[float, float, float]] | None = None,
    geometry: WorldGeometry | None = None,
    P: np.ndarray | None = None,
    **cfg_over: object,
) -> C.FormationProblem:
    mates = [(2.0, 4.0, 3.0), (2.5, -4.0, 2.5)] if mates is None else mates
    return C.FormationProblem(
        x_h_world_m=X_H,
        cov_h_m2=np.diag([0.04, 0.02, 0.03]) ** 2 if P is None else P,
        r_prev_world_m=np.array(r_prev),
        cov_r_m2=np.diag([0.05, 0.05, 0.08]) ** 2,
        teammates_p_world_m=np.array(mates, dtype=float).reshape(-1, 3),
        geometry=WorldGeometry(()) if geometry is None else geometry,
        camera=CAM,
        cfg=config.ControllerConfig(variant=variant, **cfg_over),  # type: ignore[arg-type]
        index=0,
        n_uavs=3,
    )


def test_paper_cost_equals_the_closed_form() -> None:
    pb = _problem(config.Variant.PAPER)
    r = np.array([-3.0, 2.0, 2.5])
    cfg = pb.cfg
    Zs = [view_covariance_world(m, X_H, **NOISE) for m in pb.teammates_p_world_m]
    O = fused_covariance([pb.cov_h_m2, *Zs, view_covariance_world(r, X_H, **NOISE)])
    expected = (
        cfg.lambda1 * (np.linalg.norm(r - pb.r_prev_world_m) + abs(np.linalg.norm(r - X_H) - cfg.standoff_m))
        + cfg.lambda2 * np.linalg.det(pb.cov_r_m2)
        + cfg.lambda3 * np.linalg.det(O)
    )
    assert C.cost(r, pb) == pytest.approx(float(expected), rel=1e-12)
    # the two determinants really are negligible (DESIGN 1.4): the cost is the distance terms
    assert cfg.lambda3 * np.linalg.det(O) < 1e-12


def test_paper_observation_term_alone_matches_numpy() -> None:
    """With l1 = l2 = 0 and l3 = 1 the cost is det(O_h(r)) itself, at any r."""
    pb = _problem(config.Variant.PAPER, lambda1=0.0, lambda2=0.0, lambda3=1.0)
    rng = np.random.default_rng(4)
    for r in rng.uniform(-6, 6, size=(20, 3)):
        Zs = [view_covariance_world(m, X_H, **NOISE) for m in pb.teammates_p_world_m]
        O = fused_covariance([pb.cov_h_m2, *Zs, view_covariance_world(r, X_H, **NOISE)])
        assert C.cost(r, pb) == pytest.approx(float(np.linalg.det(O)), rel=1e-9)


def _dvnfc_obs_only(**over: Any) -> C.FormationProblem:
    return _problem(
        lambda1=0.0, lambda2=0.0, safety_weight=0.0, height_weight=0.0, observation_weight=2.0, **over
    )


def test_dvnfc_observation_term_is_the_log_det_scaled_by_the_largest_contrast() -> None:
    """J(u) = w (log det O_s(u) - min) / C with every view at the standoff range, the prior made of
    the teammates' views only, and C = |log(sigma_depth^2 / sigma_lateral^2)| the log-anisotropy of
    one view at the standoff (a constant of the camera): the term fades as the team spreads."""
    pb = _dvnfc_obs_only()
    S = pb.cfg.standoff_m
    w = pb.cfg.observation_weight
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    mate_pts = [X_H + S * (m - X_H) / np.linalg.norm(m - X_H) for m in pb.teammates_p_world_m]
    prior = [view_covariance_world(m, X_H, **NOISE) for m in mate_pts]

    def logdet(u: np.ndarray, views: list[np.ndarray]) -> float:
        fused = fused_covariance([*views, view_covariance_world(X_H + S * u, X_H, **NOISE)])
        return float(np.linalg.slogdet(fused)[1])

    eig = np.linalg.eigvalsh(view_covariance_world(X_H + np.array([S, 0.0, 0.0]), X_H, **NOISE))
    contrast = abs(float(np.log(eig.max() / eig.min())))
    ld = np.array([logdet(u, prior) for u in dirs[:3000]])
    J = np.array([C.cost(X_H + S * u, pb) for u in dirs[:3000]])
    np.testing.assert_allclose(J - J.min(), w * (ld - ld.min()) / contrast, atol=2e-3 * w)
    # the cost depends on the direction only (range is the standoff term's business)
    u = dirs[0]
    assert C.cost(X_H + 3.0 * u, pb) == pytest.approx(C.cost(X_H + 9.0 * u, pb), rel=1e-12)
    all_J = C.costs(X_H + S * dirs, pb)
    assert all_J.min() >= -1e-12 and all_J.min() < 1e-3
    # the fused estimate's own covariance is not part of the prior (it holds this UAV's own view)
    other = _dvnfc_obs_only(P=np.diag([4.0, 0.01, 0.01]))
    assert C.cost(X_H + S * u, other) == pytest.approx(C.cost(X_H + S * u, pb), rel=1e-12)


def test_dvnfc_observation_prefers_views_across_the_teammates_rays() -> None:
    """With one teammate looking along +x, the best horizontal bearing is perpendicular to it."""
    pb = _dvnfc_obs_only(mates=[(-5.0, 0.0, 1.0)], P=np.eye(3))
    bearings = np.deg2rad(np.arange(0, 360, 5))
    J = [C.cost(X_H + 5.0 * np.array([math.cos(b), math.sin(b), 0.0]), pb) for b in bearings]
    best = np.rad2deg(bearings[int(np.argmin(J))]) % 180
    assert best == pytest.approx(90.0, abs=5.0)
    # a lone UAV with an isotropic prior has no preferred direction: the term is flat (zero)
    lone = _dvnfc_obs_only(mates=[], P=np.eye(3) * 0.01)
    assert max(C.cost(X_H + 5.0 * np.array([math.cos(b), math.sin(b), 0.3]), lone) for b in bearings) < 1e-9


TOWER = world_geometry(config.WorldConfig(tower=config.TowerConfig(position_m=(3.0, 0.0, 0.0))))
BOXES = WorldGeometry((*TOWER.boxes, Box((-2.0, 3.0, 1.0), (0.5, 0.5, 1.0))))


def _fd(pb: C.FormationProblem, r: np.ndarray, h: float = 1e-6) -> np.ndarray:
    return np.array([(C.cost(r + h * e, pb) - C.cost(r - h * e, pb)) / (2 * h) for e in np.eye(3)])


@pytest.mark.parametrize("variant", [config.Variant.DVNFC, config.Variant.PAPER])
def test_gradient_matches_finite_differences_at_random_points(variant: config.Variant) -> None:
    rng = np.random.default_rng(7)
    for _ in range(150):
        L = rng.normal(0, 0.1, (3, 3))
        mates = [tuple(m) for m in rng.normal(0, 4, (2, 3)) + np.array([0.0, 0.0, 3.0])]
        pb = _problem(
            variant,
            r_prev=tuple(rng.normal(0, 3, 3)),
            mates=mates,
            geometry=BOXES,
            P=L @ L.T + 1e-3 * np.eye(3),
        )
        r = rng.normal(0, 4, 3) + np.array([0.0, 0.0, 2.5])
        g = C.gradient(r, pb)
        np.testing.assert_allclose(g, _fd(pb, r), rtol=1e-5, atol=1e-5 * (1 + np.abs(g).max()))


def _terms_active(pb: C.FormationProblem, r: np.ndarray) -> dict[str, bool]:
    """Which safety terms change the cost at r (by switching each weight off)."""
    base = C.cost(r, pb)
    out = {}
    for name, over in [
        ("safety", dict(safety_weight=0.0)),
        ("los", dict(line_of_sight=False)),
    ]:
        other = dataclasses.replace(pb, cfg=dataclasses.replace(pb.cfg, **over))  # type: ignore[arg-type]
        out[name] = abs(C.cost(r, other) - base) > 1e-9
    return out


@pytest.mark.parametrize(
    ("what", "r", "mates"),
    [
        ("separation", (-3.0, 3.2, 2.4), [(-2.0, 4.0, 3.0)]),
        ("clearance", (-1.2, 3.3, 1.6), []),
        ("clearance inside", (-2.1, 3.2, 0.6), []),
        ("altitude", (-4.0, -1.0, 0.7), []),
        ("fov above", (-1.0, 0.5, 7.0), []),
        ("fov below", (-4.0, -1.0, 0.3), []),
        ("line of sight", (6.5, 0.4, 2.0), []),
    ],
)
def test_gradient_of_each_safety_term(what: str, r: tuple[float, float, float], mates: list) -> None:  # type: ignore[type-arg]
    pb = _problem(mates=mates, geometry=BOXES)
    rr = np.array(r)
    active = _terms_active(pb, rr)
    assert active["safety"], what
    if what == "line of sight":
        assert active["los"] and BOXES.segment_blocked(rr, X_H)
    g = C.gradient(rr, pb)
    np.testing.assert_allclose(g, _fd(pb, rr), rtol=1e-5, atol=1e-6 * (1 + np.abs(g).max()))


@pytest.mark.parametrize(
    ("offset", "sign"),
    [((-3.0, -0.3, 2.7), 1.0), ((-3.0, 0.2, -0.1), -1.0)],
    ids=["feet below the lower edge", "jacket top above the upper edge"],
)
def test_field_of_view_keeps_the_whole_body_in_the_image(
    offset: tuple[float, float, float], sign: float
) -> None:
    """The torso centre is inside the vertical field of view (minus the margin) but the body's
    lowest (highest) point is not: only the body-extent version of the term sees it, its
    gradient matches finite differences, and it pushes the UAV down (up) and away."""
    over: dict[str, Any] = dict(fov_body_below_m=0.0, fov_body_above_m=0.0)
    body = _problem(mates=[], geometry=WorldGeometry(()))
    torso = _problem(mates=[], geometry=WorldGeometry(()), **over)
    r = X_H + np.array(offset)
    h = float(np.hypot(*offset[:2]))
    dep_torso = math.degrees(math.atan2(offset[2], h))
    assert CAM.pitch_deg - CAM.vfov_deg / 2 + 5.0 < dep_torso < CAM.pitch_deg + CAM.vfov_deg / 2 - 5.0
    extra = C.cost(r, body) - C.cost(r, torso)  # the torso-only term is inactive: all of it is the body's
    assert extra > 1e-6
    g_term = C.gradient(r, body) - C.gradient(r, torso)
    np.testing.assert_allclose(C.gradient(r, body), _fd(body, r), rtol=1e-5, atol=1e-6)
    assert sign * g_term[2] > 0  # the cost rises going up (down)
    radial = (r - X_H)[:2] / h
    assert float(g_term[:2] @ radial) < 0  # and falls going away


def test_penalties_point_away_from_violations() -> None:
    pb = _problem(mates=[], geometry=BOXES)
    # below the minimum altitude, the cost falls going up
    assert C.gradient(np.array([-4.0, -1.0, 0.7]), pb)[2] < 0
    # right next to the obstacle box (x in [-2.5, -1.5]) on its +x side: pushed to +x
    assert C.gradient(np.array([-1.2, 3.0, 1.0]), pb)[0] < 0
    # behind the tower (x = 3): the line-of-sight term pushes sideways, out of the tower's shadow
    g = C.gradient(
        np.array([6.5, 0.4, 2.0]), _problem(mates=[], geometry=TOWER, lambda1=0.0, observation_weight=0.0)
    )
    assert g[1] < 0


def test_dvnfc_cost_is_non_negative() -> None:
    rng = np.random.default_rng(8)
    pb = _problem(geometry=BOXES)
    assert np.all(C.costs(rng.uniform(-8, 8, (500, 3)), pb) >= 0.0)


def test_rigid_offsets() -> None:
    cfg = config.ControllerConfig(variant=config.Variant.RIGID)
    offs = np.array([C.rigid_offset_m(cfg, i, 3) for i in range(3)])
    np.testing.assert_allclose(np.linalg.norm(offs, axis=1), cfg.standoff_m)
    np.testing.assert_allclose(offs[:, 2], cfg.preferred_height_m)
    angles = np.rad2deg(np.arctan2(offs[:, 1], offs[:, 0])) % 360
    np.testing.assert_allclose(angles, [180.0, 300.0, 60.0])
    given = config.ControllerConfig(
        variant=config.Variant.RIGID, rigid_offsets_m=((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))
    )
    np.testing.assert_array_equal(C.rigid_offset_m(given, 1, 3), [4.0, 5.0, 6.0])
    with pytest.raises(ValueError, match="rigid"):
        C.cost(np.zeros(3), _problem(config.Variant.RIGID))


def test_dvnfc_distance_terms_reduce_to_the_papers_with_zero_smoothing() -> None:
    """smoothness_scale_m = standoff_smoothing_m = 0 give back l1 (||r - r_prev|| + | ||r - x_h|| - S |)."""
    over: dict[str, Any] = dict(
        observation_weight=0.0,
        safety_weight=0.0,
        height_weight=0.0,
        smoothness_scale_m=0.0,
        standoff_smoothing_m=0.0,
    )
    pb = _problem(**over)
    paper = _problem(config.Variant.PAPER, lambda3=0.0)
    rng = np.random.default_rng(9)
    for r in rng.uniform(-6, 6, size=(20, 3)):
        assert C.cost(r, pb) == pytest.approx(C.cost(r, paper), rel=1e-12)
    # at the kinks themselves the zero subgradient is used, no division by zero
    assert np.all(np.isfinite(C.gradient(pb.r_prev_world_m, pb)))


def test_silent_teammates_keep_only_their_separation() -> None:
    """`viewers_p_world_m`: a teammate outside it no longer shapes the observation term but is
    still kept at the separation distance; None means every teammate views."""
    mates = [(2.0, 4.0, 3.0), (2.5, -4.0, 2.5)]
    both = _problem(mates=mates)
    same = dataclasses.replace(both, viewers_p_world_m=np.array(mates))
    rng = np.random.default_rng(8)
    for r in rng.uniform(-6, 6, size=(10, 3)):
        assert C.cost(r, same) == C.cost(r, both)
    # the second teammate fell silent: the observation term is the one of a team of the first
    # alone, wherever the separation term is zero
    silent = dataclasses.replace(both, viewers_p_world_m=np.array(mates[:1]))
    alone = _problem(mates=mates[:1])
    far = [r for r in rng.uniform(-6, 6, size=(200, 3)) if np.linalg.norm(r - np.array(mates[1])) > 3.0]
    assert len(far) > 50
    for r in far[:20]:
        assert C.cost(r, silent) == pytest.approx(C.cost(r, alone), rel=1e-12, abs=1e-12)
    assert any(abs(C.cost(r, silent) - C.cost(r, both)) > 1e-3 for r in far[:20])
    # ... and close to it the separation penalty is still there
    near = np.array(mates[1]) + np.array([0.5, 0.0, 0.0])
    assert C.cost(near, silent) > C.cost(near, alone) + 1.0
