"""`vdusd deform`: match a key pose's silhouette to its sketch (book §3.5.4, Algorithm 3.2).

Reads the key pose variant of the character's mesh, back-projects the sketch points of the
points file through the key camera to the nearest points on their rays (eq. 3.8), moves the
paired mesh points there with DFFD on the mesh's tetrahedral lattice (built and stored in the
output when the stage has none), optionally localised by the radial decay of eq. 3.11, and
writes the result as an ``over`` of that pose variant in a new layer that sublayers the input.

With ``--auto-silhouette SKETCH.png`` the input points are proposed from the sketch's outline
and the mesh's silhouette (and re-proposed in each of the ``--iterations`` rounds); pairs of
the points file, if it exists, win over proposals, and when it does not exist the final pairs
are written to it so they can be edited and replayed without the sketch.

Points file format: see :mod:`vdusd.authoring.deform.pairs` (pixel origin top-left, y down).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from vdusd.commands.console import (
    add_common,
    emit,
    parse_image_size,
    prim_at,
    stage_file,
    warn_all,
)
from vdusd.errors import VdError
from vdusd.stage_io import open_stage


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "deform", help="deform a key pose so its silhouette matches the sketch (DFFD)",
        description="View-dependent mesh deformation (book Algorithm 3.2): pair mesh points "
        "with sketch pixels, back-project them through the key camera and move the mesh there "
        "with direct free-form deformation on its tetrahedral lattice.")
    p.add_argument("--stage", required=True, metavar="CHARACTER.usda",
                   help="character stage (or shot) holding the mesh and its pose variants")
    p.add_argument("--camera", required=True, metavar="PRIM",
                   help="key camera: a UsdGeomCamera or a VdKeyView prim path")
    p.add_argument("--variant", required=True, metavar="NAME",
                   help="key pose variant to deform (created from the rest pose if missing; "
                   "not 'rest', the base pose)")
    p.add_argument("--points", metavar="POINTS.json",
                   help="points file pairing mesh point indices with sketch pixels (with "
                   "--auto-silhouette: written with the proposed pairs when it does not exist)")
    p.add_argument("--radius", type=float, metavar="R",
                   help="r_max of the radial decay (eq. 3.11) in mesh units (default: the "
                   "points file's 'radius', else no decay)")
    p.add_argument("--auto-silhouette", metavar="SKETCH.png",
                   help="propose pairs from the sketch's outline and the mesh's silhouette")
    p.add_argument("--image-size", metavar="WxH",
                   help="sketch size in pixels (default: key view, points file or sketch; "
                   "must agree with each of them that gives one)")
    p.add_argument("--mesh", metavar="PRIM",
                   help="mesh to deform (default: the view space target or the only mesh)")
    p.add_argument("--iterations", type=int, metavar="N",
                   help="rounds of Algorithm 3.2 (default 5; with a points file only, they "
                   "stop once the input points are on their sketch points)")
    p.add_argument("--damping", type=float, default=0.05, metavar="L",
                   help="damped least squares λ of the DFFD solve (default 0.05; 0 = plain "
                   "pseudoinverse)")
    p.add_argument("--method", default="auto", choices=["auto", "svd", "normal", "lsmr"],
                   help="DFFD solver (default auto)")
    p.add_argument("--cells", type=int, default=3000, metavar="N",
                   help="about how many tetrahedra a lattice built here gets (default 3000)")
    p.add_argument("--max-pairs", type=int, default=200, metavar="N",
                   help="most pairs proposed from the silhouette per round (default 200)")
    p.add_argument("--propose-only", action="store_true",
                   help="with --auto-silhouette: only write the proposed pairs to --points")
    p.add_argument("-o", "--output", metavar="OUT.usda",
                   help="output layer (default: STAGE_deform.usdc beside the stage; a .usda "
                   "name writes ASCII)")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="also add OUT to this shot's subLayers (below any bake, above the "
                   "rest; rewritten atomically), so the next command sees it")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.atomic import check_output_path
    from vdusd.authoring.deform.pairs import read_points_file, write_points_file
    from vdusd.authoring.deform.view_deform import deform_key_pose, write_key_pose_deformation
    from vdusd.authoring.layers import add_to_shot, check_into
    from vdusd.budget import check_cells

    check_into(args.into, output=args.output)
    if args.into and args.propose_only:
        raise VdError("--into adds the deformed pose layer; --propose-only writes none")
    size = parse_image_size(args.image_size) if args.image_size is not None else None
    if args.variant == "rest":
        raise VdError(f"--variant {args.variant!r} must be a valid identifier other than "
                      "'rest' (the base pose)", file=args.stage)
    if args.radius is not None and not (args.radius > 0 and args.radius < float("inf")):
        raise VdError(f"--radius {args.radius} is not a positive number")
    if args.damping < 0 or args.damping != args.damping:
        raise VdError(f"--damping {args.damping} is negative, expected >= 0")
    if args.iterations is not None and args.iterations < 1:
        raise VdError(f"--iterations {args.iterations} is not >= 1")
    if args.cells < 6:
        raise VdError(f"--cells {args.cells} is too small, expected >= 6")
    check_cells(args.cells)  # the memory budget
    if args.max_pairs < 1:
        raise VdError(f"--max-pairs {args.max_pairs} is not >= 1")
    if args.points is None and args.auto_silhouette is None:
        raise VdError("give --points POINTS.json and/or --auto-silhouette SKETCH.png")
    if args.propose_only and (args.auto_silhouette is None or args.points is None):
        raise VdError("--propose-only needs --auto-silhouette and --points (where to write)")
    if args.auto_silhouette is not None and not os.path.isfile(args.auto_silhouette):
        raise VdError("sketch image does not exist", file=args.auto_silhouette)
    stage_path = Path(args.stage)
    out = Path(args.output) if args.output else stage_path.with_name(
        f"{stage_path.stem}_deform.usdc")
    if not args.propose_only:
        out = check_output_path(out)
        if out.suffix not in (".usda", ".usdc", ".usd"):
            raise VdError("output must end in .usda, .usdc or .usd", file=str(out))
        if stage_path.is_file() and out.resolve() == stage_path.resolve():
            raise VdError("output would overwrite the input stage", file=str(out))

    pairs = None
    write_pairs_to = None
    if args.points is not None:
        if os.path.exists(args.points):
            pairs = read_points_file(args.points)
        elif args.auto_silhouette is not None:
            write_pairs_to = check_output_path(args.points)
        else:
            raise VdError("points file does not exist", file=args.points)
    if args.propose_only and write_pairs_to is None:
        raise VdError("points file exists; --propose-only writes a new one (remove it or name "
                      "another file)", file=args.points)

    stage = open_stage(str(stage_path))
    camera = prim_at(stage, args.camera)
    if not camera:
        raise VdError("no camera prim here (expected a Camera or VdKeyView)",
                      file=stage_file(stage), prim=args.camera)
    mesh = prim_at(stage, args.mesh) if args.mesh is not None else None
    if mesh is not None and not mesh:
        raise VdError("expected a Mesh, found no prim", file=stage_file(stage), prim=args.mesh)
    d = deform_key_pose(
        camera, args.variant, pairs=pairs, mesh=mesh, image_size=size,
        radius=args.radius, sketch=args.auto_silhouette,
        iterations=1 if args.propose_only else args.iterations, damping=args.damping,
        method=args.method, target_cells=args.cells, max_pairs=args.max_pairs,
        pairs_file=args.points)
    if not args.quiet:
        warn_all(d.warnings)
    wrote = []
    if not args.propose_only:
        write_key_pose_deformation(d, stage_path, out,
                                   comment=f"vdusd deform --variant {args.variant}")
        wrote.append(str(out))
        if args.into:
            add_to_shot(args.into, out)
    if write_pairs_to is not None:
        write_points_file(write_pairs_to, d.pairs)
        wrote.append(str(write_pairs_to))

    summary = {
        "variant": d.variant,
        "variant_set": d.variant_set,
        "created_variant": d.created_variant,
        "mesh": d.mesh_path,
        "rms_px": {"before": d.rms_before_px, "after": d.rms_after_px},
        "moved_points": d.moved_points() if not args.propose_only else 0,
        "input_points": len(d.pairs),
        "clamped_points": int(d.pairs.clamp.size),
        "radius": d.pairs.radius,
        "iterations": d.rounds,
        "image_size": list(d.image_size),
        "lattice": {"cells": d.lattice.num_cells, "vertices": d.lattice.num_vertices,
                    "built": d.lattice_built},
        "silhouette_px": (None if d.silhouette_px is None else
                          {"before": d.silhouette_px[0], "after": d.silhouette_px[1]}),
        "output": None if args.propose_only else str(out),
        "points_file": None if write_pairs_to is None else str(write_pairs_to),
        "warnings": d.warnings,
        "into": args.into,
    }
    lines = [
        f"{d.mesh_path} pose {d.variant!r}: {len(d.pairs)} input points"
        + (f", {d.pairs.clamp.size} clamped" if d.pairs.clamp.size else "")
        + f", reprojection RMS {d.rms_before_px:.3f} px -> {d.rms_after_px:.3f} px",
        f"  lattice: {d.lattice.num_cells} cells, {d.lattice.num_vertices} vertices"
        + (" (built, stored in the output)" if d.lattice_built else ""),
    ]
    if not args.propose_only:
        lines.append(f"  moved {summary['moved_points']} mesh points"
                     + (f" (radial decay r_max {d.pairs.radius:g})" if d.pairs.radius else ""))
    if d.silhouette_px is not None:
        lines.append(f"  silhouette to sketch outline: {d.silhouette_px[0]:.2f} px -> "
                     f"{d.silhouette_px[1]:.2f} px")
    lines += [f"  wrote {w}" for w in wrote]
    emit(args, summary, lines)
    return 0
