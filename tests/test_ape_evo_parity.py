"""Parity of dvnfc's APE with evo's (GPL-3.0, a test-only reference; dvnfc_cli never imports it).

Both sides read the same TUM files written here: a smooth random reference and estimates with
jittered stamps, a time offset, missing poses, noise, a denser clock, and a rotated, translated
and scaled copy; statistics, matched pairs and the alignment must agree to 1e-6.
"""

from __future__ import annotations

import copy
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvnfc_cli.core import metrics as m
from dvnfc_cli.io.tum import read_tum, write_tum
from dvnfc_cli.score.ape import ApeResult, ape_tum

evo = pytest.importorskip("evo")
from evo import main_ape  # noqa: E402
from evo.core import geometry, sync  # noqa: E402
from evo.core.metrics import APE, PoseRelation  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402
from evo.tools import file_interface  # noqa: E402

TOL_M = 1e-6
T0_S = 1_700_000_000.0  # epoch-like stamps, as real logs have


@pytest.fixture(autouse=True)
def _quiet_evo() -> None:
    logging.getLogger("evo").setLevel(logging.ERROR)


# --------------------------------------------------------------------------- inputs


def _smooth(t: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random path (sums of sines) and yaw-pitch-roll attitude at stamps t (s)."""
    rng = np.random.default_rng(seed)
    tau = t - T0_S
    p = np.zeros((t.size, 3))
    for axis in range(3):
        for _ in range(3):
            amp, w, phase = rng.uniform(0.5, 4.0), rng.uniform(0.05, 0.5), rng.uniform(0, 2 * np.pi)
            p[:, axis] += amp * np.sin(w * tau + phase)
    p[:, 0] += 0.2 * tau
    q_xyzw = Rotation.from_euler("zyx", np.column_stack([0.1 * tau, 0.1 * np.sin(tau), 0.05 * tau])).as_quat()
    return p, q_xyzw


def _write_tum(path: Path, t: np.ndarray, p: np.ndarray, q_xyzw: np.ndarray) -> Path:
    write_tum(path, t, p, q_xyzw)
    return path


def _read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    traj = read_tum(path)
    return traj.t_s, traj.p_world_m


def _case(name: str, tmp: Path) -> tuple[Path, Path, float]:
    """(ref.tum, est.tum, offset_s to pass) for a named estimate."""
    rng = np.random.default_rng({"jitter_offset_missing": 1, "dense_estimate": 2, "transformed": 3}[name])
    t_ref = T0_S + np.arange(1200) * 0.05
    p_ref, q_ref = _smooth(t_ref, seed=1)
    if name == "jitter_offset_missing":
        keep = np.sort(rng.choice(t_ref.size, size=1000, replace=False))
        t_true = t_ref[keep] + rng.uniform(-0.012, 0.012, keep.size)  # some beyond 0.01 s
        p_est, q_est = _smooth(t_true, seed=1)
        p_est += rng.normal(0.0, 0.03, p_est.shape)
        t_est, offset = t_true + 0.5, -0.5
    elif name == "dense_estimate":  # longer than the reference: the reference queries it
        t_est = T0_S + 5.0 + np.arange(5000) * 0.01 + rng.uniform(-0.001, 0.001, 5000)
        p_est, q_est = _smooth(t_est, seed=1)
        p_est += rng.normal(0.0, 0.05, p_est.shape)
        offset = 0.0
    elif name == "transformed":
        keep = np.sort(rng.choice(t_ref.size, size=900, replace=False))
        t_est = t_ref[keep] + rng.uniform(-0.003, 0.003, keep.size)
        p_true, q_est = _smooth(t_est, seed=1)
        R = Rotation.from_euler("zyx", [0.8, -0.3, 0.2]).as_matrix()
        p_est = 1.3 * p_true @ R.T + np.array([5.0, -3.0, 2.0]) + rng.normal(0.0, 0.01, p_true.shape)
        offset = 0.0
    else:
        raise AssertionError(name)
    ref = _write_tum(tmp / "ref.tum", t_ref, p_ref, q_ref)
    est = _write_tum(tmp / "est.tum", t_est, p_est, q_est)
    return ref, est, offset


def _ours(ref: Path, est: Path, *, align: str, offset_s: float, max_diff_s: float = 0.01) -> ApeResult:
    return ape_tum(ref, est, align=align, max_diff_s=max_diff_s, offset_s=offset_s)


def _assert_stats_equal(ours: dict[str, float], theirs: dict[str, float]) -> None:
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        assert ours[key] == pytest.approx(theirs[key], abs=TOL_M), key


# --------------------------------------------------------------------------- parity


@pytest.mark.parametrize("align", ["none", "se3", "sim3"])
@pytest.mark.parametrize("case", ["jitter_offset_missing", "dense_estimate", "transformed"])
def test_ape_matches_evo(case: str, align: str, tmp_path: Path) -> None:
    ref_path, est_path, offset = _case(case, tmp_path)
    ours = _ours(ref_path, est_path, align=align, offset_s=offset)

    traj_ref = file_interface.read_tum_trajectory_file(str(ref_path))
    traj_est = file_interface.read_tum_trajectory_file(str(est_path))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=0.01, offset_2=offset)
    result = main_ape.ape(
        copy.deepcopy(traj_ref),
        copy.deepcopy(traj_est),
        PoseRelation.translation_part,
        align=align != "none",
        correct_scale=align == "sim3",
    )

    assert ours.n_matched == traj_est.num_poses == len(result.np_arrays["error_array"])
    # not every pose matches (jitter, missing poses, partial overlap) but most do
    assert 0.5 * min(len(traj_ref.timestamps), 900) < ours.n_matched
    t_ref_all, _ = _read_tum(ref_path)
    t_est_all, _ = _read_tum(est_path)
    np.testing.assert_array_equal(t_ref_all[ours.idx_ref], traj_ref.timestamps)
    np.testing.assert_array_equal(t_est_all[ours.idx_est], traj_est.timestamps)
    np.testing.assert_allclose(ours.errors_m, result.np_arrays["error_array"], rtol=0, atol=TOL_M)
    _assert_stats_equal(ours.stats.as_dict(), result.stats)
    if align == "none":
        assert ours.alignment is None
    else:
        assert ours.alignment is not None
        np.testing.assert_allclose(
            ours.alignment.matrix(), result.np_arrays["alignment_transformation_sim3"], atol=1e-9
        )
    if case == "transformed" and align == "sim3":
        assert ours.alignment is not None and ours.alignment.scale == pytest.approx(1 / 1.3, rel=1e-3)
        assert ours.stats.rmse < 0.02  # only the noise is left


def test_ape_matches_the_evo_ape_cli(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("evo_ape")
    cli = str(exe) if exe.exists() else shutil.which("evo_ape")
    if cli is None:
        pytest.skip("evo_ape executable not found")
    ref_path, est_path, offset = _case("jitter_offset_missing", tmp_path)
    res_zip = tmp_path / "res.zip"
    # CLI defaults: --t_max_diff 0.01, no alignment; --t_offset shifts the estimate
    cmd = [cli, "tum", str(ref_path), str(est_path), "--t_offset", str(offset)]
    cmd += ["--save_results", str(res_zip), "--no_warnings", "--silent"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    result = file_interface.load_res_file(res_zip)
    ours = _ours(ref_path, est_path, align="none", offset_s=offset)
    assert ours.n_matched == len(result.np_arrays["error_array"])
    np.testing.assert_allclose(ours.errors_m, result.np_arrays["error_array"], atol=TOL_M)
    _assert_stats_equal(ours.stats.as_dict(), result.stats)
    # the default window matters: with 0.02 s more of the jittered poses match
    assert (
        _ours(ref_path, est_path, align="none", offset_s=offset, max_diff_s=0.02).n_matched > ours.n_matched
    )


def test_association_matches_evo_on_random_stamps() -> None:
    rng = np.random.default_rng(0)
    for trial in range(600):
        n1, n2 = int(rng.integers(0, 25)), int(rng.integers(1, 25))
        grid = trial % 3
        if grid == 0:  # coarse grid: many exact ties and duplicates
            s1, s2 = rng.integers(0, 20, n1) * 0.005, rng.integers(0, 20, n2) * 0.005
        elif grid == 1:
            s1, s2 = np.round(rng.uniform(0, 0.1, n1), 3), np.round(rng.uniform(0, 0.1, n2), 3)
        else:
            s1, s2 = T0_S + rng.uniform(0, 0.2, n1), T0_S + rng.uniform(0, 0.2, n2)
        if trial % 2:
            s2 = np.sort(s2)  # evo's binary-search branch; otherwise its linear branch
        max_diff = float(rng.choice([0.0, 0.005, 0.01, 0.02]))
        offset = float(rng.choice([0.0, 0.005, -0.01]))
        i1, i2 = sync.matching_time_indices(s1, s2.copy(), max_diff, offset)
        j1, j2 = m.matching_time_indices(s1, s2, max_diff_s=max_diff, offset_2_s=offset)
        assert (j1.tolist(), j2.tolist()) == (list(i1), list(i2)), (s1, s2, max_diff, offset)


@pytest.mark.parametrize(
    "s2",
    [[0.0, np.nan, 1.0], [0.0, 1.0, np.inf, np.inf], [np.inf, 0.0, 1.0, 0.5], [1.0, -np.inf, 0.0]],
)
def test_association_matches_evo_on_non_finite_stamps(s2: list[float]) -> None:
    s1 = np.array([0.0, 0.5, 1.0, np.inf, -np.inf, np.nan])
    with np.errstate(invalid="ignore"):
        i1, i2 = sync.matching_time_indices(s1, np.array(s2), 0.01, 0.0)
    j1, j2 = m.matching_time_indices(s1, s2)
    assert (j1.tolist(), j2.tolist()) == (list(i1), list(i2))


def test_associate_matches_evo_associate_trajectories_sides() -> None:
    """Which trajectory queries (the shorter; the estimate when as long) and the offset sign."""
    rng = np.random.default_rng(3)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (1, 1))
    for n_ref, n_est in [(30, 30), (20, 35), (35, 20)]:
        t_ref = np.sort(rng.integers(0, 40, n_ref) * 0.005)
        t_est = np.sort(rng.integers(0, 40, n_est) * 0.005) + 0.01

        def traj(t: np.ndarray) -> PoseTrajectory3D:
            xyz = np.column_stack([np.arange(t.size), np.zeros(t.size), np.zeros(t.size)]).astype(float)
            return PoseTrajectory3D(xyz, np.roll(np.repeat(q, t.size, axis=0), 1, axis=1), t)

        r, e = sync.associate_trajectories(traj(t_ref), traj(t_est), max_diff=0.004, offset_2=-0.01)
        i_ref, i_est = m.associate(t_ref, t_est, max_diff_s=0.004, offset_s=-0.01)
        assert i_ref.tolist() == r.positions_xyz[:, 0].astype(int).tolist()
        assert i_est.tolist() == e.positions_xyz[:, 0].astype(int).tolist()


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_matches_evo(with_scale: bool) -> None:
    rng = np.random.default_rng(11)
    for seed in range(20):
        src = rng.normal(size=(int(rng.integers(3, 60)), 3)) * rng.uniform(0.1, 100.0)
        dst = rng.normal(size=src.shape) * 3.0 + src @ Rotation.random(random_state=seed).as_matrix().T
        if seed % 5 == 0:
            dst = dst * np.array([1.0, -1.0, 1.0])  # reflected: both must return a rotation
        R, t, s = m.umeyama(src, dst, with_scale=with_scale)
        R_e, t_e, s_e = geometry.umeyama_alignment(src.T, dst.T, with_scale)
        np.testing.assert_allclose(R, R_e, atol=1e-9)
        np.testing.assert_allclose(t, t_e, atol=1e-9 * max(1.0, float(np.abs(t_e).max())))
        assert s == pytest.approx(s_e, rel=1e-12)


def test_error_stats_match_evo() -> None:
    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 1000):
        metric = APE(PoseRelation.translation_part)
        metric.error = np.abs(rng.normal(size=n))
        _assert_stats_equal(m.error_stats(metric.error).as_dict(), metric.get_all_statistics())
