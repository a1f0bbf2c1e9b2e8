"""Blend-shape bakes: a view-dependent animation as a UsdSkel blend-shape rig and a few floats
per frame (``vdusd bake --as blendshapes``).

The blend is linear in the key poses: points = Σ_p w_p pose_p with Σ_p w_p = 1 (equation
2.4), which is exactly base + Σ_p w_p (pose_p − base) for any base. So the bake layer holds,
per driven mesh, one ``UsdSkelBlendShape`` per pose that is used (its weight is not 0 at every
frame of the plan) and moves the mesh, with the offsets pose − base, and one ``SkelAnimation``
whose ``blendShapeWeights`` are the pose weights, time-sampled per frame:

- **Base.** The mesh's ``points`` are authored (default value) as the base the offsets are
  taken from: its own base points (:func:`vdusd.schema.pose_variants.base_points`), or one of
  the used poses when that stores fewer offsets (that pose then needs no blend shape). The
  layer so stands alone whatever variant is selected or whatever older bake lies beneath it.
- **Sparse offsets.** A shape lists ``pointIndices`` when it moves fewer than
  :data:`SPARSE_FRACTION` of the points; an offset no larger than :data:`SPARSE_TOLERANCE`
  times the character's size (the bounding-box diagonal of every driven mesh's base points)
  counts as unmoved. The weights are >= 0 and sum to 1, so a dropped offset moves a point by
  at most that tolerance (1e-6 of the size, a tenth of the 1e-5 the bake is checked to).
- **Skinning, exact whatever the rest and bind poses.** The key poses are final points
  (already skinned), so each driven mesh is bound in the bake layer to a bake-owned one-joint
  Skeleton (:data:`SKELETON_NAME` under the mesh's SkelRoot; identity bind and rest
  transforms) whose ``skel:animationSource`` is the bake's SkelAnimation, which carries only
  blend-shape weights. The mesh's over sets ``skel:skeleton`` to it, ``skel:joints`` to its one
  joint, constant joint influences (index 0, weight 1) and ``primvars:skel:geomBindTransform``
  to the mesh's transform in the SkelRoot's space (identity when the mesh sits directly in it):
  the character's own skeleton binding is overridden in that over, so UsdSkel skins the
  blended points by identity transforms, and a DCC's armature leaves them where they are.
  A mesh under no SkelRoot gets one: the top-most ``Xform`` above it is retyped ``SkelRoot`` in
  the bake layer (removing the layer gives the asset back exactly).
- **Normals.** UsdSkel applies ``normalOffsets`` to vertex (and varying) normals and then
  renormalises: normalise(n_base + Σ w_p (n_p − n_base)) = normalise(Σ w_p n_p), the points
  bake's normals exactly (:class:`vdusd.eval.normals.BakeNormals`). It leaves faceVarying
  normals alone (measured with ``UsdSkel.BakeSkinning``: no offsets applied, values
  unchanged). So faceVarying, uniform and constant normals whose corners agree per point in
  the base and in every used pose (smooth shading, e.g. every BCN mesh as Blender exports it)
  are re-authored per point (``vertex``, indices blocked) with ``normalOffsets``: nothing per
  frame. Normals with hard edges (corners of one point that disagree) cannot be per point;
  they are written per frame in their authored layout as the points bake writes them, and the
  bake says so in a warning.
- **Topology.** Blend shapes offset the base points: a pose variant that authors a different
  ``faceVertexCounts`` or ``faceVertexIndices`` than the base mesh is refused.

:func:`author_rig` writes the static rig (BlendShape prims, bindings, skeleton and animation
prims) and :func:`write_weights` the per-frame weights of frames ``[lo, hi)``: the same shape
as the points writers (:func:`vdusd.eval.bake.author_overs` / ``write_frames``), so a chunked
bake writes the rig once and each value clip its run of weights.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from vdusd.budget import check as check_budget_estimate
from vdusd.errors import VdError
from vdusd.eval.extent import points_bounds
from vdusd.eval.normals import SHARED_TOLERANCE, BakeNormals
from vdusd.progress import Progress
from vdusd.schema.pose_variants import base_points, base_value, read_variant_values
from vdusd.schema.query import TargetQuery
from vdusd.schema.query import authoring_layer as _file_of

if TYPE_CHECKING:
    from vdusd.eval.query import ViewSpaceQuery


class BakePlan(Protocol):
    """What the writers read of a :class:`vdusd.eval.bake.BakePlan` (it imports this module,
    so the type is described here, not imported)."""

    query: ViewSpaceQuery
    times: list
    pose_weights: np.ndarray
    key_weights: np.ndarray
    normals: list[BakeNormals | None]
    weights: bool
    warnings: list[str]


MODE = "blendshapes"
BLEND_CHUNK = 8
"""Frames of per-frame normals blended at once: at most the rows the plan's
:class:`BakeNormals` were made for (:data:`vdusd.eval.bake.BLEND_CHUNK`, 32)."""
SPARSE_TOLERANCE = 1e-6
"""An offset at most this times the character's size counts as unmoved (see module doc)."""
SPARSE_FRACTION = 0.75
"""A shape moving fewer than this fraction of the points is written with ``pointIndices`` (an
index costs 4 bytes, an offset 12: sparse is smaller below 3/4)."""
NORMAL_TOLERANCE = 1e-6
"""A normal offset (unit vectors) at most this large counts as no change."""
SKELETON_NAME = "VdBlendSkeleton"
ANIMATION_NAME = "VdBlendWeights"
JOINT = "vdBlend"
RIG_BYTES_PER_POSE_POINT = 64
"""Memory of the rig per used pose and point: the offsets in float64 and float32, the moved
mask and the written arrays (the poses themselves are held by the query already)."""
_VERTEX_LIKE = (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying)


