"""Write outputs through a temporary file in the destination folder, renamed into place."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from vdusd.errors import VdError


def check_output_path(path: str | os.PathLike[str]) -> Path:
    """Return `path` as an absolute Path after checking its folder exists and is writable.

    Raises VdError (one line naming the path) otherwise."""
    out = Path(path).absolute()
    folder = out.parent
    if not folder.is_dir():
        raise VdError("output folder does not exist (expected an existing folder)", file=str(out))
    if not os.access(folder, os.W_OK):
        raise VdError("output folder is not writable", file=str(out))
    if out.is_dir():
        raise VdError("output path is a folder, expected a file name", file=str(out))
    return out


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path` with the same extension; on success rename it onto
    `path` (atomic on POSIX), on any exception delete it and leave `path` untouched."""
    out = check_output_path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=out.suffix, dir=out.parent)
    except OSError as exc:
        raise VdError(f"cannot create a file in the output folder: {exc.strerror}",
                      file=str(out)) from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp makes the file 0600; give the output the mode a plain open() would (or keep the
    # mode of the file it replaces), so a shared pipeline can read it
    try:
        mode = out.stat().st_mode & 0o777
    except FileNotFoundError:
        mask = os.umask(0)
        os.umask(mask)
        mode = 0o666 & ~mask
    os.chmod(tmp_path, mode)
    try:
        yield tmp_path
        if tmp_path.exists():
            os.chmod(tmp_path, mode)  # writers that recreate the file (Sdf CreateNew) reset it
        os.replace(tmp_path, out)
        _reload_open_layer(out)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def _reload_open_layer(path: Path) -> None:
    """If USD has a layer of `path` open in this process, reload it from the new file."""
    if path.suffix.lower() not in (".usd", ".usda", ".usdc"):
        return
    from pxr import Sdf

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)


def export_layer(layer, path: str | os.PathLike[str], *, comment: str = "") -> Path:
    """Export an Sdf.Layer to `path` atomically (format from the extension: .usda, .usdc, .usd).

    The layer's own identifier is not changed."""
    with atomic_output(path) as tmp:
        if not layer.Export(str(tmp), comment=comment):
            raise VdError("USD could not write the layer", file=str(path))
    return Path(path).absolute()
