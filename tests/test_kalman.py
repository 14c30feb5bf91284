"""Local Kalman filter (DESIGN 1.2): closed forms, filterpy and numpy references, robustness, consistency."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy import stats

from dvnfc_cli.config import KalmanConfig
from dvnfc_cli.core.kalman import H_POS, LocalKF, cv_F, cv_Q, predict, update
from dvnfc_cli.errors import InputError

NS = 1_000_000_000


def random_spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def random_sequence(rng: np.random.Generator, n: int, miss_prob: float = 0.3):
    """(t_ns, z, R) with variable dt (5..120 ms), misses, a few misses before the first detection."""
    t_ns = 1_000_000_000
    seq = []
    for k in range(n):
        t_ns += int(rng.integers(5_000_000, 120_000_000))
        if k < 3 or rng.random() < miss_prob:
            seq.append((t_ns, None, None))
        else:
            z = np.array([3.0, -2.0, 1.0]) + 0.5 * k * 0.05 + rng.normal(scale=0.2, size=3)
            seq.append((t_ns, z, random_spd(rng, 3, 0.05)))
    return seq


def reference_kf(seq, cfg: KalmanConfig):
    """Closed-form numpy KF written independently of the module (kron blocks, solve, Joseph)."""
    out = []
    x = P = None
    t_prev = None
    for t_ns, z, R in seq:
        if x is None:
            if z is None:
                out.append(None)
                continue
            x = np.r_[z, 0.0, 0.0, 0.0]
            P = np.zeros((6, 6))
            P[:3, :3] = R
            P[3:, 3:] = cfg.init_vel_sigma_mps**2 * np.eye(3)
            t_prev = t_ns
            out.append((x.copy(), P.copy()))
            continue
        dt = (t_ns - t_prev) / NS
        t_prev = t_ns
        F = np.kron(np.array([[1.0, dt], [0.0, 1.0]]), np.eye(3))
        G = np.array([[dt * dt / 2.0], [dt]])
        Q = cfg.accel_sigma_mps2**2 * np.kron(G @ G.T, np.eye(3))
        x = F @ x
        P = F @ P @ F.T + Q
        if z is not None:
            H = np.hstack([np.eye(3), np.zeros((3, 3))])
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T  # S symmetric: (P H^T S^-1) = (S^-1 H P)^T
            x = x + K @ (z - H @ x)
            J = np.eye(6) - K @ H
            P = J @ P @ J.T + K @ R @ K.T
        out.append((x.copy(), P.copy()))
    return out


def filterpy_by_hand(seq, cfg: KalmanConfig):
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.H = H_POS.copy()
    out = []
    started = False
    t_prev = 0
    for t_ns, z, R in seq:
        if not started:
            if z is None:
                out.append(None)
                continue
            kf.x = np.r_[z, 0.0, 0.0, 0.0]
            kf.P = np.diag([0.0] * 6)
            kf.P[:3, :3] = R
            kf.P[3:, 3:] = cfg.init_vel_sigma_mps**2 * np.eye(3)
            started = True
        else:
            dt = (t_ns - t_prev) / NS
            kf.predict(F=cv_F(dt), Q=cv_Q(dt, cfg.accel_sigma_mps2))
            if z is not None:
                kf.update(z, R=R, H=H_POS)
        t_prev = t_ns
        out.append((kf.x.copy(), kf.P.copy()))
    return out


def procedure_form(seq, cfg: KalmanConfig):
    out = []
    x = P = None
    t_prev = 0
    for t_ns, z, R in seq:
        if x is None:
            if z is None:
                out.append(None)
                continue
            x = np.r_[z, np.zeros(3)]
            P = np.zeros((6, 6))
            P[:3, :3] = R
            P[3:, 3:] = cfg.init_vel_sigma_mps**2 * np.eye(3)
        else:
            dt = (t_ns - t_prev) / NS
            x, P = predict(x, P, cv_F(dt), cv_Q(dt, cfg.accel_sigma_mps2))
            if z is not None:
                x, P = update(x, P, z, R, H_POS)
        t_prev = t_ns
        out.append((x, P))
    return out


def run_wrapper(seq, cfg: KalmanConfig):
    kf = LocalKF(cfg, uav_id="uav1")
    out = []
    for t_ns, z, R in seq:
        est = kf.step(t_ns, z, R)
        out.append(None if est is None else (est.x, est.P))
    return kf, out


def assert_same(a, b, tol=1e-12):
    assert len(a) == len(b)
    for k, (ea, eb) in enumerate(zip(a, b, strict=True)):
        assert (ea is None) == (eb is None), k
        if ea is None:
            continue
        np.testing.assert_allclose(ea[0], eb[0], rtol=0, atol=tol, err_msg=f"x at {k}")
        np.testing.assert_allclose(ea[1], eb[1], rtol=0, atol=tol, err_msg=f"P at {k}")


def test_cv_F_is_a_semigroup_with_the_paper_block_form():
    F = cv_F(0.25)
    np.testing.assert_array_equal(F[:3, :3], np.eye(3))
    np.testing.assert_array_equal(F[:3, 3:], 0.25 * np.eye(3))
    np.testing.assert_array_equal(F[3:, :3], np.zeros((3, 3)))
    np.testing.assert_array_equal(F[3:, 3:], np.eye(3))
    np.testing.assert_allclose(cv_F(0.1) @ cv_F(0.3), cv_F(0.4), atol=1e-15)
    np.testing.assert_allclose(cv_F(0.7) @ cv_F(-0.7), np.eye(6), atol=1e-15)


def test_cv_Q_is_white_noise_acceleration_rank_3():
    dt, q = 0.05, 1.5
    Q = cv_Q(dt, q)
    G = np.kron(np.array([[dt**2 / 2.0], [dt]]), np.eye(3))  # 6x3, acceleration input matrix
    np.testing.assert_allclose(Q, q**2 * G @ G.T, atol=1e-18)
    np.testing.assert_allclose(Q, Q.T, atol=0)
    eig = np.linalg.eigvalsh(Q)
    assert np.all(eig > -1e-18)
    assert np.sum(eig > 1e-12 * eig.max()) == 3
    np.testing.assert_array_equal(cv_Q(0.0, q), np.zeros((6, 6)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wrapper_equals_filterpy_numpy_reference_and_procedure_form(seed):
    cfg = KalmanConfig()
    seq = random_sequence(np.random.default_rng(seed), 300)
    kf, wrapped = run_wrapper(seq, cfg)
    assert kf.reinits == 0  # the sequence has no gap > max_gap_s: a plain KF throughout
    assert wrapped[0] is None and wrapped[-1] is not None
    assert_same(wrapped, reference_kf(seq, cfg))
    assert_same(wrapped, filterpy_by_hand(seq, cfg))
    assert_same(wrapped, procedure_form(seq, cfg))
    assert kf.misses == sum(z is None for _, z, _ in seq)
    assert kf.updates == sum(z is not None for _, z, _ in seq)


def test_pure_functions_do_not_modify_inputs():
    rng = np.random.default_rng(4)
    x, P, R = rng.normal(size=6), random_spd(rng, 6, 1.0), random_spd(rng, 3, 0.1)
    z = rng.normal(size=3)
    copies = [a.copy() for a in (x, P, z, R)]
    predict(x, P, cv_F(0.1), cv_Q(0.1, 1.0))
    update(x, P, z, R, H_POS)
    for a, b in zip((x, P, z, R), copies, strict=True):
        np.testing.assert_array_equal(a, b)


def test_initialisation_from_first_measurement():
    cfg = KalmanConfig(init_vel_sigma_mps=0.7)
    kf = LocalKF(cfg, uav_id="uav2")
    assert kf.step(10, None, None) is None
    assert kf.estimate is None
    R = np.diag([0.01, 0.02, 0.09])
    est = kf.step(20, np.array([1.0, 2.0, 3.0]), R)
    assert est is not None and est.uav_id == "uav2" and est.t_ns == 20
    np.testing.assert_array_equal(est.x, [1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(est.P[:3, :3], R)
    np.testing.assert_array_equal(est.P[3:, 3:], 0.7**2 * np.eye(3))
    np.testing.assert_array_equal(est.P[:3, 3:], np.zeros((3, 3)))
    assert kf.estimate is est


def test_duplicate_and_out_of_order_stamps_are_dropped_and_counted():
    cfg = KalmanConfig()
    seq = random_sequence(np.random.default_rng(7), 60)
    _, clean = run_wrapper(seq, cfg)
    kf = LocalKF(cfg, uav_id="uav1")
    out = []
    rng = np.random.default_rng(8)
    for k, (t_ns, z, R) in enumerate(seq):
        out.append(kf.step(t_ns, z, R))
        if k > 5 and k % 7 == 0:  # a duplicate stamp and an older one, with junk measurements
            before = kf.estimate
            assert kf.step(t_ns, rng.normal(size=3), np.eye(3)) is None
            assert kf.step(t_ns - 3_000_000, rng.normal(size=3), np.eye(3)) is None
            assert kf.estimate is before
    n_injected = sum(1 for k in range(len(seq)) if k > 5 and k % 7 == 0)
    assert kf.dropped_stale == 2 * n_injected
    assert_same([None if e is None else (e.x, e.P) for e in out], clean, tol=0.0)


def test_nonfinite_measurement_is_a_counted_miss():
    cfg = KalmanConfig()
    kf = LocalKF(cfg, uav_id="uav1")
    ref = LocalKF(cfg, uav_id="uav1")
    z0, R0 = np.array([1.0, 0.0, 1.0]), 0.01 * np.eye(3)
    kf.step(0, z0, R0)
    ref.step(0, z0, R0)
    a = kf.step(33_000_000, np.array([np.nan, 0.0, 1.0]), R0)
    b = ref.step(33_000_000, None, None)
    R_bad = R0.copy()
    R_bad[1, 1] = np.inf
    c = kf.step(66_000_000, z0, R_bad)
    d = ref.step(66_000_000, None, None)
    assert kf.rejected_nonfinite == 2 and kf.misses == 2
    for e, f in ((a, b), (c, d)):
        np.testing.assert_array_equal(e.x, f.x)
        np.testing.assert_array_equal(e.P, f.P)


def test_bad_shapes_raise_input_error():
    kf = LocalKF(KalmanConfig(), uav_id="uav1")
    with pytest.raises(InputError):
        kf.step(0, np.zeros(2), np.eye(3))
    with pytest.raises(InputError):
        kf.step(1, np.zeros(3), np.eye(2))
    with pytest.raises(InputError):
        kf.step(2, np.zeros(3), None)


def test_gap_longer_than_max_gap_loses_then_reinitialises():
    cfg = KalmanConfig(max_gap_s=1.0)
    kf = LocalKF(cfg, uav_id="uav1")
    R = 0.01 * np.eye(3)
    for k in range(10):
        kf.step(k * 100_000_000, np.array([0.1 * k, 0.0, 1.0]), R)
    last = 9 * 100_000_000
    assert kf.estimate is not None and kf.estimate.x[3] > 0.5  # it learnt the velocity
    assert kf.step(last + 900_000_000, None, None) is not None  # within the gap: predict-only
    assert kf.step(last + 1_100_000_000, None, None) is None  # beyond it: lost
    assert kf.estimate is None
    est = kf.step(last + 1_200_000_000, np.array([5.0, 5.0, 1.0]), R)
    assert kf.reinits == 1
    np.testing.assert_array_equal(est.x, [5.0, 5.0, 1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(est.P[:3, :3], R)
    # a measurement exactly max_gap after the previous one is still a plain update
    est2 = kf.step(last + 2_200_000_000, np.array([5.0, 5.0, 1.0]), R)
    assert kf.reinits == 1 and est2.P[0, 0] < R[0, 0]


def test_tracking_a_constant_velocity_target_converges():
    rng = np.random.default_rng(11)
    cfg = KalmanConfig(accel_sigma_mps2=0.05)
    kf = LocalKF(cfg, uav_id="uav1")
    v = np.array([0.8, -0.3, 0.1])
    p0 = np.array([1.0, 2.0, 1.0])
    R = np.diag([0.05, 0.05, 0.2]) ** 2
    t_ns = 0
    for _ in range(600):
        t_ns += int(rng.integers(20_000_000, 50_000_000))
        truth = p0 + v * t_ns / NS
        est = kf.step(t_ns, truth + rng.multivariate_normal(np.zeros(3), R), R)
    assert est is not None
    assert np.linalg.norm(est.x[3:] - v) < 0.03
    assert np.linalg.norm(est.x[:3] - truth) < 0.1
    assert est.P[0, 0] < R[0, 0] / 4  # filtering beats a single measurement


def test_innovations_and_errors_are_chi2_when_the_model_is_right():
    """Truth drawn from the filter's own model (variable dt): NIS ~ chi2(3), NEES ~ chi2(6)."""
    rng = np.random.default_rng(3)
    cfg = KalmanConfig(accel_sigma_mps2=1.0, init_vel_sigma_mps=1.0)
    kf = LocalKF(cfg, uav_id="uav1")
    R = np.diag([0.02, 0.03, 0.1])
    x_true = np.r_[0.0, 0.0, 1.0, rng.normal(scale=1.0, size=3)]
    t_ns = 0
    z = x_true[:3] + rng.multivariate_normal(np.zeros(3), R)
    kf.step(t_ns, z, R)
    nis, nees = [], []
    n = 2000
    for _ in range(n):
        dt_ns = int(rng.integers(10_000_000, 100_000_000))
        t_ns += dt_ns
        dt = dt_ns / NS
        x_true = cv_F(dt) @ x_true + rng.multivariate_normal(np.zeros(6), cv_Q(dt, cfg.accel_sigma_mps2))
        z = x_true[:3] + rng.multivariate_normal(np.zeros(3), R)
        est = kf.step(t_ns, z, R)
        nis.append(kf.last_nis)
        e = x_true - est.x
        nees.append(float(e @ np.linalg.solve(est.P, e)))
    lo3, hi3 = stats.chi2.ppf([0.0005, 0.9995], 3 * n) / n
    assert lo3 < np.mean(nis) < hi3  # innovations of a consistent filter are white: exact bound
    # estimation errors are correlated in time, so the mean NEES gets a looser band around 6
    assert 5.0 < np.mean(nees[100:]) < 7.0
