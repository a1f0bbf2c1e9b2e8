"""The view-dependent mesh deformation algorithm (book §3.5.4, Algorithm 3.2, eq. 3.11).

Input: the posed mesh of a key pose, its control lattice (the barycentric embedding of the mesh
points, :mod:`vdusd.authoring.deform.lattice`), the key camera P (3×4, pixels) and *input points*:
mesh point indices paired with 2D points of the sketch. Then, repeated until the deformation
is achieved:

1. each sketch point is back-projected through P as a ray (eq. 3.7);
2. the point of the ray nearest to its mesh point's current position is its *target*
   (eq. 3.8, :func:`vdusd.camera.rays.nearest_point_on_ray`);
3. DFFD (:mod:`vdusd.authoring.deform.dffd`) moves the input points to their targets: the
   minimal-norm
   least-squares lattice displacement ΔS, and every mesh point follows through its barycentric
   coordinates. Clamped points are input points whose target is their own position.

With a radius r_max the effect is localised by the radial decay of eq. 3.11: a mesh point
moves by ``w · (B ΔS)`` with ``w`` the largest decay weight over the moved input points (1 at
a moved point, 0 beyond r_max from all of them), so points outside every radius stay put.
Distances are measured at the positions before the first round (the input points' original
positions), in every round: measured at the moved positions, the decay's support would creep
outwards round after round.

Frames and units: mesh points, targets, ΔS and r_max are in the frame P maps from (normally
the mesh's local frame, see :func:`key_camera_matrix`), in its units; pixels have their origin
at the top-left of the image, x right, y down.

Points file format (mesh point index <-> sketch pixel pairs, clamps, image size, radius):
see :mod:`vdusd.authoring.deform.pairs`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.deform.dffd import DffdSolution, apply_dffd, radial_decay_weights, solve_dffd
from vdusd.authoring.deform.lattice import Lattice, lattice_for_mesh, read_lattice, write_lattice
from vdusd.authoring.deform.pairs import (
    PointPairs,
    merge_pairs,
    read_points_file,
    write_points_file,
)
from vdusd.authoring.deform.silhouette import (
    mesh_silhouette,
    outline_distance,
    propose_pairs,
    sketch_outline,
)
from vdusd.authoring.posing.skeleton import read_skeleton, read_skin_binding
from vdusd.camera import CameraMatrix
from vdusd.camera.matrix import project
from vdusd.camera.rays import nearest_point_on_ray
from vdusd.errors import VdError
from vdusd.eval.normals import follow_pose
from vdusd.eval.query import KeyViewQuery, resolve_targets
from vdusd.eval.query import key_camera_matrix as key_view_camera_matrix
from vdusd.layer_metadata import copy_stage_metadata
from vdusd.mesh_topology import fan_triangulate
from vdusd.schema import KeyView
from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET as _DEFAULT_VARIANT_SET
from vdusd.schema.pose_variants import (
    REST_VARIANT,
    base_points,
    pose_variant_names,
    pose_variant_set,
    read_base_normals,
    read_pose_variants,
    read_variant_values,
    write_pose_variant,
)

__all__ = [
    "DeformResult",
    "KeyPoseDeformation",
    "PointPairs",
    "deform_key_pose",
    "find_mesh",
    "key_camera_matrix",
    "merge_pairs",
    "mesh_lattice",
    "read_points_file",
    "reprojection_rms",
    "rest_points",
    "view_dependent_deform",
    "write_key_pose_deformation",
    "write_points_file",
]


# ----------------------------------------------------------------------------------------------
# Algorithm 3.2
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DeformResult:
    """Result of :func:`view_dependent_deform`.

    points: (N, 3) float64 deformed mesh points. targets: (m, 3) target points of the last
    iteration (on the sketch points' rays). delta_s: (V, 3) total lattice displacement.
    weights: (N,) radial decay weights of the last iteration (None without a radius).
    rms_before_px / rms_after_px: RMS distance (pixels) between the projected input points
    and their sketch points before and after. iterations: iterations run. solution: the last
    DFFD solve."""

    points: np.ndarray
    targets: np.ndarray
    delta_s: np.ndarray
    weights: np.ndarray | None
    rms_before_px: float
    rms_after_px: float
    iterations: int
    solution: DffdSolution

    def moved_points(self, original: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Indices of mesh points that moved by more than `tol` from `original` (N, 3)."""
        d = np.linalg.norm(self.points - np.asarray(original, dtype=np.float64), axis=1)
        return np.flatnonzero(d > tol)


def reprojection_rms(P: np.ndarray, points: np.ndarray, pixels: np.ndarray) -> float:
    """RMS pixel distance between the projections of points (m, 3) through P and pixels
    (m, 2); 0 for no points."""
    if len(points) == 0:
        return 0.0
    d = project(P, points) - np.asarray(pixels, dtype=np.float64)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def view_dependent_deform(
    points: np.ndarray,
    lattice: Lattice | sp.spmatrix,
    P: np.ndarray,
    pairs: PointPairs,
    *,
    radius: float | None = None,
    method: str = "auto",
    iterations: int = 1,
    tolerance_px: float = 1e-3,
    clamp_weight: float = 1e6,
    damping: float = 0.0,
    decay_origin: np.ndarray | None = None,
) -> DeformResult:
    """Algorithm 3.2 on the posed mesh `points` (N, 3) in P's frame.

    lattice: the mesh's :class:`Lattice` (only its embedding is used, so the rest-pose
    embedding serves any pose) or directly the (N, V) blending matrix B. P: the key camera
    (3×4). pairs: input points (mesh indices ↔ sketch pixels) and clamps. radius: r_max of
    eq. 3.11 (None: no decay; defaults to ``pairs.radius``). method: DFFD solver. iterations:
    how many times steps 1–3 are repeated at most (stops early below `tolerance_px` RMS).
    clamp_weight: least-squares weight of clamp rows relative to moves. When all constraints
    can be met it does not matter; when they cannot (more input points in a cell than its four
    vertices can satisfy), the default 1e6 makes clamps practically hard constraints (they
    move by about 1e-6 of the conflict) and the moves give way; 1 treats both alike.
    damping: λ of damped least squares in the DFFD solve
    (:func:`vdusd.authoring.deform.dffd.solve_dffd`; 0 = plain pseudoinverse).
    decay_origin: (N, 3) positions at which the radial decay is measured — its centres (the
    moved input points) and every point's distance to them — in every iteration (default:
    `points`, the positions before the first iteration). Measuring at fixed positions and not
    at the moved ones of the previous iteration means that a point farther than r_max from
    every input point never moves, however many iterations run; an outer loop that calls this
    once per round passes the positions before its first round."""
    q0 = np.asarray(points, dtype=np.float64)
    if q0.ndim != 2 or q0.shape[1] != 3 or not np.all(np.isfinite(q0)):
        raise VdError(f"mesh points have shape {q0.shape}, expected finite (N, 3)")
    n = len(q0)
    origin = q0 if decay_origin is None else np.asarray(decay_origin, dtype=np.float64)
    if origin.shape != q0.shape or not np.all(np.isfinite(origin)):
        raise VdError(f"radial decay origin has shape {origin.shape}, expected finite "
                      f"{q0.shape}")
    B_all = lattice.barycentric_matrix() if isinstance(lattice, Lattice) else sp.csr_matrix(
        lattice)
    if B_all.shape[0] != n:
        raise VdError(f"the lattice embeds {B_all.shape[0]} points, the mesh has {n}")
    pairs.check(n)
    if len(pairs) == 0:
        raise VdError("no input points to move (expected at least one pair)")
    if iterations < 1:
        raise VdError(f"iterations is {iterations}, expected >= 1")
    r = pairs.radius if radius is None else radius
    P = np.asarray(P, dtype=np.float64)
    rows = np.concatenate([pairs.indices, pairs.clamp])
    m = len(pairs)
    B_in = sp.csr_matrix(B_all[rows])
    row_w = np.concatenate([np.ones(m), np.full(len(pairs.clamp), float(clamp_weight))])
    q = q0.copy()
    rms_before = reprojection_rms(P, q[pairs.indices], pairs.pixels)
    total_ds = np.zeros((B_all.shape[1], 3))
    weights = None
    targets = q[pairs.indices].copy()
    solution = None
    done = 0
    for _ in range(iterations):
        current = q[pairs.indices]
        targets = nearest_point_on_ray(P, pairs.pixels, current)  # steps 1-2 (eq. 3.7-3.8)
        dq = np.zeros((len(rows), 3))
        dq[:m] = targets - current
        # clamps: target = original position (so earlier iterations' drift is undone too)
        dq[m:] = q0[pairs.clamp] - q[pairs.clamp]
        solution = solve_dffd(B_in, dq, row_weights=row_w, method=method, damping=damping)  # step 3
        if r is not None:
            # eq. 3.11 at the original positions: centres and distances do not drift
            moved = np.linalg.norm(dq[:m], axis=1) > 0
            weights = radial_decay_weights(origin, origin[pairs.indices[moved]], r)
            weights[rows] = 1.0
        q = apply_dffd(q, B_all, solution.delta_s, weights)
        total_ds += solution.delta_s
        done += 1
        if reprojection_rms(P, q[pairs.indices], pairs.pixels) < tolerance_px:
            break
    rms_after = reprojection_rms(P, q[pairs.indices], pairs.pixels)
    assert solution is not None
    return DeformResult(q, targets, total_ds, weights, rms_before, rms_after, done, solution)


# ----------------------------------------------------------------------------------------------
# USD helpers
# ----------------------------------------------------------------------------------------------


def key_camera_matrix(
    stage: Usd.Stage,
    camera_path: str | Sdf.Path,
    frame_xform: np.ndarray | None = None,
    image_size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, tuple[int, int]]:
    """(P, (W, H)): the 3×4 camera matrix of a key camera mapping points of the frame whose
    row-vector local-to-world transform is `frame_xform` (e.g. the mesh's) to pixels.

    `camera_path` names a UsdGeomCamera (then `image_size` is required) or a VdKeyView: its
    ``vd:cameraMatrix`` (in its view space's frame) and ``vd:imageSize`` when authored, else
    its ``vd:camera`` target (the precedence of :func:`vdusd.eval.query.key_camera_matrix`). A
    given `image_size` that differs from a key view's ``vd:imageSize`` is an error (P is only
    valid for its own image)."""
    file = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
    prim = stage.GetPrimAtPath(Sdf.Path(str(camera_path)))
    if not prim or not prim.IsValid():
        raise VdError("no camera prim here (expected a Camera or VdKeyView)", file=file,
                      prim=str(camera_path))
    F = np.eye(4) if frame_xform is None else np.asarray(frame_xform, dtype=np.float64)
    if prim.IsA(UsdGeom.Camera):
        if image_size is None:
            raise VdError("the image size of the key camera is unknown (give --image-size "
                          "WxH, an image_size in the points file or a sketch image)",
                          file=file, prim=str(camera_path))
        return CameraMatrix.from_usd(prim, image_size=image_size, frame_xform=F).matrix, \
            image_size
    if not prim.IsA("VdKeyView"):
        raise VdError(f"prim is a {prim.GetTypeName() or 'typeless prim'}, expected a Camera "
                      "or VdKeyView", file=file, prim=str(camera_path))
    return key_view_camera_matrix(KeyViewQuery(prim), F, image_size)


# ----------------------------------------------------------------------------------------------
# Deforming a key pose of a character stage
# ----------------------------------------------------------------------------------------------

#: Name of the pose variant set when the mesh has no VdViewDependentAPI (the one constant).
DEFAULT_VARIANT_SET = _DEFAULT_VARIANT_SET
_NO_VARIANT = "__vdusd_no_variant__"


def _stage_file(stage: Usd.Stage) -> str:
    layer = stage.GetRootLayer()
    return layer.realPath or layer.identifier


def find_mesh(stage: Usd.Stage, mesh_path: str | None = None,
              camera_path: str | None = None) -> Usd.Prim:
    """The Mesh to deform: `mesh_path` when given; else the ``vd:target`` of the view space
    owning the key view `camera_path`; else the only Mesh of the stage with a pose variant set,
    else the only Mesh. Raises VdError when none or several qualify."""
    file = _stage_file(stage)
    if mesh_path is not None:
        prim = stage.GetPrimAtPath(Sdf.Path(str(mesh_path))) if Sdf.Path.IsValidPathString(
            str(mesh_path)) else Usd.Prim()
        if not prim or not prim.IsA(UsdGeom.Mesh):
            got = prim.GetTypeName() if prim else "no prim"
            raise VdError(f"expected a Mesh, found {got or 'an untyped prim'}", file=file,
                          prim=str(mesh_path))
        return prim
    if camera_path is not None and Sdf.Path.IsValidPathString(str(camera_path)):
        kv = stage.GetPrimAtPath(Sdf.Path(str(camera_path)))
        vs = kv.GetParent() if kv and kv.IsA("VdKeyView") else None
        found = resolve_targets(vs).targets if vs and vs.IsA("VdViewSpace") else ()
        if len(found) == 1:
            return found[0].prim
        if len(found) > 1:
            raise VdError(f"the view space drives {len(found)} meshes "
                          f"({', '.join(str(t.path) for t in found[:4])}); name one with "
                          "--mesh", file=file, prim=str(vs.GetPath()))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    posed = [p for p in meshes if p.GetVariantSets().HasVariantSet(_variant_set_of(p))]
    for group in (posed, meshes):
        if len(group) == 1:
            return group[0]
        if len(group) > 1:
            raise VdError(f"the stage has {len(group)} meshes "
                          f"({', '.join(str(p.GetPath()) for p in group[:4])}...); "
                          "name one with --mesh", file=file)
    raise VdError("the stage has no Mesh to deform", file=file)


_variant_set_of = pose_variant_set


def _points_with_selection(prim: Usd.Prim, variant_set: str, selection: str | None
                           ) -> np.ndarray | None:
    """Composed points of `prim` with `variant_set` switched to `selection` in the session
    layer (restored afterwards); None when there are no points."""
    stage = prim.GetStage()
    vsets = prim.GetVariantSets()
    has = vsets.HasVariantSet(variant_set)
    if has and selection is not None:
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            vsets.GetVariantSet(variant_set).SetVariantSelection(selection)
    try:
        pts = UsdGeom.Mesh(prim).GetPointsAttr().Get()
        return None if pts is None or len(pts) == 0 else np.array(pts, dtype=np.float64)
    finally:
        if has and selection is not None:
            with Usd.EditContext(stage, stage.GetSessionLayer()):
                vsets.GetVariantSet(variant_set).ClearVariantSelection()


def rest_points(prim: Usd.Prim, variant_set: str) -> np.ndarray:
    """The mesh's rest (bind) points (N, 3) float64 in its local frame: its points authored
    outside the pose variant set `variant_set`, else those of its ``rest`` variant, else the
    composed points — whatever variant is selected (the base points `vdusd pose` skins,
    :func:`vdusd.schema.pose_variants.base_points`)."""
    pts = base_points(prim, variant_set)
    if pts.ndim != 2 or pts.shape[0] == 0:
        raise VdError("mesh has no points", file=_stage_file(prim.GetStage()),
                      prim=str(prim.GetPath()))
    return pts


def mesh_lattice(prim: Usd.Prim, rest: np.ndarray, triangles: np.ndarray, *,
                 target_cells: int = 3000) -> tuple[Lattice, bool]:
    """(lattice, built): the mesh's stored lattice (:func:`read_lattice`), or one built from
    its rest points and, when the mesh is UsdSkel-bound, its skeleton and skin weights."""
    stage = prim.GetStage()
    lat = read_lattice(stage, prim.GetPath(), variant_set=_variant_set_of(prim))
    if lat is not None:
        if lat.num_points != len(rest):
            raise VdError(f"the stored lattice embeds {lat.num_points} points, the mesh has "
                          f"{len(rest)}", file=_stage_file(stage), prim=str(prim.GetPath()))
        return lat, False
    skeleton = binding = None
    if UsdSkel.BindingAPI(prim).GetInheritedSkeleton():
        binding = read_skin_binding(stage, prim.GetPath())
        skeleton = read_skeleton(stage, binding.skeleton_path)
    return lattice_for_mesh(rest, triangles, skeleton, binding, target_cells=target_cells), True


@dataclass
class KeyPoseDeformation:
    """What :func:`deform_key_pose` computed (all positions in the mesh's local frame).

    points_before/points_after: (N, 3) key pose before and after. pairs: the input points of
    the last round. silhouette_px: mean mesh silhouette ↔ sketch outline distance (pixels)
    before and after, with a sketch. normals: recomputed normals when the mesh has normals."""

    mesh_path: str
    variant_set: str
    variant: str
    created_variant: bool
    lattice: Lattice
    lattice_built: bool
    P: np.ndarray
    image_size: tuple[int, int]
    points_before: np.ndarray
    points_after: np.ndarray
    pairs: PointPairs
    rms_before_px: float
    rms_after_px: float
    rounds: int
    normals: np.ndarray | None = None
    silhouette_px: tuple[float, float] | None = None
    warnings: list[str] = field(default_factory=list)

    def moved_points(self, tol: float = 1e-7) -> int:
        """Number of mesh points that moved by more than `tol` (mesh units)."""
        d = np.linalg.norm(self.points_after - self.points_before, axis=1)
        return int(np.count_nonzero(d > tol))


def _as_prim(obj) -> Usd.Prim:
    """The Usd.Prim of a prim or a schema object (UsdGeom.Camera, vdusd.schema.KeyView, ...)."""
    return obj if isinstance(obj, Usd.Prim) else obj.GetPrim()


def deform_key_pose(
    camera: Usd.Prim | UsdGeom.Camera | KeyView | Usd.Stage,
    variant: str,
    *legacy: str,
    pairs: PointPairs | None = None,
    mesh: Usd.Prim | UsdGeom.Mesh | str | None = None,
    mesh_path: str | None = None,
    image_size: tuple[int, int] | None = None,
    radius: float | None = None,
    sketch: str | os.PathLike[str] | None = None,
    iterations: int | None = None,
    damping: float = 0.05,
    method: str = "auto",
    target_cells: int = 3000,
    max_pairs: int = 200,
    clamp_weight: float = 1e6,
    pairs_file: str | None = None,
) -> KeyPoseDeformation:
    """Algorithm 3.2 on key pose `variant` of a character, seen through the key camera
    `camera` (a UsdGeomCamera or VdKeyView prim, or its schema object): the pose's points (the
    rest points when the variant does not exist yet), the mesh's lattice (stored or built), the
    input points `pairs` and/or pairs proposed from the `sketch` image's outline (re-proposed
    from the new silhouette in every round; manual pairs and clamps win). `mesh`: the Mesh to
    deform (default: the ``vd:target`` of the key view's view space, else the stage's only
    posed mesh, else its only mesh; see :func:`find_mesh`). `iterations`: rounds of
    Algorithm 3.2 (default 5; without a sketch they stop once the input points are within
    1e-3 px of their sketch points, which with damping takes 2–4 rounds). `image_size`, when
    given, must equal the points file's ``image_size`` (and the sketch's and key view's sizes)
    when those are known; the variant may not be ``rest`` (the base pose). Nothing is written;
    see :func:`write_key_pose_deformation`.

    The older form ``deform_key_pose(stage, camera_path, variant, ..., mesh_path=...)`` (paths
    as strings) is accepted too."""
    if isinstance(camera, Usd.Stage):
        if len(legacy) != 1:
            raise TypeError("deform_key_pose(stage, camera_path, variant, ...) takes the variant "
                            "as its third argument")
        stage, camera_path, variant = camera, str(variant), legacy[0]
    else:
        if legacy:
            raise TypeError("deform_key_pose(camera, variant, ...) takes two positional "
                            "arguments")
        cam_prim = _as_prim(camera)
        if not cam_prim or not cam_prim.IsValid():
            raise VdError("the key camera prim is not valid (expected a Camera or VdKeyView)")
        stage, camera_path = cam_prim.GetStage(), str(cam_prim.GetPath())
    if mesh is not None and not isinstance(mesh, str):
        mesh_prim = _as_prim(mesh)
        if not mesh_prim or not mesh_prim.IsValid():
            raise VdError("the mesh prim is not valid (expected a Mesh)", file=_stage_file(stage))
        mesh_path = str(mesh_prim.GetPath())
    elif mesh is not None:
        mesh_path = mesh
    file = _stage_file(stage)
    prim = find_mesh(stage, mesh_path, camera_path)
    mp = str(prim.GetPath())
    vset = _variant_set_of(prim)
    if not Sdf.Path.IsValidIdentifier(variant):
        raise VdError(f"pose variant name {variant!r} is not a valid identifier", file=file,
                      prim=mp)
    if variant == REST_VARIANT:
        raise VdError(f"pose variant name {variant!r} is reserved for the base pose", file=file,
                      prim=mp)
    if (image_size is not None and pairs is not None and pairs.image_size is not None
            and tuple(image_size) != tuple(pairs.image_size)):
        raise VdError(f"image size {image_size[0]}x{image_size[1]} differs from the points "
                      f"file's image_size {pairs.image_size[0]}x{pairs.image_size[1]}",
                      file=pairs_file)
    geom = UsdGeom.Mesh(prim)
    counts = geom.GetFaceVertexCountsAttr().Get()
    indices = geom.GetFaceVertexIndicesAttr().Get()
    if not counts or not indices:
        raise VdError("mesh has no faces", file=file, prim=mp)
    triangles = fan_triangulate(np.array(counts), np.array(indices))[0]
    rest = rest_points(prim, vset)
    if triangles.size and triangles.max() >= len(rest):
        raise VdError(f"face vertex index {int(triangles.max())} is not one of the "
                      f"{len(rest)} points", file=file, prim=mp)
    created = variant not in pose_variant_names(prim, vset)
    warnings = []
    if _points_with_selection(prim, vset, _NO_VARIANT) is not None:
        warnings.append(f"{mp} has points outside its {vset!r} variants: that opinion is "
                        "stronger than every variant (LIVRPS) and hides the pose variants; "
                        "move the base points into a 'rest' variant "
                        "(vdusd.schema.pose_variants.make_rest_variant)")
    q0 = rest.copy() if created else read_pose_variants(prim, [variant], vset)[1][0].astype(
        np.float64)

    outline = None
    if sketch is not None:
        outline, sketch_size = sketch_outline(sketch)
        if image_size is not None and tuple(image_size) != sketch_size:
            raise VdError(f"the sketch is {sketch_size[0]}x{sketch_size[1]} pixels, the image "
                          f"size is {image_size[0]}x{image_size[1]}", file=str(sketch))
    size = image_size or (pairs.image_size if pairs is not None else None) or (
        sketch_size if sketch is not None else None)
    frame = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(
        Usd.TimeCode.Default()), dtype=np.float64).reshape(4, 4)
    P, size = key_camera_matrix(stage, camera_path, frame, size)
    if sketch is not None and tuple(size) != sketch_size:
        raise VdError(f"the sketch is {sketch_size[0]}x{sketch_size[1]} pixels, the key "
                      f"camera's image is {size[0]}x{size[1]}", file=str(sketch))
    if pairs is not None:
        pairs.check(len(q0), file=pairs_file)
    if pairs is None and sketch is None:
        raise VdError("no input points (expected a points file or a sketch to propose them)")
    lattice, built = mesh_lattice(prim, rest, triangles, target_cells=target_cells)
    B_all = lattice.barycentric_matrix()
    r = radius if radius is not None else (pairs.radius if pairs is not None else None)
    rounds = iterations if iterations is not None else 5
    if rounds < 1:
        raise VdError(f"iterations is {rounds}, expected >= 1")
    q = q0.copy()
    sil_before = None
    used = pairs
    if outline is None:
        res = view_dependent_deform(q, B_all, P, pairs, radius=r, method=method,
                                    iterations=rounds, damping=damping,
                                    clamp_weight=clamp_weight)
        q = res.points
    else:
        for _ in range(rounds):
            ms = mesh_silhouette(q, triangles, P, size)
            if sil_before is None:
                sil_before = outline_distance(ms.outline, outline)
            proposed = propose_pairs(ms, outline, max_pairs=max_pairs, image_size=size)
            used = merge_pairs(pairs, proposed)
            if len(used) == 0:
                raise VdError("no silhouette point of the mesh could be paired with the sketch "
                              "outline (is the sketch seen through this camera?)",
                              file=str(sketch))
            res = view_dependent_deform(q, B_all, P, used, radius=r, method=method,
                                        damping=damping, clamp_weight=clamp_weight,
                                        decay_origin=q0)
            q = res.points
    assert used is not None
    rms_before = reprojection_rms(P, q0[used.indices], used.pixels)
    rms_after = reprojection_rms(P, q[used.indices], used.pixels)
    sil = None
    if outline is not None:
        sil = (float(sil_before), outline_distance(mesh_silhouette(q, triangles, P, size).outline,
                                                   outline))
    # the mesh's authored normals (any attribute, interpolation, indices) turned by the
    # deformation from the base pose, so hard edges stay hard and unmoved corners keep theirs
    base_nrm = read_base_normals(prim, vset)
    normals = None
    if base_nrm is not None:
        start = None if created else read_variant_values(prim, vset, [variant],
                                                         base_nrm.name).get(variant)
        if start is not None and start.value is not None \
                and len(start.value) == len(base_nrm.values):
            # the variant's own normals turned by this deformation: where it moves nothing,
            # the key pose's normals are kept exactly
            posed_nrm = dataclasses.replace(base_nrm,
                                            values=np.asarray(start.value, dtype=np.float32))
            normals = follow_pose(prim, posed_nrm, q0, q)
        else:
            normals = follow_pose(prim, base_nrm, base_points(prim, vset), q)
    if radius is None and pairs is not None and pairs.radius is not None:
        r = pairs.radius
    used = PointPairs(used.indices, used.pixels, used.clamp, tuple(size), r, used.source)
    return KeyPoseDeformation(mp, vset, variant, created, lattice, built, P, tuple(size), q0, q,
                              used, rms_before, rms_after, rounds, normals, sil, warnings)


