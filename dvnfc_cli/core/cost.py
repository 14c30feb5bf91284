"""The formation cost J(r) of one UAV (paper eq. 5, DESIGN 1.4) and its analytic gradient.

Decision variable: the UAV's desired position r (world, m). Variants (`config.Variant`):

PAPER, the paper's three terms with the standoff distance and nothing else:
    J = l1 (||r - r_prev|| + | ||r - x_h|| - standoff |) + l2 det(R_h) + l3 det(O_h(r)),
    O_h(r) = (O_prior^-1 + Z(r)^-1)^-1,  O_prior^-1 = P^-1 + sum_j Z(p_j)^-1,
with P the worker estimate's position covariance, p_j the teammates' positions and Z the
observation-covariance model of `core.observation` at the true range.

DVNFC (default): the paper's terms made usable by a sign-based optimiser, plus safety terms:
    l1 (hub_s(||r - r_prev||) + hub_t(||r - x_h|| - standoff)) + l2 det(R_h)
    + w_obs * (log det O_s(u) - min_u' log det O_s(u')) / span_u(log det O_s)     (in [0, w_obs])
    + safety_weight * sum(violation^2)  (separation, clearance, altitude, field of view, line of sight)
    + height_weight * (z - z_h - preferred_height)^2
with hub_c(e) = sqrt(e^2 + c^2) - c (pseudo-Huber). Each change is deliberate:
- hub_s (scale `smoothness_scale_m`): the plain norm has a constant slope l1 = 0.5 at r_prev, a
  dead zone that no bearing preference overcomes: the formation would freeze where it starts.
- hub_t (scale `standoff_smoothing_m`): per-coordinate sign steps oscillate across a V-shaped
  kink and stall along the standoff sphere instead of sliding around it.
- observation term: O_s(u) is the fused covariance O_h with every view (this UAV's from the
  direction u of r, the teammates' from theirs) evaluated at the standoff range, so it only
  chooses viewing directions (with the true range, log det O_h -> -inf as r -> x_h and pulls
  the UAV into the worker against the standoff slope). It is normalised by its exact range
  over all directions (q = u^T M u sweeps the eigenvalues of M), so `observation_weight` is the
  cost between this UAV's best and worst viewing direction: the raw log-det varies by only
  ~0.02 over +-60 degrees of bearing with the default camera noise, which no other term would
  notice. The range is floored at `_OBS_SPAN_FLOOR` of one view's log-anisotropy, so a nearly
  isotropic team information (a lone UAV) is not amplified into a preference.
- penalties are quadratic in the violation (metres; the field-of-view violation is the angle
  times the standoff, for the worker's whole body: its lowest point, `fov_body_below_m` under
  the torso centre, inside the image's lower edge, its highest, `fov_body_above_m` over it,
  inside the upper edge) and start `safety_buffer_m` before the separation, clearance and altitude
  limits, so a UAV pushed against a limit by the other terms still honours it.
- line of sight: the squared length of the ray r -> x_h (without its last `los_trim_m`) inside
  each box grown by `los_margin_m`.

RIGID has no cost: `rigid_offset_m` gives the fixed offset from the estimate.

The evaluation is scalar code on floats with precomputed constants (on 3-vectors that is
several times faster than numpy, whose per-call overhead is ~0.5 us, and an optimiser step
needs the cost and the gradient 200 times); the DVNFC cost and the distance terms are compiled
kernels (`core.jit`), the same floating-point operations in the same order as the Python they
were written in (a run's log is byte for byte the same either way).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dvnfc_cli import config
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.core.observation import MIN_RANGE_M
from dvnfc_cli.core.obstacles import WorldGeometry
from dvnfc_cli.records import FloatArray

_TINY = 1e-12
_OBS_SPAN_FLOOR = 0.05
"""DVNFC: the observation term is normalised by its range over viewing directions, but by no less
than this fraction of one view's log-anisotropy log(s_par^2 / s_perp^2) (no amplified noise when
the team's information is nearly isotropic)."""


def focal_length_px(camera: config.CameraConfig) -> float:
    """Focal length in pixels of the square-pixel camera (from the vertical field of view)."""
    return 0.5 * camera.height_px / math.tan(math.radians(camera.vfov_deg) / 2.0)


