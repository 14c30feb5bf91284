"""Multi-UAV fusion (DESIGN 1.3, paper Algorithm 1): references, mode equivalences, robustness, team gain."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dvnfc_cli.config import FusionConfig, FusionMode, KalmanConfig
from dvnfc_cli.core.fusion import Fusion, process_noise
from dvnfc_cli.core.geometry import rot_z
from dvnfc_cli.core.kalman import H_POS, LocalKF, cv_F, predict, update
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import Estimate, TeammateMessage

NS = 1_000_000_000
INF_CFG = FusionConfig(lost_pos_sigma_m=float("inf"))


def random_spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def est(t_ns: int, uav_id: str, x, P) -> Estimate:
    return Estimate(t_ns=int(t_ns), uav_id=uav_id, x=np.asarray(x, float), P=np.asarray(P, float))


def msg(e: Estimate, received_ns: int | None = None) -> TeammateMessage:
    return TeammateMessage(
        received_ns=e.t_ns if received_ns is None else received_ns, estimate=e, sender_p_world_m=np.zeros(3)
    )


def relabel(e: Estimate, uav_id: str) -> Estimate:
    return Estimate(t_ns=e.t_ns, uav_id=uav_id, x=e.x.copy(), P=e.P.copy())


def random_local(rng, t_ns, k):
    x = np.r_[np.array([2.0, 1.0, 1.0]) + 0.02 * k, 0.6, 0.0, 0.0] + rng.normal(scale=0.1, size=6)
    return est(t_ns, "uav1", x, random_spd(rng, 6, 0.05))


def paper_algorithm_1(steps, cfg: FusionConfig):
    """Hand-written Algorithm 1. steps: (t_ns, local | None, [teammate Estimates received before])."""
    own = None
    team: dict[str, Estimate] = {}
    t_prev = None
    C = np.hstack([np.eye(3), np.zeros((3, 3))])
    R_ref = np.diag([cfg.process_pos_sigma_m**2] * 3 + [cfg.process_vel_sigma_mps**2] * 3)
    out = []
    for t_ns, local, received in steps:
        for e in received:
            if e.uav_id not in team or e.t_ns > team[e.uav_id].t_ns:
                team[e.uav_id] = e
        Ts = 0.0 if t_prev is None else (t_ns - t_prev) / NS
        t_prev = t_ns
        members = ([] if own is None else [own]) + [team[k] for k in sorted(team)]
        if not members:
            own = None if local is None else (local.x.copy(), local.P.copy())
            out.append(own)
            if own is not None:
                own = est(t_ns, "me", *own)
            continue
        n = len(members)
        A = np.eye(6)
        A[:3, 3:] = Ts * np.eye(3)
        R = Ts / cfg.process_step_s * R_ref
        x_hat = A @ (sum(m.x for m in members) / n)
        O_hat = A @ (sum(m.P for m in members) / n) @ A.T + R
        if local is None:
            x, O = x_hat, O_hat
        else:
            z, Z = C @ local.x, local.P
            K = O_hat @ C.T @ np.linalg.inv(C @ O_hat @ C.T + C @ Z @ C.T)
            x = x_hat + K @ (z - C @ x_hat)
            IKC = np.eye(6) - K @ C
            O = IKC @ O_hat @ IKC.T + K @ (C @ Z @ C.T) @ K.T
        own = est(t_ns, "me", x, O)
        out.append((x, O))
    return out


def random_paper_steps(rng, n):
    steps = []
    t_ns = 5 * NS
    for k in range(n):
        t_ns += int(rng.integers(10_000_000, 80_000_000))
        local = None if rng.random() < 0.3 else random_local(rng, t_ns, k)
        received = []
        for sender in ("uav2", "uav3"):
            if rng.random() < 0.6:
                age_ns = int(rng.integers(0, 400_000_000))
                x = np.r_[2.0 + 0.02 * k, 1.0, 1.0, 0.5, 0.0, 0.0] + rng.normal(scale=0.2, size=6)
                received.append(est(t_ns - age_ns, sender, x, random_spd(rng, 6, 0.1)))
        steps.append((t_ns, local, received))
    return steps


def run_fusion(f: Fusion, steps):
    out = []
    for t_ns, local, received in steps:
        for e in received:
            f.receive(msg(e))
        r = f.step(t_ns, local)
        out.append(None if r is None else (r.x, r.P))
    return out


def assert_same(a, b, tol=1e-12):
    assert len(a) == len(b)
    for k, (ea, eb) in enumerate(zip(a, b, strict=True)):
        assert (ea is None) == (eb is None), k
        if ea is not None:
            np.testing.assert_allclose(ea[0], eb[0], rtol=0, atol=tol, err_msg=f"x at {k}")
            np.testing.assert_allclose(ea[1], eb[1], rtol=0, atol=tol, err_msg=f"O at {k}")


# -- references ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_paper_mode_equals_hand_written_algorithm_1(seed):
    cfg = dataclasses.replace(INF_CFG, mode=FusionMode.PAPER)
    steps = random_paper_steps(np.random.default_rng(seed), 200)
    f = Fusion("uav1", cfg)
    got = run_fusion(f, steps)
    assert_same(got, paper_algorithm_1(steps, cfg))
    assert f.corrections > 50 and f.predictions_only > 20 and f.dropped_stale > 0


@pytest.mark.parametrize("mode", [FusionMode.PAPER, FusionMode.AGED])
def test_alone_is_the_single_uav_kalman_filter(mode):
    """Alone, fusion is predict(F(Ts), R(Ts)) + update(z = C x_local, Z = C P_local C^T)."""
    cfg = dataclasses.replace(INF_CFG, mode=mode)
    rng = np.random.default_rng(5)
    f = Fusion("uav1", cfg)
    t_ns = NS
    first = random_local(rng, t_ns, 0)
    out0 = f.step(t_ns, first)
    np.testing.assert_array_equal(out0.x, first.x)
    np.testing.assert_array_equal(out0.P, first.P)
    x, P = first.x, first.P
    for k in range(1, 150):
        dt_ns = int(rng.integers(10_000_000, 80_000_000))
        t_ns += dt_ns
        local = None if k % 4 == 0 else random_local(rng, t_ns, k)
        out = f.step(t_ns, local)
        x, P = predict(x, P, cv_F(dt_ns / NS), process_noise(dt_ns / NS, cfg))
        if local is not None:
            x, P = update(x, P, H_POS @ local.x, local.P[:3, :3], H_POS)
        np.testing.assert_allclose(out.x, x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out.P, P, rtol=0, atol=1e-12)
        assert out.uav_id == "uav1" and out.t_ns == t_ns


@pytest.mark.parametrize("mode", [FusionMode.PAPER, FusionMode.AGED])
@pytest.mark.parametrize("n_teammates", [1, 2, 4])
def test_identical_teammates_equal_the_single_uav_filter(mode, n_teammates):
    cfg = dataclasses.replace(INF_CFG, mode=mode)
    rng = np.random.default_rng(9)
    alone, team = Fusion("uav1", cfg), Fusion("uav1", cfg)
    t_ns = NS
    for k in range(120):
        t_ns += int(rng.integers(10_000_000, 80_000_000))
        local = None if k % 5 == 3 else random_local(rng, t_ns, k)
        if team.estimate is not None:
            for j in range(n_teammates):
                team.receive(msg(relabel(team.estimate, f"mate{j}")))
        a, b = alone.step(t_ns, local), team.step(t_ns, local)
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.P, a.P, rtol=0, atol=1e-12)
    assert team.used_teammates_last == n_teammates


def test_aged_equals_paper_when_every_age_is_the_step():
    rng = np.random.default_rng(2)
    paper = Fusion("uav1", dataclasses.replace(INF_CFG, mode=FusionMode.PAPER))
    aged = Fusion("uav1", dataclasses.replace(INF_CFG, mode=FusionMode.AGED, max_age_s=1.0))
    t_prev = None
    t_ns = NS
    for k in range(150):
        t_ns += int(rng.integers(10_000_000, 80_000_000))
        if t_prev is not None:  # teammates' estimates stamped at the previous step: age == Ts
            for sender in ("uav2", "uav3"):
                x = np.r_[2.0 + 0.01 * k, 1.0, 1.0, 0.3, 0.0, 0.0] + rng.normal(scale=0.2, size=6)
                e = est(t_prev, sender, x, random_spd(rng, 6, 0.1))
                paper.receive(msg(e))
                aged.receive(msg(e))
        local = None if k % 3 == 1 else random_local(rng, t_ns, k)
        a, b = paper.step(t_ns, local), aged.step(t_ns, local)
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.P, a.P, rtol=0, atol=1e-12)
        t_prev = t_ns
    assert aged.used_teammates_last == 2 and aged.dropped_old == 0


def test_aged_mode_compensates_message_latency():
    """A teammate's estimate 0.4 s old of a walking worker: aged predicts it to now, paper does not."""
    v = np.array([1.2, 0.0, 0.0])
    truth = lambda t_ns: np.array([0.0, 0.0, 1.0]) + v * t_ns / NS  # noqa: E731
    results = {}
    for mode in (FusionMode.PAPER, FusionMode.AGED):
        f = Fusion("uav3", dataclasses.replace(INF_CFG, mode=mode, max_age_s=1.0))
        P = np.diag([0.01] * 3 + [0.0025] * 3)
        for k in range(1, 60):
            t_ns = k * 33_000_000
            t_sent = t_ns - 400_000_000
            if t_sent > 0:
                f.receive(msg(est(t_sent, "uav1", np.r_[truth(t_sent), v], P), received_ns=t_ns))
            out = f.step(t_ns, None)  # uav3 never sees the worker
        results[mode] = np.linalg.norm(out.x[:3] - truth(t_ns))
    assert results[FusionMode.AGED] < 0.1
    assert results[FusionMode.PAPER] > 0.3


