"""Seams between a keyframed and a view-dependent part of a shot (book 3.6.3).

Hugo's run-up is keyframed, his jump view-dependent. The keyframed part is a camera plus the
character's keyframed animation already on the shot: time-sampled points on the driven meshes,
or a SkelAnimation bound (``skel:animationSource``) to the Skeleton that skins them. The
view-dependent part is a camera the view space is baked along. Over the seam, frames
F .. F + N (inside both parts' frame ranges):

* **Camera.** A Hermite spline C1 at both ends (:class:`~vdusd.authoring.paths.splines.Piece`;
  C2 with ``continuity=2``) from the first part's camera at F (its derivatives from the samples
  up to F) to the second part's at F + N (from the samples after it): keyframed ->
  view-dependent, or the reverse when the view-dependent part comes first.
* **Pose.** The points cross-fade, (1 − w)·first + w·second with w = 3s² − 2s³,
  s = (t − F) / N, between the keyframed animation and the view-dependent bake along the seam
  camera, so the pose at F is the first part's and at F + N the second part's, exactly.

Outside the seam each part is authoritative and untouched: the keyframed frames are the
keyframed animation's own values (skinned by UsdSkel for a SkelAnimation), the view-dependent
frames are the bake along the view-dependent camera over that part's frames only. The layer
written, composed over the shot, holds the seam camera (and its VdCameraPath) over the whole
shot (with a ``vd:samplingTime`` from both parts' cameras where either authors one, blended C1
over the seam) and an over of every driven mesh with time-sampled points and extent, and
normals where the mesh authors them (the keyframed animation's, skinned for a SkelAnimation;
the bake's; blended and renormalised over the seam; flat values, an indexed primvar's indices
blocked), skinning made inert where the mesh has joint influences; VdProvenanceAPI method
``seam`` on the camera and path.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.camera_path import camera_path_from_camera
from vdusd.authoring.layers import relative_asset
from vdusd.authoring.paths.splines import Piece, end_node, smoothstep
from vdusd.authoring.paths.track import (
    CameraTrack,
    editing_stage,
    finish_layer,
    read_sampling_times,
    read_track,
    require_animated,
    write_track,
)
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import resolve_camera
from vdusd.eval.query import ViewSpaceQuery, resolve_view_space
from vdusd.schema.provenance import record_provenance
from vdusd.schema.skinning import author_inert_skinning, has_joint_influences

DEFAULT_CAMERA = "/SeamCamera"


@dataclass
class KeyframedAnimation:
    """The keyframed animation of one driven mesh: 'points' (time-sampled points) or 'skel'
    (a SkelAnimation at `source`), with its time samples."""

    mesh: str
    kind: str
    source: str
    times: list[float]


@dataclass
class SeamResult:
    """What :func:`seam` wrote: the layer, the seam camera and path prims, the seam's frames,
    which part comes first, both parts' frame ranges and the bake's, and the frames the layer
    covers."""

    path: Path
    camera: str
    camera_path: str
    start: float
    end: float
    first: str
    keyframed_range: tuple[float, float]
    vd_range: tuple[float, float]
    bake_range: tuple[float, float]
    frames: np.ndarray
    animations: list[KeyframedAnimation]
    warnings: list[str] = field(default_factory=list)


def _is_bake_layer(layer: Sdf.Layer) -> bool:
    data = layer.customLayerData.get("vdusd") if layer.customLayerData else None
    return isinstance(data, dict) and "viewSpace" in data


SEAM_ROLE = "seam"
"""customLayerData ``vdusd.role`` of a seam layer: its points are a seam's, never a keyframed
animation (a second seam on a shot that holds one is refused, not seamed into the first)."""


def _is_seam_layer(layer: Sdf.Layer) -> bool:
    data = layer.customLayerData.get("vdusd") if layer.customLayerData else None
    return isinstance(data, dict) and data.get("role") == SEAM_ROLE


def _anim_source(prim: Usd.Prim) -> tuple[UsdSkel.Skeleton | None, Usd.Prim | None]:
    """The Skeleton skinning `prim` and the SkelAnimation bound to that skeleton, if any."""
    skel = UsdSkel.BindingAPI(prim).GetInheritedSkeleton() if prim.HasAPI(UsdSkel.BindingAPI) \
        else UsdSkel.Skeleton()
    if not skel:
        return None, None
    targets = UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetForwardedTargets() \
        if skel.GetPrim().HasAPI(UsdSkel.BindingAPI) else []
    anim = skel.GetPrim().GetStage().GetPrimAtPath(targets[0]) if targets else None
    return skel, anim


def find_keyframed(stage: Usd.Stage, target, file: str) -> KeyframedAnimation:
    """The keyframed animation of the driven mesh `target` (a TargetQuery): its points' time
    samples, else the SkelAnimation of the Skeleton that skins it. VdError naming the mesh
    when it has neither, when its points come from a bake layer, when the points do not
    match the mesh's topology or the animation does not match the skeleton."""
    prim, mesh = target.prim, UsdGeom.Mesh(target.prim)
    path = str(target.path)
    attr = mesh.GetPointsAttr()
    samples = attr.GetTimeSamples()
    n = len(target.composed_points)
    if samples:
        spec = next((s for s in attr.GetPropertyStack(Usd.TimeCode(samples[0]))
                     if s.layer.GetNumTimeSamplesForPath(s.path)), None)
        if spec is not None and _is_bake_layer(spec.layer):
            raise VdError(f"the points' time samples come from the bake layer "
                          f"{spec.layer.realPath or spec.layer.identifier}; give the shot "
                          "without a bake (the seam bakes its own part)", file=file, prim=path)
        if spec is not None and _is_seam_layer(spec.layer):
            raise VdError(f"the points' time samples come from the seam layer "
                          f"{spec.layer.realPath or spec.layer.identifier}; give the shot "
                          "without that seam (a seam is made from the keyframed animation "
                          "itself)", file=file, prim=path)
        for t in samples:
            value = attr.Get(t)
            if value is None or len(value) != n:
                raise VdError(f"keyframed points at time {t:g} have "
                              f"{0 if value is None else len(value)} points, expected {n} (the "
                              "mesh's topology)", file=_layer_file(attr, t, file), prim=path)
        return KeyframedAnimation(path, "points", path, [float(t) for t in samples])
    skel, anim = _anim_source(prim)
    if anim is None or not anim.IsA(UsdSkel.Animation):
        raise VdError("no keyframed animation on the mesh (expected time-sampled points, or a "
                      "SkelAnimation bound to its Skeleton with skel:animationSource)",
                      file=file, prim=path)
    from vdusd.authoring.posing.skeleton import read_skel_animation, read_skeleton

    sk = read_skeleton(stage, skel.GetPath())
    a = UsdSkel.Animation(anim)
    times: set[float] = set()
    for at in (a.GetTranslationsAttr(), a.GetRotationsAttr(), a.GetScalesAttr()):
        times.update(at.GetTimeSamples())
    for t in sorted(times) or [None]:
        read_skel_animation(stage, anim.GetPath(), sk, t)  # VdError: counts, unknown joints
    return KeyframedAnimation(path, "skel", str(anim.GetPath()), sorted(float(t) for t in times))


