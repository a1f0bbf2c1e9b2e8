"""`vdusd from-video`: a view space from a tracked video (book §4.3–4.5, issue 14 part 3).

The tracked camera (an animated UsdGeomCamera, time code k = video frame k) becomes a key view
at each key frame (eq. 3.12–3.13), the tracked 2D skeleton (TRACK.json) the pose targets of
view-dependent posing through that camera, with one pose sample at the camera's distance. The
work is done by :func:`vdusd.authoring.video.from_video.from_video`; docs/from_video.md.
"""

from __future__ import annotations

import argparse
import math
import re

from vdusd.commands.console import add_common, emit, warn_all
from vdusd.errors import VdError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "from-video", help="build a view space from a tracked camera and a tracked 2D skeleton",
        description="For each key frame: the tracked camera becomes a key view (eq. 3.12-3.13), "
        "the tracked joints pose the character through it (view-dependent posing) and one pose "
        "sample is written at the camera's distance. Writes a new shot folder that "
        "`vdusd bake DIR/shot.usda --camera /VideoCamera` runs on (book 4.5).")
    p.add_argument("--stage", required=True, metavar="SHOT",
                   help="the shot (character, Skeleton and one VdViewSpace; e.g. vdusd init)")
    p.add_argument("--camera", required=True, metavar="CAMERA.usda",
                   help="the tracked camera: an animated UsdGeomCamera, time code k = frame k")
    p.add_argument("--camera-prim", metavar="PRIM",
                   help="the camera's prim path in CAMERA.usda (default: its only camera)")
    p.add_argument("--track", required=True, metavar="TRACK.json",
                   help="tracked 2D joints per frame (vdusd track-contours)")
    keys = p.add_mutually_exclusive_group()
    keys.add_argument("--key-frames", metavar="K1,K2,...",
                      help="the key frames (video frame numbers, from 1)")
    keys.add_argument("--auto-key-frames", type=int, metavar="N",
                      help="propose N key frames by pose change (default: 3)")
    p.add_argument("--map", metavar="JOINTMAP.json",
                   help="track joint -> Skeleton joint (default: the track's names themselves)")
    scale = p.add_mutually_exclusive_group()
    scale.add_argument("--scale", type=float, metavar="S",
                       help="camera units -> shot units (default: the metersPerUnit ratio)")
    scale.add_argument("--known-distance", metavar="A:B=LENGTH",
                       help="the camera moved LENGTH shot units between frames A and B")
    p.add_argument("--skeleton", metavar="PRIM", help="Skeleton prim (default: the only one)")
    p.add_argument("--no-limits", action="store_true",
                   help="ignore the Skeleton's vd:reachCone joint limits")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="new (or empty) output folder")
    add_common(p)
    p.set_defaults(func=run)


def _key_frames(text: str) -> list[int]:
    """'12,40,77' -> [12, 40, 77]; VdError naming --key-frames otherwise."""
    parts = [t.strip() for t in text.split(",")]
    if not parts or any(not re.fullmatch(r"\d{1,9}", t) for t in parts):
        raise VdError(f"--key-frames {text!r} must be frame numbers separated by commas "
                      "(e.g. 12,40,77)")
    return [int(t) for t in parts]


def _known_distance(text: str) -> tuple[float, float, float]:
    """'1:40=2.5' -> (1, 40, 2.5); VdError naming --known-distance otherwise."""
    m = re.fullmatch(r"\s*(\d{1,9})\s*:\s*(\d{1,9})\s*=\s*([^\s]+)\s*", text)
    try:
        length = float(m.group(3)) if m else math.nan
    except ValueError:
        length = math.nan
    if not m or not math.isfinite(length) or length <= 0:
        raise VdError(f"--known-distance {text!r} must be A:B=LENGTH (frames A, B; a finite "
                      "length > 0 in shot units)")
    return float(m.group(1)), float(m.group(2)), length


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.authoring.video.from_video import from_video

    keys = _key_frames(args.key_frames) if args.key_frames is not None else None
    known = _known_distance(args.known_distance) if args.known_distance is not None else None
    if args.scale is not None and not (math.isfinite(args.scale) and args.scale > 0):
        raise VdError(f"--scale {args.scale!r} must be a finite number > 0")
    res = from_video(args.stage, args.camera, args.track, args.output, key_frames=keys,
                     auto_key_frames=args.auto_key_frames, joint_map=args.map,
                     scale=args.scale, known_distance=known, camera_prim=args.camera_prim,
                     skeleton=args.skeleton, use_limits=not args.no_limits)
    warn_all(res.warnings)
    summary = {
        "out": str(res.folder), "shot": str(res.shot), "camera_prim": res.camera,
        "view_space": res.view_space, "scale": res.scale, "scale_from": res.scale_from,
        "frame_range": list(res.frame_range), "proposed": res.proposed,
        "key_frames": [{"frame": k.frame, "key_view": k.key_view, "camera": k.camera,
                        "variant": k.variant, "sample": k.sample, "distance": k.distance,
                        "focal_length": k.focal_length, "look_at": k.look_at,
                        "rms_px": k.rms_px, "max_px": k.max_px, "targets": k.targets}
                       for k in res.key_frames],
        "written": {k: str(v) for k, v in res.layers.items()}}
    lines = [f"vdusd from-video: {len(res.key_frames)} key frame(s) "
             f"{'proposed' if res.proposed else 'given'}: "
             f"{', '.join(str(k.frame) for k in res.key_frames)} (scale {res.scale:g}, "
             f"{res.scale_from})"]
    lines += [f"  frame {k.frame}: {k.key_view}, pose {k.variant} at d = {k.distance:.4g}, "
              f"{k.targets} targets, rms {k.rms_px:.3g} px" for k in res.key_frames]
    lines += [f"wrote {res.folder}", f"bake it: vdusd bake {res.shot} --camera {res.camera} "
              f"--frames {res.frame_range[0]:g}:{res.frame_range[1]:g} -o BAKE.usdc"]
    emit(args, summary, lines)
    return 0