def rigid_offset_m(cfg: config.ControllerConfig, index: int, n_uavs: int) -> FloatArray:
    """RIGID variant: the offset of UAV `index` from the estimate.

    `cfg.rigid_offsets_m[index]` when given, else evenly spaced on the standoff sphere's circle
    at `preferred_height_m` above the worker, at angle 2 pi index / n + pi.
    """
    if cfg.rigid_offsets_m:
        return np.array(cfg.rigid_offsets_m[index % len(cfg.rigid_offsets_m)], dtype=float)
    h = min(cfg.preferred_height_m, cfg.standoff_m)
    radius = math.sqrt(max(cfg.standoff_m**2 - h**2, 0.0))
    angle = 2.0 * math.pi * index / max(n_uavs, 1) + math.pi
    return np.array([radius * math.cos(angle), radius * math.sin(angle), h])


def _info_inverse(cov: FloatArray) -> FloatArray:
    """Information of the estimate covariance; zero (no prior) when it is not positive definite."""
    c = 0.5 * (cov + cov.T)
    try:
        np.linalg.cholesky(c)
        info = np.asarray(np.linalg.inv(c), dtype=float)
    except np.linalg.LinAlgError:
        return np.zeros((3, 3))
    if not np.all(np.isfinite(info)):
        return np.zeros((3, 3))
    return info


def _sym6(m: FloatArray) -> tuple[float, float, float, float, float, float]:
    return float(m[0, 0]), float(m[1, 1]), float(m[2, 2]), float(m[0, 1]), float(m[0, 2]), float(m[1, 2])


