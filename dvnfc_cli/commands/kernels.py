"""Compiled kernels before a run, with a note on a terminal when that takes a while.

The kernels are loaded (or, on a machine's first run, compiled) on a helper thread while the main
thread waits for them: a Ctrl-C or SIGTERM is handled on the main thread, so it can end the
start-up at once (`simulate`'s partial run) without landing inside numba's compiler, which turns
an exception raised in the middle of a compilation into a RuntimeError of its cache. The thread
finishes (or is dropped with the process) on its own; numba writes each cache file whole.
"""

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
    progress bar is on). An error of the loading is raised here."""
    from dvnfc_cli.core.warmup import load_kernels as load_core_kernels
    from dvnfc_cli.sim.state_kernels import load_kernels as load_state_kernels

    failure: list[BaseException] = []

    def load_kernels() -> None:
        try:
            load_core_kernels()
            load_state_kernels()
        except BaseException as err:  # handed to the waiting main thread
            failure.append(err)

    loader = threading.Thread(target=load_kernels, name="dvnfc-kernels", daemon=True)
    timer = threading.Timer(
        NOTICE_AFTER_S,
        lambda: print(
            "dvnfc: loading the onboard kernels (a machine's first run compiles them: up to a minute) ...",
            file=sys.stderr,
            flush=True,
        ),
    )
    timer.daemon = True
    if notice:
        timer.start()
    try:
        loader.start()
        while loader.is_alive():  # short waits: a signal handler runs between two of them
            loader.join(0.05)
    finally:
        timer.cancel()
    if failure:
        raise failure[0]
