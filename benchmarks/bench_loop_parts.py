"""Where a geometric closed-loop run spends its time, per simulated second, measured in one run.

Runs the default scenario in-process with `--camera geometric` three ways, alternated and the
best of each kept: with no sinks, with the run-log sink in front of a writer that only pickles
(what the loop pays to hand records over), and with the real run-log sink (writer process and
MCAP). The no-sink runs also time the loop's parts by wrapping them (a few hundred ns of
overhead per call), so the table shows what each part costs and how often it runs.

    .venv/bin/python benchmarks/bench_loop_parts.py [--duration 15] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dvnfc_cli.core.formation import FormationController
from dvnfc_cli.core.fusion import Fusion
from dvnfc_cli.core.kalman import LocalKF
from dvnfc_cli.io import array_pickle
from dvnfc_cli.io.run_log import McapRunSink
from dvnfc_cli.scenario import default_scenario_path, load_scenario
from dvnfc_cli.sim.comms import CommsModel
from dvnfc_cli.sim.geometric_camera import GeometricCamera
from dvnfc_cli.sim.loop import SimOptions, Simulation
from dvnfc_cli.sim.world import World
from dvnfc_cli.stack import OnboardStack

PARTS: tuple[tuple[type, str, str], ...] = (
    (LocalKF, "step", "local KF (filterpy)"),
    (Fusion, "step", "fusion"),
    (FormationController, "on_estimate", "formation controller"),
    (GeometricCamera, "observe", "geometric camera"),
    (OnboardStack, "on_detection", "onboard stack, all of it"),
    (World, "torso_in_view", "visibility ray"),
    (World, "set_human", "worker pose"),
    (World, "collisions", "collisions"),
    (World, "min_clearance_m", "clearance"),
    (CommsModel, "broadcast", "comms broadcast"),
    (OnboardStack, "on_teammate", "teammate message in"),
)


class _PickleOnly:
    """A writer backend that pickles each batch as the writer process's pipe would, then drops it."""

    def submit(self, batch: list[tuple[str, tuple[Any, ...]]]) -> None:
        array_pickle.dumps(batch)

    def finish(self) -> None:
        pass


def _wrap(calls: Counter[str], spent: defaultdict[str, float]) -> Callable[[], None]:
    originals = []
    for cls, name, label in PARTS:
        fn = getattr(cls, name)
        originals.append((cls, name, fn))

        def timed(*a: Any, _fn: Any = fn, _label: str = label, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                spent[_label] += time.perf_counter() - t0
                calls[_label] += 1

        setattr(cls, name, timed)

    def undo() -> None:
        for cls, name, fn in originals:
            setattr(cls, name, fn)

    return undo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    sc = load_scenario(default_scenario_path())
    ids = [u.id for u in sc.uavs]
    best: dict[str, float] = {}
    stats: dict[str, float] = {}
    calls: Counter[str] = Counter()
    spent: defaultdict[str, float] = defaultdict(float)
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for mode in ("no sinks", "sink, pickle only", "run-log sink"):
                sinks: list[Any] = []
                if mode != "no sinks":
                    writer = "process" if mode == "run-log sink" else "thread"
                    sink = McapRunSink(
                        Path(tmp) / f"{rep}.mcap", uav_ids=ids, metadata={}, images="none", writer=writer
                    )
                    if mode == "sink, pickle only":
                        sink._backend.finish()
                        sink._backend = _PickleOnly()  # type: ignore[assignment]
                    sinks = [sink]
                undo = _wrap(calls, spent) if (mode == "no sinks" and rep == 0) else None
                sim = Simulation(sc, SimOptions(camera="geometric", duration_s=args.duration), sinks)
                t0 = time.perf_counter()
                sim.run()
                wall = time.perf_counter() - t0
                for s in sinks:
                    s.close()
                if undo is not None:
                    undo()  # the wrapped run is timed for the table only, not for the totals
                    stats = {k: v / args.duration * 1e3 for k, v in sim.stats.items()}
                    continue
                best[mode] = min(best.get(mode, float("inf")), wall / args.duration * 1e3)
    d = args.duration
    print(f"geometric camera, {d:.0f} s simulated, best of {args.repeats - 1}-{args.repeats} runs per mode")
    for mode, ms in best.items():
        print(f"  {mode:18s} {ms:6.1f} ms per simulated second   real-time factor {1e3 / ms:5.1f}x")
    print(
        "  loop's own timers (no sinks, wrapped run): "
        + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in stats.items())
    )
    print("  parts (wrapped run; nested: the stack includes the filters and the controller):")
    for label, s in sorted(spent.items(), key=lambda kv: -kv[1]):
        n = calls[label]
        print(f"    {label:26s} {s / d * 1e3:6.2f} ms/sim-s  {n / d:6.1f} calls/sim-s  {s / n * 1e6:7.1f} us")


if __name__ == "__main__":
    main()
