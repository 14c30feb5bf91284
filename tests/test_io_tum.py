"""TUM trajectory files: lossless-enough round trip, evo reads them, strict parsing with line numbers."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from dvnfc_cli.errors import TrajectoryError
from dvnfc_cli.io.tum import Trajectory, read_tum, trajectory_from_records, write_tum

RNG = np.random.default_rng(3)


def _traj(n: int = 50, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = t0 + np.cumsum(RNG.uniform(0.001, 0.1, n))
    p = RNG.normal(scale=20.0, size=(n, 3))
    q = RNG.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return t, p, q


@pytest.mark.parametrize("t0", [0.0, 1_700_000_000.0])
def test_round_trip_within_a_nanosecond_and_a_nanometre(tmp_path: Path, t0: float) -> None:
    t, p, q = _traj(t0=t0)
    path = tmp_path / "traj.tum"
    write_tum(path, t, p, q)
    tr = read_tum(path)
    assert isinstance(tr, Trajectory) and len(tr) == 50
    # 9 decimals: 0.5e-9 rounding, plus the float64 spacing of the value itself
    np.testing.assert_allclose(tr.t_s, t, rtol=0, atol=0.5e-9 + np.spacing(t.max()))
    np.testing.assert_allclose(tr.p_world_m, p, rtol=0, atol=0.6e-9)
    np.testing.assert_allclose(tr.q_xyzw, q, rtol=0, atol=0.6e-9)


def test_file_layout(tmp_path: Path) -> None:
    path = tmp_path / "a.tum"
    write_tum(path, [0.5, 1.0], [[1, 2, 3], [4, 5, 6]], [[0, 0, 0, 1], [0, 0, 1, 0]])
    assert path.read_text() == (
        "# t x y z qx qy qz qw\n"
        "0.500000000 1.000000000 2.000000000 3.000000000 0.000000000 0.000000000 0.000000000 1.000000000\n"
        "1.000000000 4.000000000 5.000000000 6.000000000 0.000000000 0.000000000 1.000000000 0.000000000\n"
    )


def test_evo_reads_our_files(tmp_path: Path) -> None:
    file_interface = pytest.importorskip("evo.tools.file_interface")
    t, p, q = _traj()
    path = tmp_path / "traj.tum"
    write_tum(path, t, p, q)
    evo_traj = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(evo_traj.timestamps, t, atol=1e-9)
    np.testing.assert_allclose(evo_traj.positions_xyz, p, atol=1e-9)
    # evo stores quaternions as w x y z
    np.testing.assert_allclose(evo_traj.orientations_quat_wxyz, q[:, [3, 0, 1, 2]], atol=1e-9)


def test_comments_blank_lines_and_tabs_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "c.tum"
    path.write_text(
        "# header\n\n  # indented comment\n1.0\t0 0 0 0 0 0 1  # trailing comment\n\n2.0 1 1 1 0 0 0 1\n"
    )
    tr = read_tum(path)
    assert tr.t_s.tolist() == [1.0, 2.0]
    assert tr.p_world_m.tolist() == [[0, 0, 0], [1, 1, 1]]


def test_trajectory_arrays_are_read_only_copies() -> None:
    t = np.array([0.0, 1.0])
    tr = Trajectory(t, np.zeros((2, 3)), np.tile([0.0, 0, 0, 1], (2, 1)))
    t[0] = 5.0
    assert tr.t_s[0] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        tr.p_world_m[0, 0] = 1.0
    with pytest.raises(TrajectoryError, match="t \\(N,\\), p \\(N, 3\\), q \\(N, 4\\)"):
        Trajectory(t, np.zeros((3, 3)), np.zeros((2, 4)))


GOOD = "1.0 0 0 0 0 0 0 1"


@pytest.mark.parametrize(
    ("body", "line", "parts"),
    [
        (f"# c\n{GOOD}\n2.0 0 0 0 0 0 1\n", 3, ["expected 8 columns", "got 7"]),
        (f"{GOOD}\n2.0 0 0 0 0 0 0 1 9\n", 2, ["expected 8 columns", "got 9"]),
        (f"{GOOD}\n2.0 0 abc 0 0 0 0 1\n", 2, ["column y", "'abc' is not a number"]),
        (f"{GOOD}\n2.0 nan 0 0 0 0 0 1\n", 2, ["column x", "not finite"]),
        (f"{GOOD}\n2.0 0 0 inf 0 0 0 1\n", 2, ["column z", "not finite"]),
        (f"{GOOD}\n0.5 0 0 0 0 0 0 1\n", 2, ["stamp 0.5 is before the previous one at line 1"]),
        (f"{GOOD}\n\n1.0 0 0 0 0 0 0 1\n", 3, ["duplicate stamp 1.0", "line 1"]),
        ("1700000000123456789 0 0 0 0 0 0 1\n", 1, ["looks like epoch nanoseconds"]),
        ("1700000000123456 0 0 0 0 0 0 1\n", 1, ["looks like epoch microseconds"]),
        ("1700000000123 0 0 0 0 0 0 1\n", 1, ["looks like epoch milliseconds"]),
        ("86400000000000 0 0 0 0 0 0 1\n", 1, ["looks like milli-, micro- or nanoseconds"]),  # since boot
        (f"{GOOD}\n2.0 0 0 0 0 0 0 0\n", 2, ["quaternion norm 0 is not 1"]),
        (f"{GOOD}\n2.0 0 0 0 0 0 0 2\n", 2, ["quaternion norm 2 is not 1"]),
        ("2.0,0,0,0,0,0,0,1\n", 1, ["expected 8 columns", "got 1"]),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path: Path, body: str, line: int, parts: list[str]) -> None:
    path = tmp_path / "traj.tum"
    path.write_text(body)
    with pytest.raises(TrajectoryError) as info:
        read_tum(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:{line}: "), msg
    for part in parts:
        assert part in msg
    assert info.value.path == str(path)


def test_exact_message_format(tmp_path: Path) -> None:
    path = tmp_path / "traj.tum"
    path.write_text(
        "\n".join([GOOD.replace("1.0", f"{i}.0", 1) for i in range(1, 17)] + ["17.0 0 0 0 0 0 1"])
    )
    with pytest.raises(TrajectoryError) as info:
        read_tum(path)
    assert str(info.value) == f"{path}:17: expected 8 columns (t x y z qx qy qz qw), got 7"


@pytest.mark.parametrize(
    ("content", "part"),
    [
        ("", "no poses"),
        ("# only a comment\n\n", "no poses"),
        (b"\xff\xfe\x00garbage", r"not a text file \(UTF-16 text: save it as UTF-8\)"),
        (gzip.compress(b"1.0 0 0 0 0 0 0 1\n"), r"not a text file \(gzip-compressed: decompress it first\)"),
        (b"1.0 0 0 0 0 0 0 1\n\x80", r"not UTF-8 text \(invalid start byte at byte 18\)"),
    ],
)
def test_empty_or_binary_files(tmp_path: Path, content: str | bytes, part: str) -> None:
    path = tmp_path / "e.tum"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(TrajectoryError, match=part):
        read_tum(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(TrajectoryError, match="cannot read"):
        read_tum(tmp_path / "nope.tum")


def test_write_refuses_what_read_would_refuse(tmp_path: Path) -> None:
    path = tmp_path / "w.tum"
    q1: list[list[float]] = [[0.0, 0.0, 0.0, 1.0]]
    with pytest.raises(TrajectoryError, match="not after the previous one"):
        write_tum(path, [1.0, 1.0], [[0, 0, 0]] * 2, q1 * 2)
    with pytest.raises(TrajectoryError, match="pose 1: p is not finite"):
        write_tum(path, [1.0, 2.0], np.array([[0, 0, 0], [0, np.nan, 0]]), q1 * 2)
    with pytest.raises(TrajectoryError, match=r"need t \(N,\)"):
        write_tum(path, [1.0, 2.0], [[0, 0, 0]], q1 * 2)
    assert not path.exists()
    write_tum(path, [], np.zeros((0, 3)), np.zeros((0, 4)))  # no poses: header only
    assert path.read_text() == "# t x y z qx qy qz qw\n"


def test_trajectory_from_records_converts_ns_to_s() -> None:
    tr = trajectory_from_records(
        [(1_500_000_000, [1, 2, 3], [0, 0, 0, 1]), (2_000_000_001, [4, 5, 6], [0, 0, 1, 0])]
    )
    assert tr.t_s.tolist() == [1.5, 2.000000001]
    assert tr.p_world_m.tolist() == [[1, 2, 3], [4, 5, 6]]
