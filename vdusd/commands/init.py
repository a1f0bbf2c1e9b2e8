"""`vdusd init`: start a shot folder from a character file exactly as a DCC wrote it.

The work is done by :func:`vdusd.authoring.shot_init.init_shot` (layout and the reasons for
it in that module's doc): the character file is referenced, never written; its meshes' base
values go into a selected ``rest`` pose variant; a view space under its root targets them.
"""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit, warn_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "init", help="start a shot folder from a character file (never rewritten)",
        description="Write DIR/shot.usda over the character file (referenced, never written): "
        "its meshes' authored points, normals and primvars move into a selected 'rest' pose "
        "variant in DIR/rest.usdc, a view space under its root prim targets every mesh (or "
        "--target ones) in DIR/viewspace.usda, and shot.usda carries the character's upAxis, "
        "metersPerUnit, rates and time range. Prints the skeletons and meshes found.")
    p.add_argument("character", metavar="CHARACTER.usd", help="the character file")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="shot folder (created; must be empty unless --force)")
    p.add_argument("--target", action="append", metavar="PRIM",
                   help="Mesh the view space drives (repeatable; default: every Mesh)")
    p.add_argument("--variant-set", default=None, help="pose variant set (default vdPose)")
    p.add_argument("--force", action="store_true", help="write into a non-empty DIR, "
                   "replacing only shot.usda, viewspace.usda, rest.usdc and character.usda")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.authoring.shot_init import init_shot
    from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET

    r = init_shot(args.character, args.output, targets=args.target,
                  variant_set=args.variant_set or DEFAULT_VARIANT_SET, force=args.force)
    warn_all(r.warnings)
    rng = f"{r.time_range[0]:g}-{r.time_range[1]:g}" if r.time_range else "none"
    lines = [f"{r.character}: up axis {r.up_axis}, {r.meters_per_unit:g} m per unit, "
             f"{r.time_codes_per_second:g} time codes/s, time range {rng}"]
    for s in r.skeletons:
        rb = "unknown" if s.rest_vs_bind is None else f"{s.rest_vs_bind:.3g}"
        lines.append(f"  skeleton {s.path}: {s.joints} joints, rest vs bind max {rb} units")
    for m in r.meshes:
        how = f"skinned by {m.skeleton}" if m.skinned else "not skinned"
        lines.append(f"  mesh {m.path}: {m.points} points, {how}, normals {m.normals or 'none'}"
                     + (", time-sampled" if m.time_sampled else "")
                     + (f", {len(m.subsets)} GeomSubset(s)" if m.subsets else ""))
    lines.append(f"  view space {r.view_space} targets {len(r.targets)} mesh(es); "
                 f"rest variant of {r.variant_set} selected")
    lines.append(f"wrote {r.shot} (over {r.viewspace.name}, {r.rest.name}, "
                 f"{r.character_layer.name})")
    emit(args, r.to_json(), lines)
    return 0
