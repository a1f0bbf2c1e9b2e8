"""The one output guard every vdusd write goes through.

An output must never be a file the run reads. :class:`OutputGuard` knows the input files of a
run by their resolved identity (device and inode, following symlinks): every layer a stage uses
(its layer stack, the layers reached through references and payloads, value clips, their
manifests), and any other input file (points files, correspondences, sketches). ``check(path)``
refuses an output that is one of them, whatever path names it (``../shot/viewspace.usda``, a
symlinked folder, a symlink or a hard link to the input), and ``atomic(path)`` /
``export(layer, path)`` write through a temporary file in the destination folder that is renamed
into place, so a failed or interrupted write leaves the old file untouched and no partial file.
A symlinked output is replaced by the new file; the file it pointed to is never written.

A *run* (:func:`begin_run`, used by ``vdusd.cli.main`` for each command) gives the process one
guard that every writer shares (the old functions :func:`check_output_path`,
:func:`atomic_output`, :func:`export_layer` and ``vdusd.stage_io.open_stage`` all report to it),
holds the advisory locks of read-modify-write updates (:func:`hold_update_lock`) until the run
ends, and remembers the files and folders the run created, so :func:`end_run` of a failed run
removes them: a failed command leaves every file and folder as it was (files it replaced were
replaced atomically and stay replaced only when the run succeeded up to that write).

Temporary files are named ``.NAME.vdusd-tmp.HOST-PID.TOKEN.EXT`` (EXT keeps the format for USD
and image writers). A run that was killed (SIGKILL) leaves one behind; the next write into the
same folder removes every such file of this machine whose process is gone (:func:`sweep_stale`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import re
import secrets
import shutil
import socket
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from vdusd.errors import VdError, tf_error_message

TMP_TAG = "vdusd-tmp"
_TMP_RE = re.compile(r"^\..*\.vdusd-tmp\.(?P<host>[0-9a-f]{6})-(?P<pid>\d+)\.[0-9a-f]+"
                     r"(\.[^.]*)?$")
_HOST = hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:6]
"""This machine in temporary names: only its own dead processes' files are swept (a shared
folder on a network file system sees other machines' live runs)."""
LOCK_TIMEOUT_S = float(os.environ.get("VDUSD_LOCK_TIMEOUT", "600"))
"""How long a read-modify-write waits for another vdusd run to finish with the same file."""

_LIVE_TEMPS: set[Path] = set()
"""Temporary files of this process not yet renamed or removed (removed on a signal)."""
_SWEPT: set[Path] = set()
_PROCESS_LOCKS: list[int] = []


@dataclass(frozen=True)
class _Input:
    path: str
    role: str