def check_into_composes(into: str | os.PathLike[str], meshes: list[str]) -> None:
    """VdError naming the file and mesh when the layer of `into` itself authors the points,
    normals or ``skel:skeleton`` of one of `meshes`: a sublayer added to it (the seam) could
    not override those opinions."""
    layer = Sdf.Layer.FindOrOpen(str(into))
    if layer is None:
        return
    for m in meshes:
        for prop in (UsdGeom.Tokens.points, "normals", "primvars:normals", "skel:skeleton"):
            if layer.GetPropertyAtPath(Sdf.Path(m).AppendProperty(prop)) is not None:
                raise VdError(f"{prop} is authored in the --into layer itself, which is "
                              "stronger than any of its sublayers, so the seam could not "
                              "override it (move the keyframed animation into a sublayer, or "
                              "compose the seam layer over the shot instead of --into)",
                              file=layer.realPath or str(into), prim=m)


def _layer_file(attr: Usd.Attribute, t: float, default: str) -> str:
    stack = attr.GetPropertyStack(Usd.TimeCode(t))
    return (stack[0].layer.realPath or stack[0].layer.identifier) if stack else default


def keyframed_points(stage: Usd.Stage, anim: KeyframedAnimation, times) -> np.ndarray:
    """(F, N, 3) float32 points of the keyframed animation at `times`, in the mesh's space: the
    composed time-sampled points, or the rest points skinned by UsdSkel with the SkelAnimation
    (what UsdSkel.BakeSkinning gives)."""
    prim = stage.GetPrimAtPath(anim.mesh)
    attr = UsdGeom.Mesh(prim).GetPointsAttr()
    if anim.kind == "points":
        return np.stack([np.asarray(attr.Get(Usd.TimeCode(float(t))), dtype=np.float32)
                         for t in times])
    from vdusd.authoring.posing.skeleton import read_skel_animation, read_skeleton, skin_mesh

    skel, _ = _anim_source(prim)
    sk = read_skeleton(stage, skel.GetPath())
    rest = np.asarray(attr.Get(), dtype=np.float32)
    cache = UsdSkel.Cache()
    return np.stack([skin_mesh(stage, anim.mesh, read_skel_animation(stage, anim.source, sk,
                                                                     float(t)),
                               points=rest, time=float(t), cache=cache).points
                     for t in times])


