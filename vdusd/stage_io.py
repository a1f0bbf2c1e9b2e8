"""Opening input stages for the CLI: one place for the one-line error on unreadable input."""

from __future__ import annotations

import os
import re

from pxr import Tf, Usd

from vdusd.errors import VdError


def tf_error_message(exc: Exception) -> str:
    """The human part of a pxr Tf.ErrorException: the quoted messages of its errors, without
    the C++ function names and source locations ("'</a.usda> is not a valid usda layer'")."""
    messages = re.findall(r" : '(.*?)'\s*(?:\n|$)", str(exc))
    text = "; ".join(m.strip() for m in messages if m.strip())
    return text or (str(exc).strip().splitlines() or ["unreadable"])[-1].strip()


def open_stage(path: str | os.PathLike[str]) -> Usd.Stage:
    """Open the USD stage at `path` (vdusd never saves it). VdError (CLI exit status 2) naming
    the file when it is missing or USD cannot read it."""
    path = str(path)
    if not os.path.isfile(path):
        raise VdError("no such file (expected a USD stage)", file=path)
    try:
        stage = Usd.Stage.Open(path)
    except Tf.ErrorException as exc:
        raise VdError(f"USD could not open it: {tf_error_message(exc)}", file=path) from None
    if stage is None:
        raise VdError("USD could not open it", file=path)
    return stage
