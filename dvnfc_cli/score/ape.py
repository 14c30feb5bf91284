"""Trajectory-vs-trajectory scoring: absolute pose error (translation part) as `evo_ape` does.

`evo_ape tum REF EST [-a | -as] [--t_max_diff 0.01] [--t_offset 0]` is
`ape(ref, est, align="none" | "se3" | "sim3", max_diff_s=0.01, offset_s=0)`: associate the
stamps (nearest stamp within `max_diff_s`, the shorter trajectory queries the longer one),
optionally Umeyama-align the matched estimate onto the reference, then take the statistics of
`||p_est - p_ref||` over the matched pairs.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from dvnfc_cli.core.metrics import (
    DEFAULT_MAX_DIFF_S,
    Alignment,
    AlignMode,
    ErrorStats,
    IntArray,
    ape_translation,
    associate,
    error_stats,
)
from dvnfc_cli.core.metrics import align as align_positions
from dvnfc_cli.errors import TrajectoryError
from dvnfc_cli.io import text_files
from dvnfc_cli.io.tum import NANOSECOND_LIKE_S, QUAT_NORM_TOL, Trajectory, read_tum, tum_from_text
from dvnfc_cli.records import FloatArray


class TrajectoryLike(Protocol):
    """What `ape` reads from a trajectory record (dvnfc_cli.io.tum.Trajectory)."""

    @property
    def t_s(self) -> FloatArray: ...

    @property
    def p_world_m(self) -> FloatArray: ...


@dataclass(frozen=True, eq=False)
class ApeResult:
    """APE statistics over the matched pairs (metres) and what produced them."""

    stats: ErrorStats
    n_matched: int
    alignment: Alignment | None
    """None without alignment; otherwise `p_est_aligned = scale * R @ p_est + t`."""
    errors_m: FloatArray
    """Per-pair translation error, in the order of the pairs."""
    idx_ref: IntArray
    idx_est: IntArray

    def to_json(self) -> dict[str, float | int]:
        """SPEC `score --json` `"ape"`: rmse, mean, median, std, min, max, sse, n_matched."""
        out: dict[str, float | int] = dict(self.stats.as_dict())
        out["n_matched"] = self.n_matched
        return out


def _stamps_and_positions(t: ArrayLike, p: ArrayLike, name: str) -> tuple[FloatArray, FloatArray]:
    t_s = np.asarray(t, dtype=np.float64)
    p_m = np.asarray(p, dtype=np.float64)
    if t_s.ndim != 1 or p_m.ndim != 2 or p_m.shape != (t_s.shape[0], 3):
        raise TrajectoryError(
            f"{name}: need stamps (N,) and positions (N, 3), got {t_s.shape} and {p_m.shape}"
        )
    if t_s.shape[0] == 0:
        raise TrajectoryError(f"{name}: trajectory has no poses")
    return t_s, p_m


def _nanosecond_hint(ref: tuple[float, float, str], est: tuple[float, float, str], max_diff_s: float) -> str:
    """When one side's stamps, read as nanoseconds, overlap the other's: a hint saying so (the
    file-level check only catches epoch nanoseconds, above NANOSECOND_LIKE_S)."""
    for (a0, a1, a_name), (b0, b1, _) in ((est, ref), (ref, est)):
        if (
            a1 - a0 > 1e6 * max(b1 - b0, 1e-9)
            and a0 * 1e-9 <= b1 + max_diff_s
            and a1 * 1e-9 >= b0 - max_diff_s
        ):
            return f"; the stamps of {a_name} look like nanoseconds (TUM stamps are seconds)"
    return ""


def ape_arrays(
    t_ref_s: ArrayLike,
    p_ref_m: ArrayLike,
    t_est_s: ArrayLike,
    p_est_m: ArrayLike,
    *,
    align: AlignMode | str = AlignMode.NONE,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
    offset_s: float = 0.0,
    ref_name: str = "reference",
    est_name: str = "estimate",
) -> ApeResult:
    """APE of an estimate against a reference given as stamps and positions.

    `offset_s` is added to the estimate's stamps for the association only. Raises
    TrajectoryError when the time ranges do not overlap, when no pose matched, or when the
    alignment is degenerate.
    """
    try:
        mode = AlignMode(align)
    except ValueError as err:
        raise TrajectoryError(f"unknown alignment {align!r} (none, se3 or sim3)") from err
    t_ref, p_ref = _stamps_and_positions(t_ref_s, p_ref_m, ref_name)
    t_est, p_est = _stamps_and_positions(t_est_s, p_est_m, est_name)

    idx_ref, idx_est = associate(t_ref, t_est, max_diff_s=max_diff_s, offset_s=offset_s)
    if idx_ref.size == 0:
        r0, r1 = float(np.nanmin(t_ref)), float(np.nanmax(t_ref))
        e0, e1 = float(np.nanmin(t_est)) + offset_s, float(np.nanmax(t_est)) + offset_s
        shift = f" (offset {offset_s:g} s)" if offset_s else ""
        if e1 < r0 - max_diff_s or e0 > r1 + max_diff_s:
            raise TrajectoryError(
                f"no overlap in time between {ref_name} [{r0:.3f}, {r1:.3f}] s and "
                f"{est_name} [{e0:.3f}, {e1:.3f}] s{shift}"
                + _nanosecond_hint((r0, r1, ref_name), (e0, e1, est_name), max_diff_s)
            )
        raise TrajectoryError(
            f"no poses matched within {max_diff_s:g} s between {ref_name} and {est_name}{shift}"
        )

    p_ref_matched = p_ref[idx_ref]
    p_est_matched = p_est[idx_est]
    alignment: Alignment | None = None
    if mode is not AlignMode.NONE:
        try:
            p_est_matched, alignment = align_positions(p_est_matched, p_ref_matched, mode=mode)
        except TrajectoryError as err:
            raise TrajectoryError(f"cannot align {est_name} to {ref_name}: {err}") from err
    errors = ape_translation(p_ref_matched, p_est_matched)
    return ApeResult(
        stats=error_stats(errors),
        n_matched=int(idx_ref.size),
        alignment=alignment,
        errors_m=errors,
        idx_ref=idx_ref,
        idx_est=idx_est,
    )


def ape(
    traj_ref: TrajectoryLike,
    traj_est: TrajectoryLike,
    *,
    align: AlignMode | str = AlignMode.NONE,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
    offset_s: float = 0.0,
    ref_name: str = "reference",
    est_name: str = "estimate",
) -> ApeResult:
    """APE of `traj_est` against `traj_ref` (dvnfc_cli.io.tum.Trajectory or any record with
    `t_s` and `p_world_m`), as evo_ape; the names go into error messages."""
    return ape_arrays(
        traj_ref.t_s,
        traj_ref.p_world_m,
        traj_est.t_s,
        traj_est.p_world_m,
        align=align,
        max_diff_s=max_diff_s,
        offset_s=offset_s,
        ref_name=ref_name,
        est_name=est_name,
    )


def read_tum_fast(path: Path) -> Trajectory:
    """`dvnfc_cli.io.tum.read_tum`, vectorised for well-formed files (about 8x faster on 200k poses).

    The file is parsed with numpy's C reader and checked with io.tum's rules (8 columns, finite,
    stamps increasing, seconds not nanoseconds, unit quaternions); anything that is not clearly
    fine is handed to `read_tum`, which owns the rules and the error messages. Both parse numbers
    with correct rounding, so the arrays are identical.
    """
    try:
        text = text_files.read_text(Path(path), max_bytes=text_files.MAX_TRAJECTORY_BYTES)
    except (OSError, UnicodeDecodeError):
        return read_tum(path)
    text = text.removeprefix("\ufeff")  # a byte-order mark is not data (evo reads past it too)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file warns; read_tum reports it
            a = np.loadtxt(io.StringIO(text), comments="#", ndmin=2, dtype=np.float64)
    except ValueError:
        return tum_from_text(path, text)
    if a.shape[0] == 0 or a.shape[1] != 8 or not np.all(np.isfinite(a)):
        return tum_from_text(path, text)
    t = a[:, 0]
    norm = np.sqrt(np.einsum("ij,ij->i", a[:, 4:8], a[:, 4:8]))
    if (
        np.any(np.diff(t) <= 0)
        or np.any(np.abs(t) > NANOSECOND_LIKE_S)
        or np.any(np.abs(norm - 1.0) > QUAT_NORM_TOL * (1.0 - 1e-9))
    ):
        return tum_from_text(path, text)
    return Trajectory(t_s=t, p_world_m=a[:, 1:4], q_xyzw=a[:, 4:8])


def ape_tum(
    ref_path: Path,
    est_path: Path,
    *,
    align: AlignMode | str = AlignMode.NONE,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
    offset_s: float = 0.0,
) -> ApeResult:
    """`evo_ape tum REF EST`: read both TUM files (strictly, io.tum's rules) and score them."""
    return ape(
        read_tum_fast(ref_path),
        read_tum_fast(est_path),
        align=align,
        max_diff_s=max_diff_s,
        offset_s=offset_s,
        ref_name=str(ref_path),
        est_name=str(est_path),
    )
