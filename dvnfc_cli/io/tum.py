"""TUM trajectory files: one pose per line, `t x y z qx qy qz qw` (seconds, metres, unit quaternion).

Written with fixed 9 decimals (1 ns, 1 nm, 1e-9 in the quaternion), a `#` header line and
'\\n' line ends, so evo, the TUM benchmark tools and numpy read them. Reading is strict:
every problem is a TrajectoryError that names the file and line (`traj.tum:17: expected 8
columns, got 7`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvnfc_cli.errors import TrajectoryError
from dvnfc_cli.io import atomic, text_files

FloatArray = NDArray[np.float64]

HEADER: Final = "# t x y z qx qy qz qw"
NANOSECOND_LIKE_S: Final = 1e12
"""A stamp above this (about 31 700 years in seconds) is taken for nanoseconds."""
QUAT_NORM_TOL: Final = 1e-3
_COLUMNS: Final = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
_COMMAS_HINT: Final = " (separated by commas: TUM columns are separated by spaces)"
_BOM_HINT: Final = " (a UTF-8 byte-order mark inside the file: files joined together?)"


def _error(path: object, reason: str, line: int | None = None) -> TrajectoryError:
    where = f"{path}:{line}" if line is not None else f"{path}"
    err = TrajectoryError(f"{where}: {reason}")
    err.path = str(path)
    return err


def _frozen(a: ArrayLike) -> FloatArray:
    out = np.array(a, dtype=np.float64)  # own copy
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Time-stamped poses: t_s (N,), p_world_m (N, 3), q_xyzw (N, 4). Arrays are read-only copies."""

    t_s: FloatArray
    p_world_m: FloatArray
    q_xyzw: FloatArray

    def __post_init__(self) -> None:
        t = _frozen(self.t_s)
        p = _frozen(self.p_world_m)
        q = _frozen(self.q_xyzw)
        n = t.shape[0] if t.ndim == 1 else -1
        if t.ndim != 1 or p.shape != (n, 3) or q.shape != (n, 4):
            raise TrajectoryError(
                f"trajectory needs t (N,), p (N, 3), q (N, 4); got {t.shape}, {p.shape}, {q.shape}"
            )
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "p_world_m", p)
        object.__setattr__(self, "q_xyzw", q)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def _check_arrays(path: object, t: FloatArray, p: FloatArray, q: FloatArray) -> None:
    if t.ndim != 1 or p.shape != (t.shape[0], 3) or q.shape != (t.shape[0], 4):
        raise _error(path, f"need t (N,), p (N, 3), q (N, 4); got {t.shape}, {p.shape}, {q.shape}")
    for name, a in (("t", t), ("p", p), ("q", q)):
        if a.size == 0:
            continue
        bad = np.flatnonzero(~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1))
        if bad.size:
            raise _error(path, f"pose {int(bad[0])}: {name} is not finite")
    if t.size > 1:
        back = np.flatnonzero(np.diff(t) <= 0)
        if back.size:
            i = int(back[0]) + 1
            raise _error(
                path,
                f"pose {i}: stamp {float(t[i])!r} s is not after the previous one ({float(t[i - 1])!r} s)",
            )


def write_tum(path: Path, t_s: ArrayLike, p_world_m: ArrayLike, q_xyzw: ArrayLike) -> None:
    """Write a TUM file (stamps strictly increasing, all finite). Zero poses write only the header."""
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(p_world_m, dtype=np.float64)
    q = np.asarray(q_xyzw, dtype=np.float64)
    _check_arrays(path, t, p, q)
    lines = [HEADER]
    lines.extend(
        " ".join(f"{v:.9f}" for v in (ti, *pi, *qi))
        for ti, pi, qi in zip(t.tolist(), p.tolist(), q.tolist(), strict=True)
    )
    text = "\n".join(lines) + "\n"
    try:
        atomic.write_text(Path(path), text, newline="\n")
    except OSError as err:
        raise _error(path, f"cannot write: {err.strerror}") from err


