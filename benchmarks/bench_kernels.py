"""The compiled kernels against the same source interpreted, measured in one run.

    .venv/bin/python benchmarks/bench_kernels.py [--repeat 3]

Runs one workload twice, in two child processes: compiled (numba, kernels loaded first) and with
NUMBA_DISABLE_JIT=1 (the kernels' Python source, as a debugger sees it), and prints the time per
call of each part and the ratio. The workload: flight-controller steps toward moving goals (MPC
tracker, SO(3) law, allocation), fusion steps with two teammates, and formation solves at Imax
200 near the tower with two teammates (the DVNFC cost and the Rprop loop).

The interpreted form is the kernels' scalar loops run by CPython, much slower than the numpy code
they replaced (a flight-controller step took 170 us with numpy, 25-30 us compiled; see the
commit that introduced core/jit.py): the ratio is what compiling buys for this source.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

_WORKLOAD = r"""
import json, sys, time
import numpy as np
from dvnfc_cli.config import FusionConfig, TrackerConfig, UavModelConfig
from dvnfc_cli.core.cost import FormationProblem
from dvnfc_cli.core.flight import FlightController
from dvnfc_cli.core.formation import solve
from dvnfc_cli.core.fusion import Fusion
from dvnfc_cli.core.obstacles import world_geometry
from dvnfc_cli.core.warmup import load_kernels
from dvnfc_cli.records import Estimate, TeammateMessage
from dvnfc_cli.scenario import load_scenario, resolve_scenario

load_kernels()
repeat = int(sys.argv[1])
rng = np.random.default_rng(0)
out = {}

def best(fn, n):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(n):
            fn(k)
        times.append((time.perf_counter() - t0) / n)
    return min(times)

fc = FlightController(UavModelConfig(), TrackerConfig(), np.zeros(3), 0.0)
goals = rng.uniform(-10.0, 10.0, (64, 3)) + [0.0, 0.0, 12.0]
p, v, R, w = np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)
def flight(k):
    if k % 50 == 0:
        fc.set_goal(goals[(k // 50) % 64], 0.5)
    fc.step(k * 10_000_000, p, v, R, w)
out["flight controller step"] = best(flight, 2000)

fusion = Fusion("a", FusionConfig())
def fuse(k):
    t_ns = (k + 1) * 33_000_000
    for mate in ("b", "c"):
        est = Estimate(t_ns=t_ns - 10_000_000, uav_id=mate, x=np.ones(6), P=np.eye(6) * 0.1)
        fusion.receive(TeammateMessage(received_ns=t_ns, estimate=est, sender_p_world_m=np.zeros(3)))
    fusion.step(t_ns, Estimate(t_ns=t_ns, uav_id="a", x=np.ones(6), P=np.eye(6) * 0.05))
out["fusion step (2 teammates)"] = best(fuse, 1000)

sc = load_scenario(resolve_scenario("tower_inspection"))
tower = np.array(sc.world.tower.position_m, dtype=float)
x_h = tower + [3.0, 0.0, 1.0]
start = x_h + [-4.0, 3.0, 3.0]
problem = FormationProblem(
    x_h_world_m=x_h, cov_h_m2=0.01 * np.eye(3), r_prev_world_m=start, cov_r_m2=0.01 * np.eye(3),
    teammates_p_world_m=np.array([x_h + [-5.0, -3.0, 3.0], x_h + [0.0, 5.0, 3.0]]),
    geometry=world_geometry(sc.world), camera=sc.camera, cfg=sc.controller, index=0, n_uavs=3,
)
out["formation solve, Imax 200"] = best(lambda k: solve(problem, start, 200), 20)
json.dump(out, sys.stdout)
"""


def _measure(disable_jit: bool, repeat: int) -> dict[str, float]:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1" if disable_jit else "0")
    proc = subprocess.run(
        [sys.executable, "-c", _WORKLOAD, str(repeat)], capture_output=True, text=True, env=env, check=True
    )
    out: dict[str, float] = json.loads(proc.stdout)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3, help="best of this many passes per part")
    args = ap.parse_args()
    compiled = _measure(False, args.repeat)
    interpreted = _measure(True, args.repeat)
    for name, t_c in compiled.items():
        t_i = interpreted[name]
        print(
            f"{name:28s}: compiled {t_c * 1e3:8.3f} ms, interpreted {t_i * 1e3:8.3f} ms, "
            f"ratio {t_i / t_c:6.1f}x"
        )


if __name__ == "__main__":
    main()
