"""The `vdusd` console script: a thin shell over the library.

Each sub-command lives in its own module in vdusd/commands/ and exposes
``register(subparsers) -> None``; the parser it adds sets ``func(args) -> int``. Every command
accepts ``--json`` (a machine-readable summary on stdout), ``--quiet`` and ``--max-memory SIZE``
(the memory budget, :mod:`vdusd.budget`).

What a run promises (``main``):

* A VdError, a USD error, an input nested too deeply and running out of memory are printed as
  one line on stderr and exit with status 2; nothing else (no traceback, no raw C++ or libpng
  line: USD's diagnostics are collected by a diagnostic delegate and other native output on
  file descriptor 2 is captured, Python warnings are recorded) reaches stderr from a failed
  run. After a successful run the collected diagnostics are printed as one
  ``vdusd: warning:`` line each.
* Every numeric option must be finite (``--time nan`` is refused before any work).
* One output guard (:mod:`vdusd.output_guard`) is shared by every write of the run; a failed run
  removes the files and folders it created and releases its locks.
* SIGINT and SIGTERM stop the command: one line, its temporary files removed, exit status
  130 / 143.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import math
import os
import pkgutil
import signal
import sys
import tempfile
import warnings
from collections.abc import Sequence

import vdusd
from vdusd import budget, commands, output_guard
from vdusd.errors import Interrupted, VdError, real_name, set_anonymous_stand_in

MAX_MEMORY_HELP = ("memory budget, e.g. 8G or 512M (default 4G or $VDUSD_MAX_MEMORY; 0 = no "
                   "limit): refuse a run whose estimated allocation is larger")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command found in vdusd.commands."""
    parser = argparse.ArgumentParser(
        prog="vdusd", description="View-dependent character animation for USD pipelines.")
    parser.add_argument("--version", action="version", version=f"vdusd {vdusd.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_") or info.name == "console":
            continue
        module = importlib.import_module(f"vdusd.commands.{info.name}")
        module.register(sub)
    for p in sub.choices.values():
        if "--max-memory" not in p._option_string_actions:
            p.add_argument("--max-memory", metavar="SIZE", help=MAX_MEMORY_HELP)
    return parser


OWN_FINITE_CHECKS = {("deform", "radius"), ("deform", "damping"), ("plot", "frame"),
                     ("recover-camera", "ransac_threshold"), ("recover-camera", "pixels_per_unit"),
                    ("recover-camera", "focal_px")}
"""(command, option) pairs whose command refuses NaN / inf itself, with its own message."""


def check_finite_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """VdError for a float option (or positional) that is NaN or infinite: no vdusd argument
    means anything there, and a NaN time or distance would flow silently into USD (options in
    OWN_FINITE_CHECKS are left to their command's message)."""
    sub = _subparser(parser, args.command)
    if sub is None:
        return
    for action in sub._actions:
        if (args.command, action.dest) in OWN_FINITE_CHECKS:
            continue
        value = getattr(args, action.dest, None)
        values = value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                longs = [o for o in action.option_strings if o.startswith("--")]
                name = (longs or action.option_strings or [action.dest])[0]
                raise VdError(f"{name} {v} must be a finite number")


def _subparser(parser: argparse.ArgumentParser, name: str | None):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and name in action.choices:
            return action.choices[name]
    return None


class _NativeStderr:
    """Capture what native code (USD's C++, libpng, OpenCV) writes to file descriptor 2 while
    Python's own sys.stderr keeps writing to the terminal. Only when sys.stderr is fd 2."""

    def __init__(self) -> None:
        self.active = False
        try:
            fd = sys.stderr.fileno()
        except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
            return
        if fd != 2:
            return
        sys.stderr.flush()
        self._orig = sys.stderr
        self._saved = os.dup(2)
        self._tmp = tempfile.TemporaryFile()  # noqa: SIM115 (closed in stop)
        os.dup2(self._tmp.fileno(), 2)
        sys.stderr = io.TextIOWrapper(io.FileIO(self._saved, "w", closefd=False),
                                      encoding=getattr(self._orig, "encoding", None) or "utf-8",
                                      errors="backslashreplace", line_buffering=True)
        self.active = True

    def stop(self) -> list[str]:
        """Restore fd 2 and sys.stderr; the captured lines."""
        if not self.active:
            return []
        self.active = False
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os.dup2(self._saved, 2)
        os.close(self._saved)
        sys.stderr = self._orig
        self._tmp.seek(0)
        text = self._tmp.read().decode("utf-8", errors="replace")
        self._tmp.close()
        return [" ".join(line.split()) for line in text.splitlines() if line.strip()]


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def _set_handlers(handler) -> dict:
    """Set `handler` for SIGINT and SIGTERM; the previous handlers (empty outside the main
    thread, where handlers cannot be set)."""
    previous = {}
    with contextlib.suppress(ValueError):
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    return previous


def _restore_handlers(previous: dict) -> None:
    with contextlib.suppress(ValueError):
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


def _run_command(parser: argparse.ArgumentParser, args: argparse.Namespace,
                 ) -> tuple[int, str | None]:
    """Run the chosen command: (exit status, the one error line or None)."""
    try:
        if getattr(args, "max_memory", None):
            budget.set_limit(args.max_memory)
        check_finite_options(parser, args)
        return int(args.func(args) or 0), None
    except VdError as exc:
        return 2, f"error: {exc}"
    except KeyboardInterrupt as exc:  # Interrupted (SIGINT, SIGTERM) is one
        _set_handlers(signal.SIG_IGN)
        signum = getattr(exc, "signum", signal.SIGINT)
        return 128 + signum, (f"interrupted ({signal.Signals(signum).name}); stopped and "
                              "removed its temporary files")
    except BrokenPipeError:  # e.g. `vdusd inspect shot.usda | head`
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return 0, None
    except RecursionError:
        return 2, "error: an input is nested too deeply to read"
    except MemoryError:
        return 2, ("error: out of memory (the run needed more than this machine has; give "
                   "smaller sizes, or a lower --max-memory so it is refused before it starts)")
    except Exception as exc:
        from pxr import Tf

        if not isinstance(exc, Tf.ErrorException):
            raise  # a bug: keep its traceback
        from vdusd.stage_io import tf_error_message

        return 2, f"error: USD: {real_name(tf_error_message(exc))}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse `argv`, run the command, map failures to one line and exit status 2
    (130 / 143 on SIGINT / SIGTERM). See the module docstring."""
    from pxr import UsdUtils

    from vdusd.stage_io import clean_usd_message

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    native = _NativeStderr()
    run = output_guard.begin_run()
    status, error = 2, None
    previous = _set_handlers(_raise_interrupted)
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    py_warnings: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as py_warnings:
            warnings.simplefilter("default")
            status, error = _run_command(parser, args)
    finally:
        _set_handlers(signal.SIG_IGN)  # no second signal while cleaning up
        try:
            output_guard.end_run(run, ok=status == 0 and error is None)
        finally:
            diags = [f"USD: {clean_usd_message(d.commentary)}"
                     for d in delegate.TakeUncoalescedDiagnostics()]
            del delegate
            captured = native.stop()
            budget.reset()
            set_anonymous_stand_in(None)
            _restore_handlers(previous)
    if error is not None:
        print(f"vdusd {args.command}: {error}", file=sys.stderr)
        return status or 2
    if status == 0:
        seen: set[str] = set()
        python = [f"{w.category.__name__}: {w.message}" for w in py_warnings]
        for line in [*run.notes, *diags, *python, *captured]:
            if line and line not in seen:
                seen.add(line)
                print(f"vdusd: warning: {line}", file=sys.stderr)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
