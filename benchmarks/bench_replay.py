"""Open-loop replay speed, measured in one run: frames per second of `Replayer` over a simulate
log with PNG images (decode + stack, three UAVs at 320x240), and its ratio to the bare
decode + detect loop over the same frames.

    .venv/bin/python benchmarks/bench_replay.py [--duration 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from dvnfc_cli.commands.simulate import SimulateRequest, run_simulation
from dvnfc_cli.core.detector import Detector, resolve_builtin_profile
from dvnfc_cli.io import rosmsg
from dvnfc_cli.io.bag_reader import open_log
from dvnfc_cli.replay import Replayer


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run_simulation(SimulateRequest(out_dir=Path(tmp) / "run", duration_s=args.duration))
        log = Path(tmp) / "run" / "run.mcap"

        t0 = time.perf_counter()
        with Replayer(log) as rp:
            frames = sum(1 for _ in rp)
        replay_s = time.perf_counter() - t0

        det = Detector(resolve_builtin_profile("orange"))
        t0 = time.perf_counter()
        n = 0
        with open_log(log) as reader:
            suffixes = ("image_raw/compressed", "compressedDepth")
            topics = [t.name for t in reader.topics() if t.name.endswith(suffixes)]
            image, encoding = None, "rgb8"
            for item in reader.decoded(topics):
                _t, array, enc = rosmsg.image_from_msg(item.msg)
                if item.topic.endswith("compressedDepth"):
                    if image is not None:  # the log writes a frame's image before its depth
                        det.find_blob(image, encoding, array)
                        n += 1
                else:
                    image, encoding = array, enc
        bare_s = time.perf_counter() - t0
    print(
        f"replay: {frames} frames in {replay_s:.2f} s = {frames / replay_s:.0f} frames/s; "
        f"bare decode+detect: {n} frames in {bare_s:.2f} s = {n / bare_s:.0f} frames/s; "
        f"ratio {replay_s / bare_s:.2f}x of the bare loop's time"
    )


if __name__ == "__main__":
    main()
