"""Communication model between UAVs: broadcast at a rate, latency, random drops, link loss.

Every send and drop is recorded so the log says what each UAV received and when. A UAV without
an estimate of the worker has nothing for the stacks to fuse, but it still says where it is
(`Presence`), over the same link with its own random draws: the flight controllers' avoidance
hears it (the stacks and the log do not).

Each directed link (sender to recipient) draws its drops from a random stream of its own,
derived from the run's seed and the two UAV ids: a UAV that fails (and stops sending and
receiving) or a window of lost links leaves every other link's drops as they were, so a run
with a fault differs from one without by the fault alone.
"""

from __future__ import annotations

import heapq
import zlib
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
    """One kind of message over the links: what is on its way, and what happened to what was sent."""

    seed: np.random.SeedSequence
    """The kind's seed; each directed link's stream is derived from it and the two ids."""
    rngs: dict[tuple[str, str], np.random.Generator] = field(default_factory=dict)
    queue: list[_InFlight] = field(default_factory=list)
    seq: int = 0
    sent: int = 0
    dropped_random: int = 0
    dropped_link: int = 0
    delivered: int = 0
    lost_failed: int = 0
    """In flight to a UAV that failed before it arrived: it reached no stack."""

    def rng(self, sender: str, recipient: str) -> np.random.Generator:
        key = (sender, recipient)
        rng = self.rngs.get(key)
        if rng is None:  # a stream of its own, the same whichever links are used before it
            ids = (zlib.crc32(sender.encode()), zlib.crc32(recipient.encode()))
            child = np.random.SeedSequence(self.seed.entropy, spawn_key=(*self.seed.spawn_key, *ids))
            rng = self.rngs[key] = np.random.default_rng(child)
        return rng

    def counters(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped_random": self.dropped_random,
            "dropped_link": self.dropped_link,
            "lost_to_failed": self.lost_failed,
        }


class CommsModel:
    """Delivers each UAV's broadcasts to its teammates with latency and drops."""

    def __init__(
        self,
        cfg: FusionConfig,
        faults: FaultSchedule,
        seed: np.random.SeedSequence,
    ) -> None:
        """`seed`: the run's seed for the comms; estimates and presence draw from children of it."""
        self.cfg = cfg
        self.faults = faults
        self.latency_ns = round(cfg.comm_latency_s * 1e9)
        estimates, presence = seed.spawn(2)
        self._estimates = _Link(estimates)
        self._presence = _Link(presence)
        self.failed: set[str] = set()
        """UAVs that failed: they send nothing, and what was on its way to them reaches no one."""

    def fail(self, uav_id: str) -> None:
        """From now on `uav_id` neither sends nor receives (see `failed`)."""
        self.failed.add(uav_id)

    def _send(self, link: _Link, t_ns: int, sender: str, recipients: list[str], make: _Make) -> None:
        if sender in self.failed:
            return
        t_s = t_ns * 1e-9
        for rid in recipients:
            if rid == sender or rid in self.failed:
                continue
            link.sent += 1
            # one draw per link and message, whatever happens, so drops do not shift the stream
            u = float(link.rng(sender, rid).random())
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

    def _due(self, link: _Link, t_ns: int, strict: bool) -> list[_InFlight]:
        out: list[_InFlight] = []
        while link.queue and link.queue[0].deliver_ns <= t_ns - (1 if strict else 0):
            item = heapq.heappop(link.queue)
            if item.recipient in self.failed:
                link.lost_failed += 1
            else:
                out.append(item)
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
