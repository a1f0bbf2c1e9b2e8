"""The ``vdusd`` console script's entry point (``[project.scripts]`` in pyproject.toml).

``import vdusd`` imports OpenUSD (about 1.7 s) before :func:`vdusd.cli.main` can install its
SIGINT / SIGTERM handlers, so a Ctrl-C in that time used to print a ``KeyboardInterrupt``
traceback. This module lives outside the package so that it runs first: it installs handlers
that print one line and exit with 128 + the signal number (130 for SIGINT, 143 for SIGTERM),
then imports the CLI, whose run installs its own handlers (which remove the run's temporary
files) and puts these back when it ends. Nothing has been written when these handlers fire.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Sequence


def _interrupted_while_starting(signum: int, frame: object) -> None:
    """Exit at once: nothing has been opened or written yet (os._exit skips no cleanup that
    matters: no file of the run exists)."""
    name = signal.Signals(signum).name
    os.write(2, f"vdusd: interrupted ({name}) while starting; nothing was done\n".encode())
    os._exit(128 + signum)


def main(argv: Sequence[str] | None = None) -> int:
    """Install the start-up handlers, import the CLI and run it (see the module docstring)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupted_while_starting)
    from vdusd.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
