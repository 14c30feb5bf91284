"""Closed-form checks of dvnfc_cli.core.metrics and the APE errors of dvnfc_cli.score.ape."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvnfc_cli.core import metrics as m
from dvnfc_cli.errors import TrajectoryError
from dvnfc_cli.io.tum import read_tum, write_tum
from dvnfc_cli.score.ape import ape, ape_arrays, ape_tum, read_tum_fast

# --------------------------------------------------------------------------- statistics


def test_error_stats_of_known_arrays() -> None:
    s = m.error_stats([3.0, 4.0])
    assert s.rmse == pytest.approx(math.sqrt(12.5))
    assert (s.mean, s.median, s.std, s.min, s.max, s.sse) == pytest.approx((3.5, 3.5, 0.5, 3.0, 4.0, 25.0))
    s = m.error_stats([1.0, 2.0, 6.0])
    # population std: sqrt(((1-3)^2 + (2-3)^2 + (6-3)^2) / 3)
    assert s.std == pytest.approx(math.sqrt(14.0 / 3.0))
    assert s.median == 2.0 and s.sse == 41.0 and s.rmse == pytest.approx(math.sqrt(41.0 / 3.0))
    assert set(s.as_dict()) == {"rmse", "mean", "median", "std", "min", "max", "sse"}


def test_error_stats_rejects_empty_and_2d() -> None:
    with pytest.raises(TrajectoryError):
        m.error_stats([])
    with pytest.raises(TrajectoryError):
        m.error_stats(np.zeros((2, 2)))


# --------------------------------------------------------------------------- association


def test_associate_picks_nearest_within_max_diff() -> None:
    t_ref = np.array([0.0, 1.0, 2.0, 3.0])
    t_est = np.array([0.004, 1.02, 1.995])  # 1.02 is 20 ms away: unmatched
    i_ref, i_est = m.associate(t_ref, t_est)
    assert i_ref.tolist() == [0, 2] and i_est.tolist() == [0, 2]
    i_ref, i_est = m.associate(t_ref, t_est, max_diff_s=0.05)
    assert i_ref.tolist() == [0, 1, 2] and i_est.tolist() == [0, 1, 2]


def test_associate_offset_is_added_to_the_estimate() -> None:
    t_ref = np.arange(10) * 0.1
    t_est = t_ref[2:7] + 5.0
    assert m.associate(t_ref, t_est)[0].size == 0
    i_ref, i_est = m.associate(t_ref, t_est, offset_s=-5.0)
    assert i_ref.tolist() == [2, 3, 4, 5, 6] and i_est.tolist() == [0, 1, 2, 3, 4]
    # the offset applies to the estimate also when the estimate is the longer trajectory
    t_ref_short = np.array([10.2, 10.3, 10.4])
    t_est_long = np.arange(100) * 0.1
    i_ref, i_est = m.associate(t_ref_short, t_est_long, offset_s=10.0)
    assert i_ref.tolist() == [0, 1, 2] and i_est.tolist() == [2, 3, 4]


def test_associate_shorter_trajectory_queries_the_longer() -> None:
    # Two reference stamps compete for one estimate stamp: the shorter one (estimate) asks,
    # so each estimate pose gets exactly one reference pose and pairs follow the estimate.
    t_ref = np.array([0.0, 0.008, 0.5])
    t_est = np.array([0.007, 0.5])
    i_ref, i_est = m.associate(t_ref, t_est)
    assert i_ref.tolist() == [1, 2] and i_est.tolist() == [0, 1]
    # Reference shorter: each reference pose takes its nearest estimate (repeats allowed).
    i_ref, i_est = m.associate(t_est[:1], t_ref)
    assert i_ref.tolist() == [0] and i_est.tolist() == [1]


def test_associate_tie_rules_follow_evo() -> None:
    t_long = np.array([0.0, 0.01, 0.01, 0.02, 0.03, 0.03])
    # halfway between 0.0 and 0.01 -> the earlier stamp; a duplicated stamp -> the last copy;
    # the final duplicated stamp -> the copy before the last (evo's clamped index).
    i_q, i_l = m.matching_time_indices([0.005, 0.01, 0.03], t_long, max_diff_s=0.006)
    assert i_q.tolist() == [0, 1, 2] and i_l.tolist() == [0, 2, 4]
    # max_diff is inclusive
    i_q, _ = m.matching_time_indices([0.25], [0.0, 0.5], max_diff_s=0.25)
    assert i_q.tolist() == [0]


def test_associate_unsorted_stamps_take_first_nearest() -> None:
    t_long = np.array([0.75, 0.25, 0.5, 0.25, 0.0])
    i_q, i_l = m.matching_time_indices([0.25, 0.0, 0.375, 0.7, 2.0], t_long, max_diff_s=0.2)
    # 0.25 is at 1 and 3 -> 1; 0.375 is exactly halfway between 0.25 (1, 3) and 0.5 (2) -> 1
    assert i_q.tolist() == [0, 1, 2, 3] and i_l.tolist() == [1, 4, 1, 0]


def test_associate_many_poses_is_vectorised() -> None:
    rng = np.random.default_rng(1)
    t_ref = np.arange(200_000) * 0.005
    t_est = np.sort(t_ref + rng.uniform(-0.002, 0.002, t_ref.size))[::2]
    i_ref, i_est = m.associate(t_ref, t_est)
    assert np.array_equal(i_est, np.arange(t_est.size))
    assert np.array_equal(i_ref, np.arange(0, t_ref.size, 2))


# --------------------------------------------------------------------------- alignment and APE


def _random_points(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 3)) * 4.0


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_a_known_transform(with_scale: bool) -> None:
    rng = np.random.default_rng(7)
    R = Rotation.random(random_state=3).as_matrix()
    t = rng.normal(size=3) * 10.0
    s = 1.7 if with_scale else 1.0
    src = _random_points(50, 2)
    dst = s * src @ R.T + t
    R_hat, t_hat, s_hat = m.umeyama(src, dst, with_scale=with_scale)
    np.testing.assert_allclose(R_hat, R, atol=1e-10)
    np.testing.assert_allclose(t_hat, t, atol=1e-9)
    assert s_hat == pytest.approx(s, abs=1e-12)
    assert np.linalg.det(R_hat) == pytest.approx(1.0)


def test_umeyama_returns_a_rotation_for_mirrored_data() -> None:
    src = _random_points(30, 4)
    dst = src * np.array([1.0, 1.0, -1.0])  # a reflection: best proper rotation, det +1
    R_hat, _, _ = m.umeyama(src, dst, with_scale=False)
    assert np.linalg.det(R_hat) == pytest.approx(1.0)


def test_umeyama_rejects_degenerate_points() -> None:
    line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    with pytest.raises(TrajectoryError, match="degenerate"):
        m.umeyama(line, line + 1.0, with_scale=False)
    with pytest.raises(TrajectoryError):
        m.umeyama(np.zeros((0, 3)), np.zeros((0, 3)), with_scale=True)


def test_align_modes() -> None:
    R = Rotation.from_euler("zyx", [0.4, -0.2, 0.1]).as_matrix()
    p_ref = _random_points(40, 5)
    p_est = (p_ref - [1.0, 2.0, 3.0]) @ R / 2.0  # ref = 2 R est + (1, 2, 3)
    out, al = m.align(p_est, p_ref, mode="none")
    np.testing.assert_array_equal(out, p_est)
    assert al.scale == 1.0 and np.array_equal(al.matrix(), np.eye(4))
    out, al = m.align(p_est, p_ref, mode="sim3")
    np.testing.assert_allclose(out, p_ref, atol=1e-9)
    assert al.scale == pytest.approx(2.0)
    np.testing.assert_allclose(al.matrix()[:3, 3], [1.0, 2.0, 3.0], atol=1e-9)
    out, al = m.align(p_est, p_ref, mode=m.AlignMode.SE3)
    assert al.scale == 1.0 and np.linalg.det(al.R) == pytest.approx(1.0)
    # SE(3) cannot undo the scale: residual remains, but it beats no alignment
    assert np.linalg.norm(out - p_ref) < np.linalg.norm(p_est - p_ref)


def test_ape_translation_is_the_distance() -> None:
    e = m.ape_translation([[0, 0, 0], [1, 1, 1]], [[3, 4, 0], [1, 1, 3]])
    np.testing.assert_allclose(e, [5.0, 2.0])


def test_ape_arrays_closed_form_and_json() -> None:
    t = np.arange(100) * 0.1
    p_ref = np.column_stack([t, np.sin(t), np.zeros_like(t)])
    p_est = p_ref + np.array([0.3, 0.0, 0.4])
    res = ape_arrays(t, p_ref, t[::2] + 0.003, p_est[::2])
    assert res.n_matched == 50
    assert res.stats.rmse == pytest.approx(0.5) and res.stats.std == pytest.approx(0.0, abs=1e-12)
    assert res.alignment is None
    assert set(res.to_json()) == {"rmse", "mean", "median", "std", "min", "max", "sse", "n_matched"}
    # an SE(3) alignment removes a pure translation
    res = ape_arrays(t, p_ref, t[::2], p_est[::2], align="se3")
    assert res.stats.max < 1e-9
    assert res.alignment is not None


def test_ape_errors_name_the_problem() -> None:
    t = np.arange(10) * 0.1
    p = np.column_stack([t, t**2, np.zeros_like(t)])
    with pytest.raises(TrajectoryError, match=r"no overlap in time between ref.tum .* and est.tum"):
        ape_arrays(t, p, t + 100.0, p, ref_name="ref.tum", est_name="est.tum")
    with pytest.raises(TrajectoryError, match=r"no poses matched within 0.01 s"):
        ape_arrays(t, p, t + 0.05, p)
    with pytest.raises(TrajectoryError, match="no poses"):
        ape_arrays(t[:0], p[:0], t, p)
    line = np.outer(t, [1.0, 2.0, 3.0])
    with pytest.raises(TrajectoryError, match="cannot align"):
        ape_arrays(t, line, t, line, align="se3")
    assert ape_arrays(t, p, t, p, align="se3").stats.max < 1e-12  # a planar path is not degenerate
    with pytest.raises(TrajectoryError, match="unknown alignment"):
        ape_arrays(t, p, t, p, align="affine")


def test_ape_on_tum_files_names_them(tmp_path: Path) -> None:
    t = 100.0 + np.arange(50) * 0.1
    p = np.column_stack([t, np.cos(t), np.sin(t)])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))
    write_tum(tmp_path / "ref.tum", t, p, q)
    write_tum(tmp_path / "est.tum", t + 0.004, p + np.array([0.0, 0.0, 0.1]), q)
    write_tum(tmp_path / "late.tum", t + 60.0, p, q)
    res = ape_tum(tmp_path / "ref.tum", tmp_path / "est.tum")
    assert res.n_matched == 50 and res.stats.rmse == pytest.approx(0.1)
    same = ape(read_tum(tmp_path / "ref.tum"), read_tum(tmp_path / "est.tum"))
    assert same.stats == res.stats
    with pytest.raises(TrajectoryError, match=r"no overlap in time between .*ref.tum .* and .*late.tum"):
        ape_tum(tmp_path / "ref.tum", tmp_path / "late.tum")
    assert ape_tum(tmp_path / "ref.tum", tmp_path / "late.tum", offset_s=-60.0).stats.max < 1e-9


_GOOD = "1.0 0 0 0 0 0 0 1\n1.5 1e-3 -2.5 3.000000001 0 0 0.6 0.8\n"


@pytest.mark.parametrize(
    "text",
    [
        "# t x y z qx qy qz qw\n" + _GOOD,
        "\n" + _GOOD.replace("\n", "  # inline comment\n") + "\n\n",
        _GOOD.replace("\n", "\r\n"),
        "1700000000.123456789 0.1 0.2 0.3 0 0 0 1\n",
    ],
)
def test_read_tum_fast_equals_read_tum(text: str, tmp_path: Path) -> None:
    path = tmp_path / "a.tum"
    path.write_bytes(text.encode())
    fast, slow = read_tum_fast(path), read_tum(path)
    for name in ("t_s", "p_world_m", "q_xyzw"):
        assert np.array_equal(getattr(fast, name), getattr(slow, name)), name


@pytest.mark.parametrize(
    "text",
    [
        "",
        "# only a header\n",
        "1.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n",  # duplicate stamp
        "2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n",  # going back
        "1.0 0 0 0 0 0 1\n",  # 7 columns
        "1.0 0 nan 0 0 0 0 1\n",
        "1.0 0 0 0 0 0 0 2\n",  # not a unit quaternion
        "1700000000000000000 0 0 0 0 0 0 1\n",  # nanoseconds
        "1.0,0,0,0,0,0,0,1\n",
        "1.0 0 0 0 0 0 0 1\n\ufeff2.0 0 0 0 0 0 0 1\n",  # a byte-order mark inside (at the start: no data)
    ],
)
def test_read_tum_fast_rejects_like_read_tum(text: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.tum"
    path.write_bytes(text.encode())
    with pytest.raises(TrajectoryError) as slow:
        read_tum(path)
    with pytest.raises(TrajectoryError) as fast:
        read_tum_fast(path)
    assert str(fast.value) == str(slow.value)


# --------------------------------------------------------------------------- run metrics


def test_standoff_errors() -> None:
    p_w = np.zeros((2, 3))
    p_u = np.array([[[5.0, 0, 0], [0, 3.0, 4.0]], [[6.0, 0, 0], [np.nan, 0, 0]]])
    e = m.standoff_errors(p_u, p_w, 5.0)
    np.testing.assert_allclose(e[0], [0.0, 0.0])
    assert e[1, 0] == pytest.approx(1.0) and np.isnan(e[1, 1])


def _clock(t_end: float = 20.0, dt: float = 0.01) -> np.ndarray:
    return np.arange(round(t_end / dt) + 1) * dt


def test_settling_time_of_a_decaying_error() -> None:
    t = _clock()
    # errors fall linearly from 3 m at t0=2 to 0 at t=8; tol 0.5 is crossed at t = 7.0
    e = np.clip(3.0 - 0.5 * (t - 2.0), 0.0, 3.0)
    err = np.column_stack([e, 0.5 * e, np.zeros_like(e)])
    assert m.settling_time_s(t, err, 0.5, 2.0, 2.0) == pytest.approx(5.0, abs=0.0101)
    # a tighter band takes longer: 0.1 m is crossed at t = 7.8
    assert m.settling_time_s(t, err, 0.1, 2.0, 2.0) == pytest.approx(5.8, abs=0.0101)


def test_settling_time_never_settles_and_runs_out() -> None:
    t = _clock()
    assert m.settling_time_s(t, np.ones((t.size, 3)), 0.5, 2.0, 0.0) is None
    # enters the band 1 s before the data ends: the 2 s hold cannot be shown
    e = np.where(t < 19.0, 1.0, 0.0)[:, None]
    assert m.settling_time_s(t, e, 0.5, 2.0, 0.0) is None
    # already settled at t0
    assert m.settling_time_s(t, np.zeros((t.size, 2)), 0.5, 2.0, 3.0) == 0.0


def test_settling_time_restarts_when_the_band_is_left() -> None:
    t = _clock()
    e = np.ones(t.size)
    e[(t >= 4.0) & (t < 5.5)] = 0.1  # 1.5 s inside: too short
    e[t >= 9.0] = 0.1  # enters for good at 9 s
    err = np.column_stack([e, np.zeros_like(e)])
    assert m.settling_time_s(t, err, 0.5, 2.0, 1.0) == pytest.approx(8.0)
    # a single excursion during the hold resets it
    e2 = np.where(t >= 3.0, 0.1, 1.0)
    e2[np.argmin(np.abs(t - 4.5))] = 0.9
    assert m.settling_time_s(t, e2[:, None], 0.5, 2.0, 0.0) == pytest.approx(4.51)


def test_settling_time_ignores_inactive_uavs() -> None:
    t = _clock()
    good = np.where(t >= 5.0, 0.1, 2.0)
    failed = np.where(t < 3.0, 2.0, np.nan)  # uav3 fails at 3 s while still out of band
    late = np.where(t >= 6.0, 0.2, np.nan)  # a UAV that only becomes active at 6 s
    err = np.column_stack([good, failed, late])
    assert m.settling_time_s(t, err, 0.5, 2.0, 0.0) == pytest.approx(5.0)
    # no active UAV at all is not settled
    assert m.settling_time_s(t, np.full((t.size, 2), np.nan), 0.5, 2.0, 0.0) is None


def test_min_pairwise_distance() -> None:
    p = np.zeros((3, 3, 3))
    p[:, 0] = [0.0, 0.0, 0.0]
    p[:, 1] = [[10.0, 0, 0], [4.0, 0, 0], [10.0, 0, 0]]
    p[:, 2] = [[0.0, 3.0, 0.0], [np.nan] * 3, [0.0, 8.0, 0.0]]
    assert m.min_pairwise_distance_m(p) == pytest.approx(3.0)
    p[:, 2] = np.nan
    assert m.min_pairwise_distance_m(p) == pytest.approx(4.0)
    assert m.min_pairwise_distance_m(p[:, :1]) is None


def test_path_length_of_a_line_and_a_parabola() -> None:
    s = np.linspace(0.0, 2.0, 7)
    assert m.path_length_m(np.column_stack([3 * s, 4 * s, 0 * s])) == pytest.approx(10.0)
    x = np.linspace(0.0, 1.0, 100_001)
    arc = (2.0 * math.sqrt(5.0) + math.asinh(2.0)) / 4.0  # length of y = x^2 on [0, 1]
    assert m.path_length_m(np.column_stack([x, x**2, 0 * x])) == pytest.approx(arc, abs=1e-9)
    p = np.column_stack([3 * s, 4 * s, 0 * s])
    p[3] = np.nan  # the two segments touching sample 3 are skipped
    assert m.path_length_m(p) == pytest.approx(10.0 * 4 / 6)
    assert m.path_length_m(p[:1]) == 0.0


def test_rms_jerk_of_polynomials() -> None:
    t = np.arange(0.0, 4.0, 0.01)
    a = np.array([0.5, -1.0, 2.0])
    cubic = np.outer(t**3, a) + np.outer(t**2, [1.0, 1.0, 1.0]) + 3.0
    assert m.rms_jerk(t, cubic) == pytest.approx(6.0 * np.linalg.norm(a), rel=1e-6)
    # a non-uniform clock is exact for cubics too
    tn = t + np.random.default_rng(0).uniform(-0.003, 0.003, t.size)
    assert m.rms_jerk(tn, np.outer(tn**3, a)) == pytest.approx(6.0 * np.linalg.norm(a), rel=1e-4)
    # quartic x = t^4: the third difference is exactly the jerk 24 t at each window's middle
    quartic = np.column_stack([t**4, 0 * t, 0 * t])
    mid = t[:-3] + 1.5 * 0.01
    assert m.rms_jerk(t, quartic) == pytest.approx(math.sqrt(np.mean((24.0 * mid) ** 2)), rel=1e-6)
    assert m.rms_jerk(t, np.outer(t, a)) == pytest.approx(0.0, abs=1e-6)
    assert m.rms_jerk(t[:3], cubic[:3]) is None


def test_interp_positions() -> None:
    t = np.array([0.0, 1.0, 3.0])
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [3.0, 0.0, 3.0]])
    q = m.interp_positions([-0.5, 0.0, 0.5, 2.0, 3.0, 3.5], t, p)
    assert np.all(np.isnan(q[[0, 5]]))
    np.testing.assert_allclose(q[1:5], [[0, 0, 0], [0.5, 1.0, 1.5], [2.0, 1.0, 3.0], [3.0, 0.0, 3.0]])
    # a query on a sample returns it even when the next sample is NaN (inactive)
    p2 = p.copy()
    p2[2] = np.nan
    np.testing.assert_allclose(m.interp_positions([1.0], t, p2)[0], [1.0, 2.0, 3.0])
    with pytest.raises(TrajectoryError):
        m.interp_positions([0.0], t[::-1], p)
