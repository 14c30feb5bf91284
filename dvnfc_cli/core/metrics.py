"""Trajectory and run metrics with evo's semantics, pure and vectorised.

Error statistics (`error_stats`), timestamp association (`associate`), Umeyama alignment
(`umeyama`, `align`) and the APE translation error (`ape_translation`) reproduce evo 1.38
(`PE.get_all_statistics`, `sync.matching_time_indices` / `associate_trajectories`,
`geometry.umeyama_alignment`, `metrics.APE` with `PoseRelation.translation_part`) to floating
point round-off, without importing it. The run-level helpers (`standoff_errors`,
`settling_time_s`, `min_pairwise_distance_m`, `path_length_m`, `rms_jerk`,
`interp_positions`) feed summary.json.

Conventions: positions are `(N, 3)` arrays in metres in one world frame; time stamps are
float seconds; a NaN position or error marks an inactive UAV / missing sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvnfc_cli.errors import TrajectoryError
from dvnfc_cli.records import FloatArray

IntArray = NDArray[np.int64]

DEFAULT_MAX_DIFF_S = 0.01
"""evo_ape's default `--t_max_diff`: the largest stamp difference of an associated pair."""

_UNSORTED_TIE_LOOP = 8
"""Tie runs up to this long are resolved vectorised in the unsorted association path."""


# --------------------------------------------------------------------------- statistics


