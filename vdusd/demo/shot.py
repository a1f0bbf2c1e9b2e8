"""The demo: a view space built from nothing, baked along an orbiting, dollying camera.

A procedurally built, UsdSkel-skinned humanoid (vdusd.demo.figure) gets six key views —
front, back, left, right, top and bottom, each with a clearly different key pose — plus two more
samples along the front direction at other distances (the book's High Jump augmentation, §2.3).
A shot camera orbits the character once while dollying in from 6 to 2.5 units; the bake turns it
into time-sampled points, and shot.usda composes every layer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Usd

from vdusd.atomic import make_folders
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
from vdusd.demo.figure import (
    KEY_VIEW_DIRECTIONS,
    build_figure,
    demo_key_poses,
    write_figure,
)
from vdusd.errors import VdError
from vdusd.eval.bake import BakeResult, bake
from vdusd.eval.data import BlendSettings

KEY_VIEWS = {  # key view name -> (view direction, pose name, distance)
    pose.capitalize(): (KEY_VIEW_DIRECTIONS[pose], pose, 4.0)
    for pose in ("front", "back", "left", "right", "top", "bottom")
}
AUGMENT = (("front_near", 2.5), ("front_far", 6.0))
LOOK_AT = (0.0, 0.95, 0.0)
FOCAL = 35.0


@dataclass
class DemoResult:
    """What the demo wrote."""

    files: ShotFiles
    bake: BakeResult
    points: int
    extras: dict[str, Path] = field(default_factory=dict)


def build_demo(out: str | os.PathLike[str], *, resolution: str | int = "default",
               frames: tuple[int, int] = (1, 120), quiet: bool = True,
               preview: bool = True) -> DemoResult:
    """Write the demo shot into folder `out` (created if missing) and bake it; with `preview`
    also write guides.usdc (the shot with usdview guides) and preview/contact_sheet.png."""
    folder = Path(out).absolute()
    try:
        make_folders(folder)  # removed again when the run fails
    except OSError as exc:
        raise VdError(f"cannot create the output folder: {exc.strerror}", file=str(folder)) \
            from None
    fig = build_figure(resolution)
    poses = demo_key_poses(fig.skeleton)
    names = [p for _, p, _ in KEY_VIEWS.values()] + [n for n, _ in AUGMENT]
    skinned = pose_points(fig.skeleton, fig.points, fig.joint_indices, fig.joint_weights,
                          np.stack([poses[n] for n in names]))
    pts = dict(zip(names, skinned, strict=True))
    samples = [KeySample(pose_name=pose, points=pts[pose], direction=d, distance=dist,
                         focal_length=FOCAL, look_at=LOOK_AT, key_view=key)
               for key, (d, pose, dist) in KEY_VIEWS.items()]
    samples += [KeySample(pose_name=n, points=pts[n], direction=KEY_VIEW_DIRECTIONS[n],
                          distance=dist,
                          focal_length=FOCAL, look_at=LOOK_AT) for n, dist in AUGMENT]
    settings = BlendSettings(selection="radial", metric="geodesic", threshold=np.pi / 2,
                             max_key_views=3, alpha=2.0)

    def character(stage: Usd.Stage) -> str:
        mesh_path, skel_path = write_figure(stage, fig)
        sk = fig.skeleton  # joint limits (reach cones) so `vdusd pose` on the demo is limited
        write_joint_limits(stage.GetPrimAtPath(skel_path),
                           humanoid_limits(sk.parents, sk.rest_local, sk.joints))
        return str(mesh_path)

    files = write_view_space(
        folder, samples, write_character=character, settings=settings, look_at=LOOK_AT,
        write_camera=lambda st: orbit_camera(st, "/ShotCamera", frames=frames, look_at=LOOK_AT,
                                             radius=(6.0, 2.5), height=(1.6, 1.2),
                                             focal_length=FOCAL))
    stage = Usd.Stage.Open(str(files.shot))
    result = bake(stage, DEFAULT_VIEW_SPACE, "/ShotCamera", folder / "bake.usdc", weights=True,
                  quiet=quiet)
    extras: dict[str, Path] = {"key poses": files.folder / "keyposes.usda"}
    # the shot without the bake: a bake's time samples hide every pose variant, so this is
    # where switching /Character/Body's vdPose variant shows each key pose
    write_shot_layer(ShotFiles(files.folder, files.character, files.viewspace, files.camera,
                               extras["key poses"]))
    write_shot_layer(files, ["./bake.usdc"])
    if preview:
        from vdusd.preview.guides import write_guides
        from vdusd.preview.render_stage import render_frames

        shot = Usd.Stage.Open(str(files.shot))
        extras["guides"] = write_guides(shot, folder / "guides.usdc", camera="/ShotCamera")[0]
        step = max(1, (frames[1] - frames[0] + 1) // 12)
        summary = render_frames(shot, "/ShotCamera", folder / "preview",
                                frames=[float(f) for f in range(frames[0], frames[1] + 1, step)],
                                size=(480, 320), quiet=quiet)
        extras["contact sheet"] = folder / "preview" / "contact_sheet.png"
        del summary
    return DemoResult(files, result, len(fig.points), extras)
