"""The interpreter's thread switch interval while dvnfc's worker threads run.

The closed loop renders on one thread and encodes the log on another, and replay decodes
images on a reader thread; their C work (MuJoCo, OpenCV, zstd) runs without the GIL, but each
call must take the GIL back when it returns. With CPython's default 5 ms switch interval a busy
main thread keeps it that long, so a worker finishing a 0.4 ms decode waits up to 5 ms to hand
its result over. A shorter interval lets the threads overlap.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

SWITCH_INTERVAL_S = 0.0005
"""Switch interval while worker threads run (CPython's default is 0.005 s)."""


@contextmanager
def short_switch_interval(seconds: float = SWITCH_INTERVAL_S) -> Iterator[None]:
    """Use `seconds` as the switch interval inside the block, then restore the previous one."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)
