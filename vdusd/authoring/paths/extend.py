"""Extend a camera path with a new segment after its end (book 4.6.3, "augmenting the path").

The path (any animated Camera or VdCameraPath of the shot, read in the view space's frame at
its own time codes and every whole frame between them) is kept as it is. After its last time
code T the new segment follows, its time codes continuing:

* ``with_camera``: another camera's animation, shifted in time so that its first sample falls
  at T + gap; a Hermite join (:class:`~vdusd.authoring.paths.splines.Piece`) fills the gap;
* ``keys``: camera keys (time code > T, position, look-at point or direction, focal length) in
  the view space frame (``vdusd extend-path --keys`` reads them in the shot's world and
  carries them in with :func:`keys_to_frame`); Hermite pieces run from the path's end through
  every key (three-point derivatives at inner keys, the camera coming to rest at the last key).

Every join is C1 (``continuity=1``) or C2 (``continuity=2``) in position, orientation and focal
length against the path's end derivatives (:func:`~vdusd.authoring.paths.splines.end_node`).
The layer written holds the extended Camera and its VdCameraPath, both with VdProvenanceAPI
(method ``extend``, the shot file, the frame range of the new segment).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.camera_path import camera_path_from_camera
from vdusd.authoring.layers import relative_asset
from vdusd.authoring.paths.splines import FIT_SAMPLES, Node, Piece, end_node, rotation_log
from vdusd.authoring.paths.track import (
    CameraTrack,
    editing_stage,
    finish_layer,
    frame_up,
    read_sampling_times,
    read_track,
    require_animated,
    write_track,
)
from vdusd.camera.projection import look_at_transform
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import resolve_camera
from vdusd.eval.query import resolve_view_space
from vdusd.schema.provenance import record_provenance

DEFAULT_GAP = 12.0
"""Frames of the join between the path's end and another camera's first sample."""


@dataclass(frozen=True)
class CameraKey:
    """A key of a new segment: time code, centre and look direction (unit) in the view space
    frame, focal length (None: the path's last) on the path's film back."""

    time: float
    position: np.ndarray
    direction: np.ndarray
    focal: float | None = None


@dataclass
class ExtendResult:
    """What :func:`extend_path` wrote: the layer, the new camera and path prims, the join time
    code T and the new segment's last, the pieces (the joins, for measuring), the whole track
    written (view space frame) and the warnings."""

    path: Path
    camera: str
    camera_path: str
    join: float
    end: float
    continuity: int
    pieces: list[Piece]
    track: CameraTrack
    warnings: list[str] = field(default_factory=list)


def parse_keys(doc, file: str, up: np.ndarray) -> list[CameraKey]:
    """Camera keys from a JSON document ``{"keys": [{"time", "position", "lookAt" | "direction",
    "focalLength"?}, ...]}`` (in the coordinates whose unit up vector is `up`); VdError naming
    the file and the JSON path of a bad entry."""
    from vdusd.json_input import at

    items = at(doc, ("keys",), file, list, expected="a list of camera keys")
    if not items:
        raise VdError("$.keys is empty; expected at least one camera key", file=file)
    out = []
    for i, _ in enumerate(items):
        where = ("keys", i)
        t = at(doc, (*where, "time"), file, (int, float), expected="a time code")
        p = _vec(at(doc, (*where, "position"), file, list, expected="[X, Y, Z]"), file,
                 (*where, "position"))
        item = items[i]
        if isinstance(item, dict) and "direction" in item:
            d = _vec(at(doc, (*where, "direction"), file, list, expected="[X, Y, Z]"), file,
                     (*where, "direction"))
        else:
            la = _vec(at(doc, (*where, "lookAt"), file, list,
                         expected="[X, Y, Z] (or a \"direction\")"), file, (*where, "lookAt"))
            d = la - p
        n = float(np.linalg.norm(d))
        if not n > 1e-12:
            raise VdError(f"$.keys[{i}]: the camera looks nowhere (its look-at point is its "
                          "position, or its direction is zero)", file=file)
        d = d / n
        if abs(float(d @ up)) > 1.0 - 1e-9:
            raise VdError(f"$.keys[{i}]: the direction is along the up axis (the key's roll is "
                          "undefined; tilt it slightly)", file=file)
        f = at(doc, (*where, "focalLength"), file, (int, float), expected="a focal length",
               default=None)
        if f is not None and not (np.isfinite(f) and f > 0):
            raise VdError(f"$.keys[{i}].focalLength {f!r} must be > 0", file=file)
        if not np.isfinite(t):
            raise VdError(f"$.keys[{i}].time {t!r} must be finite", file=file)
        out.append(CameraKey(float(t), p, d, None if f is None else float(f)))
    return out


def keys_to_frame(keys: list[CameraKey], frame_prim: Usd.Prim) -> list[CameraKey]:
    """`keys` given in the shot's world coordinates (stage units, what ``--keys`` reads) in the
    view space frame of `frame_prim`, each by the frame's world transform at the key's time
    code (so a view space under a centimetre export's root, scaled by 100, gets metres);
    directions made unit again."""
    from pxr import UsdGeom

    out = []
    for k in keys:
        F = np.asarray(UsdGeom.XformCache(Usd.TimeCode(k.time)).GetLocalToWorldTransform(
            frame_prim), dtype=np.float64)
        if not (np.isfinite(F).all() and abs(np.linalg.det(F[:3, :3])) > 1e-300):
            raise VdError(f"the view space's world transform at time {k.time:g} is singular "
                          "(the keys cannot be carried into its frame)",
                          prim=str(frame_prim.GetPath()))
        inv = np.linalg.inv(F)
        p = np.append(k.position, 1.0) @ inv
        d = k.direction @ inv[:3, :3]
        out.append(CameraKey(k.time, p[:3], d / np.linalg.norm(d), k.focal))
    return out


def _vec(v, file: str, where) -> np.ndarray:
    from vdusd.json_input import path_str

    ok = len(v) == 3 and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    a = np.asarray(v if ok else [np.nan] * 3, dtype=np.float64)
    if not ok or not np.isfinite(a).all():
        raise VdError(f"{path_str(tuple(where))}: got {v!r}, expected three finite numbers",
                      file=file)
    return a


def _three_point(prev, here, nxt, h: tuple[float, float]):
    """First and second derivative at `here` of the parabola through three values spaced
    h[0] and h[1] apart in time."""
    h0, h1 = h
    s0, s1 = (here - prev) / h0, (nxt - here) / h1
    return (s1 * h0 + s0 * h1) / (h0 + h1), 2.0 * (s1 - s0) / (h0 + h1)


def key_nodes(start: Node, keys: list[CameraKey], up: np.ndarray, file: str = "") -> list[Node]:
    """Nodes at `keys` after the path's end node `start`: positions, rotations (look-at with
    `up`, no roll) and focal lengths with three-point derivatives at inner keys (exact for a
    quadratic), zero derivatives at the last key."""
    ts = [start.t] + [k.time for k in keys]
    for i in range(1, len(ts)):
        if not ts[i] > ts[i - 1]:
            raise VdError(f"$.keys[{i - 1}].time {ts[i]:g} must be after "
                          f"{'the path end' if i == 1 else 'the previous key'} {ts[i - 1]:g}",
                          file=file)
    P = [start.p] + [k.position for k in keys]
    R = [start.R] + [look_at_transform(k.position, k.direction, up)[:3, :3].T for k in keys]
    f = [start.f] + [k.focal if k.focal is not None else start.f for k in keys]
    nodes = []
    z = np.zeros(3)
    for i in range(1, len(ts)):
        if i == len(ts) - 1:
            nodes.append(Node(ts[i], P[i], z, z, R[i], z, z, float(f[i])))
            continue
        h = (ts[i] - ts[i - 1], ts[i + 1] - ts[i])
        v, a = _three_point(P[i - 1], P[i], P[i + 1], h)
        w, al = _three_point(rotation_log(R[i - 1] @ R[i].T), z,
                             rotation_log(R[i + 1] @ R[i].T), h)
        df, ddf = _three_point(f[i - 1], f[i], f[i + 1], h)
        nodes.append(Node(ts[i], P[i], v, a, R[i], w, al, float(f[i]), float(df), float(ddf)))
    return nodes


def sample_pieces(pieces: list[Piece], times: np.ndarray, like: CameraTrack) -> CameraTrack:
    """The pieces sampled at `times` (each in the piece that covers it) as a track with the film
    back and clipping of `like`'s last sample."""
    t = np.asarray(times, dtype=np.float64)
    ends = np.array([p.n1.t for p in pieces])
    which = np.minimum(np.searchsorted(ends, t - 1e-9), len(pieces) - 1)
    n = len(t)
    centers, rots, focals = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n)
    for k, piece in enumerate(pieces):
        sel = which == k
        if sel.any():
            centers[sel] = piece.positions(t[sel])
            rots[sel] = piece.rotations(t[sel])
            focals[sel] = piece.focals(t[sel])
    if np.any(focals <= 0):
        raise VdError("the join's focal length goes to zero or below (the path's and the new "
                      "segment's focal lengths change too fast; lengthen the join)")
    return CameraTrack(like.camera, t, rots, centers, focals,
                       np.full(n, like.h_apertures[-1]), np.full(n, like.v_apertures[-1]),
                       like.clipping)


