"""A view space from video (book §4.3–4.5): what ``vdusd from-video`` runs.

Inputs: a shot (a stage composing the character, its Skeleton and a VdViewSpace, e.g. from
``vdusd init``), the tracked camera (an animated UsdGeomCamera, one time sample per video frame:
frame k of the video is time code k, frames counted from 1, as ``vdusd track-camera`` writes
it) and the tracked 2D skeleton (TRACK.json, :mod:`vdusd.authoring.video.track_file`).

For each key frame k (named, or proposed by pose change: :func:`propose_key_frames`):

* the tracked camera at time k becomes key view ``Frame<k>`` (eq. 3.12–3.13: view direction,
  look-at point on the principal ray nearest the character's joints, distance |C − l|), with
  its key camera (:func:`vdusd.authoring.camera_recovery.key_view.write_key_view`), every key
  view with its own look-at point: a general view space (§4.3.3);
* the tracked joints, through the joint map, are the pose targets of view-dependent posing
  (Algorithm 3.1, :func:`vdusd.authoring.posing.key_pose.author_key_pose`) seen through that
  key camera: pose variant ``frame<k>``;
* one VdPoseSample of that variant at the camera's distance and focal length;
* VdProvenanceAPI on the key view, its camera and its sample: method ``video``, the camera
  (key view, camera) or track file (sample) as source, frame range (k, k).

**Scale (§4.3.2).** A tracked camera lives in its reconstruction's frame, known up to an
isotropic scale; the character's frame is the shot's world. The two are matched by one scale s
(camera units -> shot units; the camera's centre C becomes s·C, its rotation and intrinsics are
kept), taken from, in this order: ``scale`` (given); ``known_distance`` = (a, b, L): the camera
centre moved L shot units between frames a and b (a true dimension in the camera's frame, as
the book asks), s = L / |C_b − C_a|; else the ratio of the two files' metersPerUnit (1 when
they agree). The camera file's axes are taken to be the shot's (a reconstruction aligned with
the set, as the book places the character in the tracked scene).

Output folder (every file new; the inputs are never written)::

    keyviews.usda  the key views and their key cameras (over the shot's view space)
    video.usda     subLayers keyviews.usda and the input shot; holds the pose variants, the
                   pose switch entries and the pose samples
    camera.usda    /VideoCamera: the tracked camera in shot units (s applied), one time sample
                   per video frame, with provenance
    shot.usda      subLayers camera.usda and video.usda; the camera's frame range and rates:
                   ``vdusd bake shot.usda --camera /VideoCamera`` runs on it (§4.5)

Baking along /VideoCamera reproduces each key pose exactly at its own frame: there the camera is
the key camera, the key view's weight is 1 and its single sample's tuple weight is 1 (§4.5).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from vdusd.atomic import export_layer, make_folders
from vdusd.authoring.camera_recovery.estimate import MODELS, CameraEstimate
from vdusd.authoring.camera_recovery.key_view import character_frame, write_key_view
from vdusd.authoring.posing.key_pose import author_key_pose, find_skeleton
from vdusd.authoring.posing.skeleton import read_skeleton
from vdusd.authoring.video.track_file import (
    Track,
    read_joint_map,
    read_track,
    resolve_joint_map,
)
from vdusd.authoring.viewspace import add_pose_sample
from vdusd.camera import CameraMatrix
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import sample_camera
from vdusd.layer_metadata import copy_stage_metadata, layer_stack_metadata
from vdusd.schema.provenance import record_provenance
from vdusd.stage_io import open_stage

__all__ = ["FROM_VIDEO_LAYERS", "VIDEO_CAMERA", "FromVideoResult", "KeyFrame", "from_video",
           "propose_key_frames"]

KEYVIEWS, VIDEO, CAMERA, SHOT = "keyviews.usda", "video.usda", "camera.usda", "shot.usda"
FROM_VIDEO_LAYERS = (KEYVIEWS, VIDEO, CAMERA, SHOT)
"""The files :func:`from_video` writes in its output folder."""
VIDEO_CAMERA = "/VideoCamera"
"""The tracked camera's prim path in camera.usda (and shot.usda)."""


