"""`vdusd stitch`: assemble bake parts (farm tasks' layers) into one value-clip set."""

from __future__ import annotations

import argparse
import math

from vdusd.commands.console import add_common, emit, warn_all
from vdusd.stage_io import open_layer_for_update


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("stitch", help="assemble bake parts into one value-clip set",
                       description="Assemble bake layers of some frames each (`vdusd bake "
                       "--frames A:B -o part_A_B.usdc` on a farm) into OUT (the clip metadata), "
                       "OUT.topology.usda and OUT.manifest.usda, referencing the parts where "
                       "they are. Refuses parts of different view spaces, cameras, settings or "
                       "shots, parts missing frames, overlaps and gaps. See docs/farm.md.")
    p.add_argument("parts", nargs="+", metavar="PART", help="bake layers, in any order")
    p.add_argument("-o", "--output", required=True, help="OUT.usda (or .usdc, .usd)")
    p.add_argument("--allow-gaps", action="store_true",
                   help="accept frames no part holds (USD interpolates them between the "
                   "neighbouring frames)")
    p.add_argument("--allow-overlaps", action="store_true",
                   help="accept parts holding the same frames: the part that starts later "
                   "gives them, from its first frame to its last")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="also add OUT as the strongest sublayer of this layer (rewritten "
                   "atomically)")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vdusd.authoring.layers import add_to_shot
    from vdusd.eval.clips import stitch

    if args.into is not None:
        open_layer_for_update(args.into, output=args.output)  # checked and locked first
    result = stitch(args.parts, args.output, allow_gaps=args.allow_gaps,
                    allow_overlaps=args.allow_overlaps)
    warn_all(result.warnings)
    first, last = float(result.frames[0]), float(result.frames[-1])
    if args.into:
        add_to_shot(args.into, result.path, strongest=True,
                    time_range=(first, last) if math.isfinite(first) else None)
    summary = {"output": str(result.path), "files": [str(f) for f in result.files],
               "parts": [str(c) for c in result.clips], "frames": len(result.frames),
               "first": first, "last": last, "gaps": [list(g) for g in result.gaps],
               "overlaps": [list(o) for o in result.overlaps], "into": args.into,
               "warnings": result.warnings}
    emit(args, summary, [f"wrote {result.path}: {len(result.frames)} frame(s) {first:g}..{last:g} "
                         f"from {len(result.clips)} part(s), with {result.files[0].name} and "
                         f"{result.files[1].name}"])
    return 0
