"""Communication model between UAVs: broadcast at a rate, latency, random drops, link loss.

Every send and drop is recorded so the log says what each UAV received and when.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np

from dvnfc_cli.config import FusionConfig
from dvnfc_cli.records import Estimate, FloatArray, TeammateMessage
from dvnfc_cli.sim.faults import FaultSchedule


@dataclass(order=True)
class _InFlight:
    deliver_ns: int
    seq: int
    recipient: str = field(compare=False)
    message: TeammateMessage = field(compare=False)


class CommsModel:
    """Delivers each UAV's broadcasts to its teammates with latency and drops."""

    def __init__(self, cfg: FusionConfig, faults: FaultSchedule, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.faults = faults
        self.rng = rng
        self.latency_ns = round(cfg.comm_latency_s * 1e9)
        self._queue: list[_InFlight] = []
        self._seq = 0
        self.sent = 0
        self.dropped_random = 0
        self.dropped_link = 0
        self.delivered = 0

    def broadcast(
        self,
        t_ns: int,
        estimate: Estimate,
        sender_p_world_m: FloatArray,
        recipients: list[str],
        sender_desired_world_m: FloatArray | None = None,
    ) -> None:
        t_s = t_ns * 1e-9
        for rid in recipients:
            if rid == estimate.uav_id:
                continue
            self.sent += 1
            # one draw per link and message, whatever happens, so drops do not shift the stream
            u = float(self.rng.random())
            if self.faults.comm_lost(estimate.uav_id, t_s) or self.faults.comm_lost(rid, t_s):
                self.dropped_link += 1
                continue
            if u < self.cfg.comm_drop_prob:
                self.dropped_random += 1
                continue
            deliver = t_ns + self.latency_ns
            desired = (
                None if sender_desired_world_m is None else np.array(sender_desired_world_m, dtype=float)
            )
            msg = TeammateMessage(deliver, estimate, np.array(sender_p_world_m, dtype=float), desired)
            heapq.heappush(self._queue, _InFlight(deliver, self._seq, rid, msg))
            self._seq += 1

    def deliver(self, t_ns: int, *, strict: bool = False) -> list[tuple[str, TeammateMessage]]:
        """Messages whose delivery time has come (`strict`: is before t_ns), in delivery order,
        received at t_ns."""
        out: list[tuple[str, TeammateMessage]] = []
        while self._queue and self._queue[0].deliver_ns <= t_ns - (1 if strict else 0):
            item = heapq.heappop(self._queue)
            m = item.message
            out.append(
                (
                    item.recipient,
                    TeammateMessage(t_ns, m.estimate, m.sender_p_world_m, m.sender_desired_world_m),
                )
            )
        self.delivered += len(out)
        return out

    def counters(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped_random": self.dropped_random,
            "dropped_link": self.dropped_link,
        }
