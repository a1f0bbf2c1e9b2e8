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

from pxr import Sdf, Tf

from vdusd.atomic import check_output_path
from vdusd.commands.console import add_common, emit, warn_all
from vdusd.errors import VdError
from vdusd.stage_io import open_stage

DEFAULT_VIEW_SPACE = "/Character/ViewSpace"  # = vdusd.authoring.camera_recovery.key_view's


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
                            "orthographic", "pinhole", "calibrated"],
                   help="camera model (default projective); pinhole: zero skew, square pixels, "
                   "principal point fixed (7 DOF), the model a sketch's clicks support best; "
                   "calibrated: pinhole with a known --focal-px (a PnP, 6 DOF)")
    p.add_argument("--principal-point", type=float, nargs=2, metavar=("X", "Y"),
                   help="fixed principal point in pixels of --model pinhole or calibrated "
                   "(default the image centre)")
    p.add_argument("--focal-px", type=float, metavar="F",
                   help="known focal length in pixels, > 0 (--model calibrated only)")
    p.add_argument("--ransac", action="store_true", help="reject mis-clicked points (RANSAC)")
    p.add_argument("--ransac-threshold", type=float, metavar="PX",
                   help="RANSAC inlier threshold in pixels, > 0 (default 1%% of the image "
                   "diagonal)")
    p.add_argument("--pixels-per-unit", type=float, metavar="S",
                   help="fixed scale of the orthographic model (overrides image.pixels_per_unit)")
    p.add_argument("--stage", metavar="CHARACTER.usda",
                   help="character stage resolving 'joint' and 'vertex' points")
    p.add_argument("--viewspace", default=None, metavar="PRIM",
                   help="VdViewSpace prim path (default: the stage's only VdViewSpace, else "
                   f"<defaultPrim>/ViewSpace, else {DEFAULT_VIEW_SPACE}); with --stage it must "
                   "be a VdViewSpace there or not exist")
    p.add_argument("--target", action="append", metavar="PRIM",
                   help="Mesh the view space drives (vd:target; repeatable). Default: the "
                   "clicked vertices' mesh, else the view space's existing target, else every "
                   "Mesh of --stage")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="add OUT to this shot's subLayers (below any bake; rewritten "
                   "atomically); --stage defaults to SHOT")
    p.add_argument("--name", default=None, metavar="KEYVIEW",
                   help="name of the NEW key view (default: from the file name); with --stage "
                   "it must not exist yet")
    p.add_argument("-o", "--output", required=True, metavar="OUT.usda")
    add_common(p)
    p.set_defaults(func=run)


def _default_name(path: str) -> str:
    return Tf.MakeValidIdentifier(Path(path).stem) or "KeyView"


def view_space_path(text: str):
    """The Sdf.Path of ``--viewspace``: an absolute prim path without variant selections
    (``/Character/ViewSpace``); VdError otherwise."""
    path = Sdf.Path(text) if Sdf.Path.IsValidPathString(text) else Sdf.Path()
    if path.isEmpty or not path.IsAbsolutePath() or not path.IsPrimPath() \
            or path.ContainsPrimVariantSelection() or path == Sdf.Path.absoluteRootPath:
        raise VdError(f"--viewspace {text!r} is not an absolute prim path (expected e.g. "
                      f"{DEFAULT_VIEW_SPACE}, without properties or variant selections)")
    return path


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
    from vdusd.authoring.viewspace import KEY_CAMERAS  # the library, imported as in run()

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


def _default_view_space(char) -> str:
    """--viewspace's default: the --stage's only VdViewSpace, else ``<defaultPrim>/ViewSpace``
    (the view space lives under the character's root), else /Character/ViewSpace."""
    if char is None:
        return DEFAULT_VIEW_SPACE
    spaces = [p for p in char.Traverse() if p.GetTypeName() == "VdViewSpace"]
    if len(spaces) == 1:
        return str(spaces[0].GetPath())
    root = char.GetDefaultPrim()
    return f"{root.GetPath()}/ViewSpace" if root else DEFAULT_VIEW_SPACE


def _targets(char, stage_arg: str | None, given: list[str] | None, vs_path) -> list[str] | None:
    """The meshes for the key view layer's vd:target: `given` (--target, each checked to be a
    Mesh of --stage), else the --stage's view space's existing targets (kept, even when
    vertices of one mesh are clicked), else every Mesh of --stage (None without a stage:
    the clicked vertices' mesh, if any)."""
    from pxr import UsdGeom

    if given:
        if char is not None:
            for t in given:
                ok = Sdf.Path.IsValidPathString(t) and Sdf.Path(t).IsAbsoluteRootOrPrimPath()
                prim = char.GetPrimAtPath(Sdf.Path(t)) if ok else None
                if not prim or not prim.IsA(UsdGeom.Mesh):
                    got = (prim.GetTypeName() or "an untyped prim") if prim else "no prim"
                    raise VdError(f"--target {t} is not a Mesh (found {got})", file=stage_arg,
                                  prim=t)
        return list(given)
    if char is None:
        return None
    vs = char.GetPrimAtPath(vs_path)
    rel = vs.GetRelationship("vd:target") if vs else None
    if rel and rel.GetTargets():
        return [str(t) for t in rel.GetTargets()]
    meshes = [str(p.GetPath()) for p in char.Traverse() if p.IsA(UsdGeom.Mesh)]
    return meshes or None


