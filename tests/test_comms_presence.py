"""The comms model's position-only broadcasts of UAVs still looking for the worker
(dvnfc_cli.sim.comms.Presence): the same link as the estimates, with draws of their own."""

from __future__ import annotations

import numpy as np

from dvnfc_cli.config import FaultConfig, FaultKind, FusionConfig
from dvnfc_cli.records import Estimate
from dvnfc_cli.sim.comms import CommsModel
from dvnfc_cli.sim.faults import FaultSchedule

IDS = ["uav1", "uav2", "uav3"]
STEP_NS = 100_000_000


def _model(*, drop: float = 0.0, latency_s: float = 0.0, faults: tuple[FaultConfig, ...] = ()) -> CommsModel:
    cfg = FusionConfig(comm_drop_prob=drop, comm_latency_s=latency_s)
    return CommsModel(cfg, FaultSchedule(faults), np.random.SeedSequence(7))


def _estimate(t_ns: int, uav: str) -> Estimate:
    return Estimate(t_ns, uav, np.arange(6, dtype=float) + t_ns * 1e-9, np.eye(6))


def _estimates_heard(m: CommsModel, *, with_presence: bool) -> list[tuple[str, int, str, list[float]]]:
    out = []
    for k in range(40):
        t = k * STEP_NS
        m.broadcast(t, _estimate(t, "uav1"), np.array([1.0, 0.0, 3.0]), IDS)
        if with_presence:
            m.broadcast_presence(t, "uav2", np.array([0.0, float(k), 3.0]), IDS)
        out += [
            (rid, msg.received_ns, msg.estimate.uav_id, msg.estimate.x.tolist()) for rid, msg in m.deliver(t)
        ]
    return out


def test_presence_traffic_does_not_change_what_the_stacks_receive() -> None:
    """Its own random draws: a lossy link drops the same estimates with or without it."""
    alone = _estimates_heard(_model(drop=0.4, latency_s=0.05), with_presence=False)
    beside = _estimates_heard(_model(drop=0.4, latency_s=0.05), with_presence=True)
    assert alone == beside and 0 < len(alone) < 2 * 40


def test_presence_arrives_after_the_latency_to_every_teammate_but_the_sender() -> None:
    m = _model(latency_s=0.25)
    m.broadcast_presence(0, "uav2", np.array([1.0, 2.0, 3.0]), IDS)
    assert m.deliver_presence(200_000_000) == []
    got = m.deliver_presence(250_000_000)
    assert [rid for rid, _ in got] == ["uav1", "uav3"]
    assert all(p.uav_id == "uav2" and p.t_ns == 0 and p.p_world_m.tolist() == [1.0, 2.0, 3.0] for _, p in got)
    assert m.deliver(10**10) == []  # nothing for the stacks
    assert m.presence_counters() == {
        "sent": 2,
        "delivered": 2,
        "dropped_random": 0,
        "dropped_link": 0,
        "lost_to_failed": 0,
    }
    assert m.counters()["sent"] == 0


def test_presence_is_lost_with_the_link_and_dropped_like_estimates() -> None:
    lost = FaultConfig(kind=FaultKind.COMM_LOSS, uav="uav2", from_s=0.0, to_s=1.0)
    m = _model(faults=(lost,))
    m.broadcast_presence(500_000_000, "uav2", np.zeros(3), IDS)  # its link is down
    m.broadcast_presence(500_000_000, "uav1", np.zeros(3), IDS)  # to uav2: down; to uav3: up
    m.broadcast_presence(1_500_000_000, "uav2", np.zeros(3), IDS)  # back up
    got = m.deliver_presence(2_000_000_000)
    assert [(rid, p.uav_id) for rid, p in got] == [("uav3", "uav1"), ("uav1", "uav2"), ("uav3", "uav2")]
    assert m.presence_counters()["dropped_link"] == 3
    always = _model(drop=1.0)
    always.broadcast_presence(0, "uav1", np.zeros(3), IDS)
    assert always.deliver_presence(10**10) == [] and always.presence_counters()["dropped_random"] == 2