@dataclass
class MeshRig:
    """The blend-shape rig of one driven mesh in the bake layer."""

    path: Sdf.Path
    channels: list[str]
    """The mesh's ``skel:blendShapes``: the channel names of the poses that move it."""
    shapes: list[Sdf.Path]
    """Its BlendShape prims, one per channel."""
    base: str
    """What its ``points`` are: "rest" (its own base points) or the pose name used as base."""
    sparse: int
    """How many of its shapes list ``pointIndices``."""
    normals: str
    """How its normals are written: "none", "normalOffsets" or "per-frame"."""
    normal_deviation: float = 0.0
    """Largest difference (unit vectors) of a pose's authored-layout normal from the per-point
    normal written for it (faceVarying normals made per point; 0 for vertex normals)."""
    frame_normals: BakeNormals | None = None
    frame_normals_spec: Sdf.AttributeSpec | None = None
    key_weights: Sdf.AttributeSpec | None = None
    pose_weights: Sdf.AttributeSpec | None = None


@dataclass
class RigSpecs:
    """What :func:`author_rig` wrote and :func:`write_weights` writes into: the used poses (their
    indices in ``plan.query.data.pose_names`` and channel names, in the SkelAnimation's
    ``blendShapes`` order), each SkelAnimation's ``blendShapeWeights`` spec and each mesh's rig."""

    poses: np.ndarray
    channels: list[str]
    weights: list[Sdf.AttributeSpec]
    meshes: list[MeshRig]
    size: float
    warnings: list[str] = field(default_factory=list)
    layer: Sdf.Layer | None = None
    """The layer the rig was authored in (held, so its specs stay valid)."""


def check_budget(query: ViewSpaceQuery) -> float:
    """Refuse a blend-shape bake whose rig would not fit the memory budget (its own estimate:
    poses x points x :data:`RIG_BYTES_PER_POSE_POINT`; the frames cost a few floats each)."""
    data = query.data
    return check_budget_estimate(float(len(data.pose_names)) * data.num_points
                                 * RIG_BYTES_PER_POSE_POINT,
                                 f"a blend-shape rig of {len(data.pose_names)} pose(s) x "
                                 f"{data.num_points} point(s)", "use fewer poses")


def used_poses(plan: BakePlan) -> np.ndarray:
    """Indices of the poses whose weight is not 0 at every frame of the plan (the whole plan,
    not a chunk: every chunk of one bake shares the rig)."""
    w = np.asarray(plan.pose_weights)
    return np.flatnonzero(np.any(w != 0, axis=0)) if w.size else np.zeros(0, dtype=np.int64)


def channel_names(names: list[str]) -> list[str]:
    """Valid, unique identifiers for pose names (the BlendShape prims' names and the channel
    tokens, which DCCs show as shape key names)."""
    out: list[str] = []
    for n in names:
        base = Tf.MakeValidIdentifier(n)
        name, k = base, 1
        while name in out:
            name, k = f"{base}_{k}", k + 1
        out.append(name)
    return out


