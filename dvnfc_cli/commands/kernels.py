"""Compiled kernels before a run, with a note on a terminal when that takes a while."""

from __future__ import annotations

import sys
import threading

NOTICE_AFTER_S = 3.0
"""Loading the kernels from numba's cache takes under this (about 1 s on a busy 2-core machine);
compiling them (a machine's first run) takes longer, and the user is told why nothing is
happening yet. The line says both, since a heavily loaded machine may also load slowly."""


def prepare_kernels(*, notice: bool) -> None:
    """`core.warmup.load_kernels` and `sim.state_kernels.load_kernels`, printing one line to
    stderr if it is still busy after NOTICE_AFTER_S and `notice` is set (a terminal: the
    progress bar is on)."""
    from dvnfc_cli.core.warmup import load_kernels as load_core_kernels
    from dvnfc_cli.sim.state_kernels import load_kernels as load_state_kernels

    def load_kernels() -> None:
        load_core_kernels()
        load_state_kernels()

    if not notice:
        load_kernels()
        return
    timer = threading.Timer(
        NOTICE_AFTER_S,
        lambda: print(
            "dvnfc: loading the onboard kernels (a machine's first run compiles them: up to a minute) ...",
            file=sys.stderr,
            flush=True,
        ),
    )
    timer.daemon = True
    timer.start()
    try:
        load_kernels()
    finally:
        timer.cancel()
