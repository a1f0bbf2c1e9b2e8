"""The 2D↔3D correspondence file of ``vdusd recover-camera`` (JSON), see docs/camera-recovery.md.

::

    {"image": {"path": "sketch.png", "width": 1920, "height": 1080},
     "points": [{"name": "hips", "world": [0.0, 1.0, 0.0], "pixel": [960.0, 540.0]},
                {"joint": "Hips/Spine/Head", "pixel": [955.0, 210.5]},
                {"vertex": 1234, "pixel": [1010.0, 700.0]}]}

Each point gives its 3D position in exactly one way:

* ``world``: [x, y, z] in the view space frame (the character's frame);
* ``joint``: a joint path of a UsdSkel Skeleton of ``--stage``, resolved in the skeleton's rest
  pose (``restTransforms`` composed by UsdSkel.SkeletonQuery, at rest) and carried through the
  skeleton prim's world transform into the view space frame; a unique suffix of a joint path
  (``"Spine/Head"``, ``"Head"``) is accepted;
* ``vertex``: an index into the points of a Mesh of ``--stage`` (its authored ``points`` at the
  default time), carried into the view space frame the same way.

``pixel`` is [x, y] with the origin at the top-left corner of the image, y down. Optional
top-level keys: ``skeleton`` and ``mesh`` (prim paths, when the stage has more than one), and
``image.pixels_per_unit`` (the fixed scale the orthographic model needs). ``image.path`` is
optional; relative paths are relative to the JSON file; when given, the image is opened with
OpenImageIO and its size must equal width × height.

The view space frame is the world transform of the view space prim in ``--stage`` (or of its
nearest existing ancestor, e.g. ``/Character`` for ``/Character/ViewSpace``; the world when
none exists).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vdusd.errors import VdError
from vdusd.json_input import load_json

KINDS = ("world", "joint", "vertex")


@dataclass
class Correspondences:
    """Loaded correspondences.

    file:             the JSON file.
    image_size:       (width, height) in pixels.
    image_path:       image path as written in the file (None when absent).
    image_file:       that path resolved against the file's folder (None when absent).
    pixels_per_unit:  image.pixels_per_unit or None.
    names:            one name per point (its ``name``, else the joint path, ``vertex <i>`` or
                      ``point <i>``).
    kinds:            "world" | "joint" | "vertex" per point.
    points3d:         (n, 3) float64, view space frame.
    pixels:           (n, 2) float64.
    skeleton_path, mesh_path: prims used to resolve joints / vertices (None when unused).
    """

    file: str
    image_size: tuple[int, int]
    image_path: str | None
    image_file: str | None
    pixels_per_unit: float | None
    names: list[str]
    kinds: list[str]
    points3d: np.ndarray
    pixels: np.ndarray
    skeleton_path: str | None = None
    mesh_path: str | None = None
    warnings: list[str] = field(default_factory=list)


def _err(file: str, pointer: str, message: str) -> VdError:
    return VdError(f"{pointer}: {message}", file=file)


def _number(value, file: str, pointer: str, what: str = "a finite number") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(float(value)):
        raise _err(file, pointer, f"got {json.dumps(value)}, expected {what}")
    return float(value)


def _vector(value, n: int, file: str, pointer: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise _err(file, pointer, f"got {json.dumps(value)}, expected a list of {n} numbers")
    return np.array([_number(v, file, f"{pointer}/{i}") for i, v in enumerate(value)])


def _positive_int(value, file: str, pointer: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise _err(file, pointer, f"got {json.dumps(value)}, expected a positive integer")
    return int(value)


def read_image_size(path: str, *, file: str, pointer: str) -> tuple[int, int]:
    """(width, height) of an image file read with OpenImageIO (any format it reads)."""
    import OpenImageIO as oiio  # noqa: N813

    if os.path.isdir(path):
        raise _err(file, pointer, f"image {path} is a folder, expected an image file")
    if not os.path.isfile(path):
        raise _err(file, pointer, f"image {path} does not exist")
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise _err(file, pointer, f"OpenImageIO cannot read the image {path}: "
                   f"{oiio.geterror().strip() or 'unknown format'}")
    try:
        spec = inp.spec()
        return int(spec.width), int(spec.height)
    finally:
        inp.close()


class _StageResolver:
    """Resolve joint and vertex points of a stage into the view space frame (lazily)."""

    def __init__(self, stage, file: str, view_space_path: str, skeleton: str | None,
                 mesh: str | None) -> None:
        self.stage = stage
        self.file = file
        self.view_space_path = view_space_path
        self.skeleton_req = skeleton
        self.mesh_req = mesh
        self._frame_inv: np.ndarray | None = None
        self._joints: tuple[list[str], np.ndarray] | None = None
        self._mesh_points: np.ndarray | None = None
        self.skeleton_path: str | None = None
        self.mesh_path: str | None = None

    def _where(self) -> str:
        return f"{self.file} (stage {self.stage.GetRootLayer().identifier})"

    def frame_inverse(self) -> np.ndarray:
        """Inverse of the view space frame's world transform (row-vector 4×4)."""
        if self._frame_inv is None:
            from pxr import Sdf, Usd, UsdGeom

            path = Sdf.Path(self.view_space_path)
            F = np.eye(4)
            while path != Sdf.Path.absoluteRootPath and not path.isEmpty:
                prim = self.stage.GetPrimAtPath(path)
                if prim:
                    if prim.IsA(UsdGeom.Xformable):
                        F = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(
                            Usd.TimeCode.Default()), dtype=np.float64)
                    elif prim.GetParent():
                        F = np.array(UsdGeom.Imageable(prim).ComputeParentToWorldTransform(
                            Usd.TimeCode.Default()), dtype=np.float64)
                    break
                path = path.GetParentPath()
            self._frame_inv = np.linalg.inv(F)
        return self._frame_inv

    def _to_frame(self, prim, local: np.ndarray) -> np.ndarray:
        from pxr import Usd, UsdGeom

        L = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(
            Usd.TimeCode.Default()), dtype=np.float64)
        M = L @ self.frame_inverse()
        return local @ M[:3, :3] + M[3, :3]

    def _find(self, type_name: str, requested: str | None, key: str):
        """The Skeleton / Mesh prim resolving joint / vertex points: the one named by the
        top-level `key` ("skeleton" / "mesh"), else (Mesh) the view space's vd:target, else the
        stage's only one."""
        from pxr import Sdf, Usd, UsdGeom, UsdSkel

        schema = UsdSkel.Skeleton if type_name == "Skeleton" else UsdGeom.Mesh
        if requested is not None:
            prim = self.stage.GetPrimAtPath(Sdf.Path(requested))
            if not prim or not prim.IsA(schema):
                raise VdError(f"/{key}: {requested} is not a {type_name} prim of the stage",
                              file=self._where())
            return prim
        if type_name == "Mesh":
            from vdusd.eval.query import resolve_targets

            vs = self.stage.GetPrimAtPath(Sdf.Path(self.view_space_path))
            targets = resolve_targets(vs).targets if vs and vs.IsA("VdViewSpace") else ()
            if targets:
                return targets[0].prim
        found = [p for p in Usd.PrimRange(self.stage.GetPseudoRoot()) if p.IsA(schema)]
        if not found:
            kind = "joint" if type_name == "Skeleton" else "vertex"
            raise VdError(f"the stage has no {type_name} prim to resolve '{kind}' points",
                          file=self._where())
        if len(found) > 1:
            names = ", ".join(str(p.GetPath()) for p in found[:5])
            raise VdError(f"the stage has {len(found)} {type_name} prims ({names}); name one "
                          f"with the top-level \"{key}\" key", file=self._where())
        return found[0]

    def joints(self) -> tuple[list[str], np.ndarray]:
        if self._joints is None:
            from pxr import Usd, UsdSkel

            prim = self._find("Skeleton", self.skeleton_req, "skeleton")
            self.skeleton_path = str(prim.GetPath())
            query = UsdSkel.Cache().GetSkelQuery(UsdSkel.Skeleton(prim))
            order = [str(j) for j in query.GetJointOrder()] if query else []
            xf = query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True) if query else []
            if not order or len(xf) != len(order):
                raise VdError("the Skeleton has no valid rest pose (joints and "
                              "restTransforms of equal length expected)",
                              file=self._where(), prim=self.skeleton_path)
            local = np.array([np.array(m, dtype=np.float64)[3, :3] for m in xf])
            self._joints = (order, self._to_frame(prim, local))
        return self._joints

    def joint(self, name: str, pointer: str) -> np.ndarray:
        order, pos = self.joints()
        if name in order:
            return pos[order.index(name)]
        matches = [i for i, j in enumerate(order) if j.endswith("/" + name)]
        if len(matches) == 1:
            return pos[matches[0]]
        if matches:
            raise VdError(f"{pointer}: joint {name!r} is ambiguous in {self.skeleton_path} "
                          f"({', '.join(order[i] for i in matches[:4])})", file=self.file)
        raise VdError(f"{pointer}: no joint {name!r} in {self.skeleton_path} (joints: "
                      f"{', '.join(order[:6])}{', ...' if len(order) > 6 else ''})",
                      file=self.file)

    def vertex(self, index, pointer: str) -> np.ndarray:
        if self._mesh_points is None:
            from pxr import UsdGeom

            prim = self._find("Mesh", self.mesh_req, "mesh")
            self.mesh_path = str(prim.GetPath())
            pts = UsdGeom.Mesh(prim).GetPointsAttr().Get()
            if pts is None or len(pts) == 0:
                raise VdError("the Mesh has no points", file=self._where(), prim=self.mesh_path)
            self._mesh_points = self._to_frame(prim, np.array(pts, dtype=np.float64))
        n = len(self._mesh_points)
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n:
            raise VdError(f"{pointer}: got {json.dumps(index)}, expected a vertex index in "
                          f"[0, {n}) of {self.mesh_path}", file=self.file)
        return self._mesh_points[index]