def _check_topology(target: TargetQuery, names: list[str]) -> None:
    """VdError when a pose variant of `names` authors other faces than the base mesh."""
    prim = target.prim
    for attr in (UsdGeom.Tokens.faceVertexCounts, UsdGeom.Tokens.faceVertexIndices):
        values = read_variant_values(prim, target.variant_set, names, attr,
                                     holder=target.variant_holder)
        base_arr = None
        for name, vv in values.items():
            if vv is None or vv.value is None:
                continue
            if base_arr is None:  # read only when some pose authors faces
                found = base_value(prim, target.variant_set, attr)
                base = found.value if found is not None else prim.GetAttribute(attr).Get()
                base_arr = np.asarray(base if base is not None else [], dtype=np.int64)
            got = np.asarray(vv.value, dtype=np.int64)
            if got.shape != base_arr.shape or not np.array_equal(got, base_arr):
                raise VdError(f"pose {name!r} authors {attr} ({len(got)} values) unlike the "
                              f"base mesh ({len(base_arr)} values): --as blendshapes needs one "
                              "topology in every pose (bake it with --as points)",
                              file=vv.layer, prim=str(target.path))


def _skel_root(prim: Usd.Prim) -> tuple[Usd.Prim, bool]:
    """The SkelRoot the rig of `prim` lives under and whether the bake layer must retype it
    (no SkelRoot above `prim`: its top-most Xform ancestor becomes one)."""
    p = prim.GetParent()
    top = None
    while p and not p.IsPseudoRoot():
        if p.IsA(UsdSkel.Root):
            return p, False
        if p.GetTypeName() == "Xform":
            top = p
        p = p.GetParent()
    if top is None:
        raise VdError("--as blendshapes needs the mesh under a SkelRoot or an Xform (UsdSkel "
                      "applies blend shapes only below a SkelRoot); found neither above it",
                      file=_file_of(prim), prim=str(prim.GetPath()))
    return top, True


def _geom_bind(prim: Usd.Prim, root: Usd.Prim) -> Gf.Matrix4d:
    """The mesh's transform into the SkelRoot's space (where the bake's Skeleton sits); VdError
    when a transform between them may vary in time (skinned points live in skeleton space)."""
    p = prim
    while p and p != root:
        xf = UsdGeom.Xformable(p)
        if xf and xf.TransformMightBeTimeVarying():
            raise VdError("--as blendshapes needs a static transform between the mesh and its "
                          f"SkelRoot {root.GetPath()}; {p.GetPath()} is animated (bake it with "
                          "--as points)", file=_file_of(prim), prim=str(prim.GetPath()))
        p = p.GetParent()
    cache = UsdGeom.XformCache()
    return cache.GetLocalToWorldTransform(prim) * cache.GetLocalToWorldTransform(root).GetInverse()


def _moved(offsets: np.ndarray, tol: float) -> np.ndarray:
    """(N,) bool: the rows of (N, 3) `offsets` with a coordinate larger than `tol` in magnitude
    (three column passes: numpy's axis-1 reductions of an (N, 3) array are several times
    slower, einsum and gemv too)."""
    a = np.abs(offsets)
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2]) > tol


def _stored(moved: np.ndarray) -> int:
    """Offsets a shape with `moved` rows stores: the moved count when sparse, else all rows."""
    k = int(np.count_nonzero(moved))
    return k if k < SPARSE_FRACTION * len(moved) else len(moved)


def _choose_base(rest: np.ndarray, poses: list[np.ndarray], weights_total: np.ndarray, tol: float
                 ) -> tuple[int | None, list[np.ndarray] | None]:
    """The base with the fewer stored offsets: None (the rest points: every used pose is a
    shape) or the index in `poses` of the most weighted pose (it needs no shape); and, for the
    rest base, each pose's moved rows (reused by the caller)."""
    if not len(poses):
        return None, []
    q = int(np.argmax(weights_total))
    masks = [_moved(p - rest, tol) for p in poses]
    cost_rest = sum(_stored(m) for m in masks)
    if cost_rest >= len(poses) * len(rest):  # all dense: a pose base saves one shape
        return q, None
    cost_pose = sum(_stored(_moved(p - poses[q], tol)) for i, p in enumerate(poses) if i != q)
    return (q, None) if cost_pose < cost_rest else (None, masks)


