"""Which detection a UAV's local filter takes: nearest-to-prediction choice and an innovation gate.

The detector hands over up to `detector.max_candidates` blobs, largest first. The reference is
the UAV's fused estimate (its own filter and its teammates'), predicted to the frame's stamp
with the constant-velocity model of the local filter. Against it every candidate gets its
normalised innovation squared

    NIS = y^T S^-1 y,   y = z - p_pred,   S = P_pred,pos + R + floor^2 I,

the candidate with the smallest NIS marks the object to follow; of the blobs within
`detector.same_object_m` of it (fragments of that object) the largest is used, and only if its
NIS <= `kalman.gate_nis`. Without a reference (before the first estimate, when lost) or once
detections have been gated out for `kalman.gate_timeout_s` in a row while no teammate has him in
sight (`OnboardStack.team_sees_him`), the gate is open: the largest blob is taken
(re-acquisition), as the paper's detector does. An orange cone nearer to a camera than the
worker is larger than him in the image, but far from where the team expects him: it is passed
over, or gated out. A barrier or tarp larger in square metres than any worker
(`detector.max_area_m2`) is a candidate only while nothing of his size is in view. (Taking the
largest in square metres when the gate opens was tried: a cone seen whole then beats the worker
seen from the ground with his torso cut off by the frame, which is how a run starts.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dvnfc_cli.config import KalmanConfig
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.core.kalman import NS_PER_S
from dvnfc_cli.records import Detection, Estimate, FloatArray


@dataclass(frozen=True, eq=False)
class GateReference:
    """The predicted worker position and its covariance at one stamp (world, m and m^2)."""

    p_world_m: FloatArray
    cov_world_m2: FloatArray


def gate_reference(est: Estimate | None, t_ns: int, cfg: KalmanConfig) -> GateReference | None:
    """`est` predicted to `t_ns` (position block only) plus the gate's floor; None without `est`."""
    if est is None:
        return None
    dt_s = max(0.0, (t_ns - est.t_ns) / NS_PER_S)
    p = np.empty(3)
    P_pos = np.empty((3, 3))
    q2 = float(cfg.accel_sigma_mps2) * float(cfg.accel_sigma_mps2)
    _predict_position(
        np.asarray(est.x, dtype=np.float64),
        np.asarray(est.P, dtype=np.float64),
        dt_s,
        q2 * dt_s**4 / 4.0,  # kalman.cv_Q's position block (Python's pow, as there)
        float(cfg.gate_floor_sigma_m) ** 2,
        p,
        P_pos,
    )
    return GateReference(p, P_pos)


@kernel
def _predict_position(
    x: FloatArray, P: FloatArray, dt: float, q_pp: float, floor2: float, p: FloatArray, P_pos: FloatArray
) -> None:
    """Position block of the constant-velocity prediction by dt: p = x_p + dt x_v and
    P_pp + dt (P_pv + P_vp) + dt^2 P_vv + q_pp I + floor2 I, elementwise in the order numpy
    evaluates the same expression."""
    for i in range(3):
        p[i] = x[i] + dt * x[3 + i]
        for j in range(3):
            v = P[i, j] + dt * (P[i, 3 + j] + P[3 + i, j]) + dt * dt * P[3 + i, 3 + j]
            P_pos[i, j] = (v + (q_pp if i == j else 0.0)) + (floor2 if i == j else 0.0)


def nis(det: Detection, ref: GateReference) -> float:
    """Normalised innovation squared of a detection with a world point against the reference."""
    assert det.p_world_m is not None and det.cov_world_m2 is not None
    return float(
        _nis(
            np.asarray(det.p_world_m, dtype=np.float64),
            np.asarray(det.cov_world_m2, dtype=np.float64),
            ref.p_world_m,
            ref.cov_world_m2,
        )
    )


@kernel
def _nis(z: FloatArray, R: FloatArray, p: FloatArray, P: FloatArray) -> float:
    """y^T (P + R)^-1 y with y = z - p; inf when P + R is singular."""
    y = z - p
    S = P + R
    try:
        return float(y @ np.linalg.solve(S, y))
    except Exception:  # numba raises a plain exception for a singular matrix
        return np.inf


def choose(
    candidates: Sequence[Detection],
    ref: GateReference | None,
    same_object_m: float,
    max_size_px_m2: float = math.inf,
) -> Detection:
    """The candidate to use, from `candidates` of one frame ordered largest blob first (non-empty).

    Only those of a worker's size are weighed (`size_px_m2` at most `max_size_px_m2`, which is
    `detector.max_area_m2` times fx fy), or all if none is: a barrier the team has locked on to is
    passed over once the worker is in view too, gated out, and the gate opens on him. Without a
    reference (the gate is open): the first (the largest in the image). When at most one has a
    world point: that one (or the first). Otherwise the object nearest the reference is
    the candidate with the smallest NIS, and of the candidates within `same_object_m` of it
    (fragments of one object, such as a worker cut in two by a tower brace) the largest blob is
    used."""
    pool = [d for d in candidates if size_px_m2(d) <= max_size_px_m2] or list(candidates)
    if ref is None:
        return pool[0]
    placed = [d for d in pool if d.found]
    if len(placed) <= 1:
        return placed[0] if placed else pool[0]
    nearest = min(placed, key=lambda d: nis(d, ref))
    assert nearest.p_world_m is not None
    for d in placed:
        assert d.p_world_m is not None
        if d is nearest or float(np.linalg.norm(d.p_world_m - nearest.p_world_m)) <= same_object_m:
            return d
    return nearest


def size_px_m2(det: Detection) -> float:
    """The blob's pixels times its depth squared: its area in square metres times fx fy (0
    without a blob, or without a depth)."""
    b = det.blob
    return 0.0 if b is None or b.depth_m is None else b.area_px * b.depth_m * b.depth_m


def accepts(det: Detection, ref: GateReference | None, gate_nis: float) -> bool:
    """Whether a detection with a world point passes the gate (always, without a reference)."""
    return ref is None or not math.isfinite(gate_nis) or nis(det, ref) <= gate_nis
