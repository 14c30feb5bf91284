"""Communication model between UAVs: broadcast at a rate, latency, random drops, link loss.

Every send and drop is recorded so the log says what each UAV received and when. A UAV without
an estimate of the worker has nothing for the stacks to fuse, but it still says where it is
(`Presence`), over the same link with its own random draws: the flight controllers' avoidance
hears it (the stacks and the log do not).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dvnfc_cli.config import FusionConfig
from dvnfc_cli.records import Estimate, FloatArray, TeammateMessage
from dvnfc_cli.sim.faults import FaultSchedule


@dataclass(frozen=True)
class Presence:
    """A UAV's position as it said it, with no estimate to go with it (it is still looking)."""

    t_ns: int
    """When it was sent."""
    uav_id: str
    p_world_m: FloatArray


@dataclass(order=True)
class _InFlight:
    deliver_ns: int
    seq: int
    recipient: str = field(compare=False)
    message: TeammateMessage | Presence = field(compare=False)


@dataclass
class _Link:
    """One kind of message over the link: what is on its way, and what happened to what was sent."""

    rng: np.random.Generator
    queue: list[_InFlight] = field(default_factory=list)
    seq: int = 0
    sent: int = 0
    dropped_random: int = 0
    dropped_link: int = 0
    delivered: int = 0

    def counters(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped_random": self.dropped_random,
            "dropped_link": self.dropped_link,
        }


class CommsModel:
    """Delivers each UAV's broadcasts to its teammates with latency and drops."""

    def __init__(
        self,
        cfg: FusionConfig,
        faults: FaultSchedule,
        rng: np.random.Generator,
        presence_rng: np.random.Generator | None = None,
    ) -> None:
        self.cfg = cfg
        self.faults = faults
        self.latency_ns = round(cfg.comm_latency_s * 1e9)
        self._estimates = _Link(rng)
        self._presence = _Link(presence_rng if presence_rng is not None else np.random.default_rng(0))

    def _send(self, link: _Link, t_ns: int, sender: str, recipients: list[str], make: _Make) -> None:
        t_s = t_ns * 1e-9
        for rid in recipients:
            if rid == sender:
                continue
            link.sent += 1
            # one draw per link and message, whatever happens, so drops do not shift the stream
            u = float(link.rng.random())
            if self.faults.comm_lost(sender, t_s) or self.faults.comm_lost(rid, t_s):
                link.dropped_link += 1
                continue
            if u < self.cfg.comm_drop_prob:
                link.dropped_random += 1
                continue
            deliver = t_ns + self.latency_ns
            heapq.heappush(link.queue, _InFlight(deliver, link.seq, rid, make(deliver)))
            link.seq += 1

    def broadcast(
        self,
        t_ns: int,
        estimate: Estimate,
        sender_p_world_m: FloatArray,
        recipients: list[str],
        sender_desired_world_m: FloatArray | None = None,
    ) -> None:
        def message(deliver_ns: int) -> TeammateMessage:  # arrays of its own for each recipient
            desired = (
                None if sender_desired_world_m is None else np.array(sender_desired_world_m, dtype=float)
            )
            return TeammateMessage(deliver_ns, estimate, np.array(sender_p_world_m, dtype=float), desired)

        self._send(self._estimates, t_ns, estimate.uav_id, recipients, message)

    def broadcast_presence(
        self, t_ns: int, uav_id: str, p_world_m: FloatArray, recipients: list[str]
    ) -> None:
        """A UAV with no estimate to broadcast says where it is (see the module's docstring)."""
        presence = Presence(int(t_ns), uav_id, np.array(p_world_m, dtype=float))
        self._send(self._presence, t_ns, uav_id, recipients, lambda _deliver: presence)

    @staticmethod
    def _due(link: _Link, t_ns: int, strict: bool) -> list[_InFlight]:
        out: list[_InFlight] = []
        while link.queue and link.queue[0].deliver_ns <= t_ns - (1 if strict else 0):
            out.append(heapq.heappop(link.queue))
        link.delivered += len(out)
        return out

    def deliver(self, t_ns: int, *, strict: bool = False) -> list[tuple[str, TeammateMessage]]:
        """Messages whose delivery time has come (`strict`: is before t_ns), in delivery order,
        received at t_ns."""
        out: list[tuple[str, TeammateMessage]] = []
        for item in self._due(self._estimates, t_ns, strict):
            m = item.message
            assert isinstance(m, TeammateMessage)
            out.append(
                (
                    item.recipient,
                    TeammateMessage(t_ns, m.estimate, m.sender_p_world_m, m.sender_desired_world_m),
                )
            )
        return out

    def deliver_presence(self, t_ns: int) -> list[tuple[str, Presence]]:
        """(recipient, presence) whose delivery time has come, in delivery order."""
        out: list[tuple[str, Presence]] = []
        for item in self._due(self._presence, t_ns, False):
            assert isinstance(item.message, Presence)
            out.append((item.recipient, item.message))
        return out

    def counters(self) -> dict[str, int]:
        """The estimates' broadcasts (what the stacks fuse and the log holds)."""
        return self._estimates.counters()

    def presence_counters(self) -> dict[str, int]:
        """The position-only broadcasts of UAVs without an estimate."""
        return self._presence.counters()


_Make = Callable[[int], TeammateMessage | Presence]
"""Builds the message of one delivery from its delivery time."""
