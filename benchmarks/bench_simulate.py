"""Simulate speed, measured in one run: real-time factor of the default scenario with rendered
320x240 RGB-D at 30 Hz (three UAVs) and with `--camera geometric`, and where the time goes.

    .venv/bin/python benchmarks/bench_simulate.py [--duration 30] [--rerun]

`--rerun`: each case runs a second time with a rerun recording, and the line says how much
longer the recorded run's loop took (the ratio of the two wall times, one run each).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

from dvnfc_cli.commands.simulate import SimulateRequest, run_simulation


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--rerun", action="store_true", help="also time each case with a rerun recording")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:

        def run(camera: str, images: str, rerun: bool = False) -> dict[str, Any]:
            name = f"{camera}-{images}" + ("-rerun" if rerun else "")
            return run_simulation(
                SimulateRequest(
                    out_dir=Path(tmp) / name,
                    duration_s=args.duration,
                    camera=camera,
                    images=images,
                    rerun_path=Path(tmp) / f"{name}.rrd" if rerun else None,
                )
            )

        for camera, images in (("rendered", "png"), ("rendered", "none"), ("geometric", "none")):
            s = run(camera, images)
            recorded = ""
            if args.rerun:
                ratio = run(camera, images, rerun=True)["wall_s"] / s["wall_s"]
                rrd_mb = (Path(tmp) / f"{camera}-{images}-rerun.rrd").stat().st_size / 1e6
                recorded = f"; with --rerun {ratio:.2f}x the wall time, .rrd {rrd_mb:.1f} MB"
            wall = s["wall_s"]
            timing = dict(s["timing_s"])
            writer_cpu = timing.pop("log_writer_cpu_s", None)
            parts = ", ".join(f"{k[:-2]} {v / wall:.0%}" for k, v in timing.items())
            parts += ", rest loop"
            if writer_cpu is not None:
                parts += f"; log writer process {writer_cpu:.1f} CPU s ({writer_cpu / wall:.0%} of a core)"
            size = sum(p.stat().st_size for p in (Path(tmp) / f"{camera}-{images}").rglob("*") if p.is_file())
            print(
                f"{camera:9s} images={images:4s}: {args.duration:.0f} s simulated in {wall:.1f} s, "
                f"real-time factor {s['realtime_factor']:.2f}x; main thread: {parts}; "
                f"run dir {size / 1e6:.1f} MB{recorded}"
            )


if __name__ == "__main__":
    main()
