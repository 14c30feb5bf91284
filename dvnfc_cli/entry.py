"""The `dvnfc` console script: imports the CLI inside a Ctrl-C guard.

Loading typer, click and the command table takes a noticeable fraction of a second on a slow
machine; a Ctrl-C in that window used to print the import's traceback. Here it is the same one
line and exit 130 as a Ctrl-C inside a command (`cli.DvnfcGroup.invoke`); so is one while click
parses the command line or prints help, outside any command.
"""

from __future__ import annotations

import signal
import sys


def main() -> None:
    try:
        from dvnfc_cli.cli import main as cli_main

        cli_main()
    except KeyboardInterrupt:
        sys.stderr.write("dvnfc: interrupted\n")
        raise SystemExit(128 + signal.SIGINT) from None


if __name__ == "__main__":
    main()