# -- robustness ------------------------------------------------------------------------------


def test_stale_own_nonfinite_and_old_messages_are_dropped():
    cfg = dataclasses.replace(INF_CFG, max_age_s=0.5)
    f = Fusion("uav1", cfg)
    P = 0.1 * np.eye(6)
    newer = est(2 * NS, "uav2", np.r_[1.0, 0, 0, 0, 0, 0], P)
    f.receive(msg(newer))
    f.receive(msg(est(2 * NS - 1, "uav2", np.r_[9.0, 0, 0, 0, 0, 0], P)))  # older
    f.receive(msg(est(2 * NS, "uav2", np.r_[9.0, 0, 0, 0, 0, 0], P)))  # duplicate stamp
    assert f.dropped_stale == 2
    assert f.teammate_messages()["uav2"].estimate is newer
    f.receive(msg(est(3 * NS, "uav1", np.r_[9.0, 0, 0, 0, 0, 0], P)))  # own id: ignored
    assert "uav1" not in f.teammate_messages()
    bad = np.r_[np.nan, 0, 0, 0, 0, 0]
    f.receive(msg(est(3 * NS, "uav3", bad, P)))
    P_bad = P.copy()
    P_bad[4, 4] = np.inf
    f.receive(msg(est(3 * NS, "uav3", np.zeros(6), P_bad)))
    assert f.dropped_nonfinite == 2 and "uav3" not in f.teammate_messages()
    with pytest.raises(InputError):
        f.receive(msg(est(3 * NS, "uav3", np.zeros(3), P)))
    # at 2.4 s the stored uav2 estimate (0.4 s old) is used; at 2.6 s it is too old and removed
    out = f.step(int(2.4 * NS), None)
    np.testing.assert_allclose(out.x, [1.0, 0, 0, 0, 0, 0])
    assert f.used_teammates_last == 1
    local = est(int(2.6 * NS), "uav1", np.r_[5.0, 0, 0, 0, 0, 0], 0.01 * np.eye(6))
    f.step(int(2.6 * NS), local)
    assert f.dropped_old == 1 and f.used_teammates_last == 0 and "uav2" not in f.teammate_messages()
    # paper mode never drops by age
    p = Fusion("uav1", dataclasses.replace(cfg, mode=FusionMode.PAPER))
    p.receive(msg(newer))
    p.step(100 * NS, None)
    assert p.used_teammates_last == 1 and p.dropped_old == 0


