"""The one JSON reader of vdusd: every failure is one VdError line naming the file and the
JSON path of the value (``$.points[3].pixel``).

:func:`load_json` refuses, besides unreadable files and syntax errors (with line and column):

* nesting deeper than ``MAX_DEPTH`` (Python's parser would raise RecursionError);
* integers with more than ``MAX_INT_DIGITS`` digits (Python refuses to convert > 4300 digits
  with a ValueError; nothing in vdusd needs more than a few);
* ``NaN``, ``Infinity`` and ``-Infinity`` literals, and numbers that overflow to infinity
  (``1e999``): JSON has no such values and no vdusd input means anything with them;
* a key given twice in one object (the last one would silently win);
* files larger than ``MAX_BYTES``.

The accessors (:func:`at`, :func:`number`, :func:`integer`, :func:`vector`, ...) check types with
the same one-line messages for readers that want them. Every file read here is an input of the
run: the output guard refuses to overwrite it.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from vdusd.errors import VdError

MAX_DEPTH = 64
MAX_INT_DIGITS = 100
MAX_BYTES = 512 * (1 << 20)


class _Bad:
    """A value the parser accepted but vdusd refuses; found by the walk that knows its path."""

    def __init__(self, why: str) -> None:
        self.why = why


class _Pairs(dict):
    """An object whose first duplicated key is kept in `duplicate`."""

    duplicate: str | None = None


def _pairs_hook(pairs: list[tuple[str, Any]]) -> dict:
    out = _Pairs()
    for key, value in pairs:
        if key in out and out.duplicate is None:
            out.duplicate = key
        out[key] = value
    return out


def _parse_int(text: str):
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        return _Bad(f"an integer of {digits} digits (more than {MAX_INT_DIGITS})")
    return int(text)


def _parse_float(text: str):
    value = float(text)
    if not math.isfinite(value):
        return _Bad(f"the number {text[:40]} overflows to infinity")
    return value


def _parse_constant(text: str):
    return _Bad(f"{text} (JSON has no NaN or Infinity; expected a finite number)")


def path_str(parts: tuple[str | int, ...] | list[str | int]) -> str:
    """``$.points[3].pixel`` from ("points", 3, "pixel"); keys that are not identifiers are
    quoted (``$["a b"]``)."""
    out = "$"
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        elif p.isidentifier():
            out += f".{p}"
        else:
            out += f"[{json.dumps(p)}]"
    return out


def _check_tree(doc: Any, file: str) -> Any:
    """Walk the parsed document iteratively: refuse depth, duplicate keys and refused values
    with their JSON path; return plain dicts."""
    stack: list[tuple[Any, tuple]] = [(doc, ())]
    while stack:
        value, where = stack.pop()
        if len(where) > MAX_DEPTH:
            raise VdError(f"{path_str(where[:MAX_DEPTH])}: nested deeper than {MAX_DEPTH} "
                          "levels", file=file)
        if isinstance(value, _Bad):
            raise VdError(f"{path_str(where)}: {value.why}", file=file)
        if isinstance(value, dict):
            dup = getattr(value, "duplicate", None)
            if dup is not None:
                raise VdError(f"{path_str(where)}: key {json.dumps(dup)} is given twice (the "
                              "second would silently replace the first)", file=file)
            stack.extend((v, (*where, k)) for k, v in reversed(list(value.items())))
        elif isinstance(value, list):
            stack.extend((v, (*where, i)) for i, v in reversed(list(enumerate(value))))
    return doc


def loads_json(text: str, *, file: str = "<json>") -> Any:
    """Parse JSON `text` (from `file`, for messages) with the checks of the module docstring."""
    try:
        doc = json.loads(text, object_pairs_hook=_pairs_hook, parse_int=_parse_int,
                         parse_float=_parse_float, parse_constant=_parse_constant)
    except json.JSONDecodeError as exc:
        raise VdError(f"not valid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})",
                      file=file) from None
    except RecursionError:
        raise VdError(f"not readable JSON: nested deeper than {MAX_DEPTH} levels",
                      file=file) from None
    except (ValueError, OverflowError) as exc:  # int/float conversion limits
        raise VdError(f"not readable JSON: {exc}", file=file) from None
    return _check_tree(doc, file)


def load_json(path: str | os.PathLike[str], *, what: str = "a JSON file",
              missing: str | None = None) -> Any:
    """Read and parse the JSON file `path` (UTF-8, with or without a BOM). VdError naming the
    file for a missing (message `missing`, default "no such file (expected WHAT)"), unreadable,
    oversized or malformed file (see the module docstring). The file becomes an input of the
    current run (never overwritten by an output)."""
    file = str(path)
    p = Path(file)
    if p.is_dir():
        raise VdError(f"is a folder, expected {what}", file=file)
    try:
        size = p.stat().st_size
        if size > MAX_BYTES:
            raise VdError(f"is {size} bytes, more than {MAX_BYTES} for {what}", file=file)
        with open(file, "rb") as fh:
            data = fh.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise VdError(missing or f"no such file (expected {what})", file=file) from None
    except OSError as exc:
        raise VdError(f"cannot read the file: {exc.strerror or exc}", file=file) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise VdError(f"not UTF-8 text (byte {exc.start}); expected {what}", file=file) from None
    from vdusd.output_guard import protect_file

    protect_file(file, "an input JSON file")
    return loads_json(text, file=file)


# ------------------------------------------------------------------------------------------
# typed access with JSON paths


def describe(value: Any) -> str:
    """A short JSON rendering of `value` for a message."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def fail(file: str, where: tuple | list, message: str) -> VdError:
    """The VdError "FILE: $.a[1].b: message"."""
    return VdError(f"{path_str(tuple(where))}: {message}", file=file)


