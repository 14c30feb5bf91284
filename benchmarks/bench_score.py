"""Benchmark: dvnfc's TUM read + association + APE against evo's, on a 200k-pose pair.

    .venv/bin/python benchmarks/bench_score.py [--poses 200000] [--align none|se3|sim3] [--repeat 3]

Prints both wall times (best of --repeat, measured in this one run) and their ratio; exits 1
when dvnfc is slower than evo (ratio > 1.0). evo (GPL-3.0) is imported here only as the
reference, never by dvnfc_cli.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dvnfc_cli.io.tum import write_tum
from dvnfc_cli.score.ape import ape_tum


def _write_tum(path: Path, t: np.ndarray, p: np.ndarray) -> None:
    write_tum(path, t, p, np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1)))


def _make_pair(tmp: Path, n: int) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    t_ref = 1_700_000_000.0 + np.arange(n) * 0.005
    tau = t_ref - t_ref[0]
    p_ref = np.column_stack([0.2 * tau, 3.0 * np.sin(0.1 * tau), 1.0 + 0.5 * np.cos(0.3 * tau)])
    keep = np.sort(rng.choice(n, size=int(0.9 * n), replace=False))
    t_est = t_ref[keep] + rng.uniform(-0.002, 0.002, keep.size)  # stays increasing
    p_est = p_ref[keep] + rng.normal(0.0, 0.05, (keep.size, 3))
    ref, est = tmp / "ref.tum", tmp / "est.tum"
    _write_tum(ref, t_ref, p_ref)
    _write_tum(est, t_est, p_est)
    return ref, est


def _ours(ref: Path, est: Path, align: str) -> float:
    return ape_tum(ref, est, align=align).stats.rmse


def _evo(ref: Path, est: Path, align: str) -> float:
    from evo import main_ape
    from evo.core import metrics, sync
    from evo.tools import file_interface

    traj_ref = file_interface.read_tum_trajectory_file(str(ref))
    traj_est = file_interface.read_tum_trajectory_file(str(est))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=0.01)
    if align == "none":
        metric = metrics.APE(metrics.PoseRelation.translation_part)
        metric.process_data((traj_ref, traj_est))
        return float(metric.get_all_statistics()["rmse"])
    res = main_ape.ape(
        traj_ref, traj_est, metrics.PoseRelation.translation_part, align=True, correct_scale=align == "sim3"
    )
    return float(res.stats["rmse"])


def _best_of(fn: Callable[[], float], repeat: int) -> tuple[float, float]:
    best, value = float("inf"), float("nan")
    for _ in range(repeat):
        t0 = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - t0)
    return best, value


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200_000)
    ap.add_argument("--align", choices=["none", "se3", "sim3"], default="none")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    logging.getLogger("evo").setLevel(logging.ERROR)
    try:
        import evo  # noqa: F401
    except ImportError:
        print("evo is not installed (pip install -e '.[parity]')", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as d:
        ref, est = _make_pair(Path(d), args.poses)
        t_ours, rmse_ours = _best_of(lambda: _ours(ref, est, args.align), args.repeat)
        t_evo, rmse_evo = _best_of(lambda: _evo(ref, est, args.align), args.repeat)
    ratio = t_ours / t_evo
    print(
        f"poses={args.poses} align={args.align} (read 2 TUM files + associate + APE, best of {args.repeat})"
    )
    print(f"dvnfc {t_ours:8.3f} s   rmse {rmse_ours:.9f} m")
    print(f"evo   {t_evo:8.3f} s   rmse {rmse_evo:.9f} m")
    print(f"ratio dvnfc/evo = {ratio:.3f}x")
    if abs(rmse_ours - rmse_evo) > 1e-6:
        print("RMSE differs from evo's by more than 1e-6 m", file=sys.stderr)
        return 1
    return 0 if ratio <= 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