def load_correspondences(path: str | os.PathLike[str], *, stage=None,
                         view_space_path: str = "/Character/ViewSpace") -> Correspondences:
    """Read and validate a correspondence file; resolve joints and vertices in ``stage``
    (a Usd.Stage, needed only when the file has such points). VdError (file, JSON pointer,
    value, expectation) on any problem."""
    file = str(path)
    doc = load_json(file, what="a correspondence file",
                    missing="correspondence file does not exist")
    if not isinstance(doc, dict):
        raise _err(file, "", "expected a JSON object with \"image\" and \"points\"")
    unknown = set(doc) - {"image", "points", "skeleton", "mesh"}
    if unknown:
        raise _err(file, f"/{sorted(unknown)[0]}", "unknown key; expected image, points, "
                   "skeleton, mesh")
    image = doc.get("image")
    if not isinstance(image, dict):
        raise _err(file, "/image", f"got {json.dumps(image)}, expected an object with width "
                   "and height")
    unknown = set(image) - {"path", "width", "height", "pixels_per_unit"}
    if unknown:
        raise _err(file, f"/image/{sorted(unknown)[0]}", "unknown key; expected path, width, "
                   "height, pixels_per_unit")
    if "width" not in image or "height" not in image:
        raise _err(file, "/image", "width and height (pixels) are required")
    W = _positive_int(image["width"], file, "/image/width")
    H = _positive_int(image["height"], file, "/image/height")
    ppu = None
    if "pixels_per_unit" in image:
        ppu = _number(image["pixels_per_unit"], file, "/image/pixels_per_unit",
                      "a positive number")
        if ppu <= 0:
            raise _err(file, "/image/pixels_per_unit", f"got {ppu}, expected a positive number")
    image_path = image.get("path")
    image_file = None
    if image_path is not None:
        if not isinstance(image_path, str) or not image_path:
            raise _err(file, "/image/path", f"got {json.dumps(image_path)}, expected a file "
                       "path string")
        image_file = str((Path(file).parent / image_path).absolute())
        w, h = read_image_size(image_file, file=file, pointer="/image/path")
        if (w, h) != (W, H):
            raise _err(file, "/image", f"the image {image_path} is {w}x{h} pixels but the "
                       f"file says {W}x{H}")
    for key in ("skeleton", "mesh"):
        if key in doc and (not isinstance(doc[key], str) or not doc[key].startswith("/")):
            raise _err(file, f"/{key}", f"got {json.dumps(doc[key])}, expected an absolute "
                       "prim path")
    points = doc.get("points")
    if not isinstance(points, list) or not points:
        raise _err(file, "/points", f"got {json.dumps(points)[:60]}, expected a non-empty list "
                   "of points")
    resolver = None
    if stage is not None:
        resolver = _StageResolver(stage, file, view_space_path, doc.get("skeleton"),
                                  doc.get("mesh"))
    names: list[str] = []
    kinds: list[str] = []
    X = np.zeros((len(points), 3))
    x = np.zeros((len(points), 2))
    for i, p in enumerate(points):
        ptr = f"/points/{i}"
        if not isinstance(p, dict):
            raise _err(file, ptr, f"got {json.dumps(p)}, expected an object")
        unknown = set(p) - {"name", "pixel", *KINDS}
        if unknown:
            raise _err(file, f"{ptr}/{sorted(unknown)[0]}", "unknown key; expected name, pixel "
                       "and one of world, joint, vertex")
        given = [k for k in KINDS if k in p]
        if len(given) != 1:
            raise _err(file, ptr, f"has {', '.join(given) or 'none'} of world/joint/vertex; "
                       "expected exactly one")
        kind = given[0]
        if "pixel" not in p:
            raise _err(file, ptr, "pixel [x, y] is missing")
        px = _vector(p["pixel"], 2, file, f"{ptr}/pixel")
        if not (0.0 <= px[0] <= W and 0.0 <= px[1] <= H):
            raise _err(file, f"{ptr}/pixel", f"{px.tolist()} lies outside the {W}x{H} image "
                       "(origin top-left, y down)")
        name = p.get("name")
        if name is not None and not isinstance(name, str):
            raise _err(file, f"{ptr}/name", f"got {json.dumps(name)}, expected a string")
        if kind == "world":
            X[i] = _vector(p["world"], 3, file, f"{ptr}/world")
            default = f"point {i}"
        else:
            if resolver is None:
                raise _err(file, f"{ptr}/{kind}", f"a '{kind}' point needs the character "
                           "stage (--stage CHARACTER.usda)")
            if kind == "joint":
                if not isinstance(p["joint"], str) or not p["joint"]:
                    raise _err(file, f"{ptr}/joint", f"got {json.dumps(p['joint'])}, expected "
                               "a joint path string")
                X[i] = resolver.joint(p["joint"], f"{ptr}/joint")
                default = p["joint"]
            else:
                X[i] = resolver.vertex(p["vertex"], f"{ptr}/vertex")
                default = f"vertex {p['vertex']}"
        x[i] = px
        names.append(name or default)
        kinds.append(kind)
    return Correspondences(
        file=file, image_size=(W, H), image_path=image_path, image_file=image_file,
        pixels_per_unit=ppu, names=names, kinds=kinds, points3d=X, pixels=x,
        skeleton_path=resolver.skeleton_path if resolver else None,
        mesh_path=resolver.mesh_path if resolver else None)
