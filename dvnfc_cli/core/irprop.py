"""The resilient-propagation family (Igel and Huesken 2000) behind one function (DESIGN 1.5).

Per coordinate i, with g(t) the partial derivative at w(t) and Delta_i the step size:

- Rprop+ (weight backtracking): same sign -> Delta *= eta+ (<= Delta_max), w -= sign(g) Delta;
  sign flip -> Delta *= eta- (>= Delta_min), w -= Delta_w(t-1) (undo the last move), g := 0;
  zero product -> w -= sign(g) Delta.
- iRprop+ (the paper's Algorithm 2): as Rprop+, but the last move is undone on a flip only
  if the cost went up, f(t) > f(t-1).
- Rprop-: Delta adapts as above, and every iteration w -= sign(g) Delta (no backtracking).
- iRprop-: as Rprop-, but on a flip g := 0, so that coordinate does not move this iteration
  and does not adapt next iteration (torch.optim.Rprop).

The stored gradient is the (possibly zeroed) g of the last iteration, so after a flip the
next iteration takes the "zero product" branch. The loop is Algorithm 2's
`while i < Imax and J > eps`: the cost is evaluated at every iterate, the result is the last
iterate and its cost. The update rule is one compiled kernel (`rprop_step`), used by
`minimize` for any Python objective and by compiled loops over a compiled one
(`core.formation`'s DVNFC problem).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from dvnfc_cli import config
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.records import FloatArray

Objective = Callable[[FloatArray], float]
Gradient = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True, eq=False)
class OptimResult:
    x: FloatArray
    cost: float
    """Cost at `x`."""
    iterations: int
    """Weight updates done (<= max_iter)."""
    converged: bool
    """True when the loop stopped because J <= eps."""


def minimize(
    fun: Objective,
    grad: Gradient,
    x0: ArrayLike,
    *,
    method: config.Optimizer,
    eta_plus: float,
    eta_minus: float,
    delta_init: float,
    delta_min: float,
    delta_max: float,
    max_iter: int,
    eps: float,
) -> OptimResult:
    """Minimise `fun` from `x0` with the Rprop flavour `method` (see the module docstring).

    `delta_init` is clamped to [delta_min, delta_max] (as torch does on its first step).
    """
    step0, steps = step_parameters(eta_plus, eta_minus, delta_init, delta_min, delta_max)
    w = np.array(np.asarray(x0, dtype=float).reshape(-1))
    n = len(w)
    delta = np.full(n, step0)
    g_prev = np.zeros(n)
    dw_prev = np.zeros(n)
    rule = rule_flags(config.Optimizer(method))
    xa = w.copy()  # the current iterate as an array, shared by fun and grad (never mutated)
    f = float(fun(xa))
    f_prev = math.inf
    i = 0
    while i < max_iter and f > eps:
        g = np.array(np.asarray(grad(xa), dtype=float).reshape(-1))
        if g.shape != w.shape:  # the kernel does not check bounds
            raise ValueError(f"gradient has {g.size} components for {w.size} weights")
        rprop_step(w, g, g_prev, delta, dw_prev, f > f_prev, rule, *steps)
        f_prev = f
        xa = w.copy()
        f = float(fun(xa))
        i += 1
    return OptimResult(x=xa.copy(), cost=f, iterations=i, converged=bool(f <= eps))


def step_parameters(
    eta_plus: float, eta_minus: float, delta_init: float, delta_min: float, delta_max: float
) -> tuple[float, tuple[float, float, float, float]]:
    """Checked step-size parameters: the first step (delta_init clamped to [delta_min, delta_max],
    as torch does) and (eta_plus, eta_minus, delta_min, delta_max) for `rprop_step`, as floats
    (one compiled signature)."""
    if not (0.0 < eta_minus < 1.0 < eta_plus):
        raise ValueError(f"need 0 < eta_minus < 1 < eta_plus, got {eta_minus}, {eta_plus}")
    if not (0.0 < delta_min <= delta_max):
        raise ValueError(f"need 0 < delta_min <= delta_max, got {delta_min}, {delta_max}")
    step0 = min(max(float(delta_init), delta_min), delta_max)
    return float(step0), (float(eta_plus), float(eta_minus), float(delta_min), float(delta_max))


def rule_flags(method: config.Optimizer) -> tuple[bool, bool, bool]:
    """(backtrack, improved_only, zero_on_flip_minus) of a flavour, for `rprop_step`."""
    return (
        method in (config.Optimizer.RPROP_PLUS, config.Optimizer.IRPROP_PLUS),
        method == config.Optimizer.IRPROP_PLUS,
        method == config.Optimizer.IRPROP_MINUS,
    )


@kernel
def rprop_step(
    w: FloatArray,
    g: FloatArray,
    g_prev: FloatArray,
    delta: FloatArray,
    dw_prev: FloatArray,
    worse: bool,
    rule: tuple[bool, bool, bool],
    eta_plus: float,
    eta_minus: float,
    delta_min: float,
    delta_max: float,
) -> None:
    """One weight update of every coordinate (the module docstring's rules), in place on w,
    g_prev, delta and dw_prev; `worse` is f(t) > f(t-1), `rule` from `rule_flags`."""
    backtrack, improved_only, zero_on_flip_minus = rule
    for j in range(w.shape[0]):
        gj = g[j]
        p = g_prev[j] * gj
        if backtrack:
            if p > 0.0:
                d = delta[j] * eta_plus
                if d > delta_max:
                    d = delta_max
                delta[j] = d
                dw = -d if gj > 0.0 else d
            elif p < 0.0:
                d = delta[j] * eta_minus
                delta[j] = d if d > delta_min else delta_min
                dw = -dw_prev[j] if (worse or not improved_only) else 0.0
                gj = 0.0
            else:
                d = delta[j]
                dw = -d if gj > 0.0 else (d if gj < 0.0 else 0.0)
            w[j] += dw
            dw_prev[j] = dw
        else:
            if p > 0.0:
                d = delta[j] * eta_plus
                delta[j] = d if d < delta_max else delta_max
            elif p < 0.0:
                d = delta[j] * eta_minus
                delta[j] = d if d > delta_min else delta_min
                if zero_on_flip_minus:
                    gj = 0.0
            if gj > 0.0:
                w[j] -= delta[j]
            elif gj < 0.0:
                w[j] += delta[j]
        g_prev[j] = gj


def minimize_from_config(
    fun: Objective, grad: Gradient, x0: ArrayLike, cfg: config.ControllerConfig, max_iter: int
) -> OptimResult:
    """`minimize` with the optimiser flavour and parameters of a controller configuration."""
    return minimize(
        fun,
        grad,
        x0,
        method=cfg.optimizer,
        eta_plus=cfg.eta_plus,
        eta_minus=cfg.eta_minus,
        delta_init=cfg.delta_init,
        delta_min=cfg.delta_min,
        delta_max=cfg.delta_max,
        max_iter=max_iter,
        eps=cfg.eps,
    )
