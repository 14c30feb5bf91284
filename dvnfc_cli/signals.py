"""Signal handling shared by the long commands (simulate, replay, sweep, compare)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

FORCE_AFTER = 3
"""Ctrl-C presses that abort the finalising of a run's files (fewer are ignored)."""


@contextlib.contextmanager
def _handling(signum: int, handler: Callable[[int, Any], None]) -> Iterator[None]:
    """`handler` for `signum` inside the block (the main thread only: elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signum, handler)
    try:
        yield
    finally:
        signal.signal(signum, previous)


def sigterm_as_interrupt() -> contextlib.AbstractContextManager[None]:
    """SIGTERM stops the command like Ctrl-C (workers ended, tables of what finished written)."""

    def _raise(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    return _handling(signal.SIGTERM, _raise)


def finalising() -> contextlib.AbstractContextManager[None]:
    """While a run's files are being completed (log closed, trajectories and summary written, a
    fraction of a second), Ctrl-C is ignored unless pressed FORCE_AFTER times: a second press
    right after the first must not leave a run without its summary."""
    presses = 0

    def _count(signum: int, frame: object) -> None:
        nonlocal presses
        presses += 1
        if presses >= FORCE_AFTER:
            raise KeyboardInterrupt

    return _handling(signal.SIGINT, _count)