def write_trajectory(path: Path, traj: Trajectory) -> None:
    write_tum(path, traj.t_s, traj.p_world_m, traj.q_xyzw)


def _unit_guess(t: float) -> str:
    """What a stamp too large for seconds probably counts: the unit in which it is a date of
    1990-2100 (epoch stamps), else any of them (a clock since boot)."""
    for unit, scale in (("milliseconds", 1e3), ("microseconds", 1e6), ("nanoseconds", 1e9)):
        if 6.3e8 <= abs(t) / scale <= 4.1e9:
            return f"epoch {unit}"
    return "milli-, micro- or nanoseconds"


def _parse_lines(path: object, lines: Iterable[str]) -> tuple[list[list[float]], list[int]]:
    rows: list[list[float]] = []
    line_nos: list[int] = []
    for n, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        tokens = text.split()
        commas = _COMMAS_HINT if "," in text and len(text.replace(",", " ").split()) == 8 else ""
        if len(tokens) != 8:
            raise _error(path, f"expected 8 columns (t x y z qx qy qz qw), got {len(tokens)}{commas}", n)
        values: list[float] = []
        for name, tok in zip(_COLUMNS, tokens, strict=True):
            try:
                v = float(tok)
            except ValueError:
                hint = _BOM_HINT if tok[:1] == "\ufeff" else (commas if "," in tok else "")
                raise _error(path, f"column {name}: {tok!r} is not a number{hint}", n) from None
            if not math.isfinite(v):
                raise _error(path, f"column {name}: {tok!r} is not finite", n)
            values.append(v)
        t = values[0]
        if abs(t) > NANOSECOND_LIKE_S:
            raise _error(path, f"stamp {tokens[0]} looks like {_unit_guess(t)}; TUM stamps are seconds", n)
        if rows:
            prev = rows[-1][0]
            if t == prev:
                raise _error(path, f"duplicate stamp {tokens[0]} (also at line {line_nos[-1]})", n)
            if t < prev:
                raise _error(path, f"stamp {tokens[0]} is before the previous one at line {line_nos[-1]}", n)
        norm = math.sqrt(sum(c * c for c in values[4:]))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise _error(path, f"quaternion norm {norm:.6g} is not 1", n)
        rows.append(values)
        line_nos.append(n)
    return rows, line_nos


def read_tum(path: Path) -> Trajectory:
    """Read a TUM file strictly (see the module docstring); `#` comments and blank lines skipped."""
    try:
        text = text_files.read_text(Path(path), max_bytes=text_files.MAX_TRAJECTORY_BYTES)
    except UnicodeDecodeError as err:
        raise _error(path, text_files.not_text(err)) from err
    except OSError as err:
        raise _error(path, f"cannot read: {err.strerror}") from err
    return tum_from_text(path, text)


def tum_from_text(path: Path, text: str) -> Trajectory:
    """`read_tum` of text already read from `path` (a pipe can be read only once). A UTF-8
    byte-order mark at its start (Windows editors write one) is not part of the data, as for evo."""
    rows, _ = _parse_lines(path, text.removeprefix("\ufeff").splitlines())
    if not rows:
        raise _error(path, "no poses (only comments or blank lines)")
    a = np.array(rows, dtype=np.float64)
    return Trajectory(t_s=a[:, 0], p_world_m=a[:, 1:4], q_xyzw=a[:, 4:8])


def trajectory_from_records(poses: Iterable[tuple[int, Any, Any]]) -> Trajectory:
    """(t_ns, p_world_m, q_xyzw) tuples (e.g. from rosmsg.pose_from_msg) -> Trajectory in seconds."""
    items = list(poses)
    t = np.array([int(ti) / 1_000_000_000 for ti, _, _ in items], dtype=np.float64)  # correctly rounded
    p = np.array([np.asarray(pi, dtype=np.float64).reshape(3) for _, pi, _ in items]).reshape(-1, 3)
    q = np.array([np.asarray(qi, dtype=np.float64).reshape(4) for _, _, qi in items]).reshape(-1, 4)
    return Trajectory(t_s=t, p_world_m=p, q_xyzw=q)
