"""Sweep throughput, measured in one run: 16 short `--camera geometric` runs of the default scenario
(seeds 0..15) with 1 local worker, 2 local workers and Ray with 2 CPUs; speed-ups over 1 worker.

    .venv/bin/python benchmarks/bench_sweep.py [--jobs 16] [--duration 5] [--repeat 2] [--skip-ray]

Each sweep writes into a fresh directory, so every job runs. The local times include starting the
pool (spawned processes importing dvnfc); the Ray time excludes starting Ray itself (printed
separately: a cluster is started once for many sweeps) but includes its workers' imports.
"""

from __future__ import annotations

import argparse
import importlib.util
import tempfile
import time
from pathlib import Path

from dvnfc_cli.commands.sweep import SweepRequest, run_sweep


def _sweep(out: Path, args: argparse.Namespace, executor: str, workers: int) -> float:
    request = SweepRequest(
        scenarios=("tower_inspection",),
        out_dir=out,
        seeds=f"0:{args.jobs}",
        camera="geometric",
        duration_s=args.duration,
        images="none",
        executor=executor,
        workers=workers,
    )
    t0 = time.perf_counter()
    report = run_sweep(request)
    wall = time.perf_counter() - t0
    if report["ran"] != args.jobs or report["failed"]:
        raise SystemExit(f"bench_sweep: expected {args.jobs} jobs to run cleanly, got {report}")
    return wall


def _ray_sweep(out: Path, args: argparse.Namespace) -> tuple[float, float]:
    """(sweep wall, Ray start) with a local Ray of 2 CPUs started outside the timed sweep."""
    import logging

    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    start = time.perf_counter() - t0
    try:
        return _sweep(out, args, "ray", 2), start
    finally:
        ray.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--jobs", type=int, default=16)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument(
        "--repeat", type=int, default=2, help="rounds (interleaved); the best time of each counts"
    )
    ap.add_argument("--skip-ray", action="store_true")
    args = ap.parse_args()
    use_ray = not args.skip_ray and importlib.util.find_spec("ray") is not None
    print(f"{args.jobs} runs of tower_inspection, --camera geometric, {args.duration:g} s each")
    times: dict[str, list[float]] = {"local1": [], "local2": [], "ray2": []}
    starts: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):  # interleaved, so that a busy moment of the machine hits all modes
            base = Path(tmp) / f"round{r}"
            times["local1"].append(_sweep(base / "local1", args, "local", 1))
            times["local2"].append(_sweep(base / "local2", args, "local", 2))
            if use_ray:
                wall, start = _ray_sweep(base / "ray2", args)
                times["ray2"].append(wall)
                starts.append(start)
    one, two = min(times["local1"]), min(times["local2"])
    print(f"best of {args.repeat}, each sweep into a fresh directory:")
    print(f"local, 1 worker : {one:6.1f} s  ({one / args.jobs:.2f} s per run)")
    print(f"local, 2 workers: {two:6.1f} s  speed-up {one / two:.2f}x")
    if not use_ray:
        print("ray: skipped" + ("" if args.skip_ray else " (not installed: pip install 'dvnfc[cluster]')"))
        return
    ray2 = min(times["ray2"])
    print(
        f"ray, 2 CPUs     : {ray2:6.1f} s  speed-up {one / ray2:.2f}x  (+ {min(starts):.1f} s to start Ray)"
    )


if __name__ == "__main__":
    main()
