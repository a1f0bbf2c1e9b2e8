"""`vdusd import-bvh`: a BVH motion capture as a UsdSkel Skeleton and SkelAnimation."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import-bvh", help="convert a BVH motion capture to a UsdSkel Skeleton + SkelAnimation",
        description="Read a BVH file (any channel order, positions on any joint, End Sites, "
        "several ROOTs) and write /Capture/Skeleton and /Capture/Animation: one time sample "
        "per BVH frame (frame k at time code k), timeCodesPerSecond = 1 / Frame Time, the "
        "length unit and up axis stated in the layer. See docs/mocap.md.")
    p.add_argument("bvh", metavar="CAPTURE.bvh")
    p.add_argument("--units", default="cm",
                   help="the BVH's length unit: mm, cm, dm, m, in, ft or metres per unit "
                   "(default cm, as is common for BVH)")
    p.add_argument("--up-axis", default="Y", choices=["Y", "Z", "y", "z"],
                   help="the BVH's up axis (default Y, the BVH convention)")
    p.add_argument("-o", "--output", required=True, metavar="capture.usda")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from pathlib import Path

    from vdusd.atomic import check_output_path
    from vdusd.authoring.mocap.bvh import read_bvh
    from vdusd.authoring.mocap.capture import capture_from_bvh, parse_units, write_capture

    mpu = parse_units(args.units)
    out = check_output_path(args.output)
    bvh = read_bvh(args.bvh)
    cap = capture_from_bvh(bvh, meters_per_unit=mpu, up_axis=args.up_axis.upper())
    written = write_capture(cap, out, comment=f"vdusd import-bvh {Path(args.bvh).name}")
    roots = [cap.joints[j] for j in range(len(cap.joints)) if cap.parents[j] < 0]
    summary = {"output": str(written), "skeleton": "/Capture/Skeleton",
               "animation": "/Capture/Animation", "joints": len(cap.joints),
               "end_sites": int(cap.end_sites.sum()), "roots": roots,
               "channels": bvh.num_channels, "frames": bvh.num_frames,
               "frame_time": bvh.frame_time, "time_codes_per_second": bvh.fps,
               "meters_per_unit": mpu, "up_axis": cap.up_axis}
    emit(args, summary, [f"wrote {written}: {len(cap.joints)} joints ({len(roots)} root(s)), "
                         f"{bvh.num_frames} frames at {bvh.fps:g} fps, {mpu:g} m per unit, "
                         f"{cap.up_axis} up"])
    return 0