@dataclass(frozen=True)
class ErrorStats:
    """evo's statistics of one error array (`std` is the population standard deviation)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float

    def as_dict(self) -> dict[str, float]:
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "sse": self.sse,
        }


def error_stats(errors: ArrayLike) -> ErrorStats:
    """Statistics of a 1-D error array exactly as evo's `PE.get_all_statistics` computes them.

    NaN values propagate (as in numpy and evo); drop them first if they mean "no sample".
    """
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 1:
        raise TrajectoryError(f"error statistics need a 1-D error array, got shape {e.shape}")
    if e.size == 0:
        raise TrajectoryError("error statistics need at least one error value")
    squared = np.power(e, 2)
    return ErrorStats(
        rmse=math.sqrt(float(np.mean(squared))),
        mean=float(np.mean(e)),
        median=float(np.median(e)),
        std=float(np.std(e)),
        min=float(np.min(e)),
        max=float(np.max(e)),
        sse=float(np.sum(squared)),
    )


# --------------------------------------------------------------------------- association


def _as_stamps(t: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(t, dtype=np.float64)
    if a.ndim != 1:
        raise TrajectoryError(f"{name}: time stamps must be a 1-D array, got shape {a.shape}")
    return a


def _match_sorted(x: FloatArray, s: FloatArray, max_diff: float) -> tuple[IntArray, IntArray]:
    """evo's binary-search branch of `matching_time_indices`, one query per element of `x`.

    Same expressions and comparisons as evo, so the same pairs win: a query halfway between two
    stamps takes the earlier one; among equal stamps it takes the last one (but the one before
    the last when the query equals the final, duplicated stamp, as evo's clamped index does).
    NaN queries never match.
    """
    n = s.shape[0]
    in_range = ~((x < s[0] - max_diff) | (x > s[-1] + max_diff))
    i2 = np.minimum(np.searchsorted(s, x, side="right"), n - 1)
    diff_ub = s[i2] - x
    diff_lb = np.where(i2 > 0, x - s[np.maximum(i2 - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    ok = in_range & (take_ub | take_lb)
    best = np.where(take_ub, i2, i2 - 1)
    idx_x = np.flatnonzero(ok).astype(np.int64)
    return idx_x, best[ok].astype(np.int64)


def _match_unsorted(x: FloatArray, s: FloatArray, max_diff: float) -> tuple[IntArray, IntArray]:
    """evo's linear branch (`argmin |s - x|`, first index wins ties), in O((N + M) log M).

    For finite stamps |s_j - x| is a valley in sorted order (rounding is monotonic), so the
    minimisers form one contiguous run of the sorted stamps, found by a vectorised bisection on
    the very differences evo compares; the smallest original index of that run wins, as in
    `np.argmin`. Non-finite stamps behave as in evo: any NaN in `s` makes `argmin` pick it for
    every query (no match at all); infinite entries of `s` never win; non-finite queries never
    match.
    """
    if np.any(np.isnan(s)):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    fin_x = np.flatnonzero(np.isfinite(x))
    fin_s = np.flatnonzero(np.isfinite(s))
    if fin_x.size < x.shape[0] or fin_s.size < s.shape[0]:
        if fin_x.size == 0 or fin_s.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        ix, js = _match_unsorted(x[fin_x], s[fin_s], max_diff)
        return fin_x[ix].astype(np.int64), fin_s[js].astype(np.int64)
    m = s.shape[0]
    order = np.argsort(s, kind="stable").astype(np.int64)
    ss = s[order]
    k = np.searchsorted(ss, x, side="left")  # ss[k-1] < x <= ss[k]
    d_lo = np.where(k > 0, np.abs(ss[np.maximum(k - 1, 0)] - x), np.inf)
    d_hi = np.where(k < m, np.abs(ss[np.minimum(k, m - 1)] - x), np.inf)
    dmin = np.minimum(d_lo, d_hi)
    # a: first sorted position p < k with |ss[p] - x| <= dmin (else k); the predicate is
    # false...true over [0, k). b: first position p >= k with |ss[p] - x| > dmin (else m).
    lo = np.zeros_like(k)
    hi = k.copy()
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        act = lo < hi
        pred = np.abs(ss[np.minimum(mid, m - 1)] - x) <= dmin
        hi = np.where(act & pred, mid, hi)
        lo = np.where(act & ~pred, mid + 1, lo)
    a = lo
    lo = k.copy()
    hi = np.full_like(k, m)
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        act = lo < hi
        pred = np.abs(ss[np.minimum(mid, m - 1)] - x) > dmin
        hi = np.where(act & pred, mid, hi)
        lo = np.where(act & ~pred, mid + 1, lo)
    b = lo
    run = b - a
    best = np.full(x.shape[0], np.iinfo(np.int64).max, dtype=np.int64)
    for r in range(min(int(run.max(initial=0)), _UNSORTED_TIE_LOOP)):
        has = r < run
        cand = order[np.minimum(a + r, m - 1)]
        best = np.where(has, np.minimum(best, cand), best)
    for q in np.flatnonzero(run > _UNSORTED_TIE_LOOP):
        best[q] = int(order[a[q] : b[q]].min())
    ok = dmin <= max_diff
    return np.flatnonzero(ok).astype(np.int64), best[ok]


def matching_time_indices(
    t_1_s: ArrayLike, t_2_s: ArrayLike, *, max_diff_s: float = DEFAULT_MAX_DIFF_S, offset_2_s: float = 0.0
) -> tuple[IntArray, IntArray]:
    """For each stamp of `t_1_s` the best stamp of `t_2_s + offset_2_s` within `max_diff_s`.

    evo's `sync.matching_time_indices`: pairs come in the order of `t_1_s`; several queries may
    take the same stamp of `t_2_s`. An unsorted `t_2_s` uses evo's nearest-stamp rule
    (first index wins ties).
    """
    x = _as_stamps(t_1_s, "first trajectory")
    s = _as_stamps(t_2_s, "second trajectory") + offset_2_s
    if x.shape[0] == 0 or s.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    with np.errstate(invalid="ignore"):  # NaN / inf stamps simply never match, as in evo
        if np.all(np.diff(s) >= 0):
            return _match_sorted(x, s, float(max_diff_s))
        return _match_unsorted(x, s, float(max_diff_s))


def associate(
    t_ref_s: ArrayLike,
    t_est_s: ArrayLike,
    *,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
    offset_s: float = 0.0,
) -> tuple[IntArray, IntArray]:
    """Indices `(idx_ref, idx_est)` of associated poses, as evo's `associate_trajectories`.

    `offset_s` is added to the estimate's stamps (evo's `offset_2` / `--t_offset`). Like evo,
    the trajectory with fewer poses queries the other one (the estimate when both are as
    long), so none of the shorter one's poses is lost to a duplicate match, and the pairs come
    in the order of the shorter trajectory. An empty result means no pose matched.
    """
    t_ref = _as_stamps(t_ref_s, "reference")
    t_est = _as_stamps(t_est_s, "estimate")
    if t_est.shape[0] > t_ref.shape[0]:
        i_ref, i_est = matching_time_indices(t_ref, t_est, max_diff_s=max_diff_s, offset_2_s=offset_s)
        return i_ref, i_est
    i_est, i_ref = matching_time_indices(t_est, t_ref, max_diff_s=max_diff_s, offset_2_s=-offset_s)
    return i_ref, i_est


# --------------------------------------------------------------------------- alignment


class AlignMode(StrEnum):
    """`score --align`: none, SE(3) Umeyama (evo_ape -a) or Sim(3) Umeyama (evo_ape -as)."""

    NONE = "none"
    SE3 = "se3"
    SIM3 = "sim3"


@dataclass(frozen=True, eq=False)
class Alignment:
    """`p_aligned = scale * R @ p + t` (evo applies the scale first, then the rotation)."""

    mode: AlignMode
    R: FloatArray
    t_m: FloatArray
    scale: float

    def matrix(self) -> FloatArray:
        """The 4x4 Sim(3) matrix, as evo's `alignment_transformation_sim3`."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.R
        m[:3, 3] = self.t_m
        return m

    def apply(self, p_m: ArrayLike) -> FloatArray:
        p = np.asarray(p_m, dtype=np.float64)
        out: FloatArray = (self.scale * p) @ self.R.T + self.t_m
        return out