def _frames(lo: float, hi: float, extra) -> np.ndarray:
    whole = np.arange(np.ceil(lo), np.floor(hi) + 1.0)
    return np.unique(np.concatenate([whole, [lo, hi],
                                     [t for t in extra if lo - 1e-9 <= t <= hi + 1e-9]]))


def _baked_points(view_space: Usd.Prim, camera: Usd.Prim, frames, meshes: list[str]
                  ) -> dict[str, np.ndarray]:
    """The bake (vdusd.eval.bake.bake) along `camera` at `frames`, read back: mesh path ->
    (F, N, 3) float32 points. The bake layer is a temporary file, removed afterwards."""
    from vdusd.eval.bake import bake

    with tempfile.TemporaryDirectory(prefix="vdusd-seam-") as tmp:
        out = Path(tmp) / "bake.usdc"
        bake(view_space, camera, out, frames=[float(f) for f in frames])
        layer = Sdf.Layer.FindOrOpen(str(out))
        result = {}
        for m in meshes:
            path = Sdf.Path(m).AppendProperty(UsdGeom.Tokens.points)
            result[m] = np.stack([np.asarray(layer.QueryTimeSample(path, float(t)),
                                             dtype=np.float32) for t in frames])
            for name in ("primvars:normals", "normals"):
                npath = Sdf.Path(m).AppendProperty(name)
                if layer.GetAttributeAtPath(npath) is None:
                    continue
                idx = layer.GetAttributeAtPath(Sdf.Path(m).AppendProperty(f"{name}:indices"))
                ind = np.asarray(idx.default, dtype=np.int64) if idx is not None and \
                    isinstance(idx.default, Vt.IntArray) else None
                vals = [np.asarray(layer.QueryTimeSample(npath, float(t)), dtype=np.float32)
                        for t in frames]
                result[m + ":normals"] = np.stack([v[ind] if ind is not None else v
                                                  for v in vals])
                break
        del layer
    return result


def seam_sampling_times(st_a: np.ndarray | None, fa: np.ndarray, st_b: np.ndarray | None,
                        fb: np.ndarray, fs: np.ndarray) -> np.ndarray | None:
    """The seam camera's sampling times (book 2.4) over the first part's frames `fa`, the seam's
    inner frames `fs` and the second part's `fb`: each part's own (`st_a`, `st_b`; a camera
    that authors none has its time codes), and over the seam the smoothstep blend of the two
    linear continuations at the parts' end rates, C1 at both ends. None when neither camera
    authors sampling times."""
    if st_a is None and st_b is None:
        return None
    a = np.asarray(fa, np.float64) if st_a is None else st_a
    b = np.asarray(fb, np.float64) if st_b is None else st_b
    if not len(fs):
        return np.concatenate([a, b])
    rate_a = (a[-1] - a[-2]) / (fa[-1] - fa[-2]) if len(a) >= 2 else 1.0
    rate_b = (b[1] - b[0]) / (fb[1] - fb[0]) if len(b) >= 2 else 1.0
    s0, s1 = float(fa[-1]), float(fb[0])
    w = smoothstep((fs - s0) / (s1 - s0))
    mid = (1.0 - w) * (a[-1] + rate_a * (fs - s0)) + w * (b[0] + rate_b * (fs - s1))
    return np.concatenate([a, mid, b])



