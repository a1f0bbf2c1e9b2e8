"""Opening input stages for the CLI: one place for the one-line error on unreadable input."""

from __future__ import annotations

import os

from pxr import Tf, Usd

from vdusd.errors import VdError


def open_stage(path: str | os.PathLike[str]) -> Usd.Stage:
    """Open the USD stage at `path` (vdusd never saves it). VdError (CLI exit status 2) naming
    the file when it is missing or USD cannot read it."""
    path = str(path)
    if not os.path.isfile(path):
        raise VdError("no such file (expected a USD stage)", file=path)
    try:
        stage = Usd.Stage.Open(path)
    except Tf.ErrorException as exc:
        text = str(exc).strip()
        first = text.splitlines()[-1].strip() if text else "unreadable"
        raise VdError(f"USD could not open it: {first}", file=path) from None
    if stage is None:
        raise VdError("USD could not open it", file=path)
    return stage
