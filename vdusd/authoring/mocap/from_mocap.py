"""A view space from motion capture (book §4.4, §6.2): ``vdusd from-mocap``.

The capture (a BVH file, or a USD file with a Skeleton and SkelAnimation) is retargeted onto
the shot character's skeleton (:mod:`vdusd.authoring.mocap.retarget`); each capture camera (a
rig file, or a virtual ring; :mod:`vdusd.authoring.mocap.capture_cameras`) becomes a VdKeyView
whose key pose is the retargeted pose at the camera's key frame. Cameras sharing a key frame
(synchronised streams) give several key views of one pose variant.

The output folder is a shot ``vdusd bake`` runs on::

    shot.usda            subLayers: camera.usda, mocap_viewspace.usda, mocap_poses.usdc, then
                         the input shot's own layers (its bake layers left out, since a bake's
                         points hide every pose variant), by relative paths
    camera.usda          /MocapCamera: one time sample per key view (time code i = key view i,
                         counted from 1), at that key camera, so a bake along it reproduces
                         each key pose at its time code
    mocap_viewspace.usda over the shot's VdViewSpace: the key cameras (Camera prims under
                         ``<view space>/KeyCameras``), one VdKeyView per capture camera with one
                         VdPoseSample, each with VdProvenanceAPI (method ``mocap``, source the
                         capture file, frame range the key frame)
    mocap_poses.usdc     the pose variants ``<prefix>f<frame>`` on every mesh bound to the
                         skeleton, their SkelAnimations, and the pose switch entries

Key views live in the view space's frame; the capture cameras are carried there by the
retargeting's similarity (rig cameras) or built there (the ring, around the key pose's root).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from vdusd.atomic import check_output_path, export_layer, make_folders
from vdusd.authoring.mocap.bvh import read_bvh
from vdusd.authoring.mocap.capture import Capture, capture_from_bvh, parse_units, read_capture
from vdusd.authoring.mocap.capture_cameras import (
    CaptureCamera,
    load_rig,
    ring_cameras,
    to_target_frame,
)
from vdusd.authoring.mocap.retarget import (
    RetargetResult,
    load_joint_map,
    resolve_joint_map,
    retarget,
    skin_centroids,
)
from vdusd.authoring.pose_switch import author_pose_switch
from vdusd.authoring.posing.key_pose import find_skeleton
from vdusd.authoring.posing.skeleton import read_skeleton, read_skin_binding
from vdusd.authoring.posing.view_pose import bound_meshes, write_pose
from vdusd.authoring.viewspace import KEY_CAMERAS, add_pose_sample, define_key_view
from vdusd.camera.camera_matrix import CameraMatrix
from vdusd.camera.matrix import define_usd_camera_from_matrix
from vdusd.errors import VdError
from vdusd.eval.query import resolve_view_space
from vdusd.layer_metadata import copy_stage_metadata
from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET, base_points
from vdusd.schema.provenance import record_provenance
from vdusd.schema.skinning import bindings_restored
from vdusd.schema.validators import bake_provenance
from vdusd.stage_io import open_stage

__all__ = ["MocapKeyView", "MocapResult", "from_mocap", "load_capture", "parse_key_frames"]

SHOT = "shot.usda"
CAMERA = "camera.usda"
VIEWSPACE = "mocap_viewspace.usda"
POSES = "mocap_poses.usdc"
SHOT_CAMERA = "/MocapCamera"


@dataclass
class MocapKeyView:
    """One key view written: its prim, key camera, capture camera name, key frame (from 1),
    pose variant, view direction and look-at (view space frame), distance and focal length."""

    key_view: str
    camera: str
    capture_camera: str
    frame: int
    variant: str
    direction: list[float]
    look_at: list[float]
    distance: float
    focal_length: float
    time_code: float


@dataclass
class MocapResult:
    """What :func:`from_mocap` wrote: the folder's files, the key views (in order: time code i
    of /MocapCamera is key view i), the retargeting (joint map, scale), and warnings."""

    folder: Path
    shot: Path
    files: dict[str, Path]
    view_space: str
    skeleton: str
    key_views: list[MocapKeyView]
    retarget: RetargetResult
    capture: Capture
    warnings: list[str] = field(default_factory=list)


def parse_key_frames(text: str | None) -> list[int] | None:
    """``"12,40"`` -> [12, 40] (BVH frames, from 1); VdError for anything else."""
    if text is None:
        return None
    try:
        frames = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        frames = []
    if not frames or any(f < 1 for f in frames):
        raise VdError(f"--key-frames {text!r} must be whole numbers >= 1 separated by commas "
                      "(BVH frames, counted from 1)")
    return frames


def load_capture(path: str | os.PathLike[str], *, units: str | float = "cm",
                 up_axis: str = "Y") -> Capture:
    """A capture from a BVH file (its unit and up axis as given) or from a USD file (a Skeleton
    with a SkelAnimation; the stage's unit and up axis)."""
    p = Path(path)
    if p.suffix.lower() == ".bvh":
        return capture_from_bvh(read_bvh(p), meters_per_unit=parse_units(units),
                                up_axis=up_axis)
    if p.suffix.lower() in (".usd", ".usda", ".usdc"):
        return read_capture(p)
    raise VdError("the capture must be a .bvh file or a USD file (.usd, .usda, .usdc) with a "
                  "Skeleton and SkelAnimation", file=str(p))


def _frames_for(cameras: list[CaptureCamera], key_frames: list[int] | None,
                warnings: list[str]) -> list[int]:
    """The key frame of every camera: --key-frames (one for all, or one per camera), else the
    rig's, else frame 1 (with a warning)."""
    n = len(cameras)
    if key_frames is not None:
        if len(key_frames) == 1:
            return key_frames * n
        if len(key_frames) == n:
            return list(key_frames)
        raise VdError(f"--key-frames gives {len(key_frames)} frames for {n} cameras (expected "
                      "one frame for every camera, or one per camera)")
    if all(c.frame is not None for c in cameras):
        return [int(c.frame) for c in cameras]
    missing = [c.name for c in cameras if c.frame is None]
    if len(missing) < n:
        raise VdError(f"camera(s) {', '.join(missing)} of the rig have no key frame (give "
                      "each a \"frame\", or --key-frames)")
    warnings.append("no key frame given: every camera keys capture frame 1")
    return [1] * n


def _shot_sublayers(stage: Usd.Stage, folder: Path) -> list[str]:
    """The layers the output shot composes from the input shot, relative to `folder`: the input
    root layer's sublayers without its bake layers when the root holds no prims itself, else the
    input root layer file."""
    root = stage.GetRootLayer()
    here = Path(root.realPath).parent
    if list(root.rootPrims):
        return [Path(os.path.relpath(root.realPath, folder)).as_posix()]
    out = []
    for sub in root.subLayerPaths:
        layer = Sdf.Layer.FindRelativeToLayer(root, sub)
        if layer is not None and bake_provenance(layer) is not None:
            continue
        real = layer.realPath if layer is not None and layer.realPath else str(here / sub)
        out.append(Path(os.path.relpath(real, folder)).as_posix())
    return out


def _check_folder(folder: Path) -> None:
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise VdError("the output folder exists and is not empty (expected a new or empty "
                      "folder)", file=str(folder))


def _copy_camera_values(src: UsdGeom.Camera, dst: UsdGeom.Camera, world: np.ndarray,
                        time: Usd.TimeCode, op: UsdGeom.XformOp) -> None:
    op.Set(Gf.Matrix4d(world.tolist()), time)
    for name in ("focalLength", "horizontalAperture", "verticalAperture",
                 "horizontalApertureOffset", "verticalApertureOffset", "clippingRange"):
        value = src.GetPrim().GetAttribute(name).Get()
        if value is not None:
            dst.GetPrim().GetAttribute(name).Set(value, time)


def from_mocap(capture_file: str | os.PathLike[str], stage_file: str | os.PathLike[str],
               folder: str | os.PathLike[str], *, joint_map: str | os.PathLike[str] | None = None,
               rig: str | os.PathLike[str] | None = None,
               ring: tuple[int, float, float] | None = None,
               key_frames: list[int] | None = None, units: str | float = "cm",
               up_axis: str = "Y", scale: str | float = "auto",
               view_space: str | None = None, skeleton: str | None = None,
               focal_length: float = 35.0, image_size: tuple[int, int] = (1920, 1080),
               ring_start_deg: float = 0.0, prefix: str = "Mocap_") -> MocapResult:
    """Write the mocap shot folder `folder` (module doc) from `capture_file` over the shot
    `stage_file`: cameras from `rig` (a rig file) or `ring` (count, height, distance in the
    shot's units), key frames from `key_frames` (one for all cameras or one per camera; else
    the rig's), the joint map from the file `joint_map` (else the built-in schemes). Nothing
    is written on error (VdError naming the file, prim and value)."""
    if (rig is None) == (ring is None):
        raise VdError("give exactly one of --cameras RIG.json or --ring N --height H "
                      "--distance D")
    if not Sdf.Path.IsValidIdentifier(prefix + "X"):
        raise VdError(f"--name-prefix {prefix!r} does not make valid prim names")
    out = Path(folder).absolute()
    _check_folder(out)
    warnings: list[str] = []
    cap = load_capture(capture_file, units=units, up_axis=up_axis)
    stage = open_stage(stage_file, label="--stage")
    sfile = stage.GetRootLayer().realPath
    vs_prim = resolve_view_space(stage, view_space)
    vs_path = vs_prim.GetPath()
    with bindings_restored(stage):
        skel_prim = find_skeleton(stage, skeleton)
        skel_path = skel_prim.GetPath()
        target = read_skeleton(stage, skel_path)
        meshes = bound_meshes(stage, skel_path)
        if not meshes:
            raise VdError("no mesh is bound to the skeleton (expected a skinned character)",
                          file=sfile, prim=str(skel_path))
        skins = []
        for mp in meshes:
            binding = read_skin_binding(stage, mp)
            pts = base_points(stage.GetPrimAtPath(mp), DEFAULT_VARIANT_SET)
            idx, w = binding.expanded(len(pts))
            skins.append(((np.c_[pts, np.ones(len(pts))] @ binding.geom_bind)[:, :3], idx, w))
        centroids = skin_centroids(target, skins)
    up = str(UsdGeom.GetStageUpAxis(stage))
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    jmap = resolve_joint_map(target, cap, load_joint_map(joint_map) if joint_map else None,
                             file=str(joint_map) if joint_map else None)
    cameras = load_rig(rig, cap.up_axis) if rig is not None else None
    if ring is not None:
        cameras_n = int(ring[0])
        if cameras_n < 1:
            raise VdError(f"--ring {ring[0]} must be at least one camera")
        placeholder = [CaptureCamera(f"Ring{i + 1}", np.zeros((3, 4)), image_size)
                       for i in range(cameras_n)]
        frames = _frames_for(placeholder, key_frames, warnings)
    else:
        frames = _frames_for(cameras, key_frames, warnings)
    cap.check_frames(frames)
    unique = sorted(set(frames))
    rt = retarget(cap, unique, target, target_up=up, target_meters_per_unit=mpu,
                  joint_map=jmap, scale=scale, leaf_targets=centroids)
    warnings += rt.warnings
    pose_of = {f: rt.local[i] for i, f in enumerate(unique)}
    # frames: skeleton space -> view space frame (row-vector 4x4)
    xf = UsdGeom.XformCache()
    skel_world = np.asarray(xf.GetLocalToWorldTransform(skel_prim), dtype=np.float64)
    vs_world = np.asarray(xf.GetLocalToWorldTransform(vs_prim), dtype=np.float64)
    skel_to_vs = skel_world @ np.linalg.inv(vs_world)
    root_joint = next(t for t, _ in jmap.pairs)
    to_skel_h = np.linalg.inv(skel_to_vs).T  # column-vector map: view space -> skeleton space
    if ring is not None:  # built in the view space frame (the shot's units), P kept in skel space
        n, height, distance = int(ring[0]), float(ring[1]), float(ring[2])
        cams = []
        for i, f in enumerate(frames):
            root = np.append(target.joint_positions(pose_of[f])[root_joint], 1.0) @ skel_to_vs
            ring_cam = ring_cameras(n, height, distance, root[:3], up_axis=up,
                                    focal_length_mm=focal_length, image_size=image_size,
                                    start_deg=ring_start_deg)[i]
            ring_cam.P = ring_cam.P @ np.linalg.inv(to_skel_h)
            cams.append(ring_cam)
    else:
        cams = [CaptureCamera(c.name, to_target_frame(c.P, rt.scale, rt.rotation),
                              c.image_size, c.frame) for c in cameras]
    names = [f"{prefix}{c.name}" for c in cams]
    for name in names:
        if not Sdf.Path.IsValidIdentifier(name):
            raise VdError(f"key view name {name!r} is not a valid prim name",
                          file=sfile, prim=str(vs_path))
        for p in (vs_path.AppendChild(name), vs_path.AppendChild(KEY_CAMERAS).AppendChild(name)):
            if stage.GetPrimAtPath(p):
                raise VdError(f"the shot already has a prim named {name!r} there (give another "
                              "--name-prefix)", file=sfile, prim=str(p))
    variant_of = {f: f"{prefix.lower()}f{f:04d}" for f in unique}
    mesh_prim = stage.GetPrimAtPath(meshes[0])
    vsets = mesh_prim.GetVariantSets()
    taken = set(vsets.GetVariantSet(DEFAULT_VARIANT_SET).GetVariantNames()) \
        if vsets.HasVariantSet(DEFAULT_VARIANT_SET) else set()
    clash = [v for v in variant_of.values() if v in taken]
    if clash:
        raise VdError(f"pose variant {clash[0]!r} already exists (give another --name-prefix)",
                      file=sfile, prim=meshes[0])

    # -- author: a working stage over the input shot, one edit target per output layer ------
    make_folders(out)
    files = {"shot": check_output_path(out / SHOT), "camera": check_output_path(out / CAMERA),
             "viewspace": check_output_path(out / VIEWSPACE),
             "poses": check_output_path(out / POSES)}
    layers = {k: Sdf.Layer.CreateAnonymous(Path(files[k]).name)
              for k in ("camera", "viewspace", "poses")}
    for layer in layers.values():
        copy_stage_metadata(stage, layer)
        if stage.GetDefaultPrim():
            layer.defaultPrim = stage.GetDefaultPrim().GetName()
    work_root = Sdf.Layer.CreateAnonymous("from-mocap.usda")
    work_root.subLayerPaths = [layers["camera"].identifier, layers["viewspace"].identifier,
                               layers["poses"].identifier, sfile]
    if stage.GetDefaultPrim():
        work_root.defaultPrim = stage.GetDefaultPrim().GetName()
    work = Usd.Stage.Open(work_root)
    source = Path(os.path.relpath(Path(capture_file).absolute(), out)).as_posix()
    with bindings_restored(work):
        with Usd.EditContext(work, Usd.EditTarget(layers["poses"])):
            for f in unique:
                write_pose(work, skel_path, variant_of[f], pose_of[f], mesh_paths=meshes)
        try:
            author_pose_switch(work.GetPrimAtPath(vs_path), layers["poses"],
                               only=list(variant_of.values()))
        except VdError as exc:
            warnings.append(f"no pose switch for {vs_path}: {exc}")
    written: list[MocapKeyView] = []
    with Usd.EditContext(work, Usd.EditTarget(layers["viewspace"])):
        for i, (cam, f, name) in enumerate(zip(cams, frames, names, strict=True)):
            P_vs = cam.P @ to_skel_h
            cm = CameraMatrix(P_vs, cam.image_size)
            C = cm.center
            v = cm.view_direction
            root_vs = np.append(target.joint_positions(pose_of[f])[root_joint], 1.0) \
                @ skel_to_vs
            depth = float((root_vs[:3] - C) @ v)
            if depth <= 0:
                raise VdError(f"capture camera {cam.name} looks away from the character at frame "
                              f"{f} (the root is {-depth:.4g} units behind it)",
                              file=str(rig) if rig else None)
            look = C + depth * v
            cam_path = vs_path.AppendChild(KEY_CAMERAS).AppendChild(name)
            pts = np.concatenate([target.joint_positions(pose_of[f]), [[0.0, 0.0, 0.0]]])
            pts_vs = (np.c_[pts, np.ones(len(pts))] @ skel_to_vs)[:-1, :3]
            usd_cam = define_usd_camera_from_matrix(work, str(cam_path), P_vs, cam.image_size,
                                                    "perspective", points=pts_vs,
                                                    frame_xform=vs_world)
            focal = float(usd_cam.GetFocalLengthAttr().Get())
            kv = define_key_view(work, vs_path, name, direction=v, look_at=look,
                                 camera_path=cam_path, camera_matrix=P_vs,
                                 image_size=cam.image_size, projection="perspective")
            sp = add_pose_sample(work, kv.GetPath(), distance=depth, focal_length=focal,
                                 pose=variant_of[f], camera_path=cam_path)
            detail = (f"capture camera {cam.name}; joint map {jmap.origin}; scale "
                      f"{rt.scale:.6g}")
            for prim in (kv, sp, usd_cam.GetPrim()):
                record_provenance(prim, "mocap", source, detail=detail,
                                  frame_range=(float(f), float(f)))
            written.append(MocapKeyView(str(kv.GetPath()), str(cam_path), cam.name, int(f),
                                        variant_of[f], v.tolist(), look.tolist(), depth, focal,
                                        float(i + 1)))
    with Usd.EditContext(work, Usd.EditTarget(layers["camera"])):
        shot_cam = UsdGeom.Camera.Define(work, SHOT_CAMERA)
        op = shot_cam.MakeMatrixXform()
        xf = UsdGeom.XformCache()
        for k in written:
            src = UsdGeom.Camera(work.GetPrimAtPath(k.camera))
            xf.SetTime(Usd.TimeCode.Default())
            world = np.asarray(xf.GetLocalToWorldTransform(src.GetPrim()), dtype=np.float64)
            _copy_camera_values(src, shot_cam, world, Usd.TimeCode(k.time_code), op)
        shot_cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    cam_layer = layers["camera"]
    cam_layer.startTimeCode, cam_layer.endTimeCode = 1.0, float(len(written))
    fps = stage.GetTimeCodesPerSecond()
    cam_layer.timeCodesPerSecond = cam_layer.framesPerSecond = fps
    del work
    for key in ("camera", "viewspace", "poses"):
        layers[key].subLayerPaths.clear()
        export_layer(layers[key], files[key], comment=f"vdusd from-mocap {Path(capture_file).name}")
    shot = Sdf.Layer.CreateAnonymous(SHOT)
    shot.subLayerPaths = [f"./{CAMERA}", f"./{VIEWSPACE}", f"./{POSES}",
                          *_shot_sublayers(stage, out)]
    copy_stage_metadata(stage, shot)
    if stage.GetDefaultPrim():
        shot.defaultPrim = stage.GetDefaultPrim().GetName()
    shot.startTimeCode, shot.endTimeCode = 1.0, float(len(written))
    shot.timeCodesPerSecond = shot.framesPerSecond = fps
    # no "camera" key: that names a bake layer's camera (vdusd.schema.validators)
    shot.customLayerData = {"vdusd": {"role": "shot", "mocap": source,
                                      "shotCamera": SHOT_CAMERA}}
    export_layer(shot, files["shot"], comment="vdusd from-mocap: composes the layers below")
    return MocapResult(out, files["shot"], files, str(vs_path), str(skel_path), written, rt,
                       cap, warnings)