def continue_sampling_times(path_st: np.ndarray | None, path_times: np.ndarray,
                            new_times: np.ndarray, *, tail: CameraTrack | None = None,
                            other: np.ndarray | None = None) -> np.ndarray | None:
    """The sampling times (book 2.4) of the extended path: the path's own `path_st` at
    `path_times`, then continued over `new_times` at the rate of its last step (sampling time
    per time code), C1 at the join; an appended camera (`tail`, its shifted track) that authors
    its own sampling times (`other`, at its samples) keeps their course from where the
    continuation reaches its first sample. None when the path authors none (the time code
    stays the sampling time)."""
    if path_st is None:
        return None
    t = np.asarray(path_times, np.float64)
    rate = float((path_st[-1] - path_st[-2]) / (t[-1] - t[-2])) if len(t) >= 2 else 1.0
    new = path_st[-1] + rate * (np.asarray(new_times, np.float64) - t[-1])
    if tail is not None and other is not None and len(tail.times):
        k = len(new) - len(tail.times)  # the tail is the last part of the new segment
        new[k:] = other - other[0] + new[k]
    return np.concatenate([path_st, new])



def _grid(start: float, stop: float, step: float, extra=()) -> np.ndarray:
    """Time codes start+step, start+2·step, ... up to `stop` (included), plus `extra`."""
    n = int(np.floor((stop - start) / step + 1e-9))
    g = start + step * np.arange(1, n + 1)
    return np.unique(np.concatenate([g, np.asarray(list(extra), float), [stop]]))