def at(doc: Any, where: tuple | list, file: str, kind: type | tuple[type, ...], *,
       expected: str, default: Any = ...) -> Any:
    """The value at JSON path `where` in `doc`, which must be an instance of `kind` (bools are
    never numbers); `default` when the last key is absent (else VdError)."""
    value = doc
    for i, key in enumerate(where):
        container_ok = isinstance(value, dict) if isinstance(key, str) else \
            isinstance(value, list)
        if not container_ok:
            raise fail(file, where[:i], f"got {describe(value)}, expected "
                       f"{'an object' if isinstance(key, str) else 'a list'}")
        if isinstance(key, str):
            if key not in value:
                if i == len(where) - 1 and default is not ...:
                    return default
                raise fail(file, where[:i + 1], f"is missing; expected {expected}")
            value = value[key]
        else:
            if not 0 <= key < len(value):
                raise fail(file, where[:i + 1], f"is missing; expected {expected}")
            value = value[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) and bool not in kinds:
        raise fail(file, where, f"got {describe(value)}, expected {expected}")
    if not isinstance(value, kinds):
        raise fail(file, where, f"got {describe(value)}, expected {expected}")
    return value


def number(value: Any, file: str, where: tuple | list, *, low: float = -math.inf,
           high: float = math.inf, what: str = "a finite number") -> float:
    """`value` as a finite float within [low, high]; VdError with its JSON path otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(float(value)) or not low <= float(value) <= high:
        raise fail(file, where, f"got {describe(value)}, expected {what}")
    return float(value)


def integer(value: Any, file: str, where: tuple | list, *, low: int | None = None,
            high: int | None = None, what: str = "an integer") -> int:
    """`value` as an int within [low, high] (a float with an integral value is accepted)."""
    ok = not isinstance(value, bool) and (isinstance(value, int) or (
        isinstance(value, float) and value.is_integer()))
    if ok:
        v = int(value)
        ok = (low is None or v >= low) and (high is None or v <= high)
    if not ok:
        raise fail(file, where, f"got {describe(value)}, expected {what}")
    return int(value)


def vector(value: Any, n: int, file: str, where: tuple | list,
           what: str | None = None) -> list[float]:
    """A list of `n` finite numbers."""
    expected = what or f"a list of {n} finite numbers"
    if not isinstance(value, list) or len(value) != n:
        raise fail(file, where, f"got {describe(value)}, expected {expected}")
    return [number(v, file, (*where, i), what=expected) for i, v in enumerate(value)]