@dataclass
class KeyFrame:
    """One key frame as written: video frame, key view / key camera / pose sample prim paths,
    pose variant, distance |C − l| and focal length (mm) of the sample, look-at point (view
    space frame), the posing's RMS and largest pixel error over its targets and the number
    of targets."""

    frame: int
    key_view: str
    camera: str
    variant: str
    sample: str
    distance: float
    focal_length: float
    look_at: list[float]
    rms_px: float
    max_px: float
    targets: int


@dataclass
class FromVideoResult:
    """What :func:`from_video` wrote: the output folder, its layers (name -> path), the shot
    root to bake, the view space and tracked camera prims, the key frames, the scale s (camera
    units -> shot units) and how it was chosen, the camera's frame range, warnings."""

    folder: Path
    layers: dict[str, Path]
    shot: Path
    view_space: str
    camera: str
    key_frames: list[KeyFrame]
    scale: float
    scale_from: str
    frame_range: tuple[float, float]
    proposed: bool = False
    warnings: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- key frames

def propose_key_frames(track: Track, names: Sequence[str], count: int) -> list[int]:
    """`count` key frames proposed by pose change: each frame's 2D pose is the tracked pixels
    of the joints `names` that every candidate frame has, centred on their mean and divided by
    their RMS radius (so camera distance and image position do not count); the pose change
    between consecutive frames is the RMS difference of those normalised poses, and the key
    frames are the first and last frames and the frames where the cumulative change first
    reaches equal steps between them (then the frames of largest change to make up the
    count). VdError when fewer than `count` frames have two or more of the joints."""
    frames = track.frame_numbers
    common = [n for n in names if all(n in track.frames[f].joints for f in frames)]
    if len(common) < 2:
        cand = [f for f in frames if sum(n in track.frames[f].joints for n in names) >= 2]
        if cand:
            common = [n for n in names if all(n in track.frames[f].joints for f in cand)]
        frames = cand
    if count < 1:
        raise VdError(f"--auto-key-frames {count} must be at least 1", file=track.file)
    if len(common) < 2 or len(frames) < count:
        raise VdError(f"only {len(frames)} tracked frame(s) share two or more mapped joints; "
                      f"cannot propose {count} key frames", file=track.file)
    poses = np.stack([np.stack([track.frames[f].joints[n] for n in common]) for f in frames])
    poses = poses - poses.mean(axis=1, keepdims=True)
    radius = np.sqrt(np.mean(np.sum(poses ** 2, axis=2), axis=1))
    poses = poses / np.maximum(radius, 1e-12)[:, None, None]
    step = np.sqrt(np.mean(np.sum(np.diff(poses, axis=0) ** 2, axis=2), axis=1))
    s = np.concatenate([[0.0], np.cumsum(step)])
    if count == 1:
        return [frames[int(np.searchsorted(s, s[-1] / 2.0))]]
    chosen: list[int] = []
    for level in np.linspace(0.0, s[-1], count):
        i = min(int(np.searchsorted(s, level - 1e-12)), len(frames) - 1)
        if frames[i] not in chosen:
            chosen.append(frames[i])
    for i in np.argsort(-np.concatenate([[0.0], step]), kind="stable"):
        if len(chosen) >= count:
            break
        if frames[i] not in chosen:
            chosen.append(frames[i])
    return sorted(chosen)


# --------------------------------------------------------------------------- the camera

