"""Associating recorded streams by stamp: images with depth, camera_info and odometry.

Recorded stamps are not always clean: publishers reorder, repeat a stamp, or publish the same
message twice. `StampIndex` and `PoseSeries` sort their samples (stable), drop exact duplicate
stamps (the first sample of a stamp wins) and count both, then answer queries and count how
many were matched or dropped:

- `StampIndex.nearest(t, tol_ns)`: the sample nearest to t within tol_ns (ties: the earlier
  one, which is the one already received), or -1;
- `PoseSeries.at(t, max_gap_ns=...)`: the pose at t, position linear and orientation slerp
  between the two samples around t; None outside the series or across a gap longer than
  max_gap_ns (a sample within `tol_ns` of t is used as it is).

The free functions `associate_nearest` and `interpolate_pose` do the same on arrays that are
already sorted (ValueError otherwise). Everything is integer nanoseconds; nothing reads files.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_NLERP_DOT = 0.9995


@dataclass
class MatchStats:
    """Counters of one stream's stamps and of the queries against it."""

    samples: int = 0
    """Samples kept (after removing duplicates)."""
    duplicates: int = 0
    """Samples dropped because an earlier one had the same stamp."""
    out_of_order: int = 0
    """Samples whose stamp was earlier than the one received before them."""
    matched: int = 0
    dropped: int = 0
    """Queries that found no sample (outside tolerance, outside the series, across a gap)."""

    def to_dict(self) -> dict[str, int]:
        return {
            "samples": self.samples,
            "duplicates": self.duplicates,
            "out_of_order": self.out_of_order,
            "matched": self.matched,
            "dropped": self.dropped,
        }


def _stamps(t_ns: ArrayLike) -> IntArray:
    t = np.asarray(t_ns)
    if t.ndim != 1:
        raise ValueError(f"stamps must be a 1-D array, got shape {t.shape}")
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"stamps must be integer nanoseconds, got {t.dtype}")
    return t.astype(np.int64, copy=False)


def sort_unique(t_ns: ArrayLike) -> tuple[IntArray, NDArray[np.intp], int, int]:
    """(sorted unique stamps, their indices in the input, duplicates, out_of_order)."""
    t = _stamps(t_ns)
    out_of_order = int(np.count_nonzero(np.diff(t) < 0)) if t.size > 1 else 0
    order = np.argsort(t, kind="stable")
    ts = t[order]
    keep = np.ones(ts.size, dtype=bool)
    if ts.size > 1:
        keep[1:] = ts[1:] != ts[:-1]
    return ts[keep], order[keep], int(ts.size - np.count_nonzero(keep)), out_of_order


def _check_sorted(t: IntArray) -> None:
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ValueError("stamps must be sorted ascending (use StampIndex / PoseSeries for raw stamps)")


def _nearest_sorted(t_query_ns: int, t: IntArray, tol_ns: int) -> int:
    """Nearest index in sorted `t` (ties: the earlier stamp; equal stamps: the first), or -1."""
    n = t.size
    if n == 0:
        return -1
    q = int(t_query_ns)
    i = int(np.searchsorted(t, q, side="left"))  # t[i - 1] < q <= t[i]
    if i == n:
        j = n - 1
    elif i == 0:
        j = 0
    else:
        j = i if int(t[i]) - q < q - int(t[i - 1]) else i - 1
    if abs(int(t[j]) - q) > tol_ns:
        return -1
    return int(np.searchsorted(t, t[j], side="left"))


def associate_nearest(t_query_ns: int, t_ns: ArrayLike, tol_ns: int) -> int:
    """Index of the stamp in sorted `t_ns` nearest to `t_query_ns` within `tol_ns`, else -1."""
    if tol_ns < 0:
        raise ValueError(f"tol_ns must be >= 0, got {tol_ns}")
    t = _stamps(t_ns)
    _check_sorted(t)
    return _nearest_sorted(t_query_ns, t, int(tol_ns))


def slerp(q0_xyzw: ArrayLike, q1_xyzw: ArrayLike, alpha: float) -> FloatArray:
    """Shortest-path spherical interpolation of unit quaternions (alpha 0 -> q0, 1 -> q1)."""
    q0 = np.asarray(q0_xyzw, dtype=np.float64)
    q1 = np.asarray(q1_xyzw, dtype=np.float64)
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    dot = float(q0 @ q1)
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > _NLERP_DOT:
        q = q0 + alpha * (q1 - q0)
    else:
        theta = float(np.arccos(min(dot, 1.0)))
        s = float(np.sin(theta))
        q = (np.sin((1.0 - alpha) * theta) / s) * q0 + (np.sin(alpha * theta) / s) * q1
    out: FloatArray = q / np.linalg.norm(q)
    return out


