"""`vdusd recover-camera`: recover a sketch's camera from 2D↔3D correspondences and write it as
a key view (UsdGeomCamera + VdKeyView) in a new layer.

The output layer holds ``<viewspace>`` (a VdViewSpace, default ``/Character/ViewSpace``),
``<viewspace>/KeyCameras`` (Scope), ``<viewspace>/KeyCameras/<name>`` (Camera) and
``<viewspace>/<name>`` (VdKeyView). It has no sublayers and no ``over``s: the view space's
ancestors are typeless ``def``s, so the layer composes over the character (put it above the
character layer in a shot's subLayers); the character's prims keep their types (a SkelRoot stays
a SkelRoot) and transforms, and the key camera's frame is the view space prim's world transform
there. Its upAxis and metersPerUnit are the character's (the strongest layer of the --stage
layer stack authoring them), else Y and 1.0.

With --stage the command refuses (VdError, exit status 2, nothing written) an -o naming the
--stage file or any layer it uses, a --viewspace where the stage has a prim that is not a
VdViewSpace, and a --name whose key view or key camera already exists there (a recovered camera
makes a new key view; replacing one would orphan its pose samples). See docs/camera-recovery.md.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from vdusd.atomic import check_output_path, export_layer
from vdusd.commands.console import add_common, emit, warn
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
                   help="RANSAC inlier threshold in pixels, > 0 (default 1%% of the image "
                   "diagonal)")
    p.add_argument("--pixels-per-unit", type=float, metavar="S",
                   help="fixed scale of the orthographic model (overrides image.pixels_per_unit)")
    p.add_argument("--stage", metavar="CHARACTER.usda",
                   help="character stage resolving 'joint' and 'vertex' points")
    p.add_argument("--viewspace", default=DEFAULT_VIEW_SPACE, metavar="PRIM",
                   help=f"VdViewSpace prim path (default {DEFAULT_VIEW_SPACE}); with --stage "
                   "it must be a VdViewSpace there or not exist")
    p.add_argument("--name", default=None, metavar="KEYVIEW",
                   help="name of the NEW key view (default: from the file name); with --stage "
                   "it must not exist yet")
    p.add_argument("-o", "--output", required=True, metavar="OUT.usda")
    add_common(p)
    p.set_defaults(func=run)


def _default_name(path: str) -> str:
    from pxr import Tf

    return Tf.MakeValidIdentifier(Path(path).stem) or "KeyView"


def view_space_path(text: str):
    """The Sdf.Path of ``--viewspace``: an absolute prim path without variant selections
    (``/Character/ViewSpace``); VdError otherwise."""
    from pxr import Sdf

    path = Sdf.Path(text) if Sdf.Path.IsValidPathString(text) else Sdf.Path()
    if path.isEmpty or not path.IsAbsolutePath() or not path.IsPrimPath() \
            or path.ContainsPrimVariantSelection() or path == Sdf.Path.absoluteRootPath:
        raise VdError(f"--viewspace {text!r} is not an absolute prim path (expected e.g. "
                      f"{DEFAULT_VIEW_SPACE}, without properties or variant selections)")
    return path


def layer_stack_metadata(stage, key: str):
    """The value of layer metadata `key` (upAxis, metersPerUnit) from the strongest layer of
    `stage`'s layer stack (session layer excluded) that authors it, else None. Stage metadata
    is only read from the root layer, so a root layer that sublayers the character would
    otherwise report USD's fallback rather than the character's value."""
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        if layer.pseudoRoot.HasInfo(key):
            return layer.pseudoRoot.GetInfo(key)
    return None


def _same_file(a: Path, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(os.path.realpath(a)) == Path(os.path.realpath(b))


def _check_not_an_input(out: Path, char, stage_arg: str) -> None:
    """VdError when `out` names the --stage file or any layer it uses (its layer stack,
    references, payloads): the output would overwrite an input."""
    if not out.exists():
        return
    for layer in char.GetUsedLayers(includeClipLayers=False):
        real = layer.realPath
        if layer.anonymous or not real:
            continue
        if _same_file(out, real):
            what = ("the --stage file" if _same_file(Path(real), stage_arg) else
                    f"layer {real} used by the --stage stage")
            raise VdError(f"-o names {what}; refusing to overwrite an input (write the key view "
                          "to a new layer)", file=str(out))


def _check_key_view_is_new(char, stage_arg: str, vs_path, name: str) -> None:
    """VdError unless the prim at `vs_path` in the --stage stage is a VdViewSpace or absent
    (a typeless ``over`` counts as absent) and the key view `name` (and its key camera) does
    not exist there yet."""
    from vdusd.authoring.viewspace import KEY_CAMERAS

    prim = char.GetPrimAtPath(vs_path)
    if prim and (prim.IsDefined() or prim.GetTypeName()) and prim.GetTypeName() != "VdViewSpace":
        raise VdError(f"--viewspace names an existing {prim.GetTypeName() or 'typeless prim'} "
                      "in --stage, expected a VdViewSpace or a path where no prim exists "
                      "(writing a view space there would retype it)", file=stage_arg,
                      prim=str(vs_path))
    for path, what in ((vs_path.AppendChild(name), "key view"),
                       (vs_path.AppendChild(KEY_CAMERAS).AppendChild(name), "key camera")):
        other = char.GetPrimAtPath(path)
        if other and (other.IsDefined() or other.GetTypeName()):
            raise VdError(f"a {what} named {name!r} already exists there "
                          f"({other.GetTypeName() or 'typeless prim'}); give a new key view "
                          "name with --name (replacing an existing key view would orphan its "
                          "pose samples)", file=stage_arg, prim=str(path))


def run(args: argparse.Namespace) -> int:
    from pxr import Sdf, Usd, UsdGeom

    from vdusd.authoring.camera_recovery.correspondences import load_correspondences
    from vdusd.authoring.camera_recovery.estimate import get_model, recover_camera, write_key_view
    from vdusd.budget import check_points
    from vdusd.camera.matrix import usd_camera_params

    out = check_output_path(args.output)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise VdError("output must end in .usda, .usdc or .usd", file=str(out))
    vs_path = view_space_path(args.viewspace)
    name = args.name or _default_name(args.correspondences)
    if not Sdf.Path.IsValidIdentifier(name) or name == "KeyCameras":
        raise VdError(f"--name {name!r} is not a valid prim name (or is reserved)")
    thr = args.ransac_threshold
    if thr is not None and not (math.isfinite(thr) and thr > 0):
        raise VdError(f"--ransac-threshold {thr!r} must be a finite number of pixels > 0")
    ppu = args.pixels_per_unit
    if ppu is not None and not (math.isfinite(ppu) and ppu > 0):
        raise VdError(f"--pixels-per-unit {ppu!r} must be a finite number > 0")
    model = get_model(args.model)
    char = open_stage(args.stage, label="--stage") if args.stage else None
    if char is not None:
        _check_not_an_input(out, char, args.stage)
        _check_key_view_is_new(char, args.stage, vs_path, name)
    corr = load_correspondences(args.correspondences, stage=char,
                                view_space_path=str(vs_path))
    check_points(len(corr.names))  # the memory budget
    scale = ppu if ppu is not None else corr.pixels_per_unit
    est = recover_camera(corr.points3d, corr.pixels, model, image_size=corr.image_size,
                         scale=scale, ransac=args.ransac, ransac_threshold_px=thr,
                         source=corr.file, names=corr.names)

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    target = corr.mesh_path
    meters = UsdGeom.LinearUnits.meters  # the vdusd convention when nothing says otherwise
    if char is not None:
        if target is None:
            meshes = [p for p in Usd.PrimRange(char.GetPseudoRoot()) if p.IsA(UsdGeom.Mesh)]
            target = str(meshes[0].GetPath()) if len(meshes) == 1 else None
        up = layer_stack_metadata(char, UsdGeom.Tokens.upAxis)
        if up in (UsdGeom.Tokens.y, UsdGeom.Tokens.z):
            UsdGeom.SetStageUpAxis(stage, up)
        mpu = layer_stack_metadata(char, UsdGeom.Tokens.metersPerUnit)
        if isinstance(mpu, (int, float)) and math.isfinite(mpu) and mpu > 0:
            meters = float(mpu)
    UsdGeom.SetStageMetersPerUnit(stage, meters)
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
        "rms_px_11dof": est.rms_px_11dof,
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
        "camera_matrix_11dof": None if est.P_11dof is None else est.P_11dof.tolist(),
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
        f"points, reprojection RMS {est.rms_px:.3f} px"
        + ("" if est.rms_px_11dof is None else
           f" (zero-skew camera; {est.rms_px_11dof:.3f} px with skew, 11 DOF)"),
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
