"""The `dvnfc` console script: imports the CLI inside a Ctrl-C guard.

Loading typer, click and the command table takes a noticeable fraction of a second on a slow
machine; a Ctrl-C in that window used to print the import's traceback. Here it is the same one
line and exit 130 as a Ctrl-C inside a command (`cli.DvnfcGroup.invoke`); so is one while click
parses the command line or prints help, outside any command. A SIGTERM is the same from the
first line on, as "dvnfc: terminated" and exit 143 (`signals.sigterm_stops_the_process`).
"""

from __future__ import annotations

import sys

from dvnfc_cli.errors import stop_signal, stop_word
from dvnfc_cli.signals import sigterm_stops_the_process


def main() -> None:
    sigterm_stops_the_process()
    try:
        from dvnfc_cli.cli import main as cli_main

        cli_main()
    except KeyboardInterrupt as err:
        signum = stop_signal(err)
        sys.stderr.write(f"dvnfc: {stop_word(signum)}\n")
        raise SystemExit(128 + signum) from None


if __name__ == "__main__":
    main()