def test_stale_step_and_nonfinite_local():
    f = Fusion("uav1", INF_CFG)
    local = est(NS, "uav1", np.r_[1.0, 2.0, 3.0, 0, 0, 0], 0.01 * np.eye(6))
    first = f.step(NS, local)
    assert f.step(NS, local) is None and f.step(NS - 5, local) is None
    assert f.stale_steps == 2 and f.estimate is first
    bad = est(2 * NS, "uav1", np.r_[np.nan, 2.0, 3.0, 0, 0, 0], 0.01 * np.eye(6))
    out = f.step(2 * NS, bad)
    assert f.rejected_nonfinite == 1 and f.predictions_only == 1
    np.testing.assert_allclose(out.x, cv_F(1.0) @ first.x)


def test_no_information_gives_none_and_disabled_returns_the_local_estimate():
    f = Fusion("uav1", FusionConfig())
    assert f.step(NS, None) is None and f.estimate is None
    off = Fusion("uav1", dataclasses.replace(FusionConfig(), enabled=False))
    off.receive(msg(est(NS, "uav2", np.zeros(6), np.eye(6))))
    local = est(2 * NS, "uav1", np.r_[1.0, 2.0, 3.0, 0, 0, 0], 0.01 * np.eye(6))
    assert off.step(2 * NS, local) is local
    assert off.step(3 * NS, None) is None