def write_key_pose_deformation(deformation: KeyPoseDeformation,
                               stage: Usd.Stage | str | os.PathLike[str],
                               out_path: str | os.PathLike[str], *, comment: str = "") -> Path:
    """Write the deformed key pose as a layer `out_path` that sublayers the character stage
    (relative path to the file of `stage`'s root layer, or to the file `stage` names) and
    holds an ``over`` of the mesh with variant ``deformation.variant`` (points, extent,
    normals) — stronger than the input's own variant of that name — plus the lattice when it
    was built here. Written atomically; returns the absolute output path."""
    guard_stage = stage if isinstance(stage, Usd.Stage) else None
    if isinstance(stage, Usd.Stage):
        root = stage.GetRootLayer()
        if root.anonymous or not root.realPath:
            raise VdError("the character stage has no file to sublayer (expected a stage "
                          "opened from disk)", file=root.identifier)
        stage = root.realPath
    src = Path(stage).absolute()
    if guard_stage is None:  # a file name: every layer it composes is an input too
        try:
            guard_stage = Usd.Stage.Open(str(src))
        except Exception:  # an unreadable stage fails below with its own message
            guard_stage = None
    out = check_output_path(out_path, stage=guard_stage, inputs=[src])
    if out.resolve() == src.resolve():
        raise VdError("output would overwrite the input stage (expected another file)",
                      file=str(out))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths.append(str(src))
    src_layer = Sdf.Layer.FindOrOpen(str(src))
    if src_layer is not None and src_layer.defaultPrim:
        layer.defaultPrim = src_layer.defaultPrim
    stage = Usd.Stage.Open(layer)
    copy_stage_metadata(stage, layer, fallbacks=False)
    d = deformation
    write_pose_variant(stage, d.mesh_path, d.variant, d.points_after.astype(np.float32),
                       normals=d.normals, variant_set=d.variant_set)
    if d.lattice_built:
        write_lattice(stage, d.mesh_path, d.lattice)
    del stage  # no recomposition when the sublayer path becomes relative
    layer.subLayerPaths[0] = Path(os.path.relpath(src, out.parent)).as_posix()
    layer.customLayerData = {"vdusd": {
        "command": "deform", "stage": src.name, "variant": d.variant,
        "rmsPxBefore": float(d.rms_before_px), "rmsPxAfter": float(d.rms_after_px),
        "inputPoints": len(d.pairs), "clampedPoints": int(d.pairs.clamp.size),
        **({"radius": float(d.pairs.radius)} if d.pairs.radius is not None else {}),
    }}
    return export_layer(layer, out, comment=comment, stage=guard_stage)
