"""`vdusd transplant`: register a camera path tracked in a foreign frame onto a view space
(book Algorithm 4.2) and write it as a layer (an animated Camera and its VdCameraPath)."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_path_outputs, check_outputs, emit, warn_all
from vdusd.errors import VdError


def parse_vector(text: str, option: str) -> tuple[float, float, float]:
    """``'X,Y,Z'`` -> three finite floats; VdError naming `option` otherwise."""
    import math

    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise VdError(f"{option} {text!r} is not X,Y,Z with three finite numbers")
    return values  # type: ignore[return-value]


def parse_dimension(text: str) -> tuple[float, float]:
    """``'SOURCE=CHARACTER'`` -> (source length, character length), both finite and > 0."""
    import math

    a, sep, b = str(text).partition("=")
    try:
        values = (float(a), float(b)) if sep else ()
    except ValueError:
        values = ()
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise VdError(f"--known-dimension {text!r} is not SOURCE_LENGTH=CHARACTER_LENGTH with "
                      "two numbers (e.g. 1.8=180)")
    if values[0] <= 0 or values[1] <= 0:
        raise VdError(f"--known-dimension {text!r}: both lengths must be > 0 (a zero or "
                      "negative dimension gives no scale)")
    return values  # type: ignore[return-value]


def read_ground_points(path: str) -> list[list[float]]:
    """Ground points from a JSON file: a list of [X, Y, Z], or {"points": [...]} whose items are
    [X, Y, Z] or objects with "world" (or "position") [X, Y, Z]."""
    from vdusd.json_input import load_json

    doc = load_json(path, what="a JSON file of ground points")
    items = doc.get("points") if isinstance(doc, dict) else doc
    if not isinstance(items, list) or not items:
        raise VdError("expected a non-empty list of points (or {\"points\": [...]})", file=path)
    out = []
    for i, item in enumerate(items):
        p = item.get("world", item.get("position")) if isinstance(item, dict) else item
        ok = isinstance(p, list) and len(p) == 3 and all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in p)
        if not ok:
            raise VdError(f"$.points[{i}] is not [X, Y, Z] (or an object with \"world\")",
                          file=path)
        out.append([float(x) for x in p])
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "transplant", help="register a tracked camera path onto a view space (Algorithm 4.2)",
        description="Place CAMERA's path on the view space of --onto: scaled by a known "
        "dimension, the source's average character ground point A moved onto the character's "
        "A', the average character-to-camera vector and the up axis kept; --rotate-about-up and "
        "--offset compose on top. Writes an animated Camera and its VdCameraPath to OUT.")
    p.add_argument("source", metavar="CAMERA.usd", help="the stage holding the tracked camera")
    p.add_argument("--camera", required=True, metavar="PRIM", help="Camera prim in CAMERA.usd")
    p.add_argument("--onto", required=True, metavar="SHOT.usda",
                   help="the shot with the view space")
    p.add_argument("--viewspace", metavar="PRIM", help="VdViewSpace (default: the only one)")
    p.add_argument("--known-dimension", metavar="SOURCE_LENGTH=CHARACTER_LENGTH",
                   help="one length in source units and the same in the shot's units "
                   "(e.g. 1.8=180 for a centimetre shot)")
    p.add_argument("--known-points", nargs=2, metavar="X,Y,Z",
                   help="two source points whose true distance is --known-length")
    p.add_argument("--known-length", type=float, metavar="LENGTH",
                   help="the true distance of --known-points in the shot's units")
    p.add_argument("--ground-point", metavar="X,Y,Z",
                   help="the character's average ground position in the source (A)")
    p.add_argument("--ground-points", metavar="FILE",
                   help="JSON of tracked ground points in the source; A is their mean")
    p.add_argument("--offset", metavar="X,Y,Z", default="0,0,0",
                   help="move the placed path by this (the shot's world axes and units)")
    p.add_argument("--rotate-about-up", type=float, default=0.0, metavar="DEG",
                   help="turn the placed path about the up axis through A' (degrees)")
    add_path_outputs(p, name_default="/TransplantedCamera",
                     name_help="the new camera's prim path (its VdCameraPath gets NAME_path)",
                     into_help="add OUT to this shot's subLayers (below any bake; rewritten "
                     "atomically)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vdusd.authoring.layers import add_to_shot
    from vdusd.authoring.paths.transplant import transplant
    from vdusd.stage_io import open_stage

    check_outputs(args)
    known_dim = parse_dimension(args.known_dimension) if args.known_dimension else None
    known_pts = None
    if args.known_points or args.known_length is not None:
        if not args.known_points or args.known_length is None:
            raise VdError("--known-points and --known-length go together")
        if known_dim is not None:
            raise VdError("give --known-dimension or --known-points, not both")
        if args.known_length <= 0:
            raise VdError(f"--known-length {args.known_length:g} must be > 0")
        known_pts = (parse_vector(args.known_points[0], "--known-points"),
                     parse_vector(args.known_points[1], "--known-points"), args.known_length)
    if args.ground_point is not None and args.ground_points is not None:
        raise VdError("give --ground-point or --ground-points, not both")
    gp = parse_vector(args.ground_point, "--ground-point") if args.ground_point else None
    offset = parse_vector(args.offset, "--offset")
    gps = read_ground_points(args.ground_points) if args.ground_points else None
    source = open_stage(args.source, label="source")
    shot = open_stage(args.onto, label="--onto")
    result = transplant(source, args.camera, shot, args.output, view_space=args.viewspace,
                        ground_point=gp, ground_points=gps, known_dimension=known_dim,
                        known_points=known_pts, offset=offset,
                        rotate_about_up=args.rotate_about_up, name=args.name)
    if args.into:
        add_to_shot(args.into, result.path,
                    time_range=(float(result.frames[0]), float(result.frames[-1])))
    warn_all(result.warnings)
    reg = result.registration
    summary = {"output": str(result.path), "camera": result.camera,
               "cameraPath": result.camera_path, "frames": len(result.frames),
               "first": float(result.frames[0]), "last": float(result.frames[-1]),
               **reg.as_dict(), "transform": reg.matrix.tolist(), "warnings": result.warnings,
               "into": args.into}
    emit(args, summary, [
        f"wrote {result.path}: {result.camera} and {result.camera_path}, "
        f"{len(result.frames)} frame(s) {result.frames[0]:g}..{result.frames[-1]:g}",
        f"  scale {reg.stage_scale:.6g} shot units per source unit ({reg.scale_from}); "
        f"A {_v(reg.A)} -> A' {_v(reg.to_world(reg.A_prime))}; "
        f"B {_v(reg.B)} -> B' {_v(reg.to_world(reg.B_prime))} (shot world)"])
    return 0


def _v(x) -> str:
    return "(" + ", ".join(f"{float(c):.4g}" for c in x) + ")"