def seam(shot: Usd.Stage, vd_camera: str | Sdf.Path, keyframed_camera: str | Sdf.Path,
         at: float, length: float, out: str | os.PathLike[str], *,
         first: str | None = None, view_space: str | None = None,
         name: str = DEFAULT_CAMERA, continuity: int = 1,
         into: str | os.PathLike[str] | None = None) -> SeamResult:
    """Write the seam layer `out` (module doc) for the seam from frame `at` to `at + length`
    between the keyframed part (`keyframed_camera` and the animation on the character) and the
    view-dependent part (`vd_camera`). `first` ("keyframed" or "vd") says which part comes
    first; by default the one that starts earlier (the keyframed one on a tie). `into`: the
    shot file the layer will be added to as a sublayer (``--into``); VdError before anything is
    written when that file's own layer authors a driven mesh's points or skinning, which would
    be stronger than the seam."""
    file = shot.GetRootLayer().realPath or shot.GetRootLayer().identifier
    out_path = check_output_path(out, stage=shot)
    if out_path.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("output must end in .usd, .usda or .usdc", file=str(out_path))
    if not (np.isfinite(at) and np.isfinite(length)) or length <= 0:
        raise VdError(f"--length {length:g} must be a number of frames > 0")
    if first not in (None, "keyframed", "vd"):
        raise VdError(f"first {first!r} is not 'keyframed' or 'vd'")
    vs = resolve_view_space(shot, view_space)
    query = ViewSpaceQuery(vs, mesh_descendants=True)
    kf_cam = resolve_camera(shot, keyframed_camera)
    vd_cam = resolve_camera(shot, vd_camera)
    if kf_cam.GetPath() == vd_cam.GetPath():
        raise VdError("--vd-camera and --keyframed-camera are the same camera", file=file,
                      prim=str(kf_cam.GetPath()))
    kf_times = require_animated(kf_cam, file, role="keyframed camera")
    vd_times = require_animated(vd_cam, file, role="view-dependent camera")
    anims = [find_keyframed(shot, t, file) for t in query.targets]
    if into is not None:
        check_into_composes(into, [str(t.path) for t in query.targets])
    kf_lo, kf_hi = kf_times[0], kf_times[-1]
    anim_times = sorted({t for a in anims for t in a.times})
    if len(anim_times) >= 2:
        kf_lo, kf_hi = max(kf_lo, anim_times[0]), min(kf_hi, anim_times[-1])
    vd_lo, vd_hi = vd_times[0], vd_times[-1]
    s0, s1 = float(at), float(at) + float(length)
    for label, lo, hi in (("keyframed", kf_lo, kf_hi), ("view-dependent", vd_lo, vd_hi)):
        if length > hi - lo:
            raise VdError(f"the seam ({length:g} frames) is longer than the {label} part "
                          f"({lo:g}..{hi:g}, {hi - lo:g} frames)", file=file)
        if s0 < lo - 1e-9 or s1 > hi + 1e-9:
            raise VdError(f"the seam {s0:g}..{s1:g} is outside the {label} part's frame range "
                          f"{lo:g}..{hi:g}", file=file)
    if first is None:
        first = "keyframed" if (kf_lo, kf_hi) <= (vd_lo, vd_hi) else "vd"
    # the two parts in play order
    if first == "keyframed":
        a_cam, a_rng, b_cam, b_rng = kf_cam, (kf_lo, kf_hi), vd_cam, (vd_lo, vd_hi)
        a_times, b_times = kf_times, vd_times
    else:
        a_cam, a_rng, b_cam, b_rng = vd_cam, (vd_lo, vd_hi), kf_cam, (kf_lo, kf_hi)
        a_times, b_times = vd_times, kf_times
    fa = _frames(a_rng[0], s0, a_times + anim_times)
    fb = _frames(s1, b_rng[1], b_times + anim_times)
    fs = _frames(s0, s1, [])[1:-1]  # the seam's inner frames
    ta = read_track(a_cam, vs, list(fa))
    tb = read_track(b_cam, vs, list(fb))
    n0 = end_node(ta.times, ta.centers, ta.rotations, ta.focals, at="end")
    n1 = end_node(tb.times, tb.centers, tb.rotations, tb.focals, at="start")
    # each part keeps its film back; the seam's focal length is on the second part's (the first
    # part's focal length is carried onto it with the same angle of view)
    fa_ratio = tb.h_apertures[0] / ta.h_apertures[-1]
    n0 = replace(n0, f=n0.f * fa_ratio, df=n0.df * fa_ratio, ddf=n0.ddf * fa_ratio)
    piece = Piece(n0, n1, continuity)
    seam_track = CameraTrack(ta.camera, fs, piece.rotations(fs), piece.positions(fs),
                             piece.focals(fs), np.full(len(fs), tb.h_apertures[0]),
                             np.full(len(fs), tb.v_apertures[0]), tb.clipping)
    if np.any(seam_track.focals <= 0):
        raise VdError("the seam camera's focal length goes to zero or below (lengthen the "
                      "seam)", file=file)
    full = CameraTrack.concatenate([ta, seam_track, tb])
    sampling = seam_sampling_times(read_sampling_times(a_cam, fa), fa,
                                   read_sampling_times(b_cam, fb), fb, fs)

    work, layer = editing_stage(shot)
    vs_work = work.GetPrimAtPath(vs.GetPath())
    cam = write_track(work, name, full, vs_work, sampling_times=sampling)
    cp = camera_path_from_camera(work, name, vs_work.GetPath(), name + "_path", full.times)
    meshes = [str(t.path) for t in query.targets]
    # the view-dependent part: its own camera over its own frames; the seam: the seam camera
    vd_frames = fb if first == "keyframed" else fa
    vd_points = _baked_points(vs_work, work.GetPrimAtPath(vd_cam.GetPath()), vd_frames, meshes)
    seam_vd = _baked_points(vs_work, cam.GetPrim(), fs, meshes) if len(fs) else {}
    kf_frames = fa if first == "keyframed" else fb
    w = smoothstep((fs - s0) / (s1 - s0))
    warnings: list[str] = []
    for anim, target in zip(anims, query.targets, strict=True):
        kf = keyframed_points(shot, anim, np.concatenate([kf_frames, fs]))
        kf_part, kf_seam = kf[:len(kf_frames)], kf[len(kf_frames):]
        vd_seam = seam_vd.get(anim.mesh)
        wk = w if first == "keyframed" else 1.0 - w  # weight of the view-dependent pose
        mixed = ((1.0 - wk)[:, None, None] * kf_seam.astype(np.float64)
                 + wk[:, None, None] * vd_seam).astype(np.float32) if len(fs) else kf_seam
        parts = ([(kf_frames, kf_part), (fs, mixed), (vd_frames, vd_points[anim.mesh])]
                 if first == "keyframed" else
                 [(vd_frames, vd_points[anim.mesh]), (fs, mixed), (kf_frames, kf_part)])
        _write_points(layer, target, parts)
        kn = keyframed_normals(shot, anim, np.concatenate([kf_frames, fs]))
        vn, sn = vd_points.get(anim.mesh + ":normals"), seam_vd.get(anim.mesh + ":normals")
        if kn is None or vn is None or (len(fs) and sn is None) or vn.shape[1:] != kn.shape[1:]:
            if kn is not None:
                warnings.append(f"{anim.mesh}: the keyframed and baked normals do not match "
                                "(layout or count): the seam layer leaves its normals as "
                                "authored")
            continue
        kn_part, kn_seam = kn[:len(kf_frames)], kn[len(kf_frames):]
        mixed_n = _unit((1.0 - wk)[:, None, None] * kn_seam + wk[:, None, None] * sn) \
            if len(fs) else kn_seam
        _write_normals(layer, target, [(kf_frames, kn_part), (fs, mixed_n), (vd_frames, vn)]
                       if first == "keyframed" else
                       [(vd_frames, vn), (fs, mixed_n), (kf_frames, kn_part)])
    detail = json.dumps({"keyframedCamera": str(kf_cam.GetPath()),
                         "vdCamera": str(vd_cam.GetPath()), "first": first, "seam": [s0, s1],
                         "keyframed": [kf_lo, kf_hi], "viewDependent": [vd_lo, vd_hi],
                         "animations": [{"mesh": a.mesh, "kind": a.kind, "source": a.source}
                                        for a in anims]})
    for prim in (cam.GetPrim(), cp.GetPrim()):
        record_provenance(prim, "seam", relative_asset(file, out_path.parent), detail=detail,
                          frame_range=(s0, s1))
    finish_layer(layer, shot, full.times,
                 f"seam {s0:g}..{s1:g} from the "
                 f"{'keyframed' if first == 'keyframed' else 'view-dependent'} part to the "
                 f"other; compose over {Path(file).name}")
    layer.customLayerData = {"vdusd": {"role": SEAM_ROLE, "seam": Vt.DoubleArray([s0, s1])}}
    export_layer(layer, out_path, comment="written by vdusd seam", stage=shot)
    bake_rng = (s0, float(vd_frames[-1])) if first == "keyframed" else (float(vd_frames[0]), s1)
    return SeamResult(out_path, name, name + "_path", s0, s1, first, (kf_lo, kf_hi),
                      (vd_lo, vd_hi), bake_rng, full.times, anims, warnings)


