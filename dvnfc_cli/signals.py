"""Signal handling shared by the long commands (simulate, replay, sweep, compare)."""

from __future__ import annotations

import contextlib
import contextvars
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

from dvnfc_cli.errors import Stopped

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


def _raise_stopped(signum: int, frame: object) -> None:
    raise Stopped(signum)


def sigterm_as_interrupt() -> contextlib.AbstractContextManager[None]:
    """SIGTERM stops the command like Ctrl-C (workers ended, tables of what finished written)."""
    return _handling(signal.SIGTERM, _raise_stopped)


def sigterm_stops_the_process() -> None:
    """From now on SIGTERM (`kill`, `timeout`, a CI job cancelled) is a Ctrl-C that says so:
    `Stopped(SIGTERM)`, which the CLI reports as "dvnfc: terminated" and exit 143, wherever it
    comes; the long commands' own handlers take over inside their blocks. Without it SIGTERM
    killed the process outright outside them (a replay still opening its bag)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_stopped)


class StopSignals:
    """SIGINT (Ctrl-C) and SIGTERM (`kill`, `timeout`, a CI job cancelled) while a run's loop goes:
    the first asks the loop to stop after its current step (`requested`; `signum` says which
    signal), so that no compiled kernel is interrupted in the middle of a call and the run's
    files are completed; a second one raises KeyboardInterrupt at once. `on_request` is called
    with the first (the simulation's stop flag)."""

    def __init__(self) -> None:
        self.requested = False
        self.signum: int = signal.SIGINT
        self.on_request: Callable[[], None] | None = None

    def __call__(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.signum = signum
        if self.on_request is not None:
            self.on_request()

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        """This object handles SIGINT and SIGTERM inside the block."""
        with _handling(signal.SIGINT, self), _handling(signal.SIGTERM, self):
            yield


_IN_A_SEQUENCE: contextvars.ContextVar[bool] = contextvars.ContextVar("dvnfc_in_a_sequence", default=False)


@contextlib.contextmanager
def runs_in_sequence() -> Iterator[None]:
    """Around a command that runs several runs in turn in this process (golden check, golden
    update): a Ctrl-C that comes while a run's files are being completed stops the sequence
    after that run (`finalising` raises Stopped after its block) instead of being dropped with
    the run it was too late for."""
    token = _IN_A_SEQUENCE.set(True)
    try:
        yield
    finally:
        _IN_A_SEQUENCE.reset(token)


@contextlib.contextmanager
def finalising(*, then_stop: bool = False) -> Iterator[None]:
    """While a run's files are being completed (log closed, trajectories and summary written, a
    fraction of a second), Ctrl-C and SIGTERM wait unless FORCE_AFTER come (then Stopped at once):
    a second press right after the first must not leave a run without its summary.

    A press that waited is dropped (the run it would stop is over) unless `then_stop` or inside
    `runs_in_sequence`: then the block ends first and Stopped is raised after it (a golden update
    stops after the golden it was writing, whole; a golden check after the run it was ending)."""
    presses: list[int] = []

    def _count(signum: int, frame: object) -> None:
        presses.append(signum)
        if len(presses) >= FORCE_AFTER:
            raise Stopped(signum)

    with _handling(signal.SIGINT, _count), _handling(signal.SIGTERM, _count):
        yield
    if presses and (then_stop or _IN_A_SEQUENCE.get()):
        raise Stopped(presses[0])