def _adjugate(m: FloatArray) -> FloatArray:
    a, b, c = m[0]
    d, e, f = m[1]
    g, h, i = m[2]
    return np.array(
        [
            [e * i - f * h, c * h - b * i, b * f - c * e],
            [f * g - d * i, a * i - c * g, c * d - a * f],
            [d * h - e * g, b * g - a * h, a * e - b * d],
        ]
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class FormationProblem:
    """Everything the cost of one UAV needs at one controller step."""

    x_h_world_m: FloatArray
    """Worker estimate position (3,)."""
    cov_h_m2: FloatArray
    """3x3 covariance of the worker estimate position (P)."""
    r_prev_world_m: FloatArray
    """Previous desired position of this UAV (3,)."""
    cov_r_m2: FloatArray
    """3x3 covariance of this UAV's own odometry position (R_h)."""
    teammates_p_world_m: FloatArray
    """(k, 3) teammates' positions (separation)."""
    viewers_p_world_m: FloatArray | None = None
    """(k', 3) positions of the teammates whose views enter the observation term (prior);
    None: every teammate's."""
    geometry: WorldGeometry
    camera: config.CameraConfig
    cfg: config.ControllerConfig
    index: int = 0
    n_uavs: int = 1

    @property
    def f_px(self) -> float:
        return focal_length_px(self.camera)

    @cached_property
    def _pre(self) -> _Precomputed:
        return _Precomputed(self)


class _Precomputed:
    """Constants of one problem as Python floats, and the scalar evaluator."""

    def __init__(self, pb: FormationProblem) -> None:
        cfg, cam = pb.cfg, pb.camera
        self.variant = cfg.variant
        x = np.asarray(pb.x_h_world_m, dtype=float).reshape(3)
        self.x = (float(x[0]), float(x[1]), float(x[2]))
        rp = np.asarray(pb.r_prev_world_m, dtype=float).reshape(3)
        self.rp = (float(rp[0]), float(rp[1]), float(rp[2]))
        mates = np.asarray(pb.teammates_p_world_m, dtype=float).reshape(-1, 3)
        self.mates = [(float(m[0]), float(m[1]), float(m[2])) for m in mates]
        self.l1 = float(cfg.lambda1)
        self.standoff = float(cfg.standoff_m)
        self.const = float(cfg.lambda2) * float(np.linalg.det(np.asarray(pb.cov_r_m2, dtype=float)))
        f = focal_length_px(cam)
        self.f2_sig2 = f * f / (cam.pixel_sigma_px**2)  # alpha = f^2 / (sigma^2 d^2)
        self.da, self.db = float(cam.depth_sigma_a_m), float(cam.depth_sigma_b_per_m)

        dvnfc = cfg.variant == config.Variant.DVNFC
        # dvnfc: the prior is the teammates' views only (DESIGN 1.4). The fused estimate's own
        # covariance holds this UAV's past view too, and planning against it makes every UAV
        # slide sideways off its own ray for ever: the formation spins round the worker.
        A = np.zeros((3, 3)) if dvnfc else _info_inverse(np.asarray(pb.cov_h_m2, dtype=float).reshape(3, 3))
        viewers = mates
        if pb.viewers_p_world_m is not None:
            viewers = np.asarray(pb.viewers_p_world_m, dtype=float).reshape(-1, 3)
        for m in viewers:
            v = x - m
            d = max(float(np.linalg.norm(v)), MIN_RANGE_M)
            u = v / d if float(np.linalg.norm(v)) > 0 else np.array([1.0, 0.0, 0.0])
            alpha, beta = self._alpha_beta(self.standoff if dvnfc else d)
            A += alpha * np.eye(3) + beta * np.outer(u, u)

        if dvnfc:
            alpha, beta = self._alpha_beta(self.standoff)
            self.beta = beta
            M = np.asarray(np.linalg.inv(A + alpha * np.eye(3)), dtype=float)
            self.M = _sym6(M)
            # As u sweeps the unit sphere, q = u^T M u sweeps [lambda_min(M), lambda_max(M)]: the
            # term's exact range over viewing directions.
            lam = np.linalg.eigvalsh(0.5 * (M + M.T))
            logs = np.log(np.maximum(1.0 + beta * lam[[0, -1]], _TINY))
            self.obs_best = float(logs.max())
            # Scaled by the largest contrast any view can have (a lone teammate looking along the
            # same ray vs across it), a constant of the camera: the term fades as the team
            # spreads, instead of pushing at full weight toward whatever direction is marginally best.
            contrast = abs(math.log(max(alpha + beta, _TINY) / alpha))
            self.obs_scale = float(cfg.observation_weight) / max(contrast, _TINY)
            self.smooth_s = float(cfg.smoothness_scale_m)
            self.standoff_s = float(cfg.standoff_smoothing_m)
            sw = float(cfg.safety_weight)
            self.sw = sw
            buffer = float(cfg.safety_buffer_m)
            self.min_sep = float(cfg.min_separation_m) + buffer
            self.min_clear = float(cfg.min_clearance_m) + buffer
            self.min_alt = float(cfg.min_altitude_m) + buffer
            half_fov = math.radians(cam.vfov_deg) / 2.0
            pitch = math.radians(cam.pitch_deg)
            margin = math.radians(cfg.fov_margin_deg)
            self.dep_min = pitch - half_fov + margin
            self.dep_max = pitch + half_fov - margin
            self.boxes = pb.geometry.box_rows
            self.los = bool(cfg.line_of_sight) and len(self.boxes) > 0
            lm = float(cfg.los_margin_m)
            self.los_boxes = _merged_extents(self.boxes, lm) if self.los else ()
            self.los_trim = float(cfg.los_trim_m)
            self.hw = float(cfg.height_weight)
            self.z_pref = self.x[2] + float(cfg.preferred_height_m)
            self.kernel_args = (
                (
                    *self.x,
                    *self.rp,
                    self.l1,
                    self.standoff,
                    self.smooth_s,
                    self.standoff_s,
                    self.const,
                    *self.M,
                    self.beta,
                    self.obs_best,
                    self.obs_scale,
                    self.sw,
                    self.min_sep,
                    self.min_clear,
                    self.min_alt,
                    # the field-of-view checks: height offset of the body point from the torso
                    # centre and the bound on its depression angle, lowest point then highest
                    float(cfg.fov_body_below_m),
                    self.dep_max,
                    -float(cfg.fov_body_above_m),
                    self.dep_min,
                    1.0 if self.los else 0.0,
                    self.los_trim,
                    self.hw,
                    self.z_pref,
                ),
                np.array(self.mates, dtype=float).reshape(-1, 3),
                np.array(self.boxes, dtype=float).reshape(-1, 6),
                np.array(self.los_boxes, dtype=float).reshape(-1, 12),
            )
            """(constants, teammates k x 3, boxes n x 6, line-of-sight boxes m x 12) for `eval_dvnfc`."""
        else:
            self.l3 = float(cfg.lambda3)
            self.A = _sym6(A)
            self.adjA = _sym6(_adjugate(A))
            self.trA = float(np.trace(A))
            adj = _adjugate(A)
            self.c2A = float(np.trace(adj))
            self.detA = float(np.linalg.det(A))

    def _alpha_beta(self, d: float) -> tuple[float, float]:
        """Information of one view at range d: alpha (I - uu^T) ... written alpha I + beta uu^T."""
        d = max(d, MIN_RANGE_M)
        alpha = self.f2_sig2 / (d * d)
        s_par = self.da + self.db * d * d
        return alpha, 1.0 / (s_par * s_par) - alpha

    # ------------------------------------------------------------------------------------
    def evaluate(self, r0: float, r1: float, r2: float, want_grad: bool) -> tuple[float, float, float, float]:
        if self.variant == config.Variant.DVNFC:
            return eval_dvnfc(*self.kernel_args, r0, r1, r2, want_grad)
        return self._eval_paper(r0, r1, r2, want_grad)

    def _distance_terms(
        self, r0: float, r1: float, r2: float, huber: bool
    ) -> tuple[float, float, float, float, float, float, float, float]:
        """Smoothness + standoff terms; also returns v = r - x, d (shared with other terms)."""
        smooth_s, standoff_s = (self.smooth_s, self.standoff_s) if huber else (0.0, 0.0)
        return _distance_terms(
            r0, r1, r2, *self.rp, *self.x, self.l1, self.standoff, smooth_s, standoff_s, huber
        )

    def _eval_paper(
        self, r0: float, r1: float, r2: float, want_grad: bool
    ) -> tuple[float, float, float, float]:
        J, g0, g1, g2, v0, v1, v2, d = self._distance_terms(r0, r1, r2, huber=False)
        J += self.const
        # det(O_h) = 1 / N,  N = det(A + alpha I + beta u u^T) = det(B) + beta u^T adj(B) u, B = A + alpha I
        dd = max(d, MIN_RANGE_M)
        if d > 0.0:
            u0, u1, u2 = -v0 / d, -v1 / d, -v2 / d  # viewing direction r -> x (sign is irrelevant)
        else:
            u0, u1, u2 = 1.0, 0.0, 0.0
        alpha = self.f2_sig2 / (dd * dd)
        s_par = self.da + self.db * dd * dd
        beta = 1.0 / (s_par * s_par) - alpha
        a00, a11, a22, a01, a02, a12 = self.A
        Au0 = a00 * u0 + a01 * u1 + a02 * u2
        Au1 = a01 * u0 + a11 * u1 + a12 * u2
        Au2 = a02 * u0 + a12 * u1 + a22 * u2
        qa = u0 * Au0 + u1 * Au1 + u2 * Au2
        j00, j11, j22, j01, j02, j12 = self.adjA
        Ju0 = j00 * u0 + j01 * u1 + j02 * u2
        Ju1 = j01 * u0 + j11 * u1 + j12 * u2
        Ju2 = j02 * u0 + j12 * u1 + j22 * u2
        qj = u0 * Ju0 + u1 * Ju1 + u2 * Ju2
        t, c2, D = self.trA, self.c2A, self.detA
        quad = alpha * alpha + alpha * (t - qa) + qj  # u^T adj(B) u
        N = alpha**3 + t * alpha * alpha + c2 * alpha + D + beta * quad
        J += self.l3 / N
        if not want_grad or d <= MIN_RANGE_M:
            return J, g0, g1, g2
        dN_dalpha = 3.0 * alpha * alpha + 2.0 * t * alpha + c2 + beta * (2.0 * alpha + t - qa)
        dN_dbeta = quad
        dalpha = -2.0 * alpha / d
        dbeta = -4.0 * self.db * d / (s_par**3) - dalpha
        radial = dN_dalpha * dalpha + dN_dbeta * dbeta  # dN/dd
        # grad_r of u^T S u for u = (x - r)/d: -2 (S u - (u^T S u) u) / d
        ka = -beta * alpha  # dN/dqa
        kj = beta  # dN/dqj
        c = -2.0 / d
        n0 = ka * c * (Au0 - qa * u0) + kj * c * (Ju0 - qj * u0)
        n1 = ka * c * (Au1 - qa * u1) + kj * c * (Ju1 - qj * u1)
        n2 = ka * c * (Au2 - qa * u2) + kj * c * (Ju2 - qj * u2)
        # grad d = (r - x)/d = -u
        n0 -= radial * u0
        n1 -= radial * u1
        n2 -= radial * u2
        k = -self.l3 / (N * N)
        return J, g0 + k * n0, g1 + k * n1, g2 + k * n2


@kernel
def _distance_terms(
    r0: float,
    r1: float,
    r2: float,
    rp0: float,
    rp1: float,
    rp2: float,
    x0: float,
    x1: float,
    x2: float,
    l1: float,
    standoff: float,
    smooth_s: float,
    standoff_s: float,
    huber: bool,
) -> tuple[float, float, float, float, float, float, float, float]:
    """Smoothness + standoff terms (Huber-smoothed with the scales, or plain norms); also returns
    v = r - x and d = |v| (shared with other terms): (J, g0, g1, g2, v0, v1, v2, d)."""
    e0, e1, e2 = r0 - rp0, r1 - rp1, r2 - rp2
    ne2 = e0 * e0 + e1 * e1 + e2 * e2
    if huber:
        s = smooth_s
        root = math.sqrt(ne2 + s * s)
        J = l1 * (root - s)
        k = l1 / root if root > 0.0 else 0.0
    else:
        ne = math.sqrt(ne2)
        J = l1 * ne
        k = l1 / ne if ne > 0.0 else 0.0
    g0, g1, g2 = k * e0, k * e1, k * e2
    v0, v1, v2 = r0 - x0, r1 - x1, r2 - x2
    d = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    dev = d - standoff
    if huber:
        s = standoff_s
        root = math.sqrt(dev * dev + s * s)
        J += l1 * (root - s)
        k = l1 * dev / root / d if d > 0.0 and root > 0.0 else 0.0
    else:
        J += l1 * abs(dev)
        k = (l1 if dev > 0.0 else -l1) / d if d > 0.0 and dev != 0.0 else 0.0
    g0 += k * v0
    g1 += k * v1
    g2 += k * v2
    return J, g0, g1, g2, v0, v1, v2, d


@kernel
def eval_dvnfc(
    c: tuple[float, ...],
    mates: FloatArray,
    boxes: FloatArray,
    los_boxes: FloatArray,
    r0: float,
    r1: float,
    r2: float,
    want_grad: bool,
) -> tuple[float, float, float, float]:
    """The DVNFC cost and its gradient at r; `c` and the arrays are `_Precomputed.kernel_args`."""
    (
        x0,
        x1,
        x2,
        rp0,
        rp1,
        rp2,
        l1,
        standoff,
        smooth_s,
        standoff_s,
        const,
        m00,
        m11,
        m22,
        m01,
        m02,
        m12,
        beta,
        obs_best,
        obs_scale,
        sw,
        ms,
        mc,
        min_alt,
        below_dz,
        below_bound,
        above_dz,
        above_bound,
        los,
        los_trim,
        hw,
        z_pref,
    ) = c
    J, g0, g1, g2, v0, v1, v2, d = _distance_terms(
        r0, r1, r2, rp0, rp1, rp2, x0, x1, x2, l1, standoff, smooth_s, standoff_s, True
    )
    J += const
    # --- observation: w * (const - log(1 + beta u^T M u)), u the viewing direction
    if d > 0.0:
        u0, u1, u2 = v0 / d, v1 / d, v2 / d  # here u = (r - x)/d; u u^T is the same
    else:
        u0, u1, u2 = 1.0, 0.0, 0.0
    Mu0 = m00 * u0 + m01 * u1 + m02 * u2
    Mu1 = m01 * u0 + m11 * u1 + m12 * u2
    Mu2 = m02 * u0 + m12 * u1 + m22 * u2
    q = u0 * Mu0 + u1 * Mu1 + u2 * Mu2
    one_bq = 1.0 + beta * q
    J += obs_scale * (obs_best - math.log(one_bq))
    if want_grad and d > 0.0:
        # grad_r q = 2 (M u - q u) / d for u = (r - x)/d
        k = -obs_scale * beta / one_bq * 2.0 / d
        g0 += k * (Mu0 - q * u0)
        g1 += k * (Mu1 - q * u1)
        g2 += k * (Mu2 - q * u2)
    # --- separation from teammates
    for i in range(mates.shape[0]):
        w0, w1, w2 = r0 - mates[i, 0], r1 - mates[i, 1], r2 - mates[i, 2]
        sep2 = w0 * w0 + w1 * w1 + w2 * w2
        if sep2 < ms * ms:
            sep = math.sqrt(sep2)
            viol = ms - sep
            J += sw * viol * viol
            if sep > 0.0:
                k = -2.0 * sw * viol / sep
                g0 += k * w0
                g1 += k * w1
                g2 += k * w2
    # --- clearance from the world boxes (signed distance to the nearest box)
    best = mc
    b0 = b1 = b2 = 0.0
    for i in range(boxes.shape[0]):
        cx, cy, cz, hx, hy, hz = boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3], boxes[i, 4], boxes[i, 5]
        ax = r0 - cx
        qx = abs(ax) - hx
        if qx >= best:
            continue
        ay = r1 - cy
        qy = abs(ay) - hy
        if qy >= best:
            continue
        az = r2 - cz
        qz = abs(az) - hz
        if qz >= best:
            continue
        if qx > 0.0 or qy > 0.0 or qz > 0.0:
            ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
            sd = math.sqrt(ox * ox + oy * oy + oz * oz)
            if sd >= best:
                continue
            best = sd
            b0 = math.copysign(ox / sd, ax)
            b1 = math.copysign(oy / sd, ay)
            b2 = math.copysign(oz / sd, az)
        else:
            inside = max(qx, qy, qz)
            if inside >= best:
                continue
            best = inside
            if best == qx:
                b0, b1, b2 = math.copysign(1.0, ax), 0.0, 0.0
            elif best == qy:
                b0, b1, b2 = 0.0, math.copysign(1.0, ay), 0.0
            else:
                b0, b1, b2 = 0.0, 0.0, math.copysign(1.0, az)
    if best < mc:
        viol = mc - best
        J += sw * viol * viol
        k = -2.0 * sw * viol
        g0 += k * b0
        g1 += k * b1
        g2 += k * b2
    # --- minimum altitude
    if r2 < min_alt:
        viol = min_alt - r2
        J += sw * viol * viol
        g2 -= 2.0 * sw * viol
    # --- the worker's body inside the vertical field of view: the depression angle of its
    # lowest point below the image's lower edge, of its highest above the upper edge (a body
    # cut by the image edge moves the blob's centroid off the torso)
    h = math.sqrt(v0 * v0 + v1 * v1)
    for check in range(2):
        below = check == 0
        dz, bound = (below_dz, below_bound) if below else (above_dz, above_bound)
        w2 = v2 + dz  # height of the UAV above that point of the body
        dep = math.atan2(w2, h)
        if (dep > bound) if below else (dep < bound):
            s = standoff
            viol = s * (dep - bound)  # signed
            J += sw * viol * viol
            dw2 = h * h + w2 * w2
            if want_grad and dw2 > 0.0:
                if h > _TINY:
                    k = -w2 / (h * dw2)
                    dd0, dd1 = k * v0, k * v1
                else:
                    dd0 = dd1 = 0.0
                dd2 = h / dw2
                k = 2.0 * sw * viol * s
                g0 += k * dd0
                g1 += k * dd1
                g2 += k * dd2
    # --- line of sight from r to the worker past the (grown) boxes: depth of the blocked part
    if los > 0.0 and d > los_trim:
        t_end = 1.0 - los_trim / d
        s0, s1, s2 = -v0, -v1, -v2  # segment direction r -> x
        # bounding box of the tested part of the ray, for a cheap reject per box
        e0, e1, e2 = r0 + t_end * s0, r1 + t_end * s1, r2 + t_end * s2
        mn0, mx0 = (r0, e0) if r0 < e0 else (e0, r0)
        mn1, mx1 = (r1, e1) if r1 < e1 else (e1, r1)
        mn2, mx2 = (r2, e2) if r2 < e2 else (e2, r2)
        for i in range(los_boxes.shape[0]):
            box = los_boxes[i]
            if (
                mx0 <= box[0]
                or mn0 >= box[1]
                or mx1 <= box[2]
                or mn1 >= box[3]
                or mx2 <= box[4]
                or mn2 >= box[5]
            ):
                continue
            depth, c0, c1, c2 = _ray_depth(r0, r1, r2, s0, s1, s2, x0, x1, x2, t_end, box, want_grad)
            if depth <= 0.0:
                continue
            J += sw * depth * depth
            k = 2.0 * sw * depth
            g0 += k * c0
            g1 += k * c1
            g2 += k * c2
    # --- preferred height above the worker
    dz = r2 - z_pref
    J += hw * dz * dz
    g2 += 2.0 * hw * dz
    return J, g0, g1, g2


