"""Error types of vdusd: every user-facing failure is a one-line VdError."""

from __future__ import annotations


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
            parts.append(str(file))
        if prim:
            parts.append(str(prim))
        prefix = ": ".join(parts)
        text = f"{prefix}: {message}" if prefix else message
        super().__init__(" ".join(text.split("\n")))
        self.file = file
        self.prim = prim


class PluginNotRegisteredError(VdError, ImportError):
    """The vdusd USD schema plugin is not known to Usd.SchemaRegistry."""