def _per_point(values: np.ndarray, corner_point: np.ndarray, n: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """(K, C, 3) per-corner normals as (K, N, 3) per point (the renormalised mean of each
    point's corners) and (K,) the largest difference of a corner from its point's normal."""
    v = np.asarray(values, dtype=np.float64)
    out = np.empty((v.shape[0], n, 3))
    dev = np.zeros(v.shape[0])
    for i, f in enumerate(v):
        acc = np.zeros((n, 3))
        for axis in range(3):
            acc[:, axis] = np.bincount(corner_point, weights=f[:, axis], minlength=n)
        norm = np.linalg.norm(acc, axis=1)
        acc /= np.where(norm > 1e-12, norm, 1.0)[:, None]
        dev[i] = np.abs(acc[corner_point] - f).max(initial=0.0)
        out[i] = acc
    return out.astype(np.float32), dev


def _pose_normals(bn: BakeNormals, poses: np.ndarray, num_poses: int) -> np.ndarray:
    """(len(poses), M, 3) float32: the normals :class:`BakeNormals` gives each pose (one-hot
    weights: the pose's own normals bit for bit), in its layout."""
    out = []
    step = BLEND_CHUNK
    for s in range(0, len(poses), step):
        rows = np.zeros((len(poses[s:s + step]), num_poses), dtype=np.float32)
        rows[np.arange(len(rows)), poses[s:s + step]] = 1.0
        out.append(np.array(bn.blend_many(rows)))
    return np.concatenate(out) if out else np.zeros((0, bn.num_values, 3), np.float32)


def _elements(values: np.ndarray, bn: BakeNormals) -> np.ndarray:
    """Normals in :class:`BakeNormals` layout (values, or flat with indices blocked) as one per
    element of the interpolation (through the indices when they stay)."""
    if bn.indices is not None and not bn.block_indices:
        return values[..., np.asarray(bn.indices, dtype=np.int64), :]
    return values


def _vertex_normals(target: TargetQuery, bn: BakeNormals, authored: np.ndarray,
                    base_elems: np.ndarray, pose_elems: np.ndarray, n: int
                    ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(base (N, 3), poses (U, N, 3)) per-point normals and the largest difference of a pose's
    corner normal from its point's (0 for vertex normals), or None when the `authored` normals
    have hard edges (corners of one point that differ by more than
    :data:`~vdusd.eval.normals.SHARED_TOLERANCE`): smooth shading stays smooth, a pose's
    corners are averaged per point."""
    interp = bn.interpolation
    if interp in _VERTEX_LIKE:
        return base_elems, pose_elems, 0.0
    mesh = UsdGeom.Mesh(target.prim)
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    if interp == UsdGeom.Tokens.faceVarying:
        corner_values = lambda a: a  # noqa: E731
    elif interp == UsdGeom.Tokens.uniform:
        face = np.repeat(np.arange(len(counts)), counts)
        corner_values = lambda a: a[..., face, :]  # noqa: E731
    elif interp == UsdGeom.Tokens.constant:
        corner_values = lambda a: np.repeat(a[..., :1, :], len(fvi), axis=-2)  # noqa: E731
    else:
        return None
    _, dev = _per_point(corner_values(authored[None]), fvi, n)
    if dev[0] > SHARED_TOLERANCE:
        return None
    both = np.concatenate([base_elems[None], pose_elems])
    per_point, dev = _per_point(corner_values(both), fvi, n)
    return per_point[0], per_point[1:], float(dev.max(initial=0.0))


def _attr(spec: Sdf.PrimSpec, name: str, type_name, value=None, *, uniform: bool = False,
          **info) -> Sdf.AttributeSpec:
    a = Sdf.AttributeSpec(spec, name, type_name,
                          Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying)
    if value is not None:
        a.default = value
    for k, v in info.items():
        a.SetInfo(k, v)
    return a


def _rel(spec: Sdf.PrimSpec, name: str, targets: list[Sdf.Path]) -> None:
    rel = spec.relationships[name] if name in spec.relationships else Sdf.RelationshipSpec(
        spec, name, custom=False)
    rel.targetPathList.ClearEditsAndMakeExplicit()
    rel.targetPathList.explicitItems = list(targets)


def _apply(spec: Sdf.PrimSpec, *schemas: str) -> None:
    spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=list(schemas)))


def _author_skeleton(layer: Sdf.Layer, root: Usd.Prim, retype: bool, channels: list[str]
                     ) -> tuple[Sdf.Path, Sdf.AttributeSpec]:
    """The bake's Skeleton and SkelAnimation under `root` (retyped SkelRoot when `retype`);
    returns the Skeleton's path and the animation's ``blendShapeWeights`` spec."""
    if retype:
        over = Sdf.CreatePrimInLayer(layer, root.GetPath())
        over.specifier = Sdf.SpecifierOver
        over.typeName = "SkelRoot"
    skel_path = root.GetPath().AppendChild(SKELETON_NAME)
    skel = Sdf.CreatePrimInLayer(layer, skel_path)
    skel.specifier, skel.typeName = Sdf.SpecifierDef, "Skeleton"
    _apply(skel, "SkelBindingAPI")
    ident = Vt.Matrix4dArray([Gf.Matrix4d(1.0)])
    _attr(skel, "joints", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray([JOINT]), uniform=True)
    _attr(skel, "bindTransforms", Sdf.ValueTypeNames.Matrix4dArray, ident, uniform=True)
    _attr(skel, "restTransforms", Sdf.ValueTypeNames.Matrix4dArray, ident, uniform=True)
    anim_path = skel_path.AppendChild(ANIMATION_NAME)
    anim = Sdf.CreatePrimInLayer(layer, anim_path)
    anim.specifier, anim.typeName = Sdf.SpecifierDef, "SkelAnimation"
    _attr(anim, "blendShapes", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray(channels),
          uniform=True)
    weights = _attr(anim, "blendShapeWeights", Sdf.ValueTypeNames.FloatArray)
    _rel(skel, "skel:animationSource", [anim_path])
    return skel_path, weights


def author_rig(layer: Sdf.Layer, plan: BakePlan) -> RigSpecs:
    """Author the static blend-shape rig of `plan` into `layer` (see the module doc): per driven
    mesh its base points, extent, BlendShape prims, bindings and normals; per SkelRoot the
    bake's Skeleton and SkelAnimation (``blendShapes`` = the used poses' channels); and
    ``mode`` in the layer's ``customLayerData['vdusd']``. Returns the specs
    :func:`write_weights` writes the frames into. Points are in each mesh's local space, in the
    stage's units."""
    query = plan.query
    data = query.data
    used = used_poses(plan)
    names = [data.pose_names[i] for i in used]
    channels = channel_names(names)
    totals = np.asarray(plan.pose_weights)[:, used].sum(axis=0) if used.size else np.zeros(0)
    bases = [base_points(t.prim, t.variant_set).astype(np.float32) for t in query.targets]
    lo_hi = [points_bounds(b) for b in bases if len(b)]
    size = float(np.linalg.norm(np.max([b[1] for b in lo_hi], axis=0)
                                - np.min([b[0] for b in lo_hi], axis=0))) if lo_hi else 0.0
    tol = SPARSE_TOLERANCE * size
    for t in query.targets:  # every pose, used or not: the rig's topology is the base's
        _check_topology(t, list(data.pose_names))
    roots: dict[Sdf.Path, tuple[Sdf.Path, Sdf.AttributeSpec]] = {}
    anims: list[Sdf.AttributeSpec] = []
    rigs: list[MeshRig] = []
    warnings: list[str] = []
    for t, r, rest, bn in zip(query.targets, query.point_ranges, bases, plan.normals,
                              strict=True):
        root, retype = _skel_root(t.prim)
        if root.GetPath() not in roots:
            roots[root.GetPath()] = _author_skeleton(layer, root, retype, channels)
            anims.append(roots[root.GetPath()][1])
        skel_path = roots[root.GetPath()][0]
        poses = [data.poses[int(j), r] for j in used]  # views, no copy
        q, rest_moved = _choose_base(rest, poses, totals, tol)
        base = rest if q is None else poses[q]
        spec = Sdf.CreatePrimInLayer(layer, t.path)
        spec.specifier = Sdf.SpecifierOver
        schemas = ["SkelBindingAPI"] + (["VdBakeWeightsAPI"] if plan.weights else [])
        _apply(spec, *schemas)
        _attr(spec, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray,
              Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(base)))
        each = np.stack([points_bounds(p) for p in [base, *poses]])
        lo_hi = np.stack([each[:, 0].min(axis=0), each[:, 1].max(axis=0)]).astype(np.float32)
        _attr(spec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array,
              Vt.Vec3fArray.FromNumpy(lo_hi))
        # the bake's skeleton replaces the character's binding in this over
        _rel(spec, "skel:skeleton", [skel_path])
        _attr(spec, "skel:joints", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray([JOINT]),
              uniform=True)
        _attr(spec, "primvars:skel:jointIndices", Sdf.ValueTypeNames.IntArray,
              Vt.IntArray([0]), interpolation=UsdGeom.Tokens.constant, elementSize=1)
        _attr(spec, "primvars:skel:jointWeights", Sdf.ValueTypeNames.FloatArray,
              Vt.FloatArray([1.0]), interpolation=UsdGeom.Tokens.constant, elementSize=1)
        _attr(spec, "primvars:skel:geomBindTransform", Sdf.ValueTypeNames.Matrix4d,
              _geom_bind(t.prim, root))
        # normals: per point with normalOffsets when they can be, else per frame
        pose_n = base_n = None
        normals_mode = "none"
        deviation = 0.0
        frame_normals = frame_spec = None
        if bn is not None:
            pn_all = _elements(_pose_normals(bn, used, len(data.pose_names)), bn)
            from vdusd.schema.pose_variants import read_base_normals

            bvals = read_base_normals(t.prim, t.variant_set)
            b_layout = bvals.flat() if bn.block_indices else bvals.values
            b_elems = _elements(np.asarray(b_layout, np.float32), bn) if q is None else \
                pn_all[q]
            authored = _elements(np.asarray(b_layout, np.float32), bn)
            vn = _vertex_normals(t, bn, authored, b_elems, pn_all, len(rest))
            if vn is not None:
                base_n, pose_n, deviation = vn
                normals_mode = "normalOffsets"
                nattr = _attr(spec, bn.name, Sdf.ValueTypeNames.Normal3fArray,
                              Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(base_n)),
                              interpolation=UsdGeom.Tokens.vertex)
                del nattr
                if bn.name.startswith("primvars:"):
                    idx = _attr(spec, f"{bn.name}:indices", Sdf.ValueTypeNames.IntArray)
                    idx.default = Sdf.ValueBlock()
            else:
                normals_mode = "per-frame"
                frame_normals, frame_spec = bn, bn.author_spec(spec)
                warnings.append(f"{t.path}: its {bn.interpolation} {bn.name} have hard edges "
                                "(corners of one point differ), which UsdSkel's normalOffsets "
                                "cannot carry: they are written per frame")
        mesh_channels, shapes, sparse = [], [], 0
        taken = {c.GetName() for c in t.prim.GetAllChildren()}
        for i, ch in enumerate(channels):
            if q is not None and i == q:
                continue
            off = poses[i] - base  # float32: the exact difference, rounded once
            moved = rest_moved[i].copy() if rest_moved is not None else _moved(off, tol)
            noff = None
            if pose_n is not None:
                noff = np.asarray(pose_n[i] - base_n, dtype=np.float32)
                moved |= _moved(noff, NORMAL_TOLERANCE)
            if not moved.any():
                continue
            shape_name = ch
            k = 1
            while shape_name in taken and not _is_ours(t.prim, shape_name):
                shape_name, k = f"{ch}_{k}", k + 1
            path = t.path.AppendChild(shape_name)
            bs = Sdf.CreatePrimInLayer(layer, path)
            bs.specifier, bs.typeName = Sdf.SpecifierDef, "BlendShape"
            if moved.sum() < SPARSE_FRACTION * len(off):
                sel = np.flatnonzero(moved)
                _attr(bs, "pointIndices", Sdf.ValueTypeNames.IntArray,
                      Vt.IntArray.FromNumpy(sel.astype(np.int32)), uniform=True)
                off = off[sel]
                noff = None if noff is None else noff[sel]
                sparse += 1
            _attr(bs, "offsets", Sdf.ValueTypeNames.Vector3fArray,
                  Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(off)), uniform=True)
            if noff is not None:
                _attr(bs, "normalOffsets", Sdf.ValueTypeNames.Vector3fArray,
                      Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(noff)), uniform=True)
            mesh_channels.append(ch)
            shapes.append(path)
        _attr(spec, "skel:blendShapes", Sdf.ValueTypeNames.TokenArray,
              Vt.TokenArray(mesh_channels), uniform=True)
        _rel(spec, "skel:blendShapeTargets", shapes)
        kw = pw = None
        if plan.weights:
            _attr(spec, "vd:keyViewNames", Sdf.ValueTypeNames.TokenArray,
                  Vt.TokenArray(list(data.key_names)), uniform=True)
            _attr(spec, "vd:poseNames", Sdf.ValueTypeNames.TokenArray,
                  Vt.TokenArray(list(data.pose_names)), uniform=True)
            kw = _attr(spec, "vd:keyWeights", Sdf.ValueTypeNames.FloatArray)
            pw = _attr(spec, "vd:poseWeights", Sdf.ValueTypeNames.FloatArray)
        rigs.append(MeshRig(t.path, mesh_channels, shapes,
                            "rest" if q is None else names[q], sparse, normals_mode,
                            deviation, frame_normals, frame_spec, kw, pw))
    cld = dict(layer.customLayerData)
    prov = dict(cld.get("vdusd", {}))
    prov["mode"] = MODE
    cld["vdusd"] = prov
    layer.customLayerData = cld
    for w in warnings:
        if w not in plan.warnings:
            plan.warnings.append(w)
    return RigSpecs(used, channels, anims, rigs, size, warnings, layer)


