"""Rprop family (core.irprop): hand-worked iterates, torch.optim.Rprop semantics, convergence."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from dvnfc_cli import config
from dvnfc_cli.core.irprop import minimize, minimize_from_config

Opt = config.Optimizer

# f(w) = (w - 1)^2, f'(w) = 2 (w - 1), from w = 0 with delta_init 0.3, eta+ 1.2, eta- 0.5.
PARAMS: dict[str, float] = dict(
    eta_plus=1.2, eta_minus=0.5, delta_init=0.3, delta_min=1e-6, delta_max=0.5, eps=-1.0
)


def _iterates(method: config.Optimizer, n: int, **over: float) -> list[float]:
    """Every point the optimiser evaluates the cost at, in order: w(0), w(1), ..., w(n)."""
    seen: list[float] = []

    def fun(w: np.ndarray) -> float:
        seen.append(float(w[0]))
        return float((w[0] - 1.0) ** 2)

    kw = {**PARAMS, **over}
    res = minimize(fun, lambda w: 2.0 * (w - 1.0), [0.0], method=method, max_iter=n, **kw)
    assert res.iterations == n
    assert res.x[0] == pytest.approx(seen[-1])
    assert res.cost == pytest.approx((seen[-1] - 1.0) ** 2)
    return seen


def test_irprop_plus_hand_worked_sequence() -> None:
    # t  w       g       branch
    # 0  0       -2      g_prev = 0: move +0.3
    # 1  0.3     -1.4    same sign: delta 0.36, move +
    # 2  0.66    -0.68   same sign: delta 0.432
    # 3  1.092   +0.184  flip: delta 0.216; f(3)=0.0085 < f(2)=0.1156: NO backtrack; g := 0
    # 4  1.092   +0.184  g_prev = 0: move -0.216 (delta not adapted)
    # 5  0.876   -0.248  flip: delta 0.108; f(5)=0.0154 > f(4)=0.0085: backtrack +0.216; g := 0
    # 6  1.092   +0.184  g_prev = 0: move -0.108
    # 7  0.984   -0.032  flip: delta 0.054; cost went down: stay; g := 0
    # 8  0.984   -0.032  g_prev = 0: move +0.054
    # 9  1.038   +0.076  flip: delta 0.027; cost went up (0.0014 > 0.0003): back to 0.984
    expected = [0.0, 0.3, 0.66, 1.092, 1.092, 0.876, 1.092, 0.984, 0.984, 1.038, 0.984]
    assert _iterates(Opt.IRPROP_PLUS, 10) == pytest.approx(expected, abs=1e-12)


def test_irprop_plus_backtracks_only_when_the_cost_rose() -> None:
    w = _iterates(Opt.IRPROP_PLUS, 10)
    f = [(x - 1.0) ** 2 for x in w]
    g = [2.0 * (x - 1.0) for x in w]
    # iterations where the sign flipped w.r.t. the stored gradient: 3, 5, 7, 9 (after each flip the
    # stored gradient is 0, so t+1 is never a flip)
    flips = [3, 5, 7, 9]
    for t in flips:
        assert g[t] * g[t - 1] < 0
        if f[t] > f[t - 1]:
            assert w[t + 1] == pytest.approx(w[t] - (w[t] - w[t - 1]))  # last move undone
        else:
            assert w[t + 1] == pytest.approx(w[t])  # no move at all
    # the step after a flip is the zero-product branch: the step size is not adapted
    assert w[5] - w[4] == pytest.approx(-0.216)  # not -0.216 * 1.2 nor * 0.5


def test_rprop_plus_always_backtracks() -> None:
    # 3: flip -> undo the +0.432 move (back to 0.66) although the cost had gone down; delta 0.216
    # 4: g_prev = 0: +0.216; 5: same sign, delta 0.2592; 6: flip -> undo; 7: +0.1296
    expected = [0.0, 0.3, 0.66, 1.092, 0.66, 0.876, 1.1352, 0.876, 1.0056]
    assert _iterates(Opt.RPROP_PLUS, 8) == pytest.approx(expected, abs=1e-12)


def test_rprop_minus_moves_on_every_iteration() -> None:
    # flips only shrink the step: 3 -> -0.216, 4 -> +0.108, 5 same sign -> +0.1296, 6 -> -0.0648
    expected = [0.0, 0.3, 0.66, 1.092, 0.876, 0.984, 1.1136, 1.0488]
    assert _iterates(Opt.RPROP_MINUS, 7) == pytest.approx(expected, abs=1e-12)


def test_irprop_minus_matches_torch_rprop_hand_sequence() -> None:
    # torch.optim.Rprop(lr=0.3, etas=(0.5, 1.2), step_sizes=(1e-6, 0.5)): on a sign flip the step
    # shrinks and the gradient is set to 0, so the parameter does not move that iteration and the
    # next one does not adapt; no backtracking.
    # 3: flip, delta 0.216, stay; 4: prev 0, -0.216; 5: flip, delta 0.108, stay; 6: +0.108;
    # 7: same sign, delta 0.1296
    expected = [0.0, 0.3, 0.66, 1.092, 1.092, 0.876, 0.876, 0.984, 1.1136]
    assert _iterates(Opt.IRPROP_MINUS, 8) == pytest.approx(expected, abs=1e-12)


def _torch_rprop_reference(
    grad: Callable[[np.ndarray], np.ndarray],
    x0: list[float],
    lr: float,
    etas: tuple[float, float],
    step_sizes: tuple[float, float],
    n: int,
) -> list[np.ndarray]:
    """A line-by-line transcription of torch.optim.Rprop's single-tensor update (torch 2.x)."""
    etaminus, etaplus = etas
    step_size_min, step_size_max = step_sizes
    param = np.array(x0, dtype=float)
    prev = np.zeros_like(param)
    step_size = np.full_like(param, lr)
    out = [param.copy()]
    for _ in range(n):
        g = grad(param)
        sign = np.sign(g * prev)
        sign[sign > 0] = etaplus
        sign[sign < 0] = etaminus
        sign[sign == 0] = 1
        step_size = np.clip(step_size * sign, step_size_min, step_size_max)
        g = g.copy()
        g[sign == etaminus] = 0
        param = param - np.sign(g) * step_size
        prev = g.copy()
        out.append(param.copy())
    return out


