"""The closed loop's schedules and random streams: a camera (or broadcast) tick is due on the first
control tick at or after each multiple of its period, and a fault changes the run by the fault
alone: a dark camera does not shift its teammates' detection noise, a failed UAV does not shift
the drops of the links between the others (docs/run-log.md: each consumer draws the same number
of values whatever happens)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_run import dvnfc
from log_payloads import payloads

from dvnfc_cli.config import FusionConfig
from dvnfc_cli.records import Estimate
from dvnfc_cli.sim.comms import CommsModel
from dvnfc_cli.sim.faults import FaultSchedule
from dvnfc_cli.sim.loop import Ticks


@pytest.mark.parametrize("rate_hz", [30.0, 10.0, 25.0, 50.0, 7.0])
def test_ticks_fall_on_the_first_control_tick_at_or_after_each_multiple(rate_hz: float) -> None:
    ctrl_ns = [round(k * 1e9 / 100.0) for k in range(0, 301)]  # 3 s at 100 Hz, its end included
    ticks = Ticks(rate_hz)
    fired = [t for t in ctrl_ns if ticks.due(t)]
    expected = [min(t for t in ctrl_ns if t * rate_hz >= j * 1e9) for j in range(int(3 * rate_hz) + 1)]
    assert fired == expected
    assert fired[-1] == 3_000_000_000  # the tick at the run's end (30 Hz summed a period and missed it)


def _estimate(t_ns: int, uav: str) -> Estimate:
    return Estimate(t_ns, uav, np.zeros(6), np.eye(6))


def _heard(fail_uav3_at: int | None) -> list[tuple[int, str, str]]:
    """(received ns, recipient, sender) of 60 broadcast rounds of a lossy 3-UAV team."""
    m = CommsModel(FusionConfig(comm_drop_prob=0.5), FaultSchedule(()), np.random.SeedSequence(3))
    team = ["uav1", "uav2", "uav3"]
    out = []
    for k in range(60):
        t = k * 33_333_333
        if k == fail_uav3_at:
            m.fail("uav3")
            team = ["uav1", "uav2"]
        out += [(t, rid, msg.estimate.uav_id) for rid, msg in m.deliver(t)]
        for uid in team:
            m.broadcast(t, _estimate(t, uid), np.zeros(3), team)
    return out


def test_a_failed_uav_leaves_the_other_links_drops_as_they_were() -> None:
    whole = _heard(None)
    failed = _heard(20)
    between = {("uav1", "uav2"), ("uav2", "uav1")}
    assert [m for m in whole if (m[1], m[2]) in between] == [m for m in failed if (m[1], m[2]) in between]
    assert 0 < len([m for m in whole if (m[1], m[2]) in between]) < 2 * 59  # lossy, not empty
    assert not [m for m in failed if m[0] > 20 * 33_333_333 and "uav3" in m[1:]]


def test_in_flight_messages_to_a_failed_uav_are_not_counted_delivered() -> None:
    m = CommsModel(FusionConfig(comm_latency_s=0.1), FaultSchedule(()), np.random.SeedSequence(0))
    m.broadcast(0, _estimate(0, "uav1"), np.zeros(3), ["uav1", "uav2", "uav3"])
    m.fail("uav3")
    assert [rid for rid, _ in m.deliver(100_000_000)] == ["uav2"]
    assert m.counters() == {
        "sent": 2,
        "delivered": 1,
        "dropped_random": 0,
        "dropped_link": 0,
        "lost_to_failed": 1,
    }


@pytest.mark.slow  # two 9 s closed-loop runs (~5 s)
def test_a_dark_camera_does_not_shift_a_teammates_detection_noise(tmp_path: Path) -> None:
    """uav2's camera goes dark at 8.5 s (both see the worker from about 8 s): uav3, whose camera
    comes after it in each tick, sees the worker through the same noise at that tick as in the
    run without the fault (it drew the noise uav2 skipped)."""
    logs = []
    dark_uav2 = "faults[0]={kind: camera_dropout, uav: uav2, from_s: 8.5, to_s: 9}"
    for name, sets in (("clean", ()), ("dark", (dark_uav2,))):
        out = tmp_path / name
        args = ["--camera", "geometric", "--duration", "9", "--out", str(out), "--set", "expect={}"]
        for s in sets:
            args += ["--set", s]
        code, _o, err = dvnfc("simulate", *args)
        assert code == 0, err
        logs.append(payloads(out / "run.mcap"))
    clean, dark = logs
    at = min(t for t, _p in clean["/uav3/detection"] if t >= 8_500_000_000)
    assert dict(clean["/uav3/detection"])[at] == dict(dark["/uav3/detection"])[at]
    assert at not in dict(dark.get("/uav2/detection", []))  # uav2 was dark then
    assert at in dict(clean["/uav2/detection"])