def _has_target(char, vs_path) -> bool:
    vs = char.GetPrimAtPath(vs_path) if char is not None else None
    rel = vs.GetRelationship("vd:target") if vs else None
    return bool(rel and rel.GetTargets())


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.authoring.camera_recovery.correspondences import load_correspondences
    from vdusd.authoring.camera_recovery.estimate import get_model
    from vdusd.authoring.camera_recovery.key_view import recover_key_view
    from vdusd.authoring.layers import add_to_shot, check_into
    from vdusd.budget import check_points

    into = check_into(args.into, output=args.output)
    if args.stage is None and into is not None:
        args.stage = str(into)
    out = check_output_path(args.output)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise VdError("output must end in .usda, .usdc or .usd", file=str(out))
    char = open_stage(args.stage, label="--stage") if args.stage else None
    vs_path = view_space_path(args.viewspace or _default_view_space(char))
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
    if args.focal_px is not None and model.name != "calibrated":
        raise VdError(f"--focal-px {args.focal_px:g} needs --model calibrated (the "
                      f"{model.name} model estimates its focal length)")
    if args.focal_px is not None and not (math.isfinite(args.focal_px) and args.focal_px > 0):
        raise VdError(f"--focal-px {args.focal_px!r} must be a finite number of pixels > 0")
    if args.principal_point is not None and model.name not in ("pinhole", "calibrated"):
        raise VdError("--principal-point needs --model pinhole or calibrated (the "
                      f"{model.name} model estimates its principal point)")
    targets = _targets(char, args.stage, args.target, vs_path)
    if char is not None:
        _check_not_an_input(out, char, args.stage)
        _check_key_view_is_new(char, args.stage, vs_path, name)
    corr = load_correspondences(args.correspondences, stage=char,
                                view_space_path=str(vs_path))
    check_points(len(corr.names))  # the memory budget
    if corr.mesh_path is not None and args.target is None and not _has_target(char, vs_path):
        targets = None  # the clicked vertices' mesh, as before
    kvl = recover_key_view(
        corr, out, name=name, model=model, view_space_path=vs_path, character=char,
        pixels_per_unit=ppu, ransac=args.ransac, ransac_threshold_px=thr,
        principal_point=args.principal_point, focal_px=args.focal_px,
        provenance={"command": "recover-camera",
                    **({"stage": str(args.stage)} if args.stage else {})},
        comment=f"vdusd recover-camera {Path(corr.file).name} --model {model.name}",
        targets=targets)
    if into is not None:
        add_to_shot(into, kvl.output)

    est, d = kvl.estimate, kvl.estimate.decomposition
    rejected = [{"index": i, "name": n, "error_px": e} for i, n, e in kvl.rejected]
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
        "focal_length_mm": kvl.focal_length_mm,
        "skew_error_px": kvl.skew_error_px,
        "camera_matrix": est.P.tolist(),
        "camera_matrix_11dof": None if est.P_11dof is None else est.P_11dof.tolist(),
        "image_size": list(kvl.image_size),
        "camera_prim": kvl.camera,
        "key_view_prim": kvl.key_view,
        "flipped": est.flipped,
        "rejected": rejected,
        "warnings": kvl.warnings,
        "output": str(out),
        "targets": targets if targets is not None else
        ([kvl.target] if kvl.target else []),
        "into": args.into,
    }
    if not args.quiet:
        warn_all(kvl.warnings)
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
                     f"({kvl.focal_length_mm:.2f} mm on a {kvl.horizontal_aperture_mm:.2f} mm "
                     f"back), principal point ({d.principal_point[0]:.1f}, "
                     f"{d.principal_point[1]:.1f})")
    else:
        lines.append(f"  scale {d.pixels_per_unit[0]:.3f} x {d.pixels_per_unit[1]:.3f} px per "
                     "unit (camera centre at infinity)")
    if kvl.skew_error_px > 0.01:
        lines.append(f"  skew {d.skew:.3g} dropped in the USD camera: up to "
                     f"{kvl.skew_error_px:.3f} px")
    for r in rejected:
        lines.append(f"  rejected point {r['index']} ({r['name']}): {r['error_px']:.1f} px")
    lines.append(f"  wrote {kvl.camera} and {kvl.key_view} to {out}")
    emit(args, summary, lines)
    return 0
