"""Opening input stages and layers: one place for the one-line error on unreadable input.

A stage that composes with errors is refused: a missing or unreadable (truncated, corrupt)
sublayer, reference or payload, a cycle in the layer stack, an unresolved reference prim path, a
missing value clip. USD's own diagnostics during the open are collected with a diagnostic
delegate (``UsdUtils.CoalescingDiagnosticDelegate``) instead of printed raw, and the first one
becomes the VdError line, which names the real file of the broken layer (never ``anon:``).

Every stage opened here is protected by the current run's output guard
(:mod:`vdusd.output_guard`): no output of the run may be one of its layers.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from pxr import Sdf, Tf, Usd, UsdUtils

from vdusd import output_guard
from vdusd.errors import VdError, clean_usd_message, set_anonymous_stand_in, tf_error_message

USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")


@contextlib.contextmanager
def usd_diagnostics() -> Iterator[list[str]]:
    """Collect USD's warnings and status messages posted in the block (they are not printed)
    into the yielded list, as clean one-line texts, when the block ends."""
    collected: list[str] = []
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        yield collected
    finally:
        for d in delegate.TakeUncoalescedDiagnostics():
            msg = clean_usd_message(d.commentary)
            if msg and msg not in collected:
                collected.append(msg)
        del delegate


def _check_file(path: str, what: str) -> None:
    if os.path.isdir(path):
        raise VdError(f"is a folder, expected {what}", file=path)
    if not os.path.exists(path):
        if os.path.islink(path):
            raise VdError(f"is a broken symlink, expected {what}", file=path)
        raise VdError(f"no such file (expected {what})", file=path)
    if not os.path.isfile(path):
        raise VdError(f"is not a regular file, expected {what}", file=path)
    if not os.access(path, os.R_OK):
        raise VdError("cannot read the file (permission denied)", file=path)


def composition_problems(stage: Usd.Stage) -> list[str]:
    """One clean line per composition error of `stage` and per value clip asset that does not
    resolve to a file."""
    out = [clean_usd_message(str(e)) for e in stage.GetCompositionErrors()]
    for prim, asset in output_guard.unresolved_clip_assets(stage):
        out.append(f"value clip {asset} of {prim} does not exist")
    return out


def open_stage(path: str | os.PathLike[str], *, for_update: bool = False,
               load_payloads: bool = True, label: str | None = None,
               strict: bool = True) -> Usd.Stage:
    """Open the USD stage at `path`. VdError (CLI exit status 2) naming the file when it is
    missing, a folder, unreadable, not USD, or composes with errors (see the module docstring).

    With `for_update` the stage's root layer file is going to be rewritten (read-modify-write):
    an exclusive advisory lock on it is taken first and held until the run ends, so a second
    run updating the same file waits for this one (no update is lost), and the guard lets that
    one file be written. Every layer of the stage is protected by the current run's guard.
    Without `load_payloads` payloads stay unloaded (their layers are neither read nor checked).
    `label` names the stage in the guard's messages ("a layer used by the LABEL stage").
    Without `strict` a stage that composes with errors is returned (for ``validate``, which
    reports them; USD's messages about them are still not printed raw)."""
    path = str(path)
    _check_file(path, "a USD stage")
    if for_update:
        folder = os.path.dirname(os.path.abspath(path))
        if not os.access(folder, os.W_OK | os.X_OK):
            raise VdError("the stage's folder is not writable (the stage file is rewritten in "
                          "place; write to a new layer with -o instead)", file=path)
        output_guard.hold_update_lock(path)
    with usd_diagnostics() as diags:
        try:
            stage = Usd.Stage.Open(path, Usd.Stage.LoadAll if load_payloads
                                   else Usd.Stage.LoadNone)
        except Tf.ErrorException as exc:
            stage = None
            reason = tf_error_message(exc)
        else:
            reason = ""
    if stage is None:
        raise VdError(f"USD could not open it: {reason or '; '.join(diags) or 'unreadable'}",
                      file=path)
    problems = composition_problems(stage) if strict else []
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise VdError(f"the stage does not compose: {problems[0]}{more}", file=path)
    run = output_guard.current_run()
    if run is not None:
        run.guard.add_stage(stage, label)
        run.notes.extend(f"USD: {d}" for d in diags)
        if not run.stand_in:
            run.stand_in = os.path.abspath(path)
            set_anonymous_stand_in(run.stand_in)
    return stage


def open_layer_for_update(path: str | os.PathLike[str], *,
                          output: str | os.PathLike[str] | None = None) -> Path:
    """Check, before any work, that the USD layer file `path` can be rewritten in place
    (``bake --into``): it exists, opens, composes without errors, its folder is writable, and it
    is not `output` (nor does it use `output` as a layer). Then lock it for the read-modify-write
    (held until the run ends) and let the guard write it. Returns its absolute path."""
    target = Path(path).absolute()
    _check_file(str(target), "an existing USD layer file")
    if target.suffix.lower() not in USD_EXTENSIONS:
        raise VdError("expected a USD layer file (.usda, .usdc or .usd)", file=str(target))
    if output is not None:
        out = Path(output).absolute()
        if (os.path.exists(out) and os.path.samefile(out, target)) or \
                os.path.realpath(out) == os.path.realpath(target):
            raise VdError("--into names the output itself; it would sublayer itself (give "
                          "the shot layer to add the output to)", file=str(target))
    output_guard.hold_update_lock(target)
    run = output_guard.current_run()
    named = run.stand_in if run is not None else None
    stage = open_stage(target, load_payloads=False)
    if run is not None and named is None:  # the input stage, opened next, names anon layers
        run.stand_in = None
        set_anonymous_stand_in(None)
    if output is not None and output_guard.current_run() is None:
        output_guard.OutputGuard.for_stage(stage).check(output)
    if not os.access(target.parent, os.W_OK | os.X_OK):
        raise VdError("the folder of the layer is not writable", file=str(target))
    return target


def open_layer(path: str | os.PathLike[str]) -> Sdf.Layer:
    """The Sdf.Layer of the USD file `path` (VdError naming it when missing or unreadable;
    USD's messages are not printed raw)."""
    p = str(path)
    _check_file(p, "a USD layer file")
    with usd_diagnostics() as diags:
        try:
            layer = Sdf.Layer.FindOrOpen(p)
        except Tf.ErrorException as exc:
            raise VdError(f"USD could not open it: {tf_error_message(exc)}", file=p) from None
    if layer is None:
        raise VdError(f"USD could not open it: {'; '.join(diags) or 'unreadable'}", file=p)
    return layer