def _identity(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(st_dev, st_ino) of the file `path` names, following symlinks; None when it does not
    exist (or cannot be stat'ed)."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


class OutputGuard:
    """Input files of a run by identity, and the outputs checked against them.

    ``OutputGuard.for_stage(stage)`` protects every layer `stage` uses; :meth:`check` refuses an
    output that is one of them (VdError, one line naming the output and the input);
    :meth:`atomic` and :meth:`export` write safely. Outputs checked before an input is added are
    re-checked when it is added, so the order of ``check`` and ``add_stage`` does not matter:
    either way the refusal comes before any work that follows. Files the guard itself wrote
    are never inputs: a run may read and rewrite its own outputs (the demo does)."""

    def __init__(self) -> None:
        self._inputs: dict[tuple[int, int], _Input] = {}
        self._claimed: dict[Path, None] = {}
        self._updates: set[tuple[int, int]] = set()
        self._written: set[tuple[int, int]] = set()  # this guard's own outputs: never inputs
        self._stages: list = []  # keeps the stages alive: ids stay unique

    # -- inputs ------------------------------------------------------------------------------

    @classmethod
    def for_stage(cls, stage, *files: str | os.PathLike[str]) -> OutputGuard:
        """A guard protecting every layer `stage` uses and the extra input `files`."""
        guard = cls()
        guard.add_stage(stage)
        for f in files:
            guard.add_file(f)
        return guard

    def add_file(self, path: str | os.PathLike[str], role: str = "an input file") -> OutputGuard:
        """Protect the file `path` (ignored when it does not exist)."""
        ident = _identity(path)
        if ident is not None and ident not in self._inputs and ident not in self._written:
            self._inputs[ident] = _Input(str(Path(path).absolute()), role)
            self._recheck(ident)
        return self

    def add_stage(self, stage, label: str | None = None) -> OutputGuard:
        """Protect every file layer `stage` uses: its layer stack (session layers included),
        layers reached through references and payloads, value clip layers and manifests (the
        clip asset paths of every prim, resolved, whether or not USD has opened them yet).
        Messages call the stage "the input stage ROOT", or "the LABEL stage" with `label`
        (e.g. ``--stage``)."""
        if any(s is stage for s in self._stages):
            files = self._stage_files(stage, clips=False)
        else:
            self._stages.append(stage)
            files = self._stage_files(stage, clips=True)
        root = stage.GetRootLayer()
        name = f"used by the {label} stage" if label else \
            f"of the input stage {root.realPath or root.identifier}"
        for path, kind in files:
            role = "the input stage" if path == root.realPath else f"{kind} {name}"
            self.add_file(path, role)
        return self

    @staticmethod
    def _stage_files(stage, *, clips: bool) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        for layer in stage.GetUsedLayers(includeClipLayers=True):
            if not layer.anonymous and layer.realPath:
                out.append((layer.realPath, "a layer"))
        if clips:
            out += [(p, "a value clip layer") for p in clip_asset_files(stage)]
        return out

    @property
    def inputs(self) -> list[str]:
        """The protected files (absolute paths as first seen)."""
        return [i.path for i in self._inputs.values()]

    def allow_update(self, path: str | os.PathLike[str]) -> Path:
        """Let `path` (an input) be rewritten: a read-modify-write of that file, which the
        caller serialises with :func:`hold_update_lock` / :func:`update_lock`."""
        ident = _identity(path)
        if ident is not None:
            self._updates.add(ident)
        return Path(path).absolute()

    def is_update_target(self, path: str | os.PathLike[str]) -> bool:
        """Whether `path` was allowed by :meth:`allow_update`."""
        ident = _identity(path)
        return ident is not None and ident in self._updates

    # -- outputs -----------------------------------------------------------------------------

    def check(self, path: str | os.PathLike[str]) -> Path:
        """`path` as an absolute Path, after checking that its folder exists and is writable,
        that it is not a folder, and that it is none of the protected inputs (unless allowed
        by :meth:`allow_update`). VdError (one line naming the path) otherwise. The path is
        remembered and re-checked against inputs added later. Stale temporary files of dead
        runs in its folder are removed (:func:`sweep_stale`)."""
        out = Path(path).absolute()
        _check_writable_location(out)
        self._check_not_input(out)
        self._claimed[out] = None
        sweep_stale(out.parent)
        return out

    def _check_not_input(self, out: Path) -> None:
        ident = _identity(out)
        if ident is None or ident in self._updates:
            return
        hit = self._inputs.get(ident)
        if hit is not None:
            what = hit.role if hit.path == str(out) else f"{hit.path}, {hit.role}"
            raise VdError(f"the output is {what}; refusing to overwrite an input (write to a "
                          "new file)", file=str(out))

    def _recheck(self, ident: tuple[int, int]) -> None:
        if ident in self._updates:
            return
        for out in self._claimed:
            if _identity(out) == ident:
                self._check_not_input(out)

    @contextlib.contextmanager
    def atomic(self, path: str | os.PathLike[str]) -> Iterator[Path]:
        """Yield a temporary path in the folder of `path` (same extension); when the block
        succeeds, rename it onto `path` (atomic on POSIX); when it raises (a signal included),
        delete it and leave `path` untouched. The temporary file exists (empty, with the mode
        the output will have) when the block starts; writers may replace it."""
        out = self.check(path)
        tmp = _temp_path(out)
        mode = _output_mode(out)
        _LIVE_TEMPS.add(tmp)  # before it exists: a signal right after the open still removes it
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except OSError as exc:
            _LIVE_TEMPS.discard(tmp)
            raise VdError(f"cannot create a file in the output folder: {exc.strerror}",
                          file=str(out)) from None
        os.close(fd)
        os.chmod(tmp, mode)
        try:
            yield tmp
            self._check_not_input(out)  # an input may have appeared meanwhile
            if not tmp.exists():
                raise VdError("the writer produced no file", file=str(out))
            os.chmod(tmp, mode)  # writers that recreate the file (Sdf CreateNew) reset it
            existed = os.path.lexists(out)
            os.replace(tmp, out)
            _LIVE_TEMPS.discard(tmp)
            self._claimed.pop(out, None)
            ident = _identity(out)
            if ident is not None:
                self._written.add(ident)  # the run may read and rewrite its own output
            run = current_run()
            if run is not None and not existed:
                run.created_files.append((out, ident))
            _reload_open_layer(out)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            _LIVE_TEMPS.discard(tmp)
            raise

    def export(self, layer, path: str | os.PathLike[str], *, comment: str = "") -> Path:
        """Export the Sdf.Layer `layer` to `path` through :meth:`atomic` (format from the
        extension: .usda, .usdc, .usd). The layer's own identifier is not changed."""
        from pxr import Tf

        with self.atomic(path) as tmp:
            try:
                ok = layer.Export(str(tmp), comment=comment)
            except Tf.ErrorException as exc:
                raise VdError(f"USD could not write the layer: {tf_error_message(exc)}",
                              file=str(path)) from None
            if not ok:
                raise VdError("USD could not write the layer", file=str(path))
        return Path(path).absolute()


def _check_writable_location(out: Path) -> None:
    folder = out.parent
    if not folder.is_dir():
        raise VdError("output folder does not exist (expected an existing folder)", file=str(out))
    if not os.access(folder, os.W_OK | os.X_OK):
        raise VdError("output folder is not writable", file=str(out))
    if out.is_dir():
        raise VdError("output path is a folder, expected a file name", file=str(out))


def _output_mode(out: Path) -> int:
    """The mode a plain open() would give a new file, or that of the file being replaced (a
    shared pipeline must be able to read the output)."""
    try:
        return out.stat().st_mode & 0o777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def temp_path(out: str | os.PathLike[str]) -> Path:
    """A new temporary name for writing `out`: ``.NAME.vdusd-tmp.HOST-PID.TOKEN.EXT`` in its
    folder (NAME shortened to fit a file name, HOST a hash of this machine's name, EXT kept so
    USD and image writers pick the format), which :func:`sweep_stale` recognises."""
    out = Path(out)
    name = out.name[:120]
    return out.parent / (f".{name}.{TMP_TAG}.{_HOST}-{os.getpid()}.{secrets.token_hex(4)}"
                         f"{out.suffix}")


_temp_path = temp_path


def _reload_open_layer(path: Path) -> None:
    """If USD has a layer of `path` open in this process, reload it from the new file."""
    if path.suffix.lower() not in (".usd", ".usda", ".usdc"):
        return
    from pxr import Sdf, Tf

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        with contextlib.suppress(Tf.ErrorException):
            layer.Reload(force=True)


def _clip_assets(stage) -> list[tuple[str, str, str]]:
    """(prim path, authored asset path, resolved file or "") of every value clip asset and clip
    manifest of every clip set authored on `stage`'s prims (template clips expanded by USD)."""
    from pxr import Usd

    out = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        if not prim.HasAuthoredMetadata("clips"):
            continue
        api = Usd.ClipsAPI(prim)
        for clip_set in list(api.GetClips() or {}):
            assets = list(api.ComputeClipAssetPaths(clip_set))
            manifest = api.GetClipManifestAssetPath(clip_set)
            if manifest is not None and manifest.path:
                assets.append(manifest)
            out += [(str(prim.GetPath()), a.path, a.resolvedPath or "") for a in assets]
    return out


def clip_asset_files(stage) -> list[str]:
    """Resolved files of every value clip asset and clip manifest authored on `stage`'s prims
    (every clip set, template clips expanded by USD), whether or not they were opened."""
    return [resolved for _, _, resolved in _clip_assets(stage) if resolved]


def unresolved_clip_assets(stage) -> list[tuple[str, str]]:
    """(prim path, asset path) of every value clip asset of `stage` that does not resolve to
    a file (a missing clip layer)."""
    return [(prim, path) for prim, path, resolved in _clip_assets(stage) if not resolved]


# ------------------------------------------------------------------------------------------
# stale temporary files


def _pid_alive_since(pid: int, mtime: float) -> bool:
    """Whether process `pid` exists and was already running at time `mtime` (a reused pid of a
    newer process does not count)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive, another user's
    try:
        started = os.stat(f"/proc/{pid}").st_ctime
    except OSError:
        return True
    return started <= mtime + 1.0


def sweep_stale(folder: str | os.PathLike[str], *, force: bool = False) -> list[Path]:
    """Remove the temporary files of vdusd runs that died (SIGKILL, power loss) from `folder`:
    names ``.NAME.vdusd-tmp.HOST-PID.*`` (:func:`temp_path`) of this machine whose process is
    gone. Done once per folder and process unless `force`. Returns what was removed (also noted
    in the current run, which reports it as a warning)."""
    d = Path(folder).absolute()
    if d in _SWEPT and not force:
        return []
    _SWEPT.add(d)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(d))
    except OSError:
        return removed
    for e in entries:
        m = _TMP_RE.match(e.name)
        if not m or m.group("host") != _HOST:
            continue
        try:
            st = e.stat(follow_symlinks=False)
        except OSError:
            continue
        if _pid_alive_since(int(m.group("pid")), st.st_mtime):
            continue
        with contextlib.suppress(OSError):
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(e.path)  # a file set's temporary folder (FileSet)
            else:
                os.unlink(e.path)
            removed.append(Path(e.path))
    run = current_run()
    if removed and run is not None:
        run.notes.append(f"removed {len(removed)} temporary file(s) left by an interrupted vdusd "
                         f"run in {d}: {', '.join(p.name for p in removed[:3])}"
                         + (" ..." if len(removed) > 3 else ""))
    return removed


def remove_live_temps() -> list[Path]:
    """Delete this process's temporary files that are still there (on a signal)."""
    gone = []
    for tmp in list(_LIVE_TEMPS):
        with contextlib.suppress(OSError):
            if tmp.is_dir() and not tmp.is_symlink():
                shutil.rmtree(tmp)  # a file set's temporary folder (FileSet)
            else:
                tmp.unlink()
            gone.append(tmp)
        _LIVE_TEMPS.discard(tmp)
    return gone


# ------------------------------------------------------------------------------------------
# runs: one guard, locks and created files per command


@dataclass
class Run:
    """The state of one command: its guard, held locks and what it created."""

    guard: OutputGuard = field(default_factory=OutputGuard)
    created_files: list[tuple[Path, tuple[int, int] | None]] = field(default_factory=list)
    created_dirs: list[Path] = field(default_factory=list)
    locks: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    stand_in: str | None = None  # the first input stage: named instead of in-memory layers


_RUN: Run | None = None


def begin_run() -> Run:
    """Start a run (one per command): a fresh guard shared by every writer of the process."""
    global _RUN
    if _RUN is not None:
        end_run(_RUN, ok=True)
    _RUN = Run()
    return _RUN


def current_run() -> Run | None:
    """The run in progress, if any."""
    return _RUN


def end_run(run: Run, *, ok: bool) -> None:
    """End `run`: when it failed (`ok` False), remove the files it created (still the ones it
    wrote) and the folders it created (when empty), then release its locks."""
    global _RUN
    try:
        if not ok:
            remove_live_temps()
            for path, ident in reversed(run.created_files):
                if ident is not None and _identity(path) == ident:
                    with contextlib.suppress(OSError):
                        path.unlink()
            for folder in reversed(run.created_dirs):
                with contextlib.suppress(OSError):
                    folder.rmdir()
    finally:
        for fd in run.locks:
            with contextlib.suppress(OSError):
                os.close(fd)  # releases the flock
        run.locks.clear()
        if _RUN is run:
            _RUN = None


def active_guard(stage=None) -> OutputGuard:
    """The current run's guard (with `stage` added), else a new guard for `stage`."""
    run = current_run()
    guard = run.guard if run is not None else OutputGuard()
    if stage is not None:
        guard.add_stage(stage)
    return guard


def make_folders(path: str | os.PathLike[str]) -> Path:
    """Create folder `path` and missing parents (like ``mkdir -p``); the current run removes
    the ones it created when it fails. VdError naming the folder when that is impossible."""
    folder = Path(path).absolute()
    missing = []
    p = folder
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    if p.exists() and not p.is_dir():
        raise VdError("output folder path runs through a file, expected folders", file=str(p))
    run = current_run()
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise VdError(f"cannot create the output folder: {exc.strerror}",
                          file=str(folder)) from None
        if run is not None:
            run.created_dirs.append(d)
    if not folder.is_dir():
        raise VdError("output path exists and is not a folder", file=str(folder))
    return folder


# ------------------------------------------------------------------------------------------
# advisory locks for read-modify-write


def _acquire(path: Path, timeout: float) -> int:
    """An fd of `path` holding an exclusive flock, after checking it is still the file at
    `path` (a writer that held it before us renamed a new file into place)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        except FileNotFoundError:
            raise VdError("no such file to update", file=str(path)) from None
        except OSError as exc:
            raise VdError(f"cannot open the file to update it: {exc.strerror}",
                          file=str(path)) from None
        try:
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError as exc:
                    if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                        raise VdError(f"cannot lock the file: {exc.strerror}",
                                      file=str(path)) from None
                    if time.monotonic() > deadline:
                        raise VdError(f"another process has been writing this file for more "
                                      f"than {timeout:g} s (lock held); try again later",
                                      file=str(path)) from None
                    time.sleep(0.02)
            st = os.fstat(fd)
            if _identity(path) == (st.st_dev, st.st_ino):
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)  # replaced while we waited: lock the new file


def _reload_for_update(path: Path) -> None:
    """Make an in-process USD layer of `path` show the file as it is now on disk."""
    if path.suffix.lower() not in (".usd", ".usda", ".usdc"):
        return
    from pxr import Sdf, Tf

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        with contextlib.suppress(Tf.ErrorException):
            layer.Reload()


def hold_update_lock(path: str | os.PathLike[str], *,
                     timeout: float | None = None) -> Path:
    """Take an exclusive advisory lock (fcntl.flock) on the file `path` for a read-modify-write
    of it and allow the guard to rewrite it; the current run keeps the lock until it ends
    (outside a run, until the process exits; prefer :func:`update_lock` there). Waits for
    another vdusd run writing the same file; the lock is on the file itself, so no lock file
    is left beside it."""
    run = current_run()
    p = Path(path).absolute()
    fd = _acquire(p, LOCK_TIMEOUT_S if timeout is None else timeout)
    (run.locks if run is not None else _PROCESS_LOCKS).append(fd)
    _reload_for_update(p)
    if run is not None:
        run.guard.allow_update(p)
    return p


@contextlib.contextmanager
def update_lock(path: str | os.PathLike[str], guard: OutputGuard | None = None, *,
                timeout: float | None = None) -> Iterator[Path]:
    """Hold an exclusive advisory lock on the file `path` for the block (read, modify and
    write it inside); `guard` (default: the current run's) may rewrite it meanwhile."""
    p = Path(path).absolute()
    fd = _acquire(p, LOCK_TIMEOUT_S if timeout is None else timeout)
    try:
        _reload_for_update(p)
        (guard or active_guard()).allow_update(p)
        yield p
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------------------
# the functions every writer calls (thin wrappers over the current guard)


def check_output_path(path: str | os.PathLike[str], *, stage=None,
                      inputs: Iterable[str | os.PathLike[str]] = ()) -> Path:
    """`path` as an absolute Path after the guard's checks (folder exists and is writable, not
    a folder, not a layer of `stage` or of any stage of the current run, nor one of `inputs`).
    VdError (one line naming the path) otherwise."""
    guard = active_guard(stage)
    for f in inputs:
        guard.add_file(f)
    return guard.check(path)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], *, stage=None) -> Iterator[Path]:
    """The guard's :meth:`OutputGuard.atomic` for `path` (checked against `stage` too)."""
    with active_guard(stage).atomic(path) as tmp:
        yield tmp


def export_layer(layer, path: str | os.PathLike[str], *, comment: str = "",
                 stage=None) -> Path:
    """Export an Sdf.Layer to `path` atomically through the guard (format from the extension:
    .usda, .usdc, .usd). The layer's own identifier is not changed."""
    return active_guard(stage).export(layer, path, comment=comment)


def protect_file(path: str | os.PathLike[str], role: str = "an input file") -> None:
    """Tell the current run's guard (if any) that `path` is an input."""
    run = current_run()
    if run is not None:
        run.guard.add_file(path, role)


# ------------------------------------------------------------------------------------------
# several files that appear together (a value-clip set: root, topology, manifest, clips)


class FileSet:
    """Several output files that appear together or not at all.

    ``FileSet(anchor)`` makes a temporary folder ``.NAME.vdusd-tmp.HOST-PID.TOKEN`` beside the
    file `anchor` (the set's main output). :meth:`add` checks a final output path with the
    current guard (not an input, folder writable) and returns where to write it inside the
    temporary folder: the same path relative to the anchor's folder, so relative asset paths
    between the files stay valid. :meth:`commit` renames every file into place in the order
    they were added (add the file that refers to the others last): a file that already exists
    is kept under a temporary name until every rename has succeeded, so a failure part-way
    restores the previous files and leaves no new one; then `stale` files (outputs of an
    older set that the new one does not use) are removed. :meth:`discard` (also on an error
    in a ``with`` block) removes the temporary folder. A killed run's folder is removed by the
    next write into the same folder (:func:`sweep_stale`)."""

    def __init__(self, anchor: str | os.PathLike[str], *, stage=None) -> None:
        self.guard = active_guard(stage)
        self.anchor = self.guard.check(anchor)
        self.base = self.anchor.parent
        self.folder = _temp_path(self.anchor.with_suffix(""))
        _LIVE_TEMPS.add(self.folder)
        try:
            self.folder.mkdir()
        except OSError as exc:
            _LIVE_TEMPS.discard(self.folder)
            raise VdError(f"cannot create a folder in the output folder: {exc.strerror}",
                          file=str(self.anchor)) from None
        self.files: list[tuple[Path, Path]] = []
        self._done = False

    def add(self, final: str | os.PathLike[str]) -> Path:
        """Check the output `final` (under the anchor's folder) and return its temporary path
        in the set's folder (parent folders created). VdError naming it when it is refused."""
        out = Path(final).absolute()
        try:
            rel = out.relative_to(self.base)
        except ValueError:
            raise VdError(f"a file of the set lies outside the output folder {self.base}",
                          file=str(out)) from None
        if out.parent.exists():
            self.guard.check(out)
        else:  # a folder the commit creates: only the name can be checked now
            self.guard._check_not_input(out)
        tmp = self.folder / rel
        tmp.parent.mkdir(parents=True, exist_ok=True)
        self.files.append((tmp, out))
        return tmp

    def commit(self, stale: Iterable[str | os.PathLike[str]] = ()) -> list[Path]:
        """Rename every file into place (see the class); returns the final paths."""
        run = current_run()
        placed: list[tuple[Path, Path | None, bool]] = []  # (final, backup, existed)
        try:
            for tmp, out in self.files:
                self.guard._check_not_input(out)  # an input may have appeared meanwhile
                if not tmp.is_file():
                    raise VdError("the writer produced no file", file=str(out))
                make_folders(out.parent)
                os.chmod(tmp, _output_mode(out))
                existed = os.path.lexists(out)
                backup = None
                if existed:  # kept until the whole set is in place
                    backup = _temp_path(out)
                    _LIVE_TEMPS.add(backup)
                    try:
                        os.link(out, backup, follow_symlinks=False)
                        linked = True
                    except OSError:
                        os.replace(out, backup)
                        linked = False
                try:
                    os.replace(tmp, out)
                except BaseException:
                    if backup is not None:
                        with contextlib.suppress(OSError):
                            if linked:
                                backup.unlink()
                            else:
                                os.replace(backup, out)
                        _LIVE_TEMPS.discard(backup)
                    raise
                placed.append((out, backup, existed))
        except BaseException:
            for out, backup, existed in reversed(placed):
                with contextlib.suppress(OSError):
                    if backup is not None:
                        os.replace(backup, out)
                        _LIVE_TEMPS.discard(backup)
                    elif not existed:
                        out.unlink()
            self.discard()
            raise
        keep = {out for _, out in self.files}
        for out, backup, existed in placed:
            if backup is not None:
                with contextlib.suppress(OSError):
                    backup.unlink()
                _LIVE_TEMPS.discard(backup)
            ident = _identity(out)
            if ident is not None:
                self.guard._written.add(ident)
            self.guard._claimed.pop(out, None)
            if run is not None and not existed:
                run.created_files.append((out, ident))
            _reload_open_layer(out)
        for old in stale:
            old = Path(old).absolute()
            if old not in keep:
                with contextlib.suppress(OSError):
                    old.unlink()
        self._done = True
        self.discard()
        return [out for _, out in self.files]

    def discard(self) -> None:
        """Remove the temporary folder and whatever is in it."""
        with contextlib.suppress(OSError):
            shutil.rmtree(self.folder)
        _LIVE_TEMPS.discard(self.folder)

    def __enter__(self) -> FileSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None or not self._done:
            self.discard()
