"""The dvnfc CLI in-process, for the command tests: `dvnfc(*args)` -> (exit code, stdout, stderr)."""

from __future__ import annotations

from typer.testing import CliRunner

from dvnfc_cli.cli import app

runner = CliRunner()


def dvnfc(*args: str) -> tuple[int, str, str]:
    """`dvnfc ARGS` as a user types it (every command is registered by dvnfc_cli.cli)."""
    result = runner.invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr
