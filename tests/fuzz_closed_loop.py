"""Run many generated scenarios in closed loop and say which keep the safety bounds: the corpus
of tests/random_scenarios.py by index, beyond the few the suite runs.

    .venv/bin/python tests/fuzz_closed_loop.py --kind random --indices 0:46
    .venv/bin/python tests/fuzz_closed_loop.py --kind crowded --indices 0:20 --camera rendered

One line per index (visibility_any, collisions, the smallest UAV separation, obstacle clearance
and distance to the worker, the estimate's RMSE, and what is out of bounds), then a count. The
bounds are the suite's: no contact, UAVs >= 1 m apart, >= 0.5 m clear, >= 2 m from the worker,
and for `random` an RMSE <= 0.35 m (a crowded search starts up to 35 m off, where the depth noise
alone is metres). Exit 1 if any index is out of bounds. Not collected by pytest (no test_ prefix).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from random_scenarios import (
    MAX_RMSE_M,
    MIN_CLEARANCE_M,
    MIN_SEPARATION_M,
    MIN_WORKER_DISTANCE_M,
    crowded_scenario,
    random_scenario,
)

DVNFC = Path(sys.executable).with_name("dvnfc")
"""The dvnfc of this interpreter's environment (the venv's)."""


def _out_of_bounds(m: dict[str, Any], *, rmse_bound: bool) -> list[str]:
    bad = []
    if m["collisions"]:
        bad.append(f"collisions {m['collisions']}")
    if m["min_uav_separation_m"] is not None and m["min_uav_separation_m"] < MIN_SEPARATION_M:
        bad.append("separation")
    if m["min_obstacle_clearance_m"] is not None and m["min_obstacle_clearance_m"] < MIN_CLEARANCE_M:
        bad.append("clearance")
    if m["min_human_distance_m"] is not None and m["min_human_distance_m"] < MIN_WORKER_DISTANCE_M:
        bad.append("worker distance")
    if rmse_bound and (not m["detections"] or m["human_rmse_m"] is None or m["human_rmse_m"] > MAX_RMSE_M):
        bad.append("rmse")
    return bad


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", choices=("random", "crowded"), default="random")
    ap.add_argument("--indices", default="0:20", help="A:B, the half-open range of indices")
    ap.add_argument("--camera", choices=("geometric", "rendered"), default="geometric")
    args = ap.parse_args()
    a, b = (int(x) for x in args.indices.split(":"))
    make = random_scenario if args.kind == "random" else crowded_scenario
    failed = 0
    print("index  vis_any  coll  sep_m  clear_m  worker_m  rmse_m  out of bounds")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a, b):
            scn = Path(tmp) / f"{args.kind}_{i}.yaml"
            scn.write_text(yaml.safe_dump(make(i), sort_keys=False))
            cmd = [str(DVNFC), "simulate", str(scn), "--camera", args.camera, "--images", "none"]
            cmd += ["--out", str(Path(tmp) / f"run_{i}"), "--json"]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if proc.returncode not in (0, 1):
                failed += 1
                last = proc.stderr.strip().splitlines()[-1:] or ["(no output)"]
                print(f"{i:5d}  exit {proc.returncode}: {last[0]}")
                continue
            m = json.loads(proc.stdout)["metrics"]
            bad = _out_of_bounds(m, rmse_bound=args.kind == "random")
            failed += bool(bad)
            print(
                f"{i:5d}  {_fmt(m['visibility_any']):>7s}  {m['collisions']:4d}  "
                f"{_fmt(m['min_uav_separation_m']):>5s}  {_fmt(m['min_obstacle_clearance_m']):>7s}  "
                f"{_fmt(m['min_human_distance_m']):>8s}  {_fmt(m['human_rmse_m']):>6s}  {', '.join(bad)}",
                flush=True,
            )
    print(f"{b - a} scenarios, {b - a - failed} within bounds")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