def mesh_normals(prim: Usd.Prim) -> tuple[str, str, bool] | None:
    """(attribute name, interpolation, indexed) of the normals the mesh authors
    (``primvars:normals`` wins over ``normals``, as in UsdGeom), None when it has none."""
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if pv and pv.HasAuthoredValue():
        return "primvars:normals", str(pv.GetInterpolation()), pv.IsIndexed()
    mesh = UsdGeom.Mesh(prim)
    attr = mesh.GetNormalsAttr()
    if attr and attr.HasAuthoredValue():
        return "normals", str(mesh.GetNormalsInterpolation()), False
    return None


def keyframed_normals(stage: Usd.Stage, anim: KeyframedAnimation, times) -> np.ndarray | None:
    """(F, M, 3) flat (indices expanded) unit normals of the keyframed animation at `times`:
    the composed normals for time-sampled points, the rest normals skinned by UsdSkel (as
    UsdSkel.BakeSkinning does) for a SkelAnimation; None when the mesh authors none."""
    prim = stage.GetPrimAtPath(anim.mesh)
    found = mesh_normals(prim)
    if found is None:
        return None
    name, interp, _ = found
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals") if name == "primvars:normals" else None

    def flat(t) -> np.ndarray:
        tc = Usd.TimeCode(float(t)) if t is not None else Usd.TimeCode.Default()
        v = pv.ComputeFlattened(tc) if pv is not None else UsdGeom.Mesh(prim).GetNormalsAttr(
            ).Get(tc)
        return np.asarray(v, dtype=np.float32)

    if anim.kind == "points":
        return np.stack([flat(t) for t in times])
    from vdusd.authoring.posing.skeleton import read_skel_animation, read_skeleton, skin_mesh

    skel, _ = _anim_source(prim)
    sk = read_skeleton(stage, skel.GetPath())
    rest_n = flat(None)
    rest = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=np.float32)
    cache = UsdSkel.Cache()
    out = []
    for t in times:
        sm = skin_mesh(stage, anim.mesh, read_skel_animation(stage, anim.source, sk, float(t)),
                       points=rest, normals=rest_n, normals_interpolation=interp,
                       time=float(t), cache=cache)
        out.append(sm.normals if sm.normals is not None else rest_n)
    return np.stack(out)