_MERGE_FRACTION = 0.5
_ALONG_RAY = 0.7
"""A box face across an axis whose direction cosine with the ray exceeds this is not a way out."""
_GROUND_Z_M = 0.0
"""A grown box whose bottom is at or below this stands on the ground: no way out underneath."""
_Box6 = tuple[float, float, float, float, float, float]
_LosBox = tuple[float, float, float, float, float, float, float, float, float, float, float, float]


@functools.lru_cache(maxsize=64)
def _merged_extents(rows: tuple[_Box6, ...], margin_m: float) -> tuple[_LosBox, ...]:
    """Each box (centre, half size) grown by `margin_m`, as (lo0, hi0, lo1, hi1, lo2, hi2), followed
    by its merged extents: along axis i, a box
    whose interval touches this one's and whose cross-section (the other two axes) shares at least
    `_MERGE_FRACTION` of this one's continues it (transitively). The tower's stacked slabs thereby
    form one column from the ground to the top: sliding the ray up or down into the next slab does
    not count as clearing the tower, only sliding it sideways (or over the top) does; a walkway,
    much wider than the slabs, keeps its own thin vertical extent (the ray clears it above or below).
    """
    boxes = [
        (
            cx - hx - margin_m,
            cx + hx + margin_m,
            cy - hy - margin_m,
            cy + hy + margin_m,
            cz - hz - margin_m,
            cz + hz + margin_m,
        )
        for cx, cy, cz, hx, hy, hz in rows
    ]
    tol = 1e-9
    out = []
    for k, bk in enumerate(boxes):
        ext = list(bk)
        for axis in range(3):
            a1, a2 = (a for a in range(3) if a != axis)
            own = (bk[2 * a1 + 1] - bk[2 * a1]) * (bk[2 * a2 + 1] - bk[2 * a2])
            partners = []
            for j, bj in enumerate(boxes):
                if j == k:
                    continue
                o1 = min(bj[2 * a1 + 1], bk[2 * a1 + 1]) - max(bj[2 * a1], bk[2 * a1])
                o2 = min(bj[2 * a2 + 1], bk[2 * a2 + 1]) - max(bj[2 * a2], bk[2 * a2])
                if o1 > 0.0 and o2 > 0.0 and o1 * o2 >= _MERGE_FRACTION * own:
                    partners.append((bj[2 * axis], bj[2 * axis + 1]))
            changed = True
            while changed:
                changed = False
                for lo, hi in partners:
                    touches = lo <= ext[2 * axis + 1] + tol and hi >= ext[2 * axis] - tol
                    if touches and (lo < ext[2 * axis] or hi > ext[2 * axis + 1]):
                        ext[2 * axis] = min(ext[2 * axis], lo)
                        ext[2 * axis + 1] = max(ext[2 * axis + 1], hi)
                        changed = True
        out.append((*bk, ext[0], ext[1], ext[2], ext[3], ext[4], ext[5]))
    return tuple(out)


