"""`dvnfc sweep` executors end to end: the same sweep through `local` and through `ray` gives the same
results.csv (apart from the timing columns), and a sweep killed midway finishes only its missing jobs."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from sweep_cli import FAST, GRID, invoke, read_csv

from dvnfc_cli.sweep.tables import TIMING_METRICS

pytestmark = pytest.mark.slow

# `python -c` has no main module file, so the spawned pool processes do not re-run this script.
# SIGINT gets Python's default handler first, as in a shell's foreground job: a test run started
# in the background by a non-interactive shell inherits SIGINT ignored (and Python keeps it so).
CLI = textwrap.dedent(
    """
    import signal, sys
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from dvnfc_cli.cli import app
    names = {c.name or getattr(c.callback, "__name__", "") for c in app.registered_commands}
    if "sweep" not in names:
        from dvnfc_cli.cli_sweep import register
        register(app)
    sys.exit(app(["sweep", *sys.argv[1:]]))
    """
)


def _without_timing(path: Path) -> list[dict[str, str]]:
    _, rows = read_csv(path)
    return [{k: v for k, v in r.items() if k not in TIMING_METRICS} for r in rows]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (dvnfc[cluster])")
def test_local_and_ray_give_identical_results(tmp_path: Path) -> None:
    args = ("tower_inspection", "--seeds", "0:2", *GRID, *FAST, "--json")
    code, stdout, err = invoke(*args, "--out", str(tmp_path / "local"))
    assert code in (0, 1), err
    local = json.loads(stdout)
    code, stdout, err = invoke(
        *args, "--executor", "ray", "--out", str(tmp_path / "ray")
    )  # --workers 2: 2 CPUs
    assert code in (0, 1), err
    ray_report = json.loads(stdout)
    assert ray_report["executor"] == "local Ray with 2 CPUs"
    assert (local["jobs"], local["failed"], ray_report["jobs"], ray_report["failed"]) == (4, 0, 4, 0)
    a = _without_timing(tmp_path / "local" / "results.csv")
    b = _without_timing(tmp_path / "ray" / "results.csv")
    assert len(a) == 4 and a == b
    # the timing columns are there, and only they may differ
    header, _ = read_csv(tmp_path / "ray" / "results.csv")
    assert set(TIMING_METRICS) <= set(header)
    assert local["best"] == ray_report["best"]  # ranked by visibility_any, not a timing metric


def _done(out: Path) -> dict[Path, int]:
    """Finished jobs: run directories with a job.json, and their summary's mtime."""
    return {p.parent: (p.parent / "summary.json").stat().st_mtime_ns for p in out.glob("runs/*/*/*/job.json")}


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_killed_sweep_reruns_only_the_missing_jobs(tmp_path: Path, how: str) -> None:
    """ctrl-c: SIGINT to the whole process group, workers included, as a terminal sends it;
    sigterm: SIGTERM to the driver only, as a batch system or `kill` sends it."""
    out = tmp_path / "sw"
    args = ["tower_inspection", "--seeds", "0:8", *FAST, "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI, *args, "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 240
        while len(_done(out)) < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no job finished in time"
            time.sleep(0.1)
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            os.kill(proc.pid, signal.SIGTERM)
        stopped, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    word, code = ("interrupted", 130) if how == "ctrl-c" else ("terminated", 143)
    assert proc.returncode == code, err  # 128 + the signal, as simulate and replay exit
    assert f"sweep {word}" in err and "Traceback" not in err
    finished = _done(out)
    assert 2 <= len(finished) < 8
    partial = json.loads(stopped)  # `ran` counts the jobs run, not those scheduled (it said 8)
    assert (partial["ran"], partial["finished"], partial["partial"]) == (len(finished), len(finished), True)
    time.sleep(2.0)
    assert _done(out) == finished  # the workers are gone: nothing finished after the driver stopped
    _, rows = read_csv(out / "results.csv")  # what finished is readable
    assert len(rows) == len(finished) and all(r["error"] == "" for r in rows)

    code, stdout, err2 = invoke(*args, "--json")
    assert code in (0, 1), err2
    report = json.loads(stdout)
    assert (report["jobs"], report["skipped"], report["ran"], report["failed"]) == (
        8,
        len(finished),
        8 - len(finished),
        0,
    )
    after = _done(out)
    assert len(after) == 8
    assert all(after[d] == mtime for d, mtime in finished.items())  # finished runs were not run again
    _, rows = read_csv(out / "results.csv")
    assert [r["seed"] for r in rows] == [str(s) for s in range(8)]


def test_a_ctrl_c_during_a_worker_spawn_is_not_lost() -> None:
    """The window in which the driver spawns pool processes with SIGINT ignored: a Ctrl-C that
    arrives then is delivered to the driver as soon as it ends (before: it was dropped and the
    sweep ran to the end). In a fresh interpreter: other tests (Ray) change the handlers."""
    code = textwrap.dedent(
        """
        import os, signal, time
        signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a foreground job (see CLI)
        from dvnfc_cli.sweep.executors import _sigint_ignored
        try:
            with _sigint_ignored():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # ignored while inside: nothing raised here
                print("inside survived", flush=True)
            for _ in range(1000):  # the pending signal runs Python's handler at a bytecode boundary
                time.sleep(0.001)
            print("lost")
        except KeyboardInterrupt:
            ok = signal.getsignal(signal.SIGINT) is signal.default_int_handler
            blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set())
            print("delivered", ok, blocked)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split("\n")[:2] == ["inside survived", "delivered True False"], out


def test_signals_during_a_pool_abort_wait_until_it_is_done() -> None:
    """`_abort_pool` runs with SIGINT and SIGTERM deferred: a second one raised in the middle of
    it (`timeout -s INT` signals the driver, then its process group) left a worker alive, and the
    interpreter's exit hook waited for it forever. With another thread running, as the pool's
    manager thread is (blocking the signal in the main thread's mask alone let the kernel hand it
    to that thread, and Python raised it in the main thread all the same)."""
    code = textwrap.dedent(
        """
        import os, signal, threading, time
        signal.signal(signal.SIGINT, signal.default_int_handler)
        from dvnfc_cli.sweep.executors import _signals_deferred
        threading.Thread(target=time.sleep, args=(2.0,), daemon=True).start()
        try:
            with _signals_deferred(signal.SIGINT, signal.SIGTERM):
                for _ in range(3):
                    os.kill(os.getpid(), signal.SIGINT)
                    time.sleep(0.05)
                print("inside survived", flush=True)
            print("lost")
        except KeyboardInterrupt:
            print("delivered", signal.getsignal(signal.SIGINT) is signal.default_int_handler)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split("\n")[:2] == ["inside survived", "delivered True"], out
