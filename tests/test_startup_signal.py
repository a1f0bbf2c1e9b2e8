"""Ctrl-C (or SIGTERM) while `vdusd` is still importing OpenUSD: one line, exit 128 + signal,
no traceback (issue 12, signals). The console script enters through vdusd_entry.main, which
installs its handlers before `import vdusd`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import REPO


def _usd_loaded(pid: int) -> bool:
    """The process has mapped an OpenUSD library: it is inside `import pxr`, i.e. past the
    entry point's first line."""
    try:
        with open(f"/proc/{pid}/maps") as fh:
            return any("libusd_" in line or "_usd.so" in line or "pxr" in line for line in fh)
    except OSError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_during_imports_is_one_line(tmp_path, sig) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys, vdusd_entry; "
         "sys.exit(vdusd_entry.main(['inspect', 'missing.usda']))"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not _usd_loaded(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    assert proc.poll() is None, "the command finished before its imports could be interrupted"
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, (proc.returncode, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert signal.Signals(sig).name in lines[0]
    assert out == ""
    assert list(tmp_path.iterdir()) == []


def test_entry_point_runs_the_cli(tmp_path) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-c", "import sys, vdusd_entry; "
                           "sys.exit(vdusd_entry.main(['inspect', 'missing.usda']))"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "missing.usda" in proc.stderr