@kernel
def _ray_depth(
    r0: float,
    r1: float,
    r2: float,
    s0: float,
    s1: float,
    s2: float,
    x0: float,
    x1: float,
    x2: float,
    t_end: float,
    box: FloatArray,
    want_grad: bool,
) -> tuple[float, float, float, float]:
    """How deep the ray p(t) = r + t s, t in [0, t_end], runs inside a box: the depth of the
    midpoint of its chord through the box (0 when it misses) inside the box's merged extents (see
    `_merged_extents`), and its gradient with respect to r (s = x - r, t_end = 1 - trim/||s||).

    Unlike the chord length, the depth decreases as the ray slides sideways out of the box, so the
    gradient points out of the occlusion even when the ray crosses the box end to end."""
    t_in, t_out = 0.0, t_end
    a_in = -1  # -1: t_in = 0
    a_out = -1  # -1: t_out = t_end
    b_in = b_out = 0.0
    lo0, hi0, lo1, hi1, lo2, hi2 = box[0], box[1], box[2], box[3], box[4], box[5]
    elo0, ehi0, elo1, ehi1, elo2, ehi2 = box[6], box[7], box[8], box[9], box[10], box[11]
    for axis, o, sv, lo, hi in ((0, r0, s0, lo0, hi0), (1, r1, s1, lo1, hi1), (2, r2, s2, lo2, hi2)):
        if -_TINY < sv < _TINY:
            if o <= lo or o >= hi:
                return 0.0, 0.0, 0.0, 0.0
            continue
        if sv > 0.0:
            near, nb, far, fb = (lo - o) / sv, lo, (hi - o) / sv, hi
        else:
            near, nb, far, fb = (hi - o) / sv, hi, (lo - o) / sv, lo
        if near > t_in:
            t_in, a_in, b_in = near, axis, nb
        if far < t_out:
            t_out, a_out, b_out = far, axis, fb
        if t_out <= t_in:
            return 0.0, 0.0, 0.0, 0.0
    t_mid = 0.5 * (t_in + t_out)
    # inside depth of the midpoint within the merged extents, active axis and side
    # Faces the ray can slide out through: not across an axis the ray runs along (moving the
    # chord's midpoint along the ray clears nothing), and not down through a box standing on the
    # ground (the ray cannot pass under the tower).
    s_norm = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    best = math.inf
    axis_a = 0
    sign_a = 0.0  # depth = sign_a * p_a + const
    for pass_ in (0, 1):
        for axis, o, sv, lo, hi in (
            (0, r0, s0, elo0, ehi0),
            (1, r1, s1, elo1, ehi1),
            (2, r2, s2, elo2, ehi2),
        ):
            if pass_ == 0 and abs(sv) > _ALONG_RAY * s_norm:
                continue
            pa = o + t_mid * sv
            if pa - lo < best and not (axis == 2 and lo <= _GROUND_Z_M):
                best, axis_a, sign_a = pa - lo, axis, 1.0
            if hi - pa < best:
                best, axis_a, sign_a = hi - pa, axis, -1.0
        if best < math.inf:
            break
    if best <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if not want_grad:
        return best, 0.0, 0.0, 0.0
    xs = (x0, x1, x2)
    ss = (s0, s1, s2)
    gm = [0.0, 0.0, 0.0]  # grad of t_in + t_out
    # d t / d r_i for t = (bnd - r_i) / (x_i - r_i) is (bnd - x_i) / (x_i - r_i)^2
    if a_out >= 0:
        gm[a_out] += (b_out - xs[a_out]) / (ss[a_out] ** 2)
    else:
        # t_end = 1 - trim / d: grad = trim / d^2 * (r - x) / d = -(1 - t_end) s / d^2
        k = -(1.0 - t_end) / (s0 * s0 + s1 * s1 + s2 * s2)
        gm[0] += k * s0
        gm[1] += k * s1
        gm[2] += k * s2
    if a_in >= 0:
        gm[a_in] += (b_in - xs[a_in]) / (ss[a_in] ** 2)
    # depth = sign_a * p_a + const, p_a = r_a + t_mid s_a: grad p_a = (1 - t_mid) e_a + s_a grad t_mid
    k = sign_a * ss[axis_a] * 0.5
    g0, g1, g2 = k * gm[0], k * gm[1], k * gm[2]
    own = sign_a * (1.0 - t_mid)
    if axis_a == 0:
        g0 += own
    elif axis_a == 1:
        g1 += own
    else:
        g2 += own
    return best, g0, g1, g2


