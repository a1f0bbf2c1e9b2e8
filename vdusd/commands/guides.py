"""`vdusd guides`: write a layer of guide prims (purpose = guide) showing every view space."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit, warn_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "guides", help="write usdview guides for every view space of a stage",
        description="Write a layer with key viewpoints, view directions, the envelope, the shot "
        "camera's path (trail and its projection on the envelope), per-frame selected key views "
        "and sketch cards in the key cameras' frusta, all with purpose = guide.")
    p.add_argument("stage", help="the shot stage")
    p.add_argument("--camera", help="shot Camera or VdCameraPath (default: found on the stage)")
    p.add_argument("--frames", help="A:B[:STEP] to sample the camera at (default: its samples)")
    p.add_argument("--no-sublayer", action="store_true",
                   help="write the guide opinions only (default: the layer sublayers STAGE, so "
                   "`usdview guides.usda` shows the shot with its guides)")
    p.add_argument("-o", "--output", required=True, help="guides.usda (or .usdc)")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="add OUT (the guide opinions only, as --no-sublayer) to "
                   "this shot's subLayers (below any bake; rewritten atomically)")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.authoring.layers import add_to_shot, check_into
    from vdusd.eval.camera_sampling import parse_frames
    from vdusd.preview.guides import write_guides
    from vdusd.stage_io import open_stage

    check_into(args.into, output=args.output)
    stage = open_stage(args.stage)
    frames = parse_frames(args.frames) if args.frames is not None else None
    path, summaries = write_guides(stage, args.output, camera=args.camera, frames=frames,
                                   sublayer_stage=not (args.no_sublayer or args.into))
    if args.into:
        add_to_shot(args.into, path)
    warn_all(w for s in summaries for w in s["warnings"])
    lines = [f"wrote {path}"]
    for s in summaries:
        cam = f", camera {s['camera']} over {s['frames']} frame(s)" if s["camera"] else \
            ", no shot camera"
        lines.append(f"  {s['viewSpace']}: {s['keyViews']} key view(s), {s['samples']} "
                     f"sample(s), {s['viewSpheres']} view sphere(s){cam}, "
                     f"{s['sketchCards']} sketch card(s)")
        drawn = s.get("provenancePaths") or []
        if drawn:  # the transplanted, extended and seamed paths (issue 15)
            lines.append(f"    {len(drawn)} provenance path(s) drawn: {', '.join(drawn)}")
    emit(args, {"output": str(path), "viewSpaces": summaries, "into": args.into}, lines)
    return 0
