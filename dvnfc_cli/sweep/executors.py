"""Where sweep jobs run: `local`, a process pool on this machine, or `ray`, Ray tasks on a local
Ray or on an existing cluster. Both yield one `JobResult` per job as jobs finish.

An executor is a context manager; `run(specs)` is a generator. An exception in the consumer, a
Ctrl-C or a SIGTERM (turned into KeyboardInterrupt by the driver) ends the running jobs: the local
pool's processes are terminated, Ray tasks are force-cancelled, so nothing keeps writing into the
sweep's directory after the driver is gone.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import socket
import threading
from collections import deque
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from types import TracebackType
from typing import Any, Protocol, TypeVar

from dvnfc_cli.errors import InputError
from dvnfc_cli.sweep.plan import JobSpec
from dvnfc_cli.sweep.worker import JobResult, init_worker, run_job

__all__ = ["EXECUTORS", "Executor", "LocalExecutor", "RayExecutor", "crash_tolerant_pool", "make_executor"]

T = TypeVar("T")
R = TypeVar("R")

EXECUTORS = ("local", "ray")
RAY_MISSING = "the ray executor needs Ray: pip install 'dvnfc[cluster]'"
CRASHED = "the worker process died while running it (crashed or killed)"
"""The error of a job (or compare run) that brought down the fresh process it was re-run in."""


class Executor(Protocol):
    def __enter__(self) -> Executor: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...

    def describe(self) -> str: ...

    def run(self, specs: Sequence[JobSpec]) -> Generator[JobResult, None, None]: ...


def _brief(err: BaseException) -> str:
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    text = lines[0] if lines else ""
    text = text if len(text) <= 300 else text[:297] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _failed(spec: JobSpec, error: str) -> JobResult:
    return JobResult(spec.key, None, False, error)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Spawn pool processes with SIGINT ignored (inherited through exec; Python keeps it so): a
    Ctrl-C on the terminal, sent to the whole process group, is the driver's to handle, even
    while a worker is still importing.

    SIGINT is also blocked meanwhile, so a Ctrl-C that arrives during the spawn stays pending
    (Linux never discards a blocked signal) and reaches the driver's own handler once the
    handler is back: ignoring it alone lost it, and the sweep ran on to the end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


@contextlib.contextmanager
def _signals_deferred(*signals: signal.Signals) -> Iterator[None]:
    """Inside the block (on the main thread; elsewhere nothing is done) `signals` are only
    noted; once it ends, the first one noted is raised again for its own handler. (Blocking
    them in this thread's mask does not do: the kernel hands a process's signal to another
    thread, and Python still runs the handler in this one.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _frame: noted.append(signum)) for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            if handler is not None:  # None: not set from Python, nothing to put back
                signal.signal(s, handler)
        if noted:
            signal.raise_signal(noted[0])


def _abort_pool(pool: ProcessPoolExecutor) -> None:
    """Terminate a pool's processes now (ProcessPoolExecutor has no public way before Python 3.14).

    A second Ctrl-C or SIGTERM waits until they are gone: raised in the middle (`timeout -s INT`
    signals the driver, then its process group), it left a worker alive, stuck on the call
    queue's lock its terminated sibling held, and the interpreter's exit hook waited for it
    forever (3 of 8 interrupted compares)."""
    with _signals_deferred(signal.SIGINT, signal.SIGTERM):
        _terminate_pool(pool)


def _terminate_pool(pool: ProcessPoolExecutor) -> None:
    by_pid = getattr(pool, "_processes", None)
    procs = list(by_pid.values()) if isinstance(by_pid, dict) else []
    for p in procs:
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.join(timeout=5.0)
        if p.is_alive():
            p.kill()
            p.join(timeout=5.0)
    # Any process left (one the pool started after the list above was taken, or one stuck on the
    # call queue's lock that a terminated sibling held): killed, or the interpreter's exit hook,
    # which joins every pool process without a timeout, would wait for it forever (seen once
    # after a SIGTERM of `compare`, the pool's other worker idle in Queue.get).
    # (`by_pid` is the pool's own dict, which its manager thread fills: shutdown drops the pool's
    # reference, not the dict)
    for p in list(by_pid.values()) if isinstance(by_pid, dict) else []:
        if p.is_alive():
            p.kill()
            p.join(timeout=5.0)


class LocalExecutor:
    """A process pool of `workers` processes (default os.cpu_count()), started with 'spawn'.

    MuJoCo's EGL contexts and fork do not mix, so workers are spawned, import dvnfc once, and run
    jobs one after another. At most `workers` jobs are in flight, so when a worker process dies
    (a crash in native code) the jobs it may have been running are known: each is re-run alone
    in a fresh process, and recorded as failed if it brings that one down too.
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers if workers is not None else (os.cpu_count() or 1)
        self._size: int | None = None
        """The pool size of the last `run` (`workers` capped at its number of jobs)."""

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        return None

    def describe(self) -> str:
        n = self._size if self._size is not None else self.workers
        return f"local pool of {n} process{'es' if n != 1 else ''}"

    def run(self, specs: Sequence[JobSpec]) -> Generator[JobResult, None, None]:
        n = max(1, min(self.workers, len(specs)))
        self._size = n
        yield from crash_tolerant_pool(specs, n, run_job, failed=_failed)


def _spawn_pool(n: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(
        max_workers=n, mp_context=multiprocessing.get_context("spawn"), initializer=init_worker
    )


def crash_tolerant_pool(
    items: Sequence[T], n: int, fn: Callable[[T], R], *, failed: Callable[[T, str], R]
) -> Generator[R, None, None]:
    """`fn(item)` for every item on a 'spawn' pool of `n` processes (`sweep.worker.init_worker`),
    results as they finish. At most `n` items are in flight, so when a worker process dies (a
    crash in native code, the OOM killer) the items it may have been running are known: each is
    re-run alone in a fresh process, and `failed(item, message)` stands for it if it brings that
    one down too; the others go on. (multiprocessing.Pool waits forever for a lost task, deaf to
    Ctrl-C.) An exception raised into the generator (Ctrl-C) terminates the pool's processes."""
    queue: deque[T] = deque(items)
    while queue:
        suspects = yield from _run_pool(n, queue, fn, failed)
        for item in suspects:
            yield _run_alone(item, fn, failed)


