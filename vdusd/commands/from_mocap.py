"""`vdusd from-mocap`: a view space from motion capture (book §4.4, §6.2)."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit, parse_image_size, warn_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "from-mocap", help="make key views from a motion capture and its cameras",
        description="Retarget a capture (BVH, or USD with a SkelAnimation) onto the shot "
        "character's skeleton and turn each capture camera (a rig file, or a virtual ring) "
        "into a key view whose key pose is the retargeted pose at the camera's key frame. "
        "Writes a shot folder `vdusd bake` runs on (bake along /MocapCamera). See "
        "docs/mocap.md.")
    p.add_argument("capture", metavar="CAPTURE.bvh|capture.usda")
    p.add_argument("--stage", required=True, metavar="SHOT.usda",
                   help="the shot (from `vdusd init` or `vdusd demo`) with the character")
    p.add_argument("--map", metavar="JOINTMAP.json",
                   help='joint map {"joints": {"<character joint>": "<capture joint>"}} '
                   "(default: built-in CMU, Mixamo and demo names, matched by suffix)")
    p.add_argument("--cameras", metavar="RIG.json", help="capture rig: intrinsics and "
                   "extrinsics per camera, in the capture's frame and unit")
    p.add_argument("--ring", type=int, metavar="N", help="a virtual ring of N cameras")
    p.add_argument("--height", type=float, metavar="H",
                   help="ring camera height above the ground (shot units)")
    p.add_argument("--distance", type=float, metavar="D",
                   help="ring radius around the character's root (shot units)")
    p.add_argument("--ring-start", type=float, default=0.0, metavar="DEG",
                   help="angle of the first ring camera from the character's front (default 0)")
    p.add_argument("--focal-length", type=float, default=35.0, metavar="MM",
                   help="ring camera focal length on a 36 mm back (default 35)")
    p.add_argument("--image-size", default="1920x1080", metavar="WxH",
                   help="ring camera image size (default 1920x1080)")
    p.add_argument("--key-frames", metavar="F[,F...]",
                   help="capture frames (from 1): one for every camera, or one per camera "
                   "(default: the rig's 'frame' per camera)")
    p.add_argument("--units", default="cm",
                   help="a BVH capture's length unit (mm, cm, m, in, ... or metres per unit; "
                   "default cm)")
    p.add_argument("--up-axis", default="Y", choices=["Y", "Z", "y", "z"],
                   help="a BVH capture's up axis (default Y)")
    p.add_argument("--scale", default="auto",
                   help="capture-to-character scale: auto (leg length ratio, default), units "
                   "(metres per unit ratio) or a number")
    p.add_argument("--viewspace", metavar="PRIM", help="VdViewSpace (default: the only one)")
    p.add_argument("--skeleton", metavar="PRIM", help="Skeleton (default: the only one)")
    p.add_argument("--name-prefix", default="Mocap_",
                   help="prefix of the key view names (default Mocap_)")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.authoring.mocap.from_mocap import from_mocap, parse_key_frames
    from vdusd.errors import VdError

    ring = None
    if args.ring is not None:
        if args.cameras is not None:
            raise VdError("give --cameras or --ring, not both")
        if args.height is None or args.distance is None:
            raise VdError("--ring N needs --height H and --distance D")
        ring = (args.ring, args.height, args.distance)
    elif args.cameras is None:
        raise VdError("give the capture cameras: --cameras RIG.json or --ring N --height H "
                      "--distance D")
    scale: str | float = args.scale
    if scale not in ("auto", "units"):
        try:
            scale = float(scale)
        except ValueError:
            raise VdError(f"--scale {args.scale!r} must be auto, units or a number > 0") \
                from None
    res = from_mocap(args.capture, args.stage, args.output, joint_map=args.map,
                     rig=args.cameras, ring=ring, key_frames=parse_key_frames(args.key_frames),
                     units=args.units, up_axis=args.up_axis.upper(), scale=scale,
                     view_space=args.viewspace, skeleton=args.skeleton,
                     focal_length=args.focal_length,
                     image_size=parse_image_size(args.image_size), ring_start_deg=args.ring_start,
                     prefix=args.name_prefix)
    if not args.quiet:
        warn_all(res.warnings)
    summary = {
        "output": str(res.folder), "shot": str(res.shot),
        "files": {k: str(v) for k, v in res.files.items()},
        "view_space": res.view_space, "skeleton": res.skeleton, "camera": "/MocapCamera",
        "joint_map": res.retarget.joint_map.origin,
        "mapped_joints": len(res.retarget.joint_map.pairs), "scale": res.retarget.scale,
        "capture_frames": res.capture.num_frames,
        "key_views": [vars(k) for k in res.key_views], "warnings": res.warnings,
    }
    lines = [f"wrote {res.folder}: {len(res.key_views)} key view(s) of "
             f"{len({k.frame for k in res.key_views})} pose(s) from {res.capture.file}"]
    lines += [f"  {k.key_view}: camera {k.capture_camera}, frame {k.frame}, pose {k.variant}, "
              f"distance {k.distance:.4g}" for k in res.key_views]
    lines.append(f"  bake it: vdusd bake {res.shot} --camera /MocapCamera -o bake.usdc")
    emit(args, summary, lines)
    return 0