def pose_between(
    t_ns: int, t0_ns: int, p0: FloatArray, q0: FloatArray, t1_ns: int, p1: FloatArray, q1: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The pose at t_ns between poses at t0_ns < t1_ns: position linearly, orientation by slerp."""
    alpha = (t_ns - t0_ns) / (t1_ns - t0_ns)
    return p0 + alpha * (p1 - p0), slerp(q0, q1, alpha)


def _interp_sorted(
    t_ns: int, times: IntArray, p: FloatArray, q: FloatArray, max_gap_ns: int | None, tol_ns: int
) -> tuple[FloatArray, FloatArray] | None:
    n = times.size
    if n == 0:
        return None
    t = int(t_ns)
    j = _nearest_sorted(t, times, tol_ns)
    if j >= 0:
        return p[j].copy(), q[j] / np.linalg.norm(q[j])
    if t < int(times[0]) or t > int(times[-1]):
        return None
    i = int(np.searchsorted(times, t, side="right")) - 1  # times[i] <= t < times[i + 1]
    t0, t1 = int(times[i]), int(times[i + 1])
    if max_gap_ns is not None and t1 - t0 > max_gap_ns:
        return None
    return pose_between(t, t0, p[i], q[i], t1, p[i + 1], q[i + 1])


def _poses(times: ArrayLike, p: ArrayLike, q: ArrayLike) -> tuple[IntArray, FloatArray, FloatArray]:
    t = _stamps(times)
    pa = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    qa = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    if not (t.size == pa.shape[0] == qa.shape[0]):
        raise ValueError(f"{t.size} stamps, {pa.shape[0]} positions and {qa.shape[0]} quaternions")
    return t, pa, qa


def interpolate_pose(
    t_ns: int,
    times: ArrayLike,
    p: ArrayLike,
    q: ArrayLike,
    *,
    max_gap_ns: int | None = None,
    tol_ns: int = 0,
) -> tuple[FloatArray, FloatArray] | None:
    """(p, q_xyzw) at t_ns from poses at sorted, distinct `times` (N,), `p` (N, 3), `q` (N, 4).

    Linear position, slerp orientation; a sample within `tol_ns` of t_ns is returned as it is
    (also just outside the ends); None outside the samples or across a gap > max_gap_ns.
    """
    t, pa, qa = _poses(times, p, q)
    _check_sorted(t)
    if t.size > 1 and np.any(np.diff(t) == 0):
        raise ValueError("pose stamps must be distinct (use PoseSeries to drop duplicates)")
    return _interp_sorted(t_ns, t, pa, qa, max_gap_ns, int(tol_ns))


class StampIndex:
    """Sorted, de-duplicated stamps of one stream, with match counters (see module doc)."""

    def __init__(self, t_ns: ArrayLike, *, name: str = "") -> None:
        self.name = name
        self.t_ns, self.index, dup, ooo = sort_unique(t_ns)
        self.stats = MatchStats(samples=int(self.t_ns.size), duplicates=dup, out_of_order=ooo)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def nearest(self, t_query_ns: int, tol_ns: int) -> int:
        """Index into the ORIGINAL stamps of the nearest sample within tol_ns, else -1 (counted)."""
        j = _nearest_sorted(t_query_ns, self.t_ns, int(tol_ns))
        if j < 0:
            self.stats.dropped += 1
            return -1
        self.stats.matched += 1
        return int(self.index[j])


class _PoseLike(Protocol):
    @property
    def t_ns(self) -> int: ...
    @property
    def p_world_m(self) -> Any: ...
    @property
    def q_xyzw(self) -> Any: ...


@dataclass(eq=False)
class PoseSeries:
    """Poses of one stream, sorted by stamp with duplicates dropped; `at()` interpolates."""

    t_ns: IntArray
    p_world_m: FloatArray
    q_xyzw: FloatArray
    name: str = ""
    stats: MatchStats = field(default_factory=MatchStats)

    @classmethod
    def from_arrays(cls, times: ArrayLike, p: ArrayLike, q: ArrayLike, *, name: str = "") -> PoseSeries:
        t, pa, qa = _poses(times, p, q)
        ts, idx, dup, ooo = sort_unique(t)
        qs = qa[idx]
        norms = np.linalg.norm(qs, axis=1, keepdims=True)
        if np.any(~np.isfinite(norms)) or np.any(norms < 1e-12):
            raise ValueError(f"{name or 'pose series'}: a quaternion is zero or not finite")
        return cls(ts, pa[idx].copy(), qs / norms, name, MatchStats(int(ts.size), dup, ooo))

    @classmethod
    def from_samples(cls, samples: Sequence[_PoseLike], *, name: str = "") -> PoseSeries:
        """From anything with t_ns, p_world_m, q_xyzw (e.g. bag_reader.PoseSample, records.Odometry)."""
        if not samples:
            return cls.from_arrays(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 4)), name=name)
        return cls.from_arrays(
            np.array([s.t_ns for s in samples], dtype=np.int64),
            np.array([np.asarray(s.p_world_m, dtype=np.float64) for s in samples]),
            np.array([np.asarray(s.q_xyzw, dtype=np.float64) for s in samples]),
            name=name,
        )

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def at(
        self, t_ns: int, *, max_gap_ns: int | None = None, tol_ns: int = 0
    ) -> tuple[FloatArray, FloatArray] | None:
        """(p_world_m, q_xyzw) at t_ns (see interpolate_pose), None when it cannot (counted)."""
        out = _interp_sorted(t_ns, self.t_ns, self.p_world_m, self.q_xyzw, max_gap_ns, int(tol_ns))
        if out is None:
            self.stats.dropped += 1
        else:
            self.stats.matched += 1
        return out

    def nearest(self, t_ns: int, tol_ns: int) -> int:
        """Index (into the sorted series) of the sample nearest t_ns within tol_ns, else -1 (counted)."""
        j = _nearest_sorted(t_ns, self.t_ns, int(tol_ns))
        if j < 0:
            self.stats.dropped += 1
        else:
            self.stats.matched += 1
        return j


__all__ = [
    "MatchStats",
    "PoseSeries",
    "StampIndex",
    "associate_nearest",
    "interpolate_pose",
    "pose_between",
    "slerp",
    "sort_unique",
]