def _is_ours(prim: Usd.Prim, name: str) -> bool:
    """True when `prim`'s child `name` is a BlendShape (an older blend-shape bake's, replaced)."""
    child = prim.GetChild(name)
    return bool(child) and child.GetTypeName() == "BlendShape"


def write_weights(layer: Sdf.Layer, plan: BakePlan, rig: RigSpecs, lo: int, hi: int, *,
                  quiet: bool = True) -> None:
    """Write the time samples of frames ``[lo, hi)``: every SkelAnimation's
    ``blendShapeWeights`` (the used poses' weights of the frame), the per-frame normals of
    meshes whose normals cannot be offsets, and (when the plan says so) the weights API.
    `layer` may be another layer than the rig's (a value clip): the attributes are then
    declared in it as overs."""
    times = plan.times
    w_all = np.asarray(plan.pose_weights, dtype=np.float32)
    key_w = plan.key_weights
    frame_n = [m for m in rig.meshes if m.frame_normals is not None]
    chunk = None
    made: dict[Sdf.Path, Sdf.AttributeSpec] = {}
    with Progress(hi - lo, "bake", quiet=quiet) as progress:
        for i in range(lo, hi):
            tc = times[i]
            value_time = tc if isinstance(tc, Usd.TimeCode) and tc.IsDefault() else float(
                tc.GetValue() if isinstance(tc, Usd.TimeCode) else tc)
            vals = [(spec, Vt.FloatArray.FromNumpy(np.ascontiguousarray(w_all[i, rig.poses])))
                    for spec in rig.weights]
            if frame_n:
                j = (i - lo) % BLEND_CHUNK
                if j == 0:
                    rows = w_all[i:min(i + BLEND_CHUNK, hi)]
                    chunk = [np.array(m.frame_normals.blend_many(rows)) for m in frame_n]
                for m, block in zip(frame_n, chunk, strict=True):
                    vals.append((m.frame_normals_spec, Vt.Vec3fArray.FromNumpy(block[j])))
            if plan.weights:
                for m in rig.meshes:
                    vals.append((m.key_weights,
                                 Vt.FloatArray.FromNumpy(key_w[i].astype(np.float32))))
                    vals.append((m.pose_weights, Vt.FloatArray.FromNumpy(
                        np.asarray(plan.pose_weights[i], dtype=np.float32))))
            for attr_spec, value in vals:
                if attr_spec.layer != layer:
                    attr_spec = _spec_in(layer, attr_spec, made)
                if isinstance(value_time, Usd.TimeCode):
                    attr_spec.default = value
                else:
                    layer.SetTimeSample(attr_spec.path, value_time, value)
            progress.update(i - lo + 1)


def _spec_in(layer: Sdf.Layer, spec: Sdf.AttributeSpec, made: dict) -> Sdf.AttributeSpec:
    """The attribute spec at `spec`'s path in `layer` (e.g. a value clip's layer, whose rig
    was authored in another), declared there (an over, same type and interpolation) if
    missing."""
    if spec.path not in made:
        found = layer.GetAttributeAtPath(spec.path)
        if found is None:
            prim = layer.GetPrimAtPath(spec.path.GetPrimPath()) or Sdf.CreatePrimInLayer(
                layer, spec.path.GetPrimPath())
            found = Sdf.AttributeSpec(prim, spec.name, spec.typeName)
            if spec.HasInfo("interpolation"):
                found.SetInfo("interpolation", spec.GetInfo("interpolation"))
        made[spec.path] = found
    return made[spec.path]

