"""The run log's encoding, measured in one run: packed CDR (io/cdr.py) against building rosbags
messages and serialising them, per message type, and the writer pipe's pickling of a batch with
compact arrays (io/array_pickle.py) against plain pickle.

    .venv/bin/python benchmarks/bench_run_log.py [--n 20000]

The messages are the ones a closed-loop run writes most: odometry and ground-truth poses at the
control rate for every UAV, detections and fused estimates at the camera rate, teammates'
messages as JSON. Both sides produce the same bytes (tests/test_io_cdr.py checks it).
"""

from __future__ import annotations

import argparse
import pickle
import time
from collections.abc import Callable

import numpy as np

from dvnfc_cli.io import array_pickle, cdr, rosmsg
from dvnfc_cli.records import Estimate, TeammateMessage


def _per_call_us(fn: Callable[[], object], n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    rng = np.random.default_rng(0)
    p, v = rng.normal(size=3).tolist(), rng.normal(size=3).tolist()
    q = (rng.normal(size=4) / 2.0).tolist()
    cov = (np.eye(3) * 0.01).tolist()
    est = Estimate(t_ns=3_000_000_000, uav_id="uav2", x=rng.normal(size=6), P=np.eye(6) * 0.1)
    msg = TeammateMessage(3_010_000_000, est, rng.normal(size=3), rng.normal(size=3))
    t = 3_020_000_000
    shared: rosmsg.ReceivedFragments = {}
    cases: list[tuple[str, Callable[[], object], Callable[[], object]]] = [
        (
            "odometry",
            lambda: cdr.odometry(t, p, q, v, cov, uav_id="uav1"),
            lambda: rosmsg.serialize(rosmsg.odometry_msg_body(t, p, q, v, cov, uav_id="uav1")),
        ),
        (
            "pose",
            lambda: cdr.pose_stamped(t, p, q),
            lambda: rosmsg.serialize(rosmsg.pose_stamped_msg(t, p, q)),
        ),
        (
            "estimate state",
            lambda: cdr.estimate_state(est.x.tolist(), est.P.tolist()),
            lambda: rosmsg.serialize(rosmsg.human_estimate_state_msg(est)),
        ),
        (
            "received, 1st",  # the first receiver of an estimate: its P and x are formatted
            lambda: cdr.string(rosmsg.received_json(msg, {})),
            lambda: rosmsg.serialize(rosmsg.received_msg(msg)),
        ),
        (
            "received, 2nd",  # every other receiver: P and x come from the fragment cache
            lambda: cdr.string(rosmsg.received_json(msg, shared)),
            lambda: rosmsg.serialize(rosmsg.received_msg(msg)),
        ),
    ]
    for name, fast, ref in cases:
        a, b = fast(), ref()
        assert a == b, name  # the same bytes
        f_us, r_us = _per_call_us(fast, n), _per_call_us(ref, n)
        print(f"{name:16s}: packed {f_us:6.2f} us, rosbags {r_us:6.2f} us, ratio {r_us / f_us:5.1f}x")
    batch = [("received", ("uav1", msg))] * 18 + [("odom", ("uav1", t, p, q, v, cov))] * 30
    k = max(1, n // 50)
    f_us = _per_call_us(lambda: array_pickle.dumps(batch), k)
    r_us = _per_call_us(lambda: pickle.dumps(batch, protocol=pickle.HIGHEST_PROTOCOL), k)
    print(f"{'pickle a batch':16s}: compact {f_us:6.1f} us, plain {r_us:6.1f} us, ratio {r_us / f_us:5.1f}x")


if __name__ == "__main__":
    main()