def _unit(n: np.ndarray) -> np.ndarray:
    return (n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)).astype(np.float32)


def _write_normals(layer: Sdf.Layer, target, parts) -> None:
    """Author the mesh's normals (its attribute and interpolation, flat values: an indexed
    primvar's indices blocked in this layer) as time samples from `parts`."""
    name, interp, indexed = mesh_normals(target.prim)
    spec = layer.GetPrimAtPath(target.path)
    attr = Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.Normal3fArray)
    attr.SetInfo("interpolation", interp)
    if indexed:
        idx = Sdf.AttributeSpec(spec, f"{name}:indices", Sdf.ValueTypeNames.IntArray)
        idx.default = Sdf.ValueBlock()
    for frames, values in parts:
        for t, n in zip(frames, values, strict=True):
            layer.SetTimeSample(attr.path, float(t),
                                Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(n, np.float32)))


def _write_points(layer: Sdf.Layer, target, parts) -> None:
    """Author an over of the mesh with time-sampled points and extent from `parts` (a list of
    (frames, (F, N, 3) points)); skinning made inert when the mesh has joint influences."""
    spec = Sdf.CreatePrimInLayer(layer, target.path)
    spec.specifier = Sdf.SpecifierOver
    pts = Sdf.AttributeSpec(spec, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
    ext = Sdf.AttributeSpec(spec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
    if has_joint_influences(target.prim):
        author_inert_skinning(spec)
    for frames, values in parts:
        for t, p in zip(frames, values, strict=True):
            p = np.ascontiguousarray(p, dtype=np.float32)
            layer.SetTimeSample(pts.path, float(t), Vt.Vec3fArray.FromNumpy(p))
            layer.SetTimeSample(ext.path, float(t), Vt.Vec3fArray.FromNumpy(
                np.stack([p.min(axis=0), p.max(axis=0)])))