def _as_points(p: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise TrajectoryError(f"{name}: positions must have shape (N, 3), got {a.shape}")
    return a


def umeyama(src_m: ArrayLike, dst_m: ArrayLike, *, with_scale: bool) -> tuple[FloatArray, FloatArray, float]:
    """Least-squares `(R, t, s)` with `dst ~ s * R @ src + t` (Umeyama 1991; evo's
    `geometry.umeyama_alignment(src.T, dst.T, with_scale)`); `s` is 1.0 without scale.

    Raises TrajectoryError when the points are degenerate (fewer than 3, or collinear) where
    evo raises "Degenerate covariance rank", and also when they are collinear up to round-off
    (singular values below 1e-12 of the largest), where evo returns an arbitrary rotation.
    """
    x = _as_points(src_m, "alignment source")
    y = _as_points(dst_m, "alignment target")
    if x.shape != y.shape:
        raise TrajectoryError(f"alignment needs as many source as target points ({x.shape} vs {y.shape})")
    n = x.shape[0]
    if n == 0:
        raise TrajectoryError("alignment needs at least 3 non-collinear matched positions, got 0")
    mean_x = x.mean(axis=0)
    mean_y = y.mean(axis=0)
    xc = x - mean_x
    yc = y - mean_y
    sigma_x = 1.0 / n * float(np.linalg.norm(xc)) ** 2
    cov_xy = np.multiply(1.0 / n, yc.T @ xc)
    u, d, v = np.linalg.svd(cov_xy)
    # evo's rank test uses an absolute eps; the relative floor also catches numerically
    # collinear points at any scale (evo returns an arbitrary rotation for those).
    if np.count_nonzero(d > max(float(np.finfo(d.dtype).eps), 1e-12 * float(d[0]))) < 2:
        raise TrajectoryError(
            "alignment is degenerate: "
            + (
                "there is 1 matched position (it needs 3 non-collinear ones)"
                if n == 1
                else f"the {n} matched positions are collinear or coincident"
            )
        )
    s_mat = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(v) < 0.0:
        s_mat[2, 2] = -1.0
    R: FloatArray = u @ s_mat @ v
    c = 1.0 / sigma_x * float(np.trace(np.diag(d) @ s_mat)) if with_scale else 1.0
    t: FloatArray = mean_y - c * (R @ mean_x)
    return R, t, c


def align(
    p_est_m: ArrayLike, p_ref_m: ArrayLike, *, mode: AlignMode | str = AlignMode.NONE
) -> tuple[FloatArray, Alignment]:
    """Align matched estimate positions onto the reference: `(p_est_aligned, alignment)`.

    `none` returns a copy with the identity; `se3` / `sim3` fit Umeyama on all pairs, as evo_ape
    `-a` / `-as` do after association.
    """
    m = AlignMode(mode)
    p_est = _as_points(p_est_m, "estimate")
    p_ref = _as_points(p_ref_m, "reference")
    if p_est.shape != p_ref.shape:
        raise TrajectoryError(f"alignment needs matched positions ({p_est.shape} vs {p_ref.shape})")
    if m is AlignMode.NONE:
        ident = Alignment(mode=m, R=np.eye(3), t_m=np.zeros(3), scale=1.0)
        return p_est.copy(), ident
    R, t, s = umeyama(p_est, p_ref, with_scale=m is AlignMode.SIM3)
    al = Alignment(mode=m, R=R, t_m=t, scale=s)
    return al.apply(p_est), al


def ape_translation(p_ref_m: ArrayLike, p_est_m: ArrayLike) -> FloatArray:
    """Per-pose APE translation error `||p_est - p_ref||` (evo's `translation_part`)."""
    p_ref = _as_points(p_ref_m, "reference")
    p_est = _as_points(p_est_m, "estimate")
    if p_ref.shape != p_est.shape:
        raise TrajectoryError(f"APE needs matched positions ({p_ref.shape} vs {p_est.shape})")
    e: FloatArray = np.sqrt(np.einsum("ij,ij->i", p_est - p_ref, p_est - p_ref))
    return e


# --------------------------------------------------------------------------- run metrics


_T_EPS_S = 1e-9


def standoff_errors(p_uav_m: ArrayLike, p_worker_m: ArrayLike, standoff_m: float) -> FloatArray:
    """`| ||p_uav - p_worker|| - standoff_m |` for `p_uav (T, n, 3)` and `p_worker (T, 3)`:
    shape `(T, n)`; NaN where the UAV position is NaN (inactive)."""
    pu = np.asarray(p_uav_m, dtype=np.float64)
    pw = np.asarray(p_worker_m, dtype=np.float64)
    if pu.ndim != 3 or pu.shape[2] != 3 or pw.shape != (pu.shape[0], 3):
        raise TrajectoryError(
            f"standoff errors need p_uav (T, n, 3) and p_worker (T, 3), got {pu.shape}, {pw.shape}"
        )
    out: FloatArray = np.abs(np.linalg.norm(pu - pw[:, None, :], axis=2) - standoff_m)
    return out


def settling_time_s(
    t_s: ArrayLike, err_m: ArrayLike, tol_m: float, hold_s: float, t0_s: float
) -> float | None:
    """Seconds from `t0_s` until every active UAV's error is below `tol_m` and stays so for
    `hold_s`; None if that never happens within the data.

    `err_m` is `(T, n_uav)` with NaN for an inactive UAV (not started, failed). A sample with
    no active UAV does not count as settled. Samples before `t0_s` are ignored. The band must
    hold on every sample in `[t, t + hold_s]` and the data must reach `t + hold_s`. Returns the
    time of the first sample of such a stretch minus `t0_s`.
    """
    t = _as_stamps(t_s, "settling time")
    e = np.asarray(err_m, dtype=np.float64)
    if e.ndim == 1:
        e = e[:, None]
    if e.ndim != 2 or e.shape[0] != t.shape[0]:
        raise TrajectoryError(f"settling time needs err (T, n_uav) for T={t.shape[0]} stamps, got {e.shape}")
    if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
        raise TrajectoryError("settling time needs strictly increasing time stamps")
    keep = t >= t0_s - _T_EPS_S
    t = t[keep]
    e = e[keep]
    if t.shape[0] == 0:
        return None
    active = ~np.isnan(e)
    with np.errstate(invalid="ignore"):
        inside = np.where(active, e < tol_m, True)
    ok = np.all(inside, axis=1) & np.any(active, axis=1)
    starts = np.flatnonzero(ok & np.concatenate(([True], ~ok[:-1])))
    if starts.size == 0:
        return None
    bad = np.flatnonzero(~ok)
    t_bad = np.full(starts.shape, np.inf)  # time of the first unsettled sample after each start
    nxt = np.searchsorted(bad, starts)
    has = nxt < bad.size
    t_bad[has] = t[bad[nxt[has]]]
    t_end = t[-1]
    good = (t_bad > t[starts] + hold_s + _T_EPS_S) & (t_end >= t[starts] + hold_s - _T_EPS_S)
    hits = np.flatnonzero(good)
    if hits.size == 0:
        return None
    return float(t[starts[hits[0]]] - t0_s)


def min_pairwise_distance_m(p_m: ArrayLike) -> float | None:
    """Smallest distance between any two of `n` points over time, `p (T, n, 3)`; NaN positions
    (inactive) are skipped; None if no pair is ever active."""
    p = np.asarray(p_m, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3:
        raise TrajectoryError(f"pairwise distances need positions (T, n, 3), got {p.shape}")
    i, j = np.triu_indices(p.shape[1], k=1)
    if i.size == 0 or p.shape[0] == 0:
        return None
    d = np.linalg.norm(p[:, i, :] - p[:, j, :], axis=2)
    if np.all(np.isnan(d)):
        return None
    return float(np.nanmin(d))


def path_length_m(p_m: ArrayLike) -> float:
    """Length of the polyline `p (T, 3)`; segments touching a NaN position are skipped."""
    p = _as_points(p_m, "path length")
    if p.shape[0] < 2:
        return 0.0
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return float(np.sum(seg[np.isfinite(seg)]))


def rms_jerk(t_s: ArrayLike, p_m: ArrayLike) -> float | None:
    """RMS of the jerk magnitude (m/s^3) of `p (T, 3)` sampled at strictly increasing `t_s`.

    Jerk is 6x the third divided difference of each window of 4 samples, which on a uniform
    clock is the third finite difference `(p3 - 3 p2 + 3 p1 - p0) / dt^3` (exact for cubics).
    Windows touching a NaN position are skipped; None with fewer than 4 usable samples.
    """
    t = _as_stamps(t_s, "jerk")
    p = _as_points(p_m, "jerk")
    if p.shape[0] != t.shape[0]:
        raise TrajectoryError(f"jerk needs one position per stamp ({t.shape[0]} vs {p.shape[0]})")
    if t.shape[0] < 4:
        return None
    if not np.all(np.diff(t) > 0):
        raise TrajectoryError("jerk needs strictly increasing time stamps")
    with np.errstate(invalid="ignore"):
        d1 = np.diff(p, axis=0) / np.diff(t)[:, None]
        d2 = np.diff(d1, axis=0) / (t[2:] - t[:-2])[:, None]
        jerk = 6.0 * np.diff(d2, axis=0) / (t[3:] - t[:-3])[:, None]
        sq = np.einsum("ij,ij->i", jerk, jerk)
    sq = sq[np.isfinite(sq)]
    if sq.size == 0:
        return None
    return math.sqrt(float(np.mean(sq)))


def interp_positions(t_query_s: ArrayLike, t_s: ArrayLike, p_m: ArrayLike) -> FloatArray:
    """Linear interpolation of `p (T, ...)` at `t_query_s (Q,)`: shape `(Q, ...)`; NaN outside
    `[t_s[0], t_s[-1]]` (no extrapolation). `t_s` must be strictly increasing."""
    tq = _as_stamps(t_query_s, "interpolation query")
    t = _as_stamps(t_s, "interpolation")
    p = np.asarray(p_m, dtype=np.float64)
    if p.shape[:1] != t.shape:
        raise TrajectoryError(f"interpolation needs one sample per stamp ({t.shape[0]} vs {p.shape[:1]})")
    n = t.shape[0]
    out = np.full((tq.shape[0], *p.shape[1:]), np.nan)
    if n == 0:
        return out
    if n > 1 and not np.all(np.diff(t) > 0):
        raise TrajectoryError("interpolation needs strictly increasing time stamps")
    if n == 1:
        out[tq == t[0]] = p[0]
        return out
    inside = (tq >= t[0]) & (tq <= t[-1])
    q = tq[inside]
    i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, n - 2)
    w = (q - t[i]) / (t[i + 1] - t[i])
    w = w.reshape((-1,) + (1,) * (p.ndim - 1))
    with np.errstate(invalid="ignore"):
        blend = p[i] * (1.0 - w) + p[i + 1] * w
    # A query on a sample returns that sample even when its neighbour is NaN (inactive).
    out[inside] = np.where(w == 0.0, p[i], np.where(w == 1.0, p[i + 1], blend))
    return out
