"""`vdusd demo --out FOLDER` never overwrites a shot (issue 12): a folder holding anything the
demo does not write is refused (exit 2, one line, nothing changed) unless --force; a previous
demo's folder is rebuilt in place."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import REPO

from vdusd.demo.shot import _foreign_entry


def _demo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vdusd.cli", "demo", *args], capture_output=True,
                          text=True, cwd=REPO, env=dict(os.environ), timeout=600, check=False)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else b"<dir>"
            for p in sorted(folder.rglob("*"))}


def test_demo_refuses_a_folder_with_other_files_and_rebuilds_its_own(tmp_path: Path) -> None:
    shot = tmp_path / "shot"
    shot.mkdir()
    (shot / "shot.usda").write_text("#usda 1.0\n(\n    doc = \"a TD's shot\"\n)\n")
    (shot / "notes.txt").write_text("mine\n")
    before = _snapshot(tmp_path)
    proc = _demo("--out", str(shot), "--points", "small", "--frames", "2")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "notes.txt" in lines[0] and "--force" in lines[0], proc.stderr
    assert _snapshot(tmp_path) == before
    # a previous demo's folder (only the names the demo writes) may be rebuilt in place
    (shot / "notes.txt").unlink()
    for name in ("bake.usdc", "keyposes.usda", "preview/contact_sheet.png",
                 "preview/frame.0001.png"):
        (shot / name).parent.mkdir(exist_ok=True)
        (shot / name).write_bytes(b"old")
    assert _foreign_entry(shot) is None
    (shot / "preview" / "mine.exr").write_bytes(b"exr")
    assert _foreign_entry(shot) == shot / "preview" / "mine.exr"
    # --force writes over a folder with other files, leaving those alone
    forced = _demo("--out", str(shot), "--points", "small", "--frames", "2", "--quiet",
                   "--force")
    assert forced.returncode == 0, forced.stderr
    assert (shot / "preview" / "mine.exr").read_bytes() == b"exr"
    assert "a TD's shot" not in (shot / "shot.usda").read_text()
    assert (shot / "bake.usdc").read_bytes() != b"old"