def test_lost_when_position_sigma_exceeds_the_bound_then_reinitialises():
    cfg = dataclasses.replace(FusionConfig(), lost_pos_sigma_m=1.0)
    f = Fusion("uav1", cfg)
    local = est(0, "uav1", np.r_[1.0, 2.0, 3.0, 0, 0, 0], 0.01 * np.eye(6))
    f.step(0, local)
    n_out = 0
    for k in range(1, 300):
        if f.step(k * 33_000_000, None) is None:
            break
        n_out += 1
    assert 5 < n_out < 299 and f.lost == 1 and f.estimate is None
    t_back = (k + 1) * 33_000_000
    back = f.step(t_back, est(t_back, "uav1", local.x, local.P))
    sig = np.sqrt(np.linalg.eigvalsh(back.P[:3, :3]).max())
    assert sig < 0.2 and f.initialisations == 2


# -- a team of three on one worker -------------------------------------------------------------


LONG_DEPTH_R_CAM = np.diag([0.6**2, 0.03**2, 0.03**2])
"""Camera-frame measurement covariance (x forward here): depth along the viewing direction is worst."""


def simulate_team(rng, *, n_steps, observing, share, cfg=INF_CFG, R_cam=LONG_DEPTH_R_CAM, central=False):
    """Three UAVs on a walking worker; UAV i sees from bearing 120 i deg with covariance R_cam.

    With `central`, hist["central"] also holds one KF fed every observing UAV's view of each frame
    (their information-weighted combination): what a centralised filter would make of them."""
    ids = ["uav1", "uav2", "uav3"]
    kcfg = KalmanConfig()
    kfs = {u: LocalKF(kcfg, uav_id=u) for u in ids}
    fus = {u: Fusion(u, cfg) for u in ids}
    central_kf = LocalKF(kcfg, uav_id="central")
    Rs = {u: rot_z(np.deg2rad(120.0 * i)) @ R_cam @ rot_z(np.deg2rad(120.0 * i)).T for i, u in enumerate(ids)}
    v = np.array([0.7, 0.2, 0.0])
    hist = {u: [] for u in [*ids, "central"]}
    t_ns = 0
    for _ in range(n_steps):
        t_ns += 33_333_333
        truth = np.array([0.0, 0.0, 1.0]) + v * t_ns / NS
        outs = {}
        zs = {}
        for u in ids:
            if u in observing:
                zs[u] = truth + rng.multivariate_normal(np.zeros(3), Rs[u])
                local = kfs[u].step(t_ns, zs[u], Rs[u])
            else:
                local = None
            outs[u] = fus[u].step(t_ns, local)
            hist[u].append((truth, outs[u]))
        if central and zs:
            R_c = np.linalg.inv(sum(np.linalg.inv(Rs[u]) for u in zs))
            z_c = R_c @ sum(np.linalg.inv(Rs[u]) @ zs[u] for u in zs)
            hist["central"].append((truth, central_kf.step(t_ns, z_c, R_c)))
        if share:
            for u, o in outs.items():
                if o is not None:
                    for w in ids:
                        if w != u:
                            fus[w].receive(msg(o, received_ns=t_ns))
    return hist


def rmse(hist):
    return float(np.sqrt(np.mean([np.sum((e.x[:3] - truth) ** 2) for truth, e in hist])))


def test_team_covariance_is_smaller_and_stays_symmetric_pd():
    alone = simulate_team(np.random.default_rng(1), n_steps=200, observing={"uav1"}, share=False)
    team = simulate_team(
        np.random.default_rng(1), n_steps=200, observing={"uav1", "uav2", "uav3"}, share=True
    )
    tr_alone = np.trace(alone["uav1"][-1][1].P[:3, :3])
    tr_team = np.trace(team["uav1"][-1][1].P[:3, :3])
    assert tr_team < 0.7 * tr_alone
    assert rmse(team["uav1"][50:]) < 0.6 * rmse(alone["uav1"][50:])  # the errors shrink too
    for _, e in team["uav1"] + team["uav2"]:
        O = e.P
        assert np.max(np.abs(O - O.T)) <= 1e-12 * np.max(np.abs(O))
        assert np.linalg.eigvalsh(0.5 * (O + O.T)).min() > 0.0