def _find_camera(stage: Usd.Stage, path: str | None) -> Usd.Prim:
    file = stage.GetRootLayer().identifier
    if path:
        prim = stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None
        if not prim or not prim.IsA(UsdGeom.Camera):
            raise VdError("no UsdGeomCamera here", file=file, prim=path)
        return prim
    found = [p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
    if len(found) != 1:
        raise VdError(f"found {len(found)} cameras; name the tracked one with --camera-prim",
                      file=file)
    return found[0]


def _camera_times(prim: Usd.Prim) -> list[float]:
    """Time samples of the camera's world transform and projection attributes."""
    times: set[float] = set()
    p = prim
    while p and not p.IsPseudoRoot():
        if p.IsA(UsdGeom.Xformable):
            times.update(UsdGeom.Xformable(p).GetTimeSamples())
        p = p.GetParent()
    for attr in prim.GetAttributes():
        times.update(attr.GetTimeSamples())
    return sorted(times)


def _camera_world(P_cam: CameraMatrix, scale: float, F: np.ndarray) -> np.ndarray:
    """P in the view space frame: pixels of view space points through the camera whose
    centre is s·C in the shot: P · diag(1/s, 1/s, 1/s, 1) · Fᵀ (F the view space's
    row-vector world transform)."""
    S = np.diag([1.0 / scale, 1.0 / scale, 1.0 / scale, 1.0])
    return np.asarray(P_cam.matrix) @ S @ F.T


def _estimate(P: np.ndarray, points: np.ndarray, image_size: tuple[int, int]) -> CameraEstimate:
    """A CameraEstimate holding a known (tracked) camera P: eq. 3.12 (view direction) and the
    look-at rule of eq. 3.13 on `points` (the character's joints, view space frame)."""
    camera = CameraMatrix.from_matrix(P, image_size).normalized()
    dec = camera.decompose()
    look, dist = camera.look_at_point(points)
    n = len(points)
    return CameraEstimate(
        model=MODELS["projective"], P=camera.matrix, P_linear=camera.matrix,
        residuals_px=np.zeros(n), inliers=np.ones(n, dtype=bool), rms_px=0.0,
        decomposition=dec, view_direction=dec.view_direction, center=dec.center,
        look_at=np.asarray(look), distance=dist)


def _write_camera_layer(cam: Usd.Prim, scale: float, times: list[float], shot: Usd.Stage,
                        out: Path, source: str) -> None:
    """camera.usda: the tracked camera as /VideoCamera in shot units — each time sample's
    world transform with its translation times `scale`, the lens attributes copied (samples or
    default), the clipping range times `scale` — with VdProvenanceAPI (video, `source`)."""
    stage = Usd.Stage.CreateInMemory()
    copy_stage_metadata(shot, stage.GetRootLayer())
    src = UsdGeom.Camera(cam)
    dst = UsdGeom.Camera.Define(stage, VIDEO_CAMERA)
    op = dst.AddTransformOp()
    for t in times or [Usd.TimeCode.Default()]:
        tc = t if isinstance(t, Usd.TimeCode) else Usd.TimeCode(t)
        M = np.array(UsdGeom.XformCache(tc).GetLocalToWorldTransform(cam), dtype=np.float64)
        M[3, :3] *= scale
        op.Set(Gf.Matrix4d(M.tolist()), tc)
    for name in ("focalLength", "horizontalAperture", "verticalAperture",
                 "horizontalApertureOffset", "verticalApertureOffset", "projection",
                 "focusDistance", "fStop"):
        a, b = src.GetPrim().GetAttribute(name), dst.GetPrim().GetAttribute(name)
        if not a or not a.HasAuthoredValue():
            continue
        samples = a.GetTimeSamples()
        if samples:
            for t in samples:
                b.Set(a.Get(t), t)
        else:
            b.Set(a.Get())
    clip = src.GetClippingRangeAttr()
    if clip.HasAuthoredValue():
        for t in clip.GetTimeSamples() or [Usd.TimeCode.Default()]:
            near, far = clip.Get(t)
            dst.GetClippingRangeAttr().Set(Gf.Vec2f(near * scale, far * scale), t)
    record_provenance(dst.GetPrim(), "video", source, detail=f"tracked camera {cam.GetPath()}, "
                      f"scale {scale:g}", frame_range=(times[0], times[-1]) if times else None)
    export_layer(stage.GetRootLayer(), out, comment="vdusd from-video: the tracked camera")


# --------------------------------------------------------------------------- the run

def _rel(path: str | os.PathLike[str], folder: Path) -> str:
    return Path(os.path.relpath(os.path.abspath(path), folder)).as_posix()


def _check_folder(folder: Path) -> None:
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise VdError("output folder exists and is not empty; expected a new or empty folder",
                      file=str(folder))


def _scale(scale: float | None, known_distance: tuple[float, float, float] | None,
           cam: Usd.Prim, cam_stage: Usd.Stage, shot: Usd.Stage, times: list[float],
           image_size: tuple[int, int]) -> tuple[float, str]:
    file = cam_stage.GetRootLayer().identifier
    if scale is not None and known_distance is not None:
        raise VdError("--scale and --known-distance exclude each other")
    if scale is not None:
        if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
            raise VdError(f"--scale {scale!r} must be a finite number > 0")
        return float(scale), "given"
    if known_distance is not None:
        a, b, length = known_distance
        if not (math.isfinite(length) and length > 0):
            raise VdError(f"--known-distance length {length!r} must be a finite number > 0")
        for f in (a, b):
            if times and not times[0] <= f <= times[-1]:
                raise VdError(f"--known-distance frame {f:g} is outside the camera's frames "
                              f"{times[0]:g}..{times[-1]:g}", file=file, prim=str(cam.GetPath()))
        ca = CameraMatrix.from_usd(cam, Usd.TimeCode(a), image_size).center
        cb = CameraMatrix.from_usd(cam, Usd.TimeCode(b), image_size).center
        moved = float(np.linalg.norm(np.asarray(cb) - np.asarray(ca)))
        if not moved > 1e-12:
            raise VdError(f"the camera centre does not move between frames {a:g} and {b:g}: "
                          "--known-distance needs a baseline", file=file,
                          prim=str(cam.GetPath()))
        return length / moved, f"known distance {length:g} between frames {a:g} and {b:g}"
    mc = layer_stack_metadata(cam_stage).get(UsdGeom.Tokens.metersPerUnit)
    ms = layer_stack_metadata(shot).get(UsdGeom.Tokens.metersPerUnit)
    if isinstance(mc, int | float) and isinstance(ms, int | float) and mc > 0 and ms > 0:
        return float(mc) / float(ms), "metersPerUnit"
    return 1.0, "default"


def from_video(
    stage_file: str | os.PathLike[str],
    camera_file: str | os.PathLike[str],
    track_file: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    key_frames: Sequence[int] | None = None,
    auto_key_frames: int | None = None,
    joint_map: str | os.PathLike[str] | Mapping[str, str] | None = None,
    scale: float | None = None,
    known_distance: tuple[float, float, float] | None = None,
    camera_prim: str | None = None,
    skeleton: str | None = None,
    use_limits: bool = True,
) -> FromVideoResult:
    """Build a view space from a tracked video into the new folder `out` (module docstring).

    key_frames: video frame numbers (in the track and within the camera's samples), or
    auto_key_frames: how many to propose by pose change (:func:`propose_key_frames`; default
    when neither is given: 3). joint_map: a JOINTMAP.json path or a mapping track joint ->
    Skeleton joint. scale / known_distance = (frame a, frame b, length): see the module doc.
    camera_prim: the tracked camera in `camera_file` (default its only camera). skeleton: the
    Skeleton prim (default the stage's only one). use_limits: enforce the Skeleton's
    vd:reachCone limits.

    Everything is checked before anything is written. VdError (one line) for a folder that is
    not new or empty, a stage without exactly one VdViewSpace, a malformed track or joint map,
    joints in the map unknown to the skeleton, key frames outside the track or the camera's
    frames, a bad scale, or a key frame with no mapped joint."""
    folder = Path(out).absolute()
    _check_folder(folder)
    track = read_track(track_file)
    stage = open_stage(stage_file)
    sfile = stage.GetRootLayer().identifier
    views = [p for p in stage.Traverse() if p.GetTypeName() == "VdViewSpace"]
    if len(views) != 1:
        raise VdError(f"found {len(views)} VdViewSpace prims, expected one (start the shot "
                      "with `vdusd init`)", file=sfile)
    vs_prim = views[0]
    vs_path = str(vs_prim.GetPath())
    skel_prim = find_skeleton(stage, skeleton)
    skel = read_skeleton(stage, str(skel_prim.GetPath()))
    names_seen = sorted({n for f in track.frames.values() for n in f.joints})
    if isinstance(joint_map, str | os.PathLike):
        map_file: str | None = str(joint_map)
        mapping: Mapping[str, str] | None = read_joint_map(joint_map)
    else:
        map_file, mapping = None, joint_map
    resolved = resolve_joint_map(skel.joints, names_seen, mapping, file=map_file)
    if not resolved:
        raise VdError(f"no tracked joint ({', '.join(names_seen[:5]) or 'none'}) names a joint "
                      "of the skeleton; give --map JOINTMAP.json", file=track.file)
    if key_frames is not None and auto_key_frames is not None:
        raise VdError("--key-frames and --auto-key-frames exclude each other")
    proposed = key_frames is None
    if key_frames is None:
        keys = propose_key_frames(track, list(resolved), 3 if auto_key_frames is None
                                  else int(auto_key_frames))
    else:
        keys = []
        for k in key_frames:
            if k not in track.frames:
                nums = track.frame_numbers
                raise VdError(f"key frame {k} is not in the track (tracked frames "
                              f"{nums[0]}..{nums[-1]}, {len(nums)} of them)", file=track.file)
            if k in keys:
                raise VdError(f"key frame {k} is given twice")
            keys.append(int(k))
        if not keys:
            raise VdError("--key-frames names no frame")
    cam_stage = open_stage(camera_file)
    cfile = cam_stage.GetRootLayer().identifier
    cam = _find_camera(cam_stage, camera_prim)
    times = _camera_times(cam)
    for k in keys:
        if times and not times[0] <= k <= times[-1]:
            raise VdError(f"key frame {k} is outside the camera's time samples "
                          f"{times[0]:g}..{times[-1]:g}", file=cfile, prim=str(cam.GetPath()))
        targets = {resolved[n]: px for n, px in track.frames[k].joints.items() if n in resolved}
        if not targets:
            raise VdError(f"frame {k} tracks none of the mapped joints", file=track.file)
    s, how = _scale(scale, known_distance, cam, cam_stage, stage, times, track.image_size)
    F, corners = character_frame(stage, vs_path)
    # the character's joints in the view space frame (rest pose): where the look-at goes
    skel_world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(skel_prim),
                          dtype=np.float64)
    joints_vs = skel.rest_world()[:, 3, :3] @ skel_world[:3, :3] + skel_world[3, :3]
    inv = np.linalg.inv(F)
    joints_vs = joints_vs @ inv[:3, :3] + inv[3, :3]
    estimates = {}
    for k in keys:
        P = CameraMatrix.from_usd(cam, Usd.TimeCode(k), track.image_size)
        est = _estimate(_camera_world(P, s, F), joints_vs, track.image_size)
        if est.center is None or not np.all(
                CameraMatrix.from_matrix(est.P).depths(joints_vs) > 0):
            raise VdError(f"frame {k}: the character's joints are not all in front of the "
                          f"tracked camera (scale {s:g} from {how}); check --scale",
                          file=cfile, prim=str(cam.GetPath()))
        estimates[k] = est

    # ------------------------------------------------------------------ write
    make_folders(folder)
    layers = {name: folder / name for name in FROM_VIDEO_LAYERS}
    cam_src, track_src = _rel(cfile, folder), _rel(track.file, folder)
    kv_stage = Usd.Stage.CreateInMemory()
    copy_stage_metadata(stage, kv_stage.GetRootLayer())
    for anc in reversed(Sdf.Path(vs_path).GetParentPath().GetPrefixes()):
        kv_stage.DefinePrim(anc)
    written: dict[int, tuple[str, str]] = {}
    for k in keys:
        name = f"Frame{k:04d}"
        kv, kcam = write_key_view(kv_stage, vs_path, name, estimates[k], track.image_size,
                                  points3d=joints_vs, frame_xform=F, clip_points=corners)
        detail = f"tracked camera {cam.GetPath()} at frame {k}, scale {s:g} ({how})"
        record_provenance(kv, "video", cam_src, detail=detail, frame_range=(k, k))
        record_provenance(kcam.GetPrim(), "video", cam_src, detail=detail, frame_range=(k, k))
        written[k] = (str(kv.GetPath()), str(kcam.GetPath()))
    root = kv_stage.GetRootLayer()
    if stage.GetDefaultPrim():
        root.defaultPrim = stage.GetDefaultPrim().GetName()
    export_layer(root, layers[KEYVIEWS], comment="vdusd from-video: key views of the tracked "
                 "camera at the key frames")
    video = Sdf.Layer.CreateAnonymous(".usda")
    video.subLayerPaths = [f"./{KEYVIEWS}", _rel(sfile, folder)]
    copy_stage_metadata(stage, video)
    if stage.GetDefaultPrim():
        video.defaultPrim = stage.GetDefaultPrim().GetName()
    export_layer(video, layers[VIDEO], comment="vdusd from-video: poses and pose samples")
    work = Usd.Stage.Open(str(layers[VIDEO]))
    results: list[KeyFrame] = []
    warnings: list[str] = []
    for k in keys:
        kv_path, kcam_path = written[k]
        targets = {resolved[n]: px for n, px in track.frames[k].joints.items() if n in resolved}
        variant = f"frame{k:04d}"
        posed = author_key_pose(work.GetPrimAtPath(str(skel_prim.GetPath())),
                                work.GetPrimAtPath(kcam_path), targets, variant,
                                image_size=track.image_size, use_limits=use_limits)
        warnings += [f"frame {k}: {w}" for w in posed.warnings]
        cs = sample_camera(work.GetPrimAtPath(kcam_path), work.GetPrimAtPath(vs_path),
                           [Usd.TimeCode.Default()])
        est = estimates[k]
        dist = float(np.linalg.norm(np.asarray(est.look_at) - cs.centers[0]))
        sample = add_pose_sample(work, kv_path, distance=dist, focal_length=float(cs.focals[0]),
                                 pose=variant, camera_path=kcam_path)
        record_provenance(sample, "video", track_src, detail=f"tracked joints of frame {k}",
                          frame_range=(k, k))
        export_layer(work.GetRootLayer(), layers[VIDEO], comment="vdusd from-video: poses "
                     "and pose samples")
        pose = posed.solution.pose
        results.append(KeyFrame(k, kv_path, kcam_path, variant, str(sample.GetPath()), dist,
                                float(cs.focals[0]), [float(v) for v in est.look_at],
                                pose.rms_px, pose.max_px, len(targets)))
    del work
    _write_camera_layer(cam, s, times, stage, layers[CAMERA], cam_src)
    shot = Sdf.Layer.CreateAnonymous(".usda")
    shot.subLayerPaths = [f"./{CAMERA}", f"./{VIDEO}"]
    copy_stage_metadata(stage, shot)
    copy_stage_metadata(cam_stage, shot, fields=("timeCodesPerSecond", "framesPerSecond"),
                        fallbacks=False)
    frame_range = (float(times[0]), float(times[-1])) if times else (float(min(keys)),
                                                                       float(max(keys)))
    shot.startTimeCode, shot.endTimeCode = frame_range
    if stage.GetDefaultPrim():
        shot.defaultPrim = stage.GetDefaultPrim().GetName()
    export_layer(shot, layers[SHOT], comment=f"vdusd from-video: bake with `vdusd bake shot.usda "
                 f"--camera {VIDEO_CAMERA}`")
    return FromVideoResult(folder, layers, layers[SHOT], vs_path, VIDEO_CAMERA, results, s, how,
                           frame_range, proposed, warnings)
