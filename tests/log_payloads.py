"""Message payloads of an MCAP log by topic, for the byte-for-byte determinism and replay tests."""

from __future__ import annotations

from pathlib import Path

STACK_OUTPUTS = (
    "detection",
    "detection/covariance",
    "human_estimate",
    "human_estimate/state",
    "desired_pose",
)
"""Per-UAV topics (`/K/<suffix>`) that hold the onboard stack's outputs: what replay reproduces."""


def payloads(mcap_path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log time ns, payload bytes)] in log-time order."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = {}
    with mcap_path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))
    return out
