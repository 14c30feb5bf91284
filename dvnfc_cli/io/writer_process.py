"""The run log's writer process: a `RunLogEncoder` in a child process fed batches through a pipe.

Why a process: building ROS messages, CDR encoding and MCAP chunking are Python work that, on a
writer *thread*, competes with the closed loop for the GIL; in a child they run on the other
core. The child is `python -m dvnfc_cli.io.writer_process` (a fresh interpreter: nothing of the
parent is forked, such as the render thread's EGL context, and the caller's `__main__` is not
re-imported, so scripts need no main guard) in a session of its own, so a terminal's Ctrl-C
reaches only the parent, which stops the loop, sends what is pending and the end marker; the
child writes it all and finalises the file. If the parent dies (SIGKILL), the child sees its
stdin close and finalises the file with everything it was sent.

Protocol (length-prefixed pickles on the child's stdin and stdout): parent -> child the
encoder's arguments, then batches `[(method, args), ...]`, then `None`; child -> parent
`("ready", None)` once the log is open (or `("error", text)`; the parent does not wait for it,
it reads what the child said at every submit without blocking), and at the end `("done", cpu_s)`
or `("error", text)`. After an error the child keeps reading (and dropping) batches so that the
parent never blocks on a full pipe; the parent raises the error at its next submit or at finish.
A parent that is gone cannot be told anything: the child then finishes the file quietly.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import select
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import dvnfc_cli
from dvnfc_cli.errors import DvnfcError, InputError
from dvnfc_cli.io import array_pickle

try:
    import fcntl
except ImportError:  # not POSIX: no pipe sizing, and no writer process (see below)
    fcntl = None  # type: ignore[assignment]

_PACKAGE_ROOT = str(Path(dvnfc_cli.__file__).resolve().parent.parent)
"""Where this dvnfc_cli was imported from: the child imports the very same code (a source
checkout on sys.path, a worktree, an editable install alike)."""

Batch = list[tuple[str, tuple[Any, ...]]]
EncoderArgs = tuple[Path, list[str], dict[str, dict[str, str]], str]
"""(path, uav_ids, metadata, images) of the RunLogEncoder the child builds."""


class LogWriterError(InputError):
    """The writer process failed (its one-line message names the file and cause); exit 2."""


def process_writer_available() -> bool:
    """False where no interpreter can be started (an embedded Python) or pipes cannot be polled
    (not POSIX): the writer thread is used there."""
    return bool(sys.executable) and os.name == "posix" and fcntl is not None


def _describe(err: BaseException, path: object) -> str:
    """One line for the user: a dvnfc error as it is (it names its file), others with the log's path."""
    if isinstance(err, DvnfcError):
        return str(err)
    return f"{path}: writing the log failed: {type(err).__name__}: {err}"


PIPE_BYTES = 1 << 20
"""Pipe buffer asked for (Linux's default limit for unprivileged users): a rendered camera tick
with its RGB and depth frames is about 400 kB, so the loop does not wait on the writer's PNG
encoding of every frame."""
_HEADER = struct.Struct("<Q")
"""Each message is its pickle's length (8 bytes, little-endian) and the pickle."""


def _send(fd: int, obj: object) -> None:
    data = array_pickle.dumps(obj)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view) :]


def _read_exactly(fd: int, n: int) -> bytes:
    parts: list[bytes] = []
    while n > 0:
        chunk = os.read(fd, min(n, 1 << 20))
        if not chunk:
            raise EOFError("the pipe closed")
        parts.append(chunk)
        n -= len(chunk)
    return b"".join(parts)


def _recv(fd: int) -> Any:
    (n,) = _HEADER.unpack(_read_exactly(fd, _HEADER.size))
    return pickle.loads(_read_exactly(fd, n))


def _tell(fd: int, obj: object) -> None:
    """Child -> parent; a parent that is gone (killed) is not an error of the child's."""
    with contextlib.suppress(OSError):
        _send(fd, obj)