# ---------------------------------------------------------------------------------------------
def cost_and_gradient(r: FloatArray, problem: FormationProblem) -> tuple[float, FloatArray]:
    """J(r) and its gradient (3,) in one pass."""
    if problem.cfg.variant == config.Variant.RIGID:
        raise ValueError("the rigid variant has no cost")
    r0, r1, r2 = (float(c) for c in np.asarray(r, dtype=float).reshape(3))
    J, g0, g1, g2 = problem._pre.evaluate(r0, r1, r2, True)
    return J, np.array([g0, g1, g2])


def cost(r: FloatArray, problem: FormationProblem) -> float:
    """J(r) of the problem's variant (PAPER or DVNFC)."""
    if problem.cfg.variant == config.Variant.RIGID:
        raise ValueError("the rigid variant has no cost")
    r0, r1, r2 = (float(c) for c in np.asarray(r, dtype=float).reshape(3))
    return problem._pre.evaluate(r0, r1, r2, False)[0]


def gradient(r: FloatArray, problem: FormationProblem) -> FloatArray:
    """Analytic gradient of J at r (3,). At the kinks (r = r_prev for PAPER, ||r - x_h|| = standoff)
    the zero subgradient of that term is used."""
    return cost_and_gradient(r, problem)[1]


def costs(rs: FloatArray, problem: FormationProblem) -> FloatArray:
    """J at each row of (m, 3) points (cost maps, plots)."""
    pts = np.asarray(rs, dtype=float).reshape(-1, 3)
    pre = problem._pre
    return np.array([pre.evaluate(float(p[0]), float(p[1]), float(p[2]), False)[0] for p in pts])
