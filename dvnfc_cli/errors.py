"""The one error hierarchy of dvnfc. The CLI catches DvnfcError once and exits with `exit_code`."""

from __future__ import annotations

import signal


class DvnfcError(Exception):
    """Base of every error dvnfc raises on purpose. The message is one line for the user."""

    exit_code: int = 2
    partial_summary: dict[str, object] | None = None
    """The summary.json of a run cut short by this error, where one was written (`--json`
    prints it before the error line)."""


class InputError(DvnfcError):
    """Bad input: a file that cannot be read, a bad option, a malformed record (exit 2)."""

    def __init__(self, message: str, *, path: object | None = None) -> None:
        self.path = None if path is None else str(path)
        super().__init__(message if self.path is None else f"{self.path}: {message}")


class OutputError(InputError):
    """An output that cannot be written (a full disk, a file size limit): exit 2 like bad input,
    and never taken for a fault of the input being read (a replay does not warn and go on)."""


class ScenarioError(InputError):
    """A scenario that does not validate. Formats as `scenario FILE: FIELD.PATH: message`."""

    def __init__(self, message: str, *, file: object = "<scenario>", field: str = "") -> None:
        self.file = str(file)
        self.field = field
        self.reason = message
        text = f"scenario {self.file}: {field}: {message}" if field else f"scenario {self.file}: {message}"
        DvnfcError.__init__(self, text)
        self.path = self.file


class BagError(InputError):
    """A bag or log that cannot be read (corrupt, truncated, missing topic)."""


class ImageError(InputError):
    """An image that cannot be decoded or has an unusable shape or encoding."""


class TrajectoryError(InputError):
    """A trajectory file (TUM) that cannot be parsed or used."""


class ExpectationFailed(DvnfcError):
    """The run worked but failed its expectations or a regression check (exit 1)."""

    exit_code = 1


class Stopped(KeyboardInterrupt):
    """A stop by a signal that says which: `signum` (SIGINT 2, SIGTERM 15), the exit code being
    128 + it. A KeyboardInterrupt, so whoever handles Ctrl-C handles it; Python's own
    KeyboardInterrupt is a Ctrl-C (`stop_signal`)."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__()
        self.signum = signum


def stop_signal(err: KeyboardInterrupt) -> int:
    """The signal behind a KeyboardInterrupt: a Stopped's own, else SIGINT (Ctrl-C)."""
    return err.signum if isinstance(err, Stopped) else signal.SIGINT


def stop_word(signum: int) -> str:
    """How the messages name a stop by `signum`: SIGTERM (15) terminates, anything else interrupts."""
    return "terminated" if signum == signal.SIGTERM else "interrupted"


class RunInterrupted(Stopped):
    """Ctrl-C (or SIGTERM) ended a run whose files were finalised: `summary` is its summary.json
    (`partial` true) with `run_dir`, for `--json` to print before the exit 130 (143)."""

    def __init__(self, summary: dict[str, object], signum: int = signal.SIGINT) -> None:
        super().__init__(signum)
        self.summary = summary

    @property
    def partial_summary(self) -> dict[str, object]:
        """The summary, under the name `DvnfcError.partial_summary` gives a cut-short result."""
        return self.summary


class Interrupted(DvnfcError):
    """Ctrl-C (or SIGTERM, `signum` 15) stopped a command whose output was finalised: exit 130
    (143)."""

    exit_code = 130

    def __init__(self, message: str, *, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.exit_code = 128 + signum

    @classmethod
    def with_finished(cls, command: str, done: str, table: object, signum: int) -> Interrupted:
        """`sweep terminated: 5 of 20 jobs finished (DIR/results.csv); run the same command ...`
        (`done` is "5 of 20 jobs")."""
        return cls(
            f"{command} {stop_word(signum)}: {done} finished ({table}); "
            "run the same command again to finish the rest",
            signum=signum,
        )
