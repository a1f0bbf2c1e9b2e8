"""Error types of vdusd: every user-facing failure is a one-line VdError."""

from __future__ import annotations

import re
import signal

_ANON = re.compile(r"anon:0x[0-9a-fA-F]+(?::[^\s:,;)'\"]*)?")
_STAND_IN: list[str] = []


def set_anonymous_stand_in(path: str | None) -> None:
    """Name the real file that in-memory (anonymous) layers of this run stand in for: the
    input stage they compose over. Errors that would name ``anon:0x...`` name it instead."""
    _STAND_IN[:] = [path] if path else []


def real_name(text: str) -> str:
    """`text` with anonymous layer identifiers (``anon:0x55d0:shot.usda``) replaced by the
    stand-in file (see :func:`set_anonymous_stand_in`), else by "an in-memory layer"."""
    stand_in = _STAND_IN[0] if _STAND_IN else None
    return _ANON.sub(lambda m: stand_in or "an in-memory layer", text)


class VdError(Exception):
    """A user-facing error: one line naming the file, the prim path, the value and
    what was expected. The CLI prints it and exits with status 2."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        prim: str | None = None,
    ) -> None:
        parts = []
        if file:
            parts.append(real_name(str(file)))
        if prim:
            parts.append(str(prim))
        prefix = ": ".join(parts)
        text = f"{prefix}: {message}" if prefix else str(message)
        super().__init__(real_name(re.sub(r"\s*[\r\n]+\s*", " ", text)))
        self.file = file
        self.prim = prim


class PluginNotRegisteredError(VdError, ImportError):
    """The vdusd USD schema plugin is not known to Usd.SchemaRegistry."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived: the command stops, removes its temporary files and exits
    with 128 + the signal number (130, 143). A KeyboardInterrupt, so cleanup code that handles
    Ctrl-C handles both."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)


def tf_error_message(exc: Exception) -> str:
    """The human part of a pxr Tf.ErrorException: the quoted messages of its errors, without
    the C++ function names and source locations ("'</a.usda> is not a valid usda layer'")."""
    messages = re.findall(r" : '(.*?)'\s*(?:\n|$)", str(exc), flags=re.S)
    text = "; ".join(clean_usd_message(m) for m in messages if m.strip())
    return text or clean_usd_message((str(exc).strip().splitlines() or ["unreadable"])[-1])


def clean_usd_message(text: str) -> str:
    """One line of a USD diagnostic for a user: asset brackets ``@a.usda@`` and ``</a.usda>``
    removed, the "(instantiating stage on stage ...)" tail and anonymous layer names dropped."""
    text = re.sub(r"\s*\(instantiating stage on stage @[^)]*\)\s*$", "", text.strip())
    text = re.sub(r",?@anon:0x[0-9a-f]+:[^@]*@", "", text)
    text = re.sub(r"anon:0x[0-9a-f]+:?", "", text)
    text = re.sub(r"@([^@\s]*)@", r"\1", text)
    text = re.sub(r"</(/[^>]*)>", r"\1", text)
    return " ".join(text.split())
