"""`vdusd track-camera VIDEO -o CAMERA.usda`: track the camera of a video (book §4.3.1).

VIDEO is a movie OpenCV reads or an image-sequence pattern (``frame.%04d.png``, EXR through
OpenImageIO). The output layer holds an animated UsdGeomCamera (one sample per frame, time
codes from 1, the stage's fps from the video), the background points as a guide
UsdGeomPoints and the per-frame reprojection RMS. See docs/video.md.
"""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit, warn_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track-camera", help="track a video's camera into an animated UsdGeomCamera",
        description="Track the camera of a video: KLT features on the background (outside "
        "--mask), keyframe-based incremental reconstruction, sparse bundle adjustment. "
        "Writes an animated UsdGeomCamera, the background points (guide) and the per-frame "
        "reprojection RMS. Frames count from 1.")
    p.add_argument("video", metavar="VIDEO",
                   help="movie file (mp4, avi, mov) or image sequence pattern frame.%%04d.png")
    p.add_argument("-o", "--output", required=True, metavar="CAMERA.usda")
    p.add_argument("--mask", metavar="MASK.json",
                   help="polygons masking the moving character, keyed on frames counted "
                   "from 1 and interpolated vertex by vertex")
    intr = p.add_mutually_exclusive_group()
    intr.add_argument("--focal-px", type=float, metavar="F", help="focal length in pixels")
    intr.add_argument("--fov", type=float, metavar="DEG",
                      help="horizontal angle of view in degrees")
    intr.add_argument("--calibration", metavar="K.json",
                      help='intrinsics: {"K": [[fx,0,cx],[0,fy,cy],[0,0,1]]} or '
                      '{"focal_px": F, "principal_point": [cx, cy]}')
    p.add_argument("--known-distance", metavar="X1,Y1:X2,Y2=METERS[@FRAME]",
                   help="two pixels on frame 1 (or FRAME) whose scene points are METERS "
                   "apart: fixes the scale (the output is then in metres)")
    p.add_argument("--rotation-only", action="store_true",
                   help="the rotation-only solution of a camera that pans about a fixed "
                   "centre (no baseline)")
    p.add_argument("--fps", type=float, metavar="FPS",
                   help="frame rate (default: the movie's; 24 for an image sequence)")
    p.add_argument("--camera-prim", default="/Track/Camera", metavar="PRIM",
                   help="path of the camera prim (default /Track/Camera)")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import math

    from vdusd.atomic import check_output_path
    from vdusd.authoring.video.track_camera import (
        TrackOptions,
        check_camera_prim,
        check_size,
        intrinsics,
        load_calibration,
        parse_known_distance,
        summary,
        track_camera,
        write_camera_track,
    )
    from vdusd.authoring.video.video_io import load_mask, read_frames
    from vdusd.errors import VdError
    from vdusd.progress import Progress

    out = check_output_path(args.output)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise VdError("output must end in .usda, .usdc or .usd", file=str(out))
    if args.fps is not None and not args.fps > 0:
        raise VdError(f"--fps {args.fps} must be > 0")
    check_camera_prim(args.camera_prim)
    kd = parse_known_distance(args.known_distance) if args.known_distance else None
    K = load_calibration(args.calibration) if args.calibration else None
    mask = load_mask(args.mask) if args.mask else None
    opts = TrackOptions(focal_px=args.focal_px, fov_deg=args.fov, K=K, mask=mask,
                        known_distance=kd, rotation_only=args.rotation_only)
    intrinsics(opts, (2, 2))  # refuse a bad --focal-px / --fov before reading the video
    frames, fps = read_frames(args.video, gray=True, fps=args.fps)
    check_output_path(out)  # the video's files are inputs now: -o must not name one
    check_size(K, mask, (frames.shape[2], frames.shape[1]), args.video)
    bars: dict[str, Progress] = {}

    def progress(stage: str, done: int, total: int) -> None:
        bar = bars.get(stage)
        if bar is None:
            for other in bars.values():
                other.close()
            bar = bars[stage] = Progress(total, f"track-camera: {stage}", quiet=args.quiet)
        bar.update(done)

    try:
        track = track_camera(frames, fps, opts, source=args.video, progress=progress)
    finally:
        for bar in bars.values():
            bar.close()
    prim = write_camera_track(track, out, camera_prim=args.camera_prim, source=args.video)
    info = summary(track, prim, str(out))
    std = track.focal_std_px
    focal = (f"{track.focal_px:.2f} px" + (f" +- {std:.2f} (self-calibrated)"
                                           if not math.isnan(std) else ""))
    lines = [f"wrote {out}: {prim}, {track.frames} frames at {track.fps:g} fps",
             f"  focal length {focal}; reprojection RMS {track.rms_all_px:.3f} px "
             f"(max frame {float(track.rms_px.max()):.3f} px); {len(track.points)} "
             "background points" + ("; scale from the known distance (metres)"
                                    if track.scale_known else "; arbitrary scale")]
    if track.rotation_only:
        lines.append("  rotation-only solution: every camera at the origin")
    emit(args, info, lines)
    warn_all(track.warnings)
    return 0
