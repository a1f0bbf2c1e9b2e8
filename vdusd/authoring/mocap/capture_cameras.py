"""Capture cameras: the calibrated cameras of a motion capture rig, or a virtual ring of them
(book §4.4, §6.2: a capture's cameras are calibrated, so each is a key viewpoint).

**Rig file** (RIG.json; docs/mocap.md)::

    {"cameras": [
       {"name": "cam1", "frame": 12,
        "image": {"width": 1920, "height": 1080},
        "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],       or "focal_px": F (principal point
                                                          at the image centre)
        "R": [[...], [...], [...]], "t": [tx, ty, tz]      world -> camera: x_cam = R X + t,
                                                          camera x right, y down, z forward
                                                          (OpenCV's convention)
        or "center": [x, y, z], "look_at": [x, y, z]      (image up as close to the capture's
                                                          up axis as possible)
       }, ...]}

Extrinsics are in the capture's world frame and length unit (the BVH's), as a rig calibrated
in the capture volume gives them. ``frame`` (optional, BVH frames counted from 1) is the
camera's key frame; cameras sharing a frame are synchronised streams seeing one pose.

**Ring**: N cameras at height H above the ground and horizontal distance D from the
character's root at the key frame, in the character's units, evenly spaced starting at
`start_deg` from the character's front (+Z when Y is up, −Y when Z is up), each looking at the
root; focal length in mm on a 36 mm wide back.

Every camera is returned as a 3×4 matrix P mapping points of the character's skeleton space
to pixels (origin top-left, y down).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from vdusd.camera.camera_matrix import CameraMatrix
from vdusd.errors import VdError

__all__ = ["CaptureCamera", "load_rig", "ring_cameras", "to_target_frame"]


@dataclass
class CaptureCamera:
    """One capture camera: its name (a valid prim name), P (3, 4) in the frame it was given
    in, the image size (W, H) in pixels and its key frame (from 1) when the rig names one."""

    name: str
    P: np.ndarray
    image_size: tuple[int, int]
    frame: int | None = None


def _matrix(value, shape: tuple[int, ...], what: str, file: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise VdError(f"{where}: {what} must be {'x'.join(map(str, shape))} finite numbers",
                      file=file)
    return a


def load_rig(path: str | os.PathLike[str], up_axis: str = "Y") -> list[CaptureCamera]:
    """Read a rig file (module doc); P maps the capture's world frame to pixels. VdError naming
    the file and the camera for a missing or malformed field, a repeated or invalid name, a
    camera that is not a finite perspective camera, or a key frame that is not a whole number
    >= 1."""
    from pxr import Sdf, Tf

    from vdusd.json_input import load_json

    file = str(path)
    doc = load_json(path, what="a capture rig JSON")
    cams = doc.get("cameras") if isinstance(doc, dict) else None
    if not isinstance(cams, list) or not cams:
        raise VdError('a rig file must be {"cameras": [{...}, ...]} with at least one camera',
                      file=file)
    up = np.eye(3)[1 if up_axis == "Y" else 2]
    out: list[CaptureCamera] = []
    for i, cam in enumerate(cams):
        where = f"cameras[{i}]"
        if not isinstance(cam, dict):
            raise VdError(f"{where} must be an object", file=file)
        name = cam.get("name", f"Cam{i + 1}")
        if not isinstance(name, str) or not name:
            raise VdError(f"{where}: name must be a non-empty string", file=file)
        name = Tf.MakeValidIdentifier(name)
        if not Sdf.Path.IsValidIdentifier(name) or name in {c.name for c in out}:
            raise VdError(f"{where}: camera name {name!r} is repeated or not a valid prim name",
                          file=file)
        image = cam.get("image")
        try:
            w, h = int(image["width"]), int(image["height"])
        except (TypeError, KeyError, ValueError):
            w = h = 0
        if w <= 0 or h <= 0:
            raise VdError(f"{where}: image must be {{\"width\": W, \"height\": H}} with "
                          "positive whole numbers of pixels", file=file)
        if "K" in cam:
            K = _matrix(cam["K"], (3, 3), "K", file, where)
        elif "focal_px" in cam:
            f = cam["focal_px"]
            if not isinstance(f, (int, float)) or not np.isfinite(f) or f <= 0:
                raise VdError(f"{where}: focal_px {f!r} must be a number of pixels > 0",
                              file=file)
            K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
        else:
            raise VdError(f"{where}: give the intrinsics as K (3x3) or focal_px", file=file)
        try:
            if "R" in cam and "t" in cam:
                R = _matrix(cam["R"], (3, 3), "R", file, where)
                if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
                    raise VdError(f"{where}: R is not a rotation matrix (orthonormal, det +1)",
                                  file=file)
                P = CameraMatrix.from_krt(K, R, _matrix(cam["t"], (3,), "t", file, where))
            elif "center" in cam and "look_at" in cam:
                C = _matrix(cam["center"], (3,), "center", file, where)
                L = _matrix(cam["look_at"], (3,), "look_at", file, where)
                if np.linalg.norm(L - C) < 1e-12:
                    raise VdError(f"{where}: look_at equals center", file=file)
                P = CameraMatrix.look_at(C, L, K, up=up)
            else:
                raise VdError(f"{where}: give the extrinsics as R and t, or center and look_at",
                              file=file)
        except VdError as exc:
            if exc.file:
                raise
            raise VdError(f"{where}: {exc}", file=file) from None
        frame = cam.get("frame")
        if frame is not None and (not isinstance(frame, int) or isinstance(frame, bool)
                                  or frame < 1):
            raise VdError(f"{where}: frame {frame!r} must be a whole number >= 1 (BVH frames "
                          "are counted from 1)", file=file)
        out.append(CaptureCamera(name, P.matrix, (w, h), frame))
    return out


def to_target_frame(P: np.ndarray, scale: float, rotation: np.ndarray) -> np.ndarray:
    """P of a capture-frame camera, re-expressed for the character's skeleton space where
    ``x_t = scale · rotation · x_s`` (the retargeting's similarity): ``P · S⁻¹``."""
    S_inv = np.eye(4)
    S_inv[:3, :3] = rotation.T / scale
    return np.asarray(P, dtype=np.float64) @ S_inv


def ring_cameras(count: int, height: float, distance: float, centre: np.ndarray, *,
                 up_axis: str = "Y", focal_length_mm: float = 35.0,
                 image_size: tuple[int, int] = (1920, 1080), start_deg: float = 0.0,
                 aim: np.ndarray | None = None) -> list[CaptureCamera]:
    """`count` cameras ``Ring1..RingN`` on a horizontal circle of radius `distance` around
    `centre` (skeleton space; its up component is ignored) at `height` above the ground (up
    = 0), evenly spaced from `start_deg` off the front, each looking at `aim` (default
    `centre`); P in the character's skeleton space (module doc)."""
    if count < 1:
        raise VdError(f"--ring {count} must be at least one camera")
    for what, v in (("height", height), ("distance", distance),
                    ("focal length", focal_length_mm)):
        if not np.isfinite(v) or (v <= 0 if what != "height" else False):
            raise VdError(f"ring {what} {v!r} must be a finite number"
                          + (" > 0" if what != "height" else ""))
    u = 1 if up_axis == "Y" else 2
    up = np.eye(3)[u]
    front = np.array([0.0, 0.0, 1.0]) if up_axis == "Y" else np.array([0.0, -1.0, 0.0])
    side = np.cross(up, front)
    target = np.asarray(centre if aim is None else aim, dtype=np.float64)
    base = np.asarray(centre, dtype=np.float64).copy()
    base[u] = 0.0
    w, h = image_size
    f_px = focal_length_mm / 36.0 * w
    out = []
    for i in range(count):
        a = np.radians(start_deg) + 2 * np.pi * i / count
        C = base + distance * (np.cos(a) * front + np.sin(a) * side) + height * up
        if np.linalg.norm(target - C) < 1e-9:
            raise VdError("a ring camera sits on the point it looks at (give a distance > 0)")
        P = CameraMatrix.look_at(C, target, focal_px=f_px, image_size=(w, h), up=up)
        out.append(CaptureCamera(f"Ring{i + 1}", P.matrix, (int(w), int(h))))
    return out