def test_irprop_minus_matches_torch_rprop_reference_in_3d() -> None:
    A = np.array([[3.0, 0.5, 0.2], [0.5, 2.0, -0.3], [0.2, -0.3, 1.0]])
    b = np.array([1.0, -2.0, 0.5])

    def grad(x: np.ndarray) -> np.ndarray:
        return np.asarray(A @ x - b)

    seen: list[np.ndarray] = []

    def fun(x: np.ndarray) -> float:
        seen.append(x.copy())
        return float(0.5 * x @ A @ x - b @ x)

    x0 = [4.0, -3.0, 2.0]
    minimize(
        fun,
        grad,
        x0,
        method=Opt.IRPROP_MINUS,
        eta_plus=1.2,
        eta_minus=0.5,
        delta_init=0.05,
        delta_min=1e-6,
        delta_max=0.5,
        max_iter=60,
        eps=-np.inf,
    )
    ref = _torch_rprop_reference(grad, x0, 0.05, (0.5, 1.2), (1e-6, 0.5), 60)
    np.testing.assert_allclose(np.array(seen), np.array(ref), atol=1e-12)


def test_variants_differ_as_in_the_paper() -> None:
    """iRprop+ keeps a move that improved the cost where Rprop+ reverts it (Igel and Huesken)."""
    plus = _iterates(Opt.RPROP_PLUS, 8)
    iplus = _iterates(Opt.IRPROP_PLUS, 8)
    assert plus[:4] == pytest.approx(iplus[:4])
    # first flip at t = 3 after an improving step: Rprop+ returns to 0.66, iRprop+ stays at 1.092
    assert plus[4] == pytest.approx(0.66) and iplus[4] == pytest.approx(1.092)
    assert (iplus[4] - 1.0) ** 2 < (plus[4] - 1.0) ** 2
    # the minus flavours never backtrack: Rprop- still moves on a flip, iRprop- does not
    minus = _iterates(Opt.RPROP_MINUS, 4)
    iminus = _iterates(Opt.IRPROP_MINUS, 4)
    assert minus[4] != pytest.approx(minus[3]) and iminus[4] == pytest.approx(iminus[3])


def test_step_size_is_clamped_to_delta_max() -> None:
    # f = -w grows without bound: every step the same sign; steps 0.3, 0.36, 0.432, 0.5, 0.5, ...
    seen: list[float] = []

    def fun(w: np.ndarray) -> float:
        seen.append(float(w[0]))
        return float(-w[0])

    kw = {**PARAMS, "eps": -np.inf}
    minimize(fun, lambda w: -np.ones_like(w), [0.0], method=Opt.IRPROP_PLUS, max_iter=6, **kw)
    steps = np.diff(seen)
    np.testing.assert_allclose(steps, [0.3, 0.36, 0.432, 0.5, 0.5, 0.5], atol=1e-12)


