"""`vdusd recover-camera`: recover a sketch's camera from 2D↔3D correspondences and write it as
a key view (UsdGeomCamera + VdKeyView) in a new layer.

The output layer holds ``<viewspace>`` (a VdViewSpace, default ``/Character/ViewSpace``),
``<viewspace>/KeyCameras`` (Scope), ``<viewspace>/KeyCameras/<name>`` (Camera) and
``<viewspace>/<name>`` (VdKeyView). It has no sublayers and no ``over``s: the view space's
ancestors are typeless ``def``s, so the layer composes over the character (put it above the
character layer in a shot's subLayers); the character's prims keep their types (a SkelRoot stays
a SkelRoot) and transforms, and the key camera's frame is the view space prim's world transform
there.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from vdusd.atomic import check_output_path, export_layer
from vdusd.cli import add_common, emit, warn
from vdusd.errors import VdError
from vdusd.stage_io import open_stage

DEFAULT_VIEW_SPACE = "/Character/ViewSpace"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recover-camera", help="recover a sketch's camera from 2D-3D correspondences",
        description="Estimate the camera of a sketch from clicked correspondences (normalised "
        "DLT, Gold Standard affine, weak-perspective, scaled-orthographic or orthographic, then "
        "reprojection-error refinement) and write it as a key view: a UsdGeomCamera a TD can "
        "look through and a VdKeyView.")
    p.add_argument("correspondences", metavar="CORRESPONDENCES.json")
    p.add_argument("--model", default="projective",
                   choices=["projective", "affine", "weak-perspective", "scaled-orthographic",
                            "orthographic"], help="camera model (default projective)")
    p.add_argument("--ransac", action="store_true", help="reject mis-clicked points (RANSAC)")
    p.add_argument("--ransac-threshold", type=float, metavar="PX",
                   help="RANSAC inlier threshold in pixels (default 1%% of the image diagonal)")
    p.add_argument("--pixels-per-unit", type=float, metavar="S",
                   help="fixed scale of the orthographic model (overrides image.pixels_per_unit)")
    p.add_argument("--stage", metavar="CHARACTER.usda",
                   help="character stage resolving 'joint' and 'vertex' points")
    p.add_argument("--viewspace", default=DEFAULT_VIEW_SPACE, metavar="PRIM",
                   help=f"VdViewSpace prim path (default {DEFAULT_VIEW_SPACE})")
    p.add_argument("--name", default=None, metavar="KEYVIEW",
                   help="key view prim name (default: from the file name)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.usda")
    add_common(p)
    p.set_defaults(func=run)


def _default_name(path: str) -> str:
    from pxr import Tf

    return Tf.MakeValidIdentifier(Path(path).stem) or "KeyView"


def run(args: argparse.Namespace) -> int:
    from pxr import Sdf, Usd, UsdGeom

    from vdusd.authoring.camera_recovery import get_model, recover_camera, write_key_view
    from vdusd.authoring.correspondences import load_correspondences
    from vdusd.cameras import usd_camera_params

    out = check_output_path(args.output)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise VdError("output must end in .usda, .usdc or .usd", file=str(out))
    if not Sdf.Path.IsValidPathString(args.viewspace) or not args.viewspace.startswith("/") \
            or args.viewspace == "/":
        raise VdError(f"--viewspace {args.viewspace!r} is not an absolute prim path")
    vs_path = Sdf.Path(args.viewspace)
    name = args.name or _default_name(args.correspondences)
    if not Sdf.Path.IsValidIdentifier(name) or name == "KeyCameras":
        raise VdError(f"--name {name!r} is not a valid prim name (or is reserved)")
    model = get_model(args.model)
    char = open_stage(args.stage) if args.stage else None
    corr = load_correspondences(args.correspondences, stage=char,
                                view_space_path=str(vs_path))
    scale = args.pixels_per_unit if args.pixels_per_unit is not None else corr.pixels_per_unit
    est = recover_camera(corr.points3d, corr.pixels, model, image_size=corr.image_size,
                         scale=scale, ransac=args.ransac,
                         ransac_threshold_px=args.ransac_threshold, source=corr.file)

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    target = corr.mesh_path
    if char is not None:
        if target is None:
            meshes = [p for p in Usd.PrimRange(char.GetPseudoRoot()) if p.IsA(UsdGeom.Mesh)]
            target = str(meshes[0].GetPath()) if len(meshes) == 1 else None
        UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(char))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(char) if char is not None
                                  else UsdGeom.LinearUnits.meters)
    for anc in reversed(vs_path.GetParentPath().GetPrefixes()):
        # typeless def, with or without --stage: the layer always composes over a character,
        # whose layer gives the type (an Xform here would hide a SkelRoot)
        stage.DefinePrim(anc)
    sketch = None
    if corr.image_file is not None:
        sketch = Path(os.path.relpath(corr.image_file, out.parent)).as_posix()
    kv, cam = write_key_view(stage, str(vs_path), name, est, corr.image_size,
                             points3d=corr.points3d[est.inliers], sketch=sketch, target=target,
                             names=corr.names)
    stage.SetDefaultPrim(stage.GetPrimAtPath(vs_path.GetPrefixes()[0]))
    params = usd_camera_params(est.P, corr.image_size, model.token,
                               points=corr.points3d[est.inliers])
    stage.GetRootLayer().customLayerData = {
        "vdusd": {"command": "recover-camera", "correspondences": str(Path(corr.file).name),
                  "model": model.name, "rmsPx": est.rms_px,
                  **({"stage": str(args.stage)} if args.stage else {})}}
    export_layer(stage.GetRootLayer(), out,
                 comment=f"vdusd recover-camera {Path(corr.file).name} --model {model.name}")

    d = est.decomposition
    rejected = [{"index": i, "name": corr.names[i], "error_px": float(est.residuals_px[i])}
                for i in est.rejected]
    summary = {
        "model": model.name,
        "projection": model.token,
        "points": len(corr.names),
        "rms_px": est.rms_px,
        "center": None if est.center is None else est.center.tolist(),
        "view_direction": est.view_direction.tolist(),
        "look_at": est.look_at.tolist(),
        "distance": est.distance,
        "focal_px": None if d.focal_px is None else list(d.focal_px),
        "pixels_per_unit": None if d.pixels_per_unit is None else list(d.pixels_per_unit),
        "principal_point": None if d.principal_point is None else d.principal_point.tolist(),
        "focal_length_mm": float(params.focal_length) if d.focal_px is not None else None,
        "skew_error_px": params.skew_error_px,
        "camera_matrix": est.P.tolist(),
        "image_size": list(corr.image_size),
        "camera_prim": str(cam.GetPath()),
        "key_view_prim": str(kv.GetPath()),
        "flipped": est.flipped,
        "rejected": rejected,
        "warnings": est.warnings,
        "output": str(out),
    }
    if not args.quiet:
        for w in est.warnings:
            warn(w)
    v = est.view_direction
    lines = [
        f"{corr.file}: {model.name} camera from {int(est.inliers.sum())} of {len(corr.names)} "
        f"points, reprojection RMS {est.rms_px:.3f} px",
        f"  view direction ({v[0]:+.4f}, {v[1]:+.4f}, {v[2]:+.4f})"
        + ("" if est.distance is None else f", distance {est.distance:.4g}"),
    ]
    if d.focal_px is not None:
        lines.append(f"  focal length {d.focal_px[0]:.1f} x {d.focal_px[1]:.1f} px "
                     f"({params.focal_length:.2f} mm on a {params.horizontal_aperture:.2f} mm "
                     f"back), principal point ({d.principal_point[0]:.1f}, "
                     f"{d.principal_point[1]:.1f})")
    else:
        lines.append(f"  scale {d.pixels_per_unit[0]:.3f} x {d.pixels_per_unit[1]:.3f} px per "
                     "unit (camera centre at infinity)")
    if params.skew_error_px > 0.01:
        lines.append(f"  skew {d.skew:.3g} dropped in the USD camera: up to "
                     f"{params.skew_error_px:.3f} px")
    for r in rejected:
        lines.append(f"  rejected point {r['index']} ({r['name']}): {r['error_px']:.1f} px")
    lines.append(f"  wrote {cam.GetPath()} and {kv.GetPath()} to {out}")
    emit(args, summary, lines)
    return 0