def test_uav_without_detections_follows_the_team():
    hist = simulate_team(np.random.default_rng(4), n_steps=200, observing={"uav1", "uav2"}, share=True)
    blind = hist["uav3"]
    assert blind[0][1] is None  # nothing received yet at the first step
    assert all(e is not None for _, e in blind[1:])
    err_blind = [np.linalg.norm(e.x[:3] - truth) for truth, e in blind[50:]]
    err_seer = [np.linalg.norm(e.x[:3] - truth) for truth, e in hist["uav1"][50:]]
    assert np.sqrt(np.mean(np.square(err_blind))) < 0.3
    assert np.sqrt(np.mean(np.square(err_blind))) < 2.0 * np.sqrt(np.mean(np.square(err_seer)))
    gap = [
        np.linalg.norm(b.x[:3] - s.x[:3])
        for (_, b), (_, s) in zip(blind[50:], hist["uav1"][50:], strict=True)
    ]
    assert np.max(gap) < 0.3


@pytest.mark.parametrize(
    "R_cam",
    [np.diag([0.07**2, 0.036**2, 0.036**2]), LONG_DEPTH_R_CAM],
    ids=["rgbd-at-5m", "long-depth-axis"],
)
def test_default_fusion_uses_the_teammates_views_as_well_as_a_centralised_filter(R_cam):
    """With the default process noise each UAV's fused estimate is about as good as one filter
    fed every UAV's view (within 20 %); with the pre-2026-12-18 default (0.05 m / 0.2 m/s per
    step) the fusion followed each UAV's own local estimate and was 1.5-2x worse."""
    ids = ["uav1", "uav2", "uav3"]

    def fused_and_central_rmse(cfg: FusionConfig) -> np.ndarray:
        out = []
        for seed in range(3):
            h = simulate_team(
                np.random.default_rng(seed), n_steps=300, observing=set(ids), share=True,
                cfg=cfg, R_cam=R_cam, central=True,
            )  # fmt: skip
            out.append((rmse([s for u in ids for s in h[u][100:]]), rmse(h["central"][100:])))
        return np.mean(out, axis=0)

    default = fused_and_central_rmse(FusionConfig())
    assert default[0] < 1.2 * default[1]
    old = dataclasses.replace(FusionConfig(), process_pos_sigma_m=0.05, process_vel_sigma_mps=0.2)
    before = fused_and_central_rmse(old)
    assert before[0] > 1.4 * before[1]


def test_written_out_kernels_are_the_matrix_formulas() -> None:
    """The fusion's written-out prediction, correction and largest position variance against
    the matrix forms of the module docstring (numpy), to rounding."""
    from dvnfc_cli.core import fusion as fu
    from dvnfc_cli.core.kalman import H_POS, cv_F, update

    rng = np.random.default_rng(11)
    for k in (1, 2, 4):
        xs = rng.normal(size=(k, 6))
        Ps = np.array([(lambda A: A @ A.T + 0.1 * np.eye(6))(rng.normal(size=(6, 6))) for _ in range(k)])
        ages = rng.uniform(0.0, 0.3, k)
        x, O = fu._predict_mean(xs, Ps, ages, 1 / 30, 0.04, 0.25)
        R = [np.diag(a * 30 * np.array([0.04] * 3 + [0.25] * 3)) for a in ages]
        want_x = np.mean([cv_F(a) @ xs[j] for j, a in enumerate(ages)], axis=0)
        want_O = np.mean([cv_F(a) @ Ps[j] @ cv_F(a).T + R[j] for j, a in enumerate(ages)], axis=0)
        np.testing.assert_allclose(x, want_x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(O, want_O, rtol=1e-12, atol=1e-12)
        z = rng.normal(size=3)
        B = rng.normal(size=(3, 3))
        Z = B @ B.T + 0.01 * np.eye(3)
        got_x, got_P = fu._update_position(x, O, z, Z)
        ref_x, ref_P = update(x, O, z, Z, H_POS)
        np.testing.assert_allclose(got_x, ref_x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(got_P, ref_P, rtol=1e-10, atol=1e-12)
        for M in (O, np.diag([3.0, 1.0, 2.0, 0, 0, 0]), np.eye(6), 1e-9 * O):
            assert fu._max_pos_var(M) == pytest.approx(float(np.linalg.eigvalsh(M[:3, :3]).max()), rel=1e-9)