def child_main(inp: int, out: int) -> None:
    """The child's loop: build the encoder, apply batches until the end marker or EOF, close."""
    from dvnfc_cli.io.run_log import RunLogEncoder

    path: object = "run log"
    try:
        args: EncoderArgs = _recv(inp)
        path = args[0]
        encoder = RunLogEncoder(args[0], uav_ids=args[1], metadata=args[2], images=args[3])
    except BaseException as err:
        _tell(out, ("error", _describe(err, path)))
        return
    _tell(out, ("ready", None))
    error: str | None = None
    try:
        while True:
            try:
                batch = _recv(inp)
            except (EOFError, OSError, pickle.UnpicklingError):  # the parent is gone: keep what it sent
                break
            if batch is None:
                break
            if error is None:
                try:
                    encoder.run(batch)
                except BaseException as err:
                    error = _describe(err, path)
                    _tell(out, ("error", error))
    finally:
        try:
            encoder.close()
        except BaseException as err:
            if error is None:
                error = _describe(err, path)
                _tell(out, ("error", error))
    if error is None:
        _tell(out, ("done", f"{time.process_time():.6f}"))  # the writer's CPU seconds


class WriterProcess:
    """Parent side: `submit(batch)` in order, then `finish()` (waits for the file to be complete)."""

    def __init__(self, args: EncoderArgs) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_PACKAGE_ROOT, env.get("PYTHONPATH")) if p)
        self._proc = subprocess.Popen(
            # -P: no working directory first on sys.path, so a `dvnfc_cli` there (another
            # checkout) cannot stand in for the package this process runs
            [sys.executable, "-P", "-m", "dvnfc_cli.io.writer_process"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            bufsize=0,
            env=env,
            start_new_session=True,  # no terminal signals: the parent decides when it ends
        )
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._to_child = self._proc.stdin.fileno()
        self._from_child = self._proc.stdout.fileno()
        with contextlib.suppress(OSError, AttributeError):  # Linux: room for a few camera frames
            fcntl.fcntl(self._to_child, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        self._path = args[0]
        self.cpu_s: float | None = None
        """CPU seconds the writer process used, once it has finished."""
        self._error: str | None = None
        self._finished = False
        with contextlib.suppress(OSError):  # a child that died at once is reported at the next check
            _send(self._to_child, args)

    def _receive(self) -> tuple[str, str | None]:
        try:
            kind, text = _recv(self._from_child)
        except (EOFError, OSError, pickle.UnpicklingError, ValueError):
            code = self._proc.poll()
            return "error", f"{self._path}: the log writer process ended unexpectedly (exit code {code})"
        return str(kind), text

    def _handle(self, kind: str, text: str | None) -> None:
        if kind == "error":
            self._error = text  # "ready" needs nothing: the child opened the log

    def _check(self) -> None:
        """Take in what the child has said so far (never waits); raise its error."""
        while self._error is None and select.select([self._from_child], [], [], 0)[0]:
            self._handle(*self._receive())
        if self._error is not None:
            raise LogWriterError(self._error)

    def submit(self, batch: Batch) -> None:
        self._check()
        try:
            _send(self._to_child, batch)
        except OSError:
            self._error = self._error or self._receive()[1]
            self._check()

    def finish(self) -> None:
        """Send the end marker, wait until the file is finalised, raise the writer's error."""
        if self._finished:
            return
        self._finished = True
        try:
            _send(self._to_child, None)
        except OSError:
            pass  # the child is gone: the receive below says so
        finally:
            with contextlib.suppress(OSError):
                self._proc.stdin.close()  # type: ignore[union-attr]
        while self._error is None:
            kind, text = self._receive()
            if kind == "done":
                self.cpu_s = float(text) if text else None
                break
            self._handle(kind, text)
        self._proc.wait()
        self._proc.stdout.close()  # type: ignore[union-attr]
        if self._error is not None:
            raise LogWriterError(self._error)


if __name__ == "__main__":
    # the protocol owns the original stdout; anything else printed to fd 1 goes to stderr
    _protocol_out = os.dup(sys.stdout.fileno())
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    child_main(sys.stdin.fileno(), _protocol_out)