def extend_path(shot: Usd.Stage, camera: str | Sdf.Path, out: str | os.PathLike[str], *,
                with_camera: str | Sdf.Path | None = None, keys: list[CameraKey] | None = None,
                continuity: int = 1, gap: float | None = None, view_space: str | None = None,
                name: str | None = None, fit_samples: int = FIT_SAMPLES,
                keys_file: str = "") -> ExtendResult:
    """Append a new segment to `camera`'s path (module doc) and write the layer `out` with the
    extended Camera at `name` (default: the camera's path + ``_extended``) and its VdCameraPath
    at ``name + "_path"``, in the view space's frame."""
    file = shot.GetRootLayer().realPath or shot.GetRootLayer().identifier
    out_path = check_output_path(out, stage=shot)
    if out_path.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("output must end in .usd, .usda or .usdc", file=str(out_path))
    if continuity not in (1, 2):
        raise VdError(f"--continuity {continuity} is not 1 or 2")
    if (with_camera is None) == (keys is None):
        raise VdError("give the new segment as another camera (--with) or as keys (--keys), "
                      "one of them")
    vs = resolve_view_space(shot, view_space)
    cam_prim = resolve_camera(shot, camera)
    times = require_animated(cam_prim, file)
    times = sorted(set(times) | {float(f) for f in np.arange(np.ceil(times[0]),
                                                              np.floor(times[-1]) + 1)})
    track = read_track(cam_prim, vs, times)
    if continuity == 2 and len(track) < 3:
        raise VdError("C2 needs a path of at least 3 samples", file=file, prim=str(camera))
    step = float(np.median(np.diff(track.times)))
    n0 = end_node(track.times, track.centers, track.rotations, track.focals,
                  samples=fit_samples)
    T = n0.t
    warnings: list[str] = []
    tail: CameraTrack | None = None
    other_st: np.ndarray | None = None
    if with_camera is not None:
        other = resolve_camera(shot, with_camera)
        if other.GetPath() == cam_prim.GetPath():
            raise VdError("--with names the path's own camera (expected another camera)",
                          file=file, prim=str(with_camera))
        o_times = require_animated(other, file, role="--with camera")
        o_times = sorted(set(o_times) | {float(f) for f in np.arange(np.ceil(o_times[0]),
                                                                      np.floor(o_times[-1]) + 1)})
        g = DEFAULT_GAP * step if gap is None else float(gap)
        if not (np.isfinite(g) and g > 0):
            raise VdError(f"--gap {g!r} must be > 0 frames")
        o_track = read_track(other, vs, o_times)
        other_st = read_sampling_times(other, o_times)
        shift = T + g - o_track.times[0]
        tail = replace(o_track, times=o_track.times + shift)
        n1 = end_node(tail.times, tail.centers, tail.rotations, tail.focals, at="start",
                      samples=fit_samples)
        pieces = [Piece(n0, n1, continuity)]
        join_times = _grid(T, n1.t, step)[:-1]
        new = CameraTrack.concatenate([sample_pieces(pieces, join_times, track), tail]) \
            if len(join_times) else tail
        source = {"with": str(other.GetPath()), "gap": g, "shift": shift}
    else:
        up = frame_up(shot, vs)
        nodes = key_nodes(n0, keys, up, keys_file)
        pieces = [Piece(a, b, continuity) for a, b in zip([n0, *nodes[:-1]], nodes,
                                                          strict=True)]
        new = sample_pieces(pieces, _grid(T, nodes[-1].t, step, [k.time for k in keys]), track)
        source = {"keys": keys_file or f"{len(keys)} key(s)"}
    full = CameraTrack.concatenate([track, new])
    end = float(full.times[-1])
    sampling = continue_sampling_times(read_sampling_times(cam_prim, track.times), track.times,
                                       new.times, tail=tail, other=other_st)

    work, layer = editing_stage(shot)
    vs_work = work.GetPrimAtPath(vs.GetPath())
    cam_path = str(Sdf.Path(name)) if name else str(cam_prim.GetPath()) + "_extended"
    path_path = cam_path + "_path"
    cam = write_track(work, cam_path, full, vs_work, sampling_times=sampling)
    cp = camera_path_from_camera(work, cam_path, vs_work.GetPath(), path_path, full.times)
    detail = json.dumps({"camera": str(cam_prim.GetPath()), **source, "join": T,
                         "continuity": continuity, "pathFrames": [float(track.times[0]), T]})
    for prim in (cam.GetPrim(), cp.GetPrim()):
        record_provenance(prim, "extend", relative_asset(file, out_path.parent), detail=detail,
                          frame_range=(T, end))
    finish_layer(layer, shot, full.times,
                 f"{cam_prim.GetPath()} extended after time {T:g} to {end:g} (C{continuity} "
                 f"join); compose over {Path(file).name}")
    export_layer(layer, out_path, comment="written by vdusd extend-path", stage=shot)
    return ExtendResult(out_path, cam_path, path_path, T, end, continuity, pieces, full,
                        warnings)