@pytest.mark.parametrize("method", list(Opt))
def test_converges_on_a_3d_convex_quadratic(method: config.Optimizer) -> None:
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    A = Q @ np.diag([1.0, 10.0, 100.0]) @ Q.T
    x_star = np.array([1.5, -2.0, 0.7])

    def fun(x: np.ndarray) -> float:
        e = x - x_star
        return float(0.5 * e @ A @ e)

    res = minimize(
        fun,
        lambda x: A @ (x - x_star),
        [-5.0, 4.0, 6.0],
        method=method,
        eta_plus=1.2,
        eta_minus=0.5,
        delta_init=0.1,
        delta_min=1e-9,
        delta_max=1.0,
        max_iter=500,
        eps=-1.0,
    )
    np.testing.assert_allclose(res.x, x_star, atol=1e-4)
    assert not res.converged


def _rosenbrock(method: config.Optimizer, n: int) -> tuple[np.ndarray, float]:
    def fun(x: np.ndarray) -> float:
        return float((1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2)

    def grad(x: np.ndarray) -> np.ndarray:
        return np.array([-2.0 * (1.0 - x[0]) - 400.0 * x[0] * (x[1] - x[0] ** 2), 200.0 * (x[1] - x[0] ** 2)])

    res = minimize(
        fun,
        grad,
        [-1.2, 1.0],
        method=method,
        eta_plus=1.2,
        eta_minus=0.5,
        delta_init=0.1,
        delta_min=1e-12,
        delta_max=0.5,
        max_iter=n,
        eps=-1.0,
    )
    return res.x, res.cost


def test_irprop_plus_solves_rosenbrock() -> None:
    x, _ = _rosenbrock(Opt.IRPROP_PLUS, 5000)
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-3)


def test_improved_flavours_beat_the_originals_on_rosenbrock() -> None:
    """Igel and Huesken's finding on a deterministic run: after 2000 iterations the improved
    flavours are far closer to the optimum than Rprop+ / Rprop-."""
    costs = {m: _rosenbrock(m, 2000)[1] for m in Opt}
    assert costs[Opt.IRPROP_PLUS] < 0.1 * costs[Opt.RPROP_PLUS]
    assert costs[Opt.IRPROP_MINUS] < 0.1 * costs[Opt.RPROP_MINUS]


def test_stops_when_cost_reaches_eps() -> None:
    calls = []

    def fun(x: np.ndarray) -> float:
        calls.append(1)
        return float(np.sum((x - 1.0) ** 2))

    res = minimize(
        fun,
        lambda x: 2.0 * (x - 1.0),
        [0.0, 0.0],
        method=Opt.IRPROP_PLUS,
        eta_plus=1.2,
        eta_minus=0.5,
        delta_init=0.3,
        delta_min=1e-6,
        delta_max=0.5,
        max_iter=200,
        eps=0.05,
    )
    assert res.converged and res.cost <= 0.05
    assert res.iterations < 10 and len(calls) == res.iterations + 1
    # J <= eps already at x0: no iteration at all
    res0 = minimize_from_config(
        lambda x: 0.0, lambda x: np.ones(3), [1.0, 2.0, 3.0], config.ControllerConfig(), 200
    )
    assert res0.iterations == 0 and res0.converged
    np.testing.assert_array_equal(res0.x, [1.0, 2.0, 3.0])


def test_from_config_uses_the_configured_flavour_and_imax() -> None:
    cfg = config.ControllerConfig(optimizer=Opt.RPROP_MINUS, delta_init=0.3, eps=-1.0)
    seen: list[float] = []

    def fun(w: np.ndarray) -> float:
        seen.append(float(w[0]))
        return float((w[0] - 1.0) ** 2)

    res = minimize_from_config(fun, lambda w: 2.0 * (w - 1.0), [0.0], cfg, 7)
    assert res.iterations == 7
    assert seen == pytest.approx([0.0, 0.3, 0.66, 1.092, 0.876, 0.984, 1.1136, 1.0488])


def test_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="eta"):
        minimize(
            lambda x: 0.0,
            lambda x: x,
            [1.0],
            method=Opt.IRPROP_PLUS,
            eta_plus=0.9,
            eta_minus=0.5,
            delta_init=0.1,
            delta_min=1e-6,
            delta_max=0.5,
            max_iter=1,
            eps=0.0,
        )


def test_rejects_a_gradient_of_the_wrong_size() -> None:
    """The update rule is a compiled kernel without bounds checks: a gradient that does not match
    the weights is an error, not a read past the array."""
    with pytest.raises(ValueError, match="gradient has 2 components for 3 weights"):
        minimize(
            lambda x: float(x @ x),
            lambda x: x[:2],
            [1.0, 2.0, 3.0],
            method=Opt.IRPROP_PLUS,
            max_iter=5,
            **PARAMS,
        )
