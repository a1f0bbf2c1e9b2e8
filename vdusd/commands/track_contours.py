"""`vdusd track-contours`: track a character's B-spline contours through a video with Kalman
active contours (book §4.3.2) and carry the 2D skeleton tied to them; write TRACK.json.

Formats and settings: docs/contours.md.
"""

from __future__ import annotations

import argparse
import json
import math

from vdusd.commands.console import add_common, emit, warn_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track-contours", help="track B-spline contours and a 2D skeleton through a video",
        description="Kalman active-contour tracking after Blake and Isard (book 4.3.2): each "
        "contour drawn on the first frame has a shape space (similarity, affine or free), "
        "second-order dynamics and edge measurements along its normals; the joints of the 2D "
        "skeleton are tied to their contours on the first frame. Writes TRACK.json.")
    p.add_argument("video", metavar="VIDEO",
                   help="a movie OpenCV reads, or an image sequence pattern frame.%%04d.png")
    p.add_argument("--init", required=True, metavar="CONTOURS.json",
                   help="the contours and joints drawn on the first frame")
    p.add_argument("--correct", action="append", default=[], metavar="CORRECTION.json",
                   help="control points at frame k that restart the tracker there "
                   "(repeatable)")
    p.add_argument("--smooth", type=float, default=1.0, metavar="PX",
                   help="Gaussian smoothing of each frame before the edge search, in pixels "
                   "(default 1; 0: none)")
    p.add_argument("-o", "--output", required=True, metavar="TRACK.json")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from vdusd import budget
    from vdusd.authoring.video.track_contours import (
        read_contours,
        read_corrections,
        track,
        track_document,
    )
    from vdusd.authoring.video.video_io import open_video
    from vdusd.errors import VdError
    from vdusd.output_guard import atomic_output, check_output_path
    from vdusd.progress import Progress

    if not 0.0 <= args.smooth <= 20.0:
        raise VdError(f"--smooth {args.smooth:g} must be in [0, 20] pixels")
    check_output_path(args.output)
    spec = read_contours(args.init)
    corrections = read_corrections(args.correct, spec)
    video = open_video(args.video)
    check_output_path(args.output, inputs=video.files)
    if video.count < 2:
        raise VdError(f"has {video.count} frame; tracking needs at least 2", file=args.video)
    if (video.width, video.height) != (spec.width, spec.height):
        raise VdError(f"the video is {video.width}x{video.height} but the contours were drawn "
                      f"on a {spec.width}x{spec.height} image", file=args.init)
    # held at once: a decoded BGR frame, its gray, smoothed and sampling copies (~32 B a
    # pixel), and the track: every frame's control points and joints as floats and JSON text
    points = sum(len(c.control_points) for c in spec.contours) + len(spec.joints)
    budget.check(32.0 * video.width * video.height + 200.0 * video.count * points,
                 f"tracking {video.count} frame(s) of {video.width}x{video.height} pixels",
                 "track a shorter or smaller video")
    with Progress(video.count, "track-contours", quiet=args.quiet or args.json) as bar:
        result = track(video.iter_frames(dtype=np.float32), spec, corrections=corrections,
                       smooth_px=args.smooth, fps=video.fps, on_frame=bar.update)
    doc = track_document(result)
    with atomic_output(args.output) as tmp:
        tmp.write_text(json.dumps(doc, separators=(",", ":")) + "\n", encoding="utf-8")
    warn_all(result.warnings)
    frames = len(result.frames)
    fps = frames / result.seconds if result.seconds > 0 else None
    mean_res = {}
    for c in spec.contours:
        vals = [ft.residual_px[c.name] for ft in result.frames
                if math.isfinite(ft.residual_px[c.name])]
        mean_res[c.name] = round(sum(vals) / len(vals), 4) if vals else None
    summary = {"output": args.output, "frames": frames, "residual_px_mean": mean_res,
               "contours": [c.name for c in spec.contours],
               "joints": [j.name for j in spec.joints],
               "corrections": sorted(corrections), "frames_per_s": fps,
               "warnings": result.warnings}
    emit(args, summary, [f"tracked {len(spec.contours)} contours and {len(spec.joints)} joints "
                         f"over {frames} frames ({fps or 0:.0f} frames/s) -> {args.output}"])
    return 0
