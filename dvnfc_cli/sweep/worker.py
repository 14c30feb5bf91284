"""One sweep job, run inside a worker process (a local pool process or a Ray worker).

`run_job` never raises for a failing job: an exception, a timeout or an interrupt becomes a
`JobResult` with `error` set (and the traceback in the run directory's `error.txt`), so the
sweep goes on. A job is *done* when its run directory holds a `summary.json` with
`"partial": false` and a `job.json` with the job's key; `job.json` is written last, after the
summary, so an interrupted job is never mistaken for a finished one.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dvnfc_cli.io import atomic
from dvnfc_cli.sweep.plan import JobSpec

__all__ = ["JOB_FILE", "JobResult", "JobTimeout", "init_worker", "load_done", "run_job"]

JOB_FILE = "job.json"
ERROR_FILE = "error.txt"
_MAX_TIMER_S = 1.0e8


@dataclass(frozen=True)
class JobResult:
    key: str
    metrics: dict[str, Any] | None
    """summary.json's `metrics` as written (non-finite values are null); None when the job failed."""
    passed: bool
    error: str | None
    """One line: why the job failed (exception, timeout, interrupt); None when it ran."""
    wall_s: float = 0.0
    dvnfc_version: str = ""


class JobTimeout(BaseException):
    """Raised inside a job by its --timeout-s alarm (a BaseException: no `except Exception` swallows it)."""


@contextlib.contextmanager
def _deadline(timeout_s: float | None) -> Iterator[None]:
    """Raise JobTimeout in this thread after `timeout_s` (SIGALRM; main thread only, as in both executors)."""
    if timeout_s is None or threading.current_thread() is not threading.main_thread():
        yield
        return

    def _fire(signum: int, frame: object) -> None:
        raise JobTimeout

    previous = signal.signal(signal.SIGALRM, _fire)
    # setitimer overflows past the platform's time_t; a timeout of years is no timeout
    signal.setitimer(signal.ITIMER_REAL, min(timeout_s, _MAX_TIMER_S))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    from dvnfc_cli.errors import DvnfcError

    if isinstance(err, DvnfcError):
        return text or type(err).__name__
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    atomic.write_text(path, json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")


def load_done(run_dir: Path, key: str) -> dict[str, Any] | None:
    """The summary of a finished run of job `key` in `run_dir`, or None if it must (re)run."""
    try:
        job = json.loads((run_dir / JOB_FILE).read_text())
        if not isinstance(job, dict) or job.get("key") != key:  # e.g. `[]`: not this job's record
            return None
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if (
        not isinstance(summary, dict)
        or summary.get("partial", True)
        or not isinstance(summary.get("metrics"), dict)
    ):
        return None
    return summary


def run_job(spec: JobSpec) -> JobResult:
    """Run one job: `run_simulation` into its run directory, progress off; never raises for a job."""
    from dvnfc_cli import __version__

    t0 = time.perf_counter()
    run_dir = Path(spec.run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        for name in (JOB_FILE, ERROR_FILE):
            (run_dir / name).unlink(missing_ok=True)
        with _deadline(spec.timeout_s):
            summary = _simulate(spec, run_dir)
        job = {**spec.meta, "key": spec.key, "dvnfc_version": __version__, "wall_s": summary.get("wall_s")}
        _write_json_atomic(run_dir / JOB_FILE, job)
        return JobResult(
            key=spec.key,
            metrics=summary["metrics"],
            passed=bool(summary["pass"]),
            error=None,
            wall_s=time.perf_counter() - t0,
            dvnfc_version=__version__,
        )
    except JobTimeout:
        error, tb = f"timed out after {spec.timeout_s!r} s (--timeout-s)", traceback.format_exc()
    except KeyboardInterrupt:  # the run's files are finalised (summary.json `partial`): no traceback
        error, tb = "interrupted (the same sweep again runs this job)", ""
    except Exception as err:
        error, tb = _one_line(err), traceback.format_exc()
    with contextlib.suppress(OSError):
        (run_dir / ERROR_FILE).write_text(f"{error}\n\n{tb}" if tb else f"{error}\n")
    return JobResult(spec.key, None, False, error, time.perf_counter() - t0, __version__)


def _simulate(spec: JobSpec, run_dir: Path) -> dict[str, Any]:
    """The job's run, from its resolved scenario text (no file of it is written: a worker that a
    stopped sweep kills leaves nothing behind; the log's `scenario.source` is the driver's file)."""
    from dvnfc_cli.commands.simulate import SimulateRequest, simulate_scenario
    from dvnfc_cli.scenario import scenario_from_yaml
    from dvnfc_cli.sweep.plan import job_key

    source = str(spec.meta.get("source", "<sweep job>"))
    sc = scenario_from_yaml(spec.scenario_yaml, source=source, overrides=[f"seed={spec.seed}"])
    if job_key(sc, spec.camera) != spec.key:
        raise RuntimeError(
            "this worker resolves the job's scenario differently from the driver "
            "(a different dvnfc version on this node?)"
        )
    simulate_scenario(
        sc,
        SimulateRequest(
            out_dir=run_dir,
            seed=spec.seed,
            camera=spec.camera,
            images=spec.images,
            force=True,
            progress=False,
        ),
        source=source,
    )
    # What the run wrote (non-finite metrics are null there), so a skipped job's row reads the same.
    summary: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return summary


ORPHAN_CHECK_S = 1.0
"""How often a pool worker looks whether its driver is still there."""


def init_worker() -> None:
    """Local pool initializer: Ctrl-C is the driver's to handle, and a worker dies with the driver."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(Exception):  # Linux: SIGTERM when the parent dies (even by SIGKILL)
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM)
    driver = os.getppid()
    threading.Thread(target=_end_when_orphaned, args=(driver,), name="dvnfc-orphan", daemon=True).start()


def _end_when_orphaned(driver_pid: int) -> None:
    """SIGTERM to this worker, every few seconds, once its driver is gone (a SIGKILLed sweep).

    A job that is running takes the first as a stop (its run is finalised, partial); then the
    worker, idle, dies by the next. The parent-death signal alone stopped the job but left the
    worker waiting for work forever (it holds its own end of the task queue's pipe)."""
    while True:
        time.sleep(ORPHAN_CHECK_S)
        if os.getppid() != driver_pid:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(2.0 * ORPHAN_CHECK_S)