def _run_pool(
    n: int, queue: deque[T], fn: Callable[[T], R], failed: Callable[[T, str], R]
) -> Generator[R, None, list[T]]:
    """Run from `queue` until it is empty or the pool breaks; returns the items in flight at a break."""
    pool = _spawn_pool(n)
    inflight: dict[Future[R], T] = {}
    suspects: list[T] = []
    try:
        while queue or inflight:
            while queue and len(inflight) < n and not suspects:
                item = queue.popleft()
                try:
                    with _sigint_ignored():  # submit may spawn a process
                        inflight[pool.submit(fn, item)] = item
                except BrokenProcessPool:
                    queue.appendleft(item)
                    break
            if not inflight:
                break
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in done:
                item = inflight.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    suspects.append(item)
                    continue
                except Exception as err:  # the item could not be sent or its result not received
                    result = failed(item, _brief(err))
                yield result
            if suspects:
                # Every item in flight when the pool broke may be the one that broke it.
                suspects.extend(inflight.values())
                inflight.clear()
                break
    except BaseException:
        _abort_pool(pool)
        raise
    pool.shutdown(wait=True)
    return suspects


def _run_alone(item: T, fn: Callable[[T], R], failed: Callable[[T, str], R]) -> R:
    pool = _spawn_pool(1)
    try:
        try:
            with _sigint_ignored():
                future = pool.submit(fn, item)
            result = future.result()
        except BrokenProcessPool:
            result = failed(item, CRASHED)
        except Exception as err:
            result = failed(item, _brief(err))
    except BaseException:
        _abort_pool(pool)
        raise
    pool.shutdown(wait=True)
    return result


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast on a HOST:PORT (or ray://HOST:PORT) nobody listens on: ray.init retries for minutes."""
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    if address == "auto" or not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise InputError(
            f"--ray-address {address}: cannot reach a Ray cluster there ({err.strerror or err})"
        ) from err


class RayExecutor:
    """Ray tasks (one CPU each). Without an address, starts a local Ray with `workers` CPUs (default
    os.cpu_count()) and shuts it down at the end; with one, connects to that cluster (`HOST:6379`,
    `auto`, or a Ray Client `ray://HOST:10001`) and, if `workers` is given, keeps at most that many
    jobs in flight. A Ray that is already initialised in this process is used as it is.
    """

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        self.workers = workers
        self.address = address
        try:  # here, not when the jobs start: a sweep without Ray writes nothing into its --out
            import ray
        except ImportError as err:
            raise InputError(RAY_MISSING) from err
        self._ray: Any = ray
        self._owned = False
        if address:  # a HOST:PORT nobody listens on is refused before the sweep writes anything
            _check_reachable(address)

    def __enter__(self) -> RayExecutor:
        ray = self._ray
        if ray.is_initialized():
            return self
        common: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
        if self.address:
            _check_reachable(self.address)
        try:
            if self.address:
                ray.init(address=self.address, **common)
            else:
                ray.init(num_cpus=self.workers or os.cpu_count() or 1, include_dashboard=False, **common)
        except Exception as err:
            where = f"--ray-address {self.address}" if self.address else "a local Ray"
            raise InputError(f"cannot start {where}: {_brief(err)}") from err
        self._owned = True
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._owned and self._ray is not None:
            self._ray.shutdown()
            self._owned = False

    def describe(self) -> str:
        if self.address:
            return f"Ray cluster at {self.address}"
        cpus = self.workers or os.cpu_count() or 1
        return f"local Ray with {cpus} CPU{'s' if cpus != 1 else ''}"

    def run(self, specs: Sequence[JobSpec]) -> Generator[JobResult, None, None]:
        ray = self._ray
        if ray is None:
            raise RuntimeError("RayExecutor.run outside its `with` block")
        task = ray.remote(num_cpus=1, max_retries=1)(run_job)
        limit = self.workers if (self.address and self.workers) else max(1, len(specs))
        queue: deque[JobSpec] = deque(specs)
        inflight: dict[Any, JobSpec] = {}
        try:
            while queue or inflight:
                while queue and len(inflight) < limit:
                    spec = queue.popleft()
                    inflight[task.remote(spec)] = spec
                done, _ = ray.wait(list(inflight), num_returns=1)
                for ref in done:
                    spec = inflight.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as err:  # the task's worker died, the node was lost, ...
                        result = _failed(spec, f"ray: {_brief(err)}")
                    yield result
        except BaseException:
            for ref in inflight:
                with contextlib.suppress(Exception):  # best effort while stopping
                    ray.cancel(ref, force=True)
            raise


def make_executor(name: str, *, workers: int | None = None, ray_address: str | None = None) -> Executor:
    """`local` or `ray`; InputError for anything else or a --workers below 1."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if name == "local":
        if ray_address:
            raise InputError("--ray-address needs --executor ray")
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(workers, ray_address)
    raise InputError(f"--executor must be local or ray, not {name!r}")
