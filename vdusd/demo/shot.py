"""The demo: a view space built from nothing, baked along an orbiting, dollying camera.

A procedurally built, UsdSkel-skinned humanoid (vdusd.demo.figure) gets six key views —
front, back, left, right, top and bottom, each with a clearly different key pose — plus two more
samples along the front direction at other distances (the book's High Jump augmentation, §2.3).
A shot camera orbits the character once while dollying in from 6 to 2.5 units; the bake turns it
into time-sampled points, and shot.usda composes every layer.

The demo is built Y up in metres by default, or in any :class:`~vdusd.demo.figure.FigureFrame`
(``up_axis="Z"``, ``meters_per_unit=0.01``): the figure, its skeleton and joint limits, the key
view directions, look-at point and distances, the key cameras and the shot camera are all
authored in that axis and unit (no transform on a root prim), and every layer states the
frame's upAxis and metersPerUnit. The pictures are the same: each camera is the native one
carried rigidly into the frame.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from vdusd.atomic import export_layer, make_folders
from vdusd.authoring.layers import (
    DEFAULT_VIEW_SPACE,
    KeySample,
    ShotFiles,
    orbit_camera,
    write_shot_layer,
    write_view_space,
)
from vdusd.authoring.posing.reach_cone import humanoid_limits, write_joint_limits
from vdusd.authoring.posing.skeleton import pose_points
from vdusd.authoring.viewspace import KEY_CAMERAS
from vdusd.camera.projection import look_at_transform
from vdusd.demo.figure import (
    KEY_VIEW_DIRECTIONS,
    FigureFrame,
    build_figure,
    demo_key_poses,
    write_figure,
)
from vdusd.errors import VdError
from vdusd.eval.bake import BakeResult, bake
from vdusd.eval.data import BlendSettings
from vdusd.preview.guides import write_guides
from vdusd.preview.render_stage import render_frames

KEY_VIEWS = {  # key view name -> (view direction, pose name, distance)
    pose.capitalize(): (KEY_VIEW_DIRECTIONS[pose], pose, 4.0)
    for pose in ("front", "back", "left", "right", "top", "bottom")
}
AUGMENT = (("front_near", 2.5), ("front_far", 6.0))
LOOK_AT = (0.0, 0.95, 0.0)
FOCAL = 35.0


@dataclass
class DemoResult:
    """What the demo wrote: the shot's files, the bake, the figure's point count, the preview
    files (guides, contact sheet, the shot without its bake) and the warnings of the bake and
    the guides."""

    files: ShotFiles
    bake: BakeResult
    points: int
    extras: dict[str, Path] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _stamp_frame(path: Path, frame: FigureFrame) -> None:
    """Give the layer file `path` the frame's upAxis and metersPerUnit (rewritten atomically);
    nothing to do for the native frame."""
    if frame.native:
        return
    layer = Sdf.Layer.FindOrOpen(str(path))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, frame.up_axis)
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, float(frame.meters_per_unit))
    export_layer(layer, path, comment="written by vdusd")
    layer.Reload(force=True)


def _rigid_key_cameras(viewspace_file: Path, frame: FigureFrame) -> None:
    """Re-author the key cameras of the viewspace layer as the native key cameras carried
    rigidly into `frame` (the authoring writes a look-at camera with +Y as its up; in a Z-up
    frame that would roll every view by 90 degrees)."""
    if frame.native:
        return
    layer = Sdf.Layer.FindOrOpen(str(viewspace_file))
    cams = layer.GetPrimAtPath(Sdf.Path(DEFAULT_VIEW_SPACE).AppendChild(KEY_CAMERAS))
    R, s = frame.rotation, frame.scale
    for spec in cams.nameChildren if cams else []:
        attr = spec.attributes.get("xformOp:transform")
        if attr is None or attr.default is None:
            continue
        M = np.array(attr.default, dtype=np.float64).reshape(4, 4)
        centre = M[3, :3] @ R.T / s
        forward = -M[2, :3] @ R.T
        native = look_at_transform(centre, forward / np.linalg.norm(forward))
        attr.default = Gf.Matrix4d(frame.rigid(native).tolist())
    export_layer(layer, viewspace_file, comment="written by vdusd")
    layer.Reload(force=True)


def _frame_camera(stage: Usd.Stage, path: str, frame: FigureFrame) -> None:
    """Carry the native shot camera at `path` (time-sampled matrix, clipping range) into
    `frame`, rigidly, in the current edit target."""
    if frame.native:
        return
    cam = UsdGeom.Camera(stage.GetPrimAtPath(path))
    op = UsdGeom.Xformable(cam).GetOrderedXformOps()[0]
    attr = op.GetAttr()
    for t in attr.GetTimeSamples():
        M = np.array(attr.Get(t), dtype=np.float64).reshape(4, 4)
        attr.Set(Gf.Matrix4d(frame.rigid(M).tolist()), t)
    near, far = cam.GetClippingRangeAttr().Get()
    cam.GetClippingRangeAttr().Set(Gf.Vec2f(near * frame.scale, far * frame.scale))


DEMO_FILES = frozenset({"shot.usda", "character.usdc", "viewspace.usda", "camera.usdc",
                        "bake.usdc", "keyposes.usda", "guides.usdc", "preview"})
"""The entries the demo writes in its folder (preview/ holds contact_sheet.png and
frame.NNNN.png)."""


def _foreign_entry(folder: Path) -> Path | None:
    """The first entry of `folder` that a demo run does not write, else None (an empty folder
    or a previous demo's output, which a new run may replace)."""
    for entry in sorted(folder.iterdir()):
        if entry.name not in DEMO_FILES:
            return entry
        if entry.name == "preview":
            if not entry.is_dir() or entry.is_symlink():
                return entry
            for img in sorted(entry.iterdir()):
                if not (img.is_file() and (img.name == "contact_sheet.png" or (
                        img.name.startswith("frame.") and img.suffix == ".png"))):
                    return img
        elif not entry.is_file() or entry.is_symlink():
            return entry
    return None


def build_demo(out: str | os.PathLike[str], *, resolution: str | int = "default",
               frames: tuple[int, int] = (1, 120), quiet: bool = True,
               preview: bool = True, up_axis: str = "Y",
               meters_per_unit: float = 1.0, force: bool = False) -> DemoResult:
    """Write the demo shot into folder `out` (created if missing) and bake it; with `preview`
    also write guides.usdc (the shot with usdview guides) and preview/contact_sheet.png.
    `up_axis` (``"Y"``/``"Z"``) and `meters_per_unit` choose the frame everything is built in
    (module doc). An existing `out` must be empty or hold only a previous demo's files
    (:data:`DEMO_FILES`), unless `force`: VdError naming the first other entry."""
    frame = FigureFrame(str(up_axis).upper(), float(meters_per_unit))
    folder = Path(out).absolute()
    if folder.is_dir() and not force:
        foreign = _foreign_entry(folder)
        if foreign is not None:
            raise VdError("the output folder holds files the demo does not write (it would "
                          "overwrite a shot); give a new or empty folder, or --force",
                          file=str(foreign))
    try:
        make_folders(folder)  # removed again when the run fails
    except OSError as exc:
        raise VdError(f"cannot create the output folder: {exc.strerror}", file=str(folder)) \
            from None
    native = build_figure(resolution)
    fig = frame.figure(native)
    poses = demo_key_poses(native.skeleton)
    names = [p for _, p, _ in KEY_VIEWS.values()] + [n for n, _ in AUGMENT]
    skinned = pose_points(native.skeleton, native.points, native.joint_indices,
                          native.joint_weights, np.stack([poses[n] for n in names]))
    if not frame.native:
        skinned = frame.points(skinned).astype(np.float32)
    pts = dict(zip(names, skinned, strict=True))
    look_at = tuple(float(x) for x in frame.points(LOOK_AT))
    s = frame.scale
    samples = [KeySample(pose_name=pose, points=pts[pose], direction=frame.directions(d),
                         distance=dist * s, focal_length=FOCAL, look_at=look_at, key_view=key)
               for key, (d, pose, dist) in KEY_VIEWS.items()]
    samples += [KeySample(pose_name=n, points=pts[n],
                          direction=frame.directions(KEY_VIEW_DIRECTIONS[n]), distance=dist * s,
                          focal_length=FOCAL, look_at=look_at) for n, dist in AUGMENT]
    settings = BlendSettings(selection="radial", metric="geodesic", threshold=np.pi / 2,
                             max_key_views=3, alpha=2.0)

    def character(stage: Usd.Stage) -> str:
        mesh_path, skel_path = write_figure(stage, fig)
        sk = fig.skeleton  # joint limits (reach cones) so `vdusd pose` on the demo is limited
        write_joint_limits(stage.GetPrimAtPath(skel_path),
                           humanoid_limits(sk.parents, sk.rest_local, sk.joints, up=frame.up))
        return str(mesh_path)

    def camera(st: Usd.Stage) -> None:
        orbit_camera(st, "/ShotCamera", frames=frames, look_at=LOOK_AT, radius=(6.0, 2.5),
                     height=(1.6, 1.2), focal_length=FOCAL)
        _frame_camera(st, "/ShotCamera", frame)

    files = write_view_space(
        folder, samples, write_character=character, settings=settings, look_at=look_at,
        write_camera=camera)
    _rigid_key_cameras(files.viewspace, frame)
    for path in (files.character, files.viewspace, files.camera, files.shot):
        _stamp_frame(path, frame)
    stage = Usd.Stage.Open(str(files.shot))
    result = bake(stage.GetPrimAtPath(DEFAULT_VIEW_SPACE), stage.GetPrimAtPath("/ShotCamera"),
                  folder / "bake.usdc", weights=True, quiet=quiet)
    warnings = list(result.warnings)
    extras: dict[str, Path] = {"key poses": files.folder / "keyposes.usda"}
    # the shot without the bake: a bake's time samples hide every pose variant, so this is
    # where switching /Character/Body's vdPose variant shows each key pose
    write_shot_layer(ShotFiles(files.folder, files.character, files.viewspace, files.camera,
                               extras["key poses"]))
    write_shot_layer(files, ["./bake.usdc"])
    for path in (extras["key poses"], files.shot):
        _stamp_frame(path, frame)
    if preview:
        shot = Usd.Stage.Open(str(files.shot))
        extras["guides"], guides = write_guides(shot, folder / "guides.usdc",
                                                camera="/ShotCamera")
        warnings += [w for g in guides for w in g["warnings"]]
        step = max(1, (frames[1] - frames[0] + 1) // 12)
        summary = render_frames(shot, "/ShotCamera", folder / "preview",
                                frames=[float(f) for f in range(frames[0], frames[1] + 1, step)],
                                size=(480, 320), quiet=quiet)
        extras["contact sheet"] = folder / "preview" / "contact_sheet.png"
        del summary
    return DemoResult(files, result, len(fig.points), extras, warnings)
