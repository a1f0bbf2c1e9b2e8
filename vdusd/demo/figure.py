"""A procedurally built, skinned humanoid: the demo character of vdusd.

The figure stands on y = 0 at the origin, Y up, faces +Z (its left is +X), about 1.8 units tall,
arms hanging in an A-pose (50° below horizontal). Its skeleton has 21 joints::

    Hips/Spine/Chest/Neck/Head
    Hips/Spine/Chest/{Left,Right}Clavicle/…UpperArm/…LowerArm/…Hand
    Hips/{Left,Right}UpperLeg/…LowerLeg/…Foot/…Toe

Every joint's rest rotation is the identity (joint frames are parallel to the skeleton frame in the
rest pose), so a rotation about +X bends a joint forward, about +Y turns it to its left, about
+Z tips it toward +Y on the left side.

The surface is a set of closed, consistently wound (outward, counter-clockwise) triangle meshes,
one per body part: swept elliptical tubes with rounded caps along the torso, neck, limbs, hands and
feet, an ellipsoidal head with a nose (so front and back read apart), and thumbs. Parts overlap at
the joints (no boolean union). Point count is set by ``resolution`` (default ~25k, small ~2k).
Skin weights come from the distance to each part's candidate bones (``(d + eps)^-4``), the four
largest kept and normalised.

USD layout written by :func:`write_figure`: SkelRoot ``/Character``, Skeleton ``/Character/Skel``,
Mesh ``/Character/Body`` (UsdSkel-bound, vertex normals, primvars:skel:* elementSize 4).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from vdusd.authoring.posing.skeleton import (
    Skeleton,
    define_skinned_mesh,
    parents_from_joint_paths,
    pose_points,
    world_transforms,
)
from vdusd.errors import VdError

__all__ = [
    "DEFAULT_POINTS",
    "KEY_POSE_DESCRIPTIONS",
    "KEY_VIEW_DIRECTIONS",
    "SMALL_POINTS",
    "Y_TO_Z",
    "Figure",
    "FigureFrame",
    "build_figure",
    "demo_key_poses",
    "figure_skeleton",
    "random_pose",
    "vertex_normals",
    "write_figure",
]

DEFAULT_POINTS = 25_000
SMALL_POINTS = 2_000
NUM_INFLUENCES = 4

ARM_DOWN_DEG = 50.0

KEY_POSE_DESCRIPTIONS: dict[str, str] = {
    "front": "waving with the right hand, head tilted",
    "back": "both arms raised in a V, looking up",
    "left": "front kick with the left leg, arms counter-swinging",
    "right": "formal bow: hip hinge, right hand across the belly, left arm swept back",
    "top": "T-pose with a torso and head twist, feet apart",
    "bottom": "deep crouch, arms reaching forward",
    "front_near": "jump preparation: half crouch, arms swung back",
    "front_far": "leap: airborne, arms up, left knee driven up, right leg trailing",
}

# View direction (unit vector from the camera centre toward the character) each key pose is
# meant for, in the character's frame (faces +Z, left = +X, Y up). "left" is the camera on the
# character's left side. front_near / front_far share the front direction (near / far distance).
KEY_VIEW_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "front": (0.0, 0.0, -1.0),
    "back": (0.0, 0.0, 1.0),
    "left": (-1.0, 0.0, 0.0),
    "right": (1.0, 0.0, 0.0),
    "top": (0.0, -1.0, 0.0),
    "bottom": (0.0, 1.0, 0.0),
    "front_near": (0.0, 0.0, -1.0),
    "front_far": (0.0, 0.0, -1.0),
}


# ----------------------------------------------------------------------------------------------
# Skeleton
# ----------------------------------------------------------------------------------------------


def _arm_dir(side: float) -> np.ndarray:
    a = np.radians(ARM_DOWN_DEG)
    return np.array([side * np.cos(a), -np.sin(a), 0.0])


def _joint_positions() -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
    """Joint paths, rest skeleton-space positions (J, 3) before grounding, and bone tips of
    the leaf joints (end points used for skin weights)."""
    names: list[tuple[str, str | None, np.ndarray]] = [
        ("Hips", None, np.array([0.0, 0.98, 0.0])),
        ("Spine", "Hips", np.array([0.0, 1.10, -0.01])),
        ("Chest", "Spine", np.array([0.0, 1.28, -0.01])),
        ("Neck", "Chest", np.array([0.0, 1.50, -0.02])),
        ("Head", "Neck", np.array([0.0, 1.59, 0.0])),
    ]
    tips: dict[str, np.ndarray] = {"Head": np.array([0.0, 1.78, 0.01])}
    for side, sgn in (("Left", 1.0), ("Right", -1.0)):
        d = _arm_dir(sgn)
        shoulder = np.array([sgn * 0.18, 1.44, -0.02])
        elbow = shoulder + 0.29 * d
        wrist = elbow + 0.26 * d
        names += [
            (f"{side}Clavicle", "Chest", np.array([sgn * 0.03, 1.45, -0.01])),
            (f"{side}UpperArm", f"{side}Clavicle", shoulder),
            (f"{side}LowerArm", f"{side}UpperArm", elbow),
            (f"{side}Hand", f"{side}LowerArm", wrist),
        ]
        tips[f"{side}Hand"] = wrist + 0.18 * d
    for side, sgn in (("Left", 1.0), ("Right", -1.0)):
        names += [
            (f"{side}UpperLeg", "Hips", np.array([sgn * 0.095, 0.93, 0.0])),
            (f"{side}LowerLeg", f"{side}UpperLeg", np.array([sgn * 0.10, 0.50, 0.01])),
            (f"{side}Foot", f"{side}LowerLeg", np.array([sgn * 0.105, 0.085, -0.01])),
            (f"{side}Toe", f"{side}Foot", np.array([sgn * 0.11, 0.03, 0.135])),
        ]
        tips[f"{side}Toe"] = np.array([sgn * 0.11, 0.03, 0.21])
    paths: dict[str, str] = {}
    joints: list[str] = []
    for name, parent, _ in names:
        paths[name] = name if parent is None else f"{paths[parent]}/{name}"
        joints.append(paths[name])
    pos = np.array([p for _, _, p in names])
    return joints, pos, tips


def figure_skeleton() -> Skeleton:
    """The figure's 21-joint skeleton (rest = bind pose, identity joint rotations), the same for
    every resolution (``build_figure(...).skeleton``)."""
    return _template().skeleton


def _skeleton_from_positions(joints: list[str], pos: np.ndarray) -> Skeleton:
    parents = parents_from_joint_paths(joints)
    rest = np.tile(np.eye(4), (len(joints), 1, 1))
    rest[:, 3, :3] = pos - np.where(parents[:, None] >= 0, pos[np.maximum(parents, 0)], 0.0)
    return Skeleton(tuple(joints), parents, rest, world_transforms(rest, parents))


# ----------------------------------------------------------------------------------------------
# Surface: swept elliptical tubes
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Part:
    """A closed tube from pole `a` to pole `b`. keys: (s, rx, rz, off) with s the distance from
    `a` along the axis, rx the radius along `e1` (the hint orthogonalised to the axis), rz the
    radius along e2 = axis × e1, off a shift of the cross-section centre along `off_dir`.
    Between a pole and its nearest key the profile is a quarter ellipse (a rounded cap)."""

    name: str
    a: np.ndarray
    b: np.ndarray
    e1_hint: np.ndarray
    keys: tuple[tuple[float, float, float, float], ...]
    bones: tuple[str, ...]
    off_dir: np.ndarray | None = None


def _mirror(p: _Part, left: str = "Left", right: str = "Right") -> _Part:
    m = np.array([-1.0, 1.0, 1.0])
    return _Part(
        p.name.replace(left, right),
        p.a * m,
        p.b * m,
        p.e1_hint * m,
        p.keys,
        tuple(b.replace(left, right) for b in p.bones),
        None if p.off_dir is None else p.off_dir * m,
    )


def _parts(pos: dict[str, np.ndarray]) -> list[_Part]:
    """Body parts of the figure (rest pose, before grounding)."""
    x, y, z = np.eye(3)
    parts = [
        _Part("Torso", np.array([0.0, 0.835, 0.0]), np.array([0.0, 1.53, -0.02]), x,
              ((0.045, 0.11, 0.085, -0.005), (0.085, 0.165, 0.115, -0.01),
               (0.165, 0.17, 0.12, -0.015), (0.245, 0.137, 0.097, 0.0),
               (0.345, 0.147, 0.103, 0.01), (0.465, 0.172, 0.118, 0.02),
               (0.565, 0.182, 0.105, 0.0), (0.635, 0.14, 0.08, -0.01)),
              ("Hips", "Spine", "Chest", "Neck", "LeftClavicle", "RightClavicle",
               "LeftUpperLeg", "RightUpperLeg"), z),
        _Part("Neck", np.array([0.0, 1.42, -0.025]), np.array([0.0, 1.63, 0.0]), x,
              ((0.04, 0.058, 0.055, 0.0), (0.17, 0.05, 0.05, 0.0)),
              ("Chest", "Neck", "Head")),
        _Part("Head", np.array([0.0, 1.555, 0.015]), np.array([0.0, 1.80, 0.01]), x,
              ((0.05, 0.062, 0.075, 0.012), (0.13, 0.086, 0.098, 0.0),
               (0.185, 0.084, 0.097, -0.005)),
              ("Head",), z),
        _Part("Nose", np.array([0.0, 1.655, 0.08]), np.array([0.0, 1.648, 0.128]), x,
              ((0.024, 0.015, 0.02, 0.0),), ("Head",)),
    ]
    d = _arm_dir(1.0)
    sh, el, wr = pos["LeftUpperArm"], pos["LeftLowerArm"], pos["LeftHand"]
    a0 = sh - 0.055 * d
    s_el = float(np.dot(el - a0, d))
    s_wr = float(np.dot(wr - a0, d))
    parts.append(_Part(
        "LeftArm", a0, wr + 0.012 * d, z,
        ((0.05, 0.058, 0.06, 0.0), (0.16, 0.048, 0.052, 0.0), (s_el, 0.037, 0.039, 0.0),
         (s_el + 0.08, 0.042, 0.041, 0.0), (s_wr - 0.02, 0.027, 0.023, 0.0)),
        ("LeftClavicle", "LeftUpperArm", "LeftLowerArm", "LeftHand"),
    ))
    parts.append(_Part(
        "LeftHand", wr - 0.015 * d, wr + 0.19 * d, z,
        ((0.035, 0.03, 0.018, 0.0), (0.095, 0.045, 0.02, 0.0), (0.15, 0.04, 0.016, 0.0)),
        ("LeftLowerArm", "LeftHand"),
    ))
    tdir = 0.55 * d + 0.8 * z
    tdir /= np.linalg.norm(tdir)
    t0 = wr + 0.025 * d + 0.012 * z
    parts.append(_Part("LeftThumb", t0, t0 + 0.085 * tdir, d,
                       ((0.04, 0.014, 0.012, 0.0),), ("LeftHand",)))
    hip, knee, ank = pos["LeftUpperLeg"], pos["LeftLowerLeg"], pos["LeftFoot"]
    la = np.array([hip[0], 1.0, hip[2]])
    lb = ank + np.array([0.0, -0.025, 0.0])
    ld = (lb - la) / np.linalg.norm(lb - la)
    s_kn = float(np.dot(knee - la, ld))
    s_an = float(np.dot(ank - la, ld))
    parts.append(_Part(
        "LeftLeg", la, lb, x,
        ((0.07, 0.082, 0.088, 0.0), (0.25, 0.075, 0.08, 0.005), (s_kn - 0.05, 0.056, 0.058, 0.0),
         (s_kn + 0.02, 0.05, 0.054, 0.0), (s_kn + 0.13, 0.054, 0.06, -0.012),
         (s_an - 0.12, 0.04, 0.042, -0.004), (s_an - 0.03, 0.034, 0.036, 0.0)),
        ("Hips", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot"), z,
    ))
    parts.append(_Part(
        "LeftFoot", np.array([0.105, 0.048, -0.075]), np.array([0.11, 0.03, 0.222]), x,
        ((0.045, 0.036, 0.042, 0.0), (0.13, 0.043, 0.045, 0.0), (0.205, 0.046, 0.034, -0.008),
         (0.262, 0.042, 0.026, -0.006)),
        ("LeftLowerLeg", "LeftFoot", "LeftToe"), y,
    ))
    sided = [p for p in parts if p.name.startswith("Left")]
    return parts + [_mirror(p) for p in sided]


def _frame(p: _Part) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    ax = p.b - p.a
    length = float(np.linalg.norm(ax))
    ax = ax / length
    e1 = p.e1_hint - np.dot(p.e1_hint, ax) * ax
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax, e1)
    return ax, e1, e2, length


def _profile(p: _Part, length: float) -> tuple[np.ndarray, ...]:
    """Dense samples of the meridian (s, rx, rz, off) from pole a to pole b, and the
    cumulative arc length of the mean-radius meridian curve."""
    k = np.array(p.keys, dtype=np.float64)
    if np.any(np.diff(k[:, 0]) <= 0) or k[0, 0] <= 0 or k[-1, 0] >= length:
        raise ValueError(f"part {p.name}: keys must be strictly inside (0, {length:.3f})")
    th = np.linspace(0.0, np.pi / 2, 24)
    s0, s1 = k[0, 0], k[-1, 0]
    cap0 = np.c_[s0 * (1 - np.cos(th)), k[0, 1] * np.sin(th), k[0, 2] * np.sin(th),
                 np.full_like(th, k[0, 3])]
    cap1 = np.c_[s1 + (length - s1) * np.sin(th), k[-1, 1] * np.cos(th),
                 k[-1, 2] * np.cos(th), np.full_like(th, k[-1, 3])]
    if len(k) > 1:
        s = np.linspace(s0, s1, 64)
        interp = PchipInterpolator(k[:, 0], k[:, 1:], axis=0)
        body = np.c_[s, interp(s)]
        dense = np.vstack([cap0, body[1:-1], cap1])
    else:
        dense = np.vstack([cap0, cap1[1:]])
    rm = 0.5 * (dense[:, 1] + dense[:, 2])
    arc = np.r_[0.0, np.cumsum(np.hypot(np.diff(dense[:, 0]), np.diff(rm)))]
    return dense, arc


def _lowest_y(p: _Part, dense: np.ndarray) -> float:
    """Lowest y of the part's surface: per profile sample, centre_y - |(rx e1_y, rz e2_y)|.
    Rings interpolated between samples (and their points) cannot go lower (convexity)."""
    ax, e1, e2, _ = _frame(p)
    off_y = 0.0 if p.off_dir is None else p.off_dir[1]
    cy = p.a[1] + dense[:, 0] * ax[1] + dense[:, 3] * off_y
    return float(np.min(cy - np.hypot(dense[:, 1] * e1[1], dense[:, 2] * e2[1])))


@dataclass(frozen=True)
class _Template:
    """Resolution-independent data: grounded joints, bone segments, parts and profiles."""

    skeleton: Skeleton
    names: tuple[str, ...]
    seg_a: np.ndarray
    seg_b: np.ndarray
    parts: tuple[_Part, ...]
    profiles: tuple[tuple[np.ndarray, np.ndarray], ...]
    ground: float


@functools.cache
def _template() -> _Template:
    joints, pos, tips = _joint_positions()
    names = tuple(j.rsplit("/", 1)[-1] for j in joints)
    parts = tuple(_parts(dict(zip(names, pos, strict=True))))
    profiles = tuple(_profile(p, _frame(p)[3]) for p in parts)
    ground = min(_lowest_y(p, dense) for p, (dense, _) in zip(parts, profiles, strict=True))
    shift = np.array([0.0, ground, 0.0])
    pos = pos - shift
    skel = _skeleton_from_positions(joints, pos)
    seg_b = np.empty_like(pos)
    for j, name in enumerate(names):
        if name in tips:
            seg_b[j] = tips[name] - shift
        elif name == "Hips":
            seg_b[j] = pos[skel.index("Spine")]
        elif name == "Chest":
            seg_b[j] = pos[skel.index("Neck")]
        else:
            seg_b[j] = pos[skel.children(j)[0]]
    for arr in (pos, seg_b):
        arr.setflags(write=False)
    return _Template(skel, names, pos, seg_b, parts, profiles, ground)


def _ring_counts(dense: np.ndarray, arc: np.ndarray, h: float) -> tuple[int, int]:
    rx, rz = dense[:, 1], dense[:, 2]
    perim = np.pi * (3 * (rx + rz) - np.sqrt((3 * rx + rz) * (rx + 3 * rz)))  # Ramanujan
    rings = max(3, round(arc[-1] / h) - 1)
    segs = max(8, round(float(perim.max()) / h))
    return rings, segs


def _tube_mesh(
    p: _Part, dense: np.ndarray, arc: np.ndarray, rings: int, segs: int
) -> tuple[np.ndarray, np.ndarray]:
    """Points (2 + rings*segs, 3) and outward triangles (2*segs*rings, 3) of one part."""
    ax, e1, e2, _ = _frame(p)
    off_dir = np.zeros(3) if p.off_dir is None else p.off_dir
    t = arc[-1] * (np.arange(1, rings + 1) / (rings + 1))
    s, rx, rz, off = (np.interp(t, arc, dense[:, c]) for c in range(4))
    phi = 2 * np.pi * np.arange(segs) / segs
    # stagger alternate rings by half a segment for better-shaped triangles
    phi = phi[None, :] + (np.arange(rings) % 2)[:, None] * (np.pi / segs)
    centre = p.a + s[:, None] * ax + off[:, None] * off_dir
    ring = (centre[:, None, :] + (rx[:, None] * np.cos(phi))[..., None] * e1
            + (rz[:, None] * np.sin(phi))[..., None] * e2)
    pole_off = np.array([dense[0, 3], dense[-1, 3]])
    pts = np.vstack([p.a + pole_off[0] * off_dir, ring.reshape(-1, 3),
                     p.b + pole_off[1] * off_dir])
    j = np.arange(segs)
    jn = (j + 1) % segs
    first = 1 + j
    fan0 = np.c_[np.zeros(segs, np.int64), 1 + jn, first]
    r = np.arange(rings - 1)[:, None]
    v00 = 1 + r * segs + j
    v01 = 1 + r * segs + jn
    v10 = v00 + segs
    v11 = v01 + segs
    # staggered rings: odd rings are shifted +half a step, the diagonals follow the shift
    even = (r % 2 == 0)
    q1 = np.where(even[..., None], np.stack([v00, v01, v10], -1), np.stack([v00, v01, v11], -1))
    q2 = np.where(even[..., None], np.stack([v01, v11, v10], -1), np.stack([v00, v11, v10], -1))
    last = 1 + (rings - 1) * segs
    top = len(pts) - 1
    fan1 = np.c_[np.full(segs, top), last + j, last + jn]
    tris = np.vstack([fan0, q1.reshape(-1, 3), q2.reshape(-1, 3), fan1])
    return pts, tris


def _skin_weights(
    pts: np.ndarray, part_of: np.ndarray, parts: list[_Part], skel: Skeleton,
    seg_a: np.ndarray, seg_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) joint indices and normalised weights from distance to the candidate bones."""
    ab = seg_b - seg_a
    ab2 = np.maximum(np.einsum("jc,jc->j", ab, ab), 1e-12)
    rel = pts[:, None, :] - seg_a[None]
    t = np.clip(np.einsum("njc,jc->nj", rel, ab) / ab2, 0.0, 1.0)
    d = np.linalg.norm(rel - t[..., None] * ab[None], axis=-1)
    w = (d + 0.01) ** -4.0
    allowed = np.zeros((len(parts), skel.num_joints), dtype=bool)
    for i, p in enumerate(parts):
        allowed[i, [skel.index(b) for b in p.bones]] = True
    w = np.where(allowed[part_of], w, 0.0)
    k = NUM_INFLUENCES
    top = np.argsort(-w, axis=1)[:, :k]
    tw = np.take_along_axis(w, top, axis=1)
    tw /= tw.sum(axis=1, keepdims=True)
    tw = np.where(tw < 1e-3, 0.0, tw)
    tw /= tw.sum(axis=1, keepdims=True)
    top = np.where(tw > 0, top, top[:, :1])  # unused slots point at the main joint, weight 0
    return top.astype(np.int32), tw.astype(np.float32)


def vertex_normals(pts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals (N, 3) of a triangle mesh (outward for CCW faces)."""
    fn = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    n = np.zeros_like(pts)
    for c in range(3):
        for i in range(3):
            n[:, c] += np.bincount(tris[:, i], weights=fn[:, c], minlength=len(pts))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


# ----------------------------------------------------------------------------------------------
# Figure
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Figure:
    """A skinned triangle mesh and its skeleton, in the skeleton's frame (Y up, on y = 0).

    points (N, 3) float32; face_vertex_counts (F,) int32 (all 3); face_vertex_indices (3F,)
    int32 (counter-clockwise seen from outside); normals (N, 3) float32 vertex normals;
    joint_indices/joint_weights (N, 4) int32/float32 (rows sum to 1); parts (N,) int16 index
    into part_names; height: top of the head above the ground."""

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    normals: np.ndarray | None
    skeleton: Skeleton
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    parts: np.ndarray
    part_names: tuple[str, ...]
    height: float

    @property
    def triangles(self) -> np.ndarray:
        """Faces as (F, 3) point indices."""
        return self.face_vertex_indices.reshape(-1, 3)

    def posed(self, local_transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points and vertex normals (N, 3) float32 of the figure skinned (LBS) into a pose
        given as local joint transforms (J, 4, 4); normals recomputed from the posed mesh."""
        pts = pose_points(self.skeleton, self.points, self.joint_indices, self.joint_weights,
                          local_transforms)
        return pts, vertex_normals(pts.astype(np.float64), self.triangles).astype(np.float32)


def _target_points(resolution: str | int) -> int:
    if isinstance(resolution, str):
        table = {"default": DEFAULT_POINTS, "small": SMALL_POINTS}
        if resolution not in table:
            raise VdError(f"unknown figure resolution {resolution!r} (expected 'default', "
                          "'small' or a point count)")
        return table[resolution]
    if isinstance(resolution, bool) or not isinstance(resolution, int | np.integer):
        raise VdError(f"figure resolution {resolution!r} is not a name or an integer")
    if not 500 <= int(resolution) <= 5_000_000:
        raise VdError(f"figure resolution {resolution} out of range (expected 500..5000000)")
    return int(resolution)


def build_figure(resolution: str | int = "default") -> Figure:
    """Build the demo humanoid with about `resolution` points ("default" ≈ 25k, "small" ≈ 2k,
    or an integer target, matched within a few percent)."""
    target = _target_points(resolution)
    tpl = _template()
    parts, profiles = list(tpl.parts), tpl.profiles

    def count(h: float) -> int:
        total = 0
        for dense, arc in profiles:
            r, s = _ring_counts(dense, arc, h)
            total += r * s + 2
        return total

    lo, hi = 1e-4, 1.0  # spacing: count(lo) >= target >= count(hi)
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        if count(mid) >= target:
            lo = mid
        else:
            hi = mid
    h = lo if abs(count(lo) - target) <= abs(count(hi) - target) else hi

    all_pts, all_tris, part_of = [], [], []
    base = 0
    for i, (p, (dense, arc)) in enumerate(zip(parts, profiles, strict=True)):
        r, s = _ring_counts(dense, arc, h)
        pts, tris = _tube_mesh(p, dense, arc, r, s)
        all_pts.append(pts)
        all_tris.append(tris + base)
        part_of.append(np.full(len(pts), i, dtype=np.int16))
        base += len(pts)
    pts = np.vstack(all_pts)
    tris = np.vstack(all_tris)
    part = np.concatenate(part_of)
    pts[:, 1] -= tpl.ground  # stand on y = 0 (the lowest point of the exact surface)
    skel = tpl.skeleton
    idx, w = _skin_weights(pts, part, parts, skel, tpl.seg_a, tpl.seg_b)
    normals = vertex_normals(pts, tris)
    return Figure(
        points=pts.astype(np.float32),
        face_vertex_counts=np.full(len(tris), 3, dtype=np.int32),
        face_vertex_indices=tris.reshape(-1).astype(np.int32),
        normals=normals.astype(np.float32),
        skeleton=skel,
        joint_indices=idx,
        joint_weights=w,
        parts=part,
        part_names=tuple(p.name for p in parts),
        height=float(pts[:, 1].max()),
    )


def write_figure(
    stage: Usd.Stage, figure: Figure, root_path: str | Sdf.Path = "/Character"
) -> tuple[Sdf.Path, Sdf.Path]:
    """Write the figure as SkelRoot `root_path`, Skeleton `root_path/Skel` and skinned Mesh
    `root_path/Body` (see :func:`define_skinned_mesh`). Stage metadata the figure implies is
    filled in only where the root layer has none: upAxis Y, metersPerUnit 1, and defaultPrim
    = the SkelRoot when it is a root prim. Returns (mesh path, skeleton path)."""
    mesh_path, skel_path = define_skinned_mesh(
        stage, root_path, "Body", figure.points, figure.face_vertex_counts,
        figure.face_vertex_indices, figure.skeleton, figure.joint_indices, figure.joint_weights,
        figure.normals, skel_name="Skel",
    )
    if not stage.HasAuthoredMetadata(UsdGeom.Tokens.upAxis):
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    if not stage.HasAuthoredMetadata(UsdGeom.Tokens.metersPerUnit):
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = Sdf.Path(str(root_path))
    if not stage.HasDefaultPrim() and root.GetParentPath() == Sdf.Path.absoluteRootPath:
        stage.SetDefaultPrim(stage.GetPrimAtPath(root))
    return mesh_path, skel_path


# ----------------------------------------------------------------------------------------------
# Poses
# ----------------------------------------------------------------------------------------------


def _unit(v: Sequence[float]) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def _minimal_rotation(u: np.ndarray, v: np.ndarray) -> Rotation:
    """Smallest rotation taking unit vector u onto unit vector v."""
    c = np.cross(u, v)
    s = np.linalg.norm(c)
    dot = float(np.dot(u, v))
    if s < 1e-12:
        if dot > 0:
            return Rotation.identity()
        perp = np.cross(u, [1.0, 0, 0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(u, [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * _unit(perp))
    return Rotation.from_rotvec(c / s * np.arctan2(s, dot))


class _PoseBuilder:
    """Builds a local pose by aiming bones at skeleton-space directions, root to tip."""

    def __init__(self, skel: Skeleton) -> None:
        self.skel = skel
        self.local = np.array(skel.rest_local)

    def _bone_dir(self, j: int) -> np.ndarray:
        kids = self.skel.children(j)
        # towards the first child, or along the joint's own offset for a leaf
        v = self.skel.rest_local[kids[0] if len(kids) else j, 3, :3]
        return _unit(v)

    def rotate(self, joint: str, rot: Rotation) -> _PoseBuilder:
        """Pre-multiply the joint's local rotation (turn in its own frame)."""
        j = self.skel.index(joint)
        r = np.eye(4)
        r[:3, :3] = rot.as_matrix().T
        self.local[j] = r @ self.local[j]
        return self

    def euler(self, joint: str, xyz_deg: Sequence[float]) -> _PoseBuilder:
        return self.rotate(joint, Rotation.from_euler("xyz", xyz_deg, degrees=True))

    def aim(self, joint: str, world_dir: Sequence[float], twist_deg: float = 0.0) -> _PoseBuilder:
        """Set the joint's rotation so its bone (towards its first child, or its own offset for
        leaves) points along `world_dir` in skeleton space, given the current parent pose."""
        j = self.skel.index(joint)
        world = self.skel.world_transforms(self.local)
        p = int(self.skel.parents[j])
        parent_rows = world[p, :3, :3] if p >= 0 else np.eye(3)
        target = _unit(world_dir) @ parent_rows.T  # into the parent's frame (rows orthonormal)
        b = self._bone_dir(j)
        q = _minimal_rotation(b, _unit(target)) * Rotation.from_rotvec(
            np.radians(twist_deg) * b)
        self.local[j, :3, :3] = q.as_matrix().T
        return self

    def ground(self) -> _PoseBuilder:
        """Shift the root vertically so the lowest foot/toe joint is as high as in the rest
        pose (keeps the feet on the floor)."""
        feet = [self.skel.index(n) for n in ("LeftFoot", "RightFoot", "LeftToe", "RightToe")]
        rest_min = self.skel.joint_positions()[feet, 1].min()
        now_min = self.skel.joint_positions(self.local)[feet, 1].min()
        self.local[0, 3, 1] += rest_min - now_min
        return self

    def lift(self, dy: float) -> _PoseBuilder:
        self.local[0, 3, 1] += dy
        return self


def _both(b: _PoseBuilder, side_fn) -> None:
    for side, sgn in (("Left", 1.0), ("Right", -1.0)):
        side_fn(b, side, sgn)


def demo_key_poses(skeleton: Skeleton) -> dict[str, np.ndarray]:
    """Local transforms (J, 4, 4) of the demo's key poses, keyed by key-view name: "front",
    "back", "left", "right", "top", "bottom" (six clearly different poses) and "front_near" /
    "front_far" (two more along the front direction). See KEY_POSE_DESCRIPTIONS. Needs the
    figure's joint names (:func:`figure_skeleton`)."""
    poses: dict[str, np.ndarray] = {}

    b = _PoseBuilder(skeleton)  # front: wave
    b.euler("Spine", (0, 0, 4)).euler("Head", (0, 8, 10))
    b.aim("RightUpperArm", (-0.95, 0.22, 0.2)).aim("RightLowerArm", (-0.12, 1, 0.18))
    b.aim("RightHand", (-0.45, 1, 0.1), twist_deg=-20)
    b.aim("LeftUpperArm", (0.3, -1, 0.05)).aim("LeftLowerArm", (0.2, -1, 0.35))
    poses["front"] = b.ground().local

    b = _PoseBuilder(skeleton)  # back: arms up in a V
    b.euler("Chest", (-8, 0, 0)).euler("Neck", (-10, 0, 0)).euler("Head", (-15, 0, 0))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperArm", (g * 0.55, 1, -0.05))
          .aim(f"{s}LowerArm", (g * 0.45, 1, 0.05)).aim(f"{s}Hand", (g * 0.4, 1, 0.1)))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperLeg", (g * 0.12, -1, 0)))
    poses["back"] = b.ground().local

    b = _PoseBuilder(skeleton)  # left: front kick with the left leg
    b.euler("Spine", (-10, 0, 0)).euler("Chest", (-6, 0, 0))
    b.aim("LeftUpperLeg", (0.02, -0.3, 1)).aim("LeftLowerLeg", (0.02, -0.05, 1))
    b.aim("LeftFoot", (0, 0.5, 1)).aim("LeftToe", (0, 0.4, 1))
    b.aim("LeftUpperArm", (0.3, -0.75, -0.6)).aim("LeftLowerArm", (0.25, -0.5, -0.8))
    b.aim("RightUpperArm", (-0.45, -0.45, 0.75)).aim("RightLowerArm", (-0.1, 0.2, 1))
    poses["left"] = b.ground().local

    b = _PoseBuilder(skeleton)  # right: bow
    b.euler("Hips", (25, 0, 0)).euler("Spine", (20, 0, 0)).euler("Chest", (15, 0, 0))
    b.euler("Neck", (10, 0, 0))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperLeg", (g * 0.02, -1, -0.05)))
    b.aim("RightUpperArm", (-0.35, -0.6, 0.75)).aim("RightLowerArm", (0.9, 0.1, 0.45))
    b.aim("RightHand", (1, 0.1, 0.1))
    b.aim("LeftUpperArm", (0.25, -0.2, -1)).aim("LeftLowerArm", (0.1, 0.1, -1))
    _both(b, lambda b, s, g: b.aim(f"{s}Foot", (0, -0.38, 1)))
    poses["right"] = b.ground().local

    b = _PoseBuilder(skeleton)  # top: T-pose with a twist
    b.euler("Spine", (0, 20, 0)).euler("Chest", (0, 20, 0)).euler("Head", (0, 35, 0))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperArm", (g, 0.02, 0))
          .aim(f"{s}LowerArm", (g, 0.02, 0)).aim(f"{s}Hand", (g, 0, 0)))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperLeg", (g * 0.3, -1, 0))
          .aim(f"{s}LowerLeg", (g * 0.3, -1, 0)).aim(f"{s}Foot", (g * 0.1, -0.38, 1)))
    poses["top"] = b.ground().local

    b = _PoseBuilder(skeleton)  # bottom: deep crouch
    b.euler("Spine", (30, 0, 0)).euler("Chest", (10, 0, 0)).euler("Head", (-30, 0, 0))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperLeg", (g * 0.3, 0.17, 0.95))
          .aim(f"{s}LowerLeg", (g * 0.05, -0.87, -0.5)).aim(f"{s}Foot", (g * 0.15, -0.38, 1))
          .aim(f"{s}Toe", (g * 0.15, 0, 1)))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperArm", (g * 0.25, -0.1, 1))
          .aim(f"{s}LowerArm", (g * 0.1, 0.1, 1)))
    poses["bottom"] = b.ground().local

    b = _PoseBuilder(skeleton)  # front_near: jump preparation
    b.euler("Spine", (30, 0, 0)).euler("Chest", (10, 0, 0)).euler("Head", (-25, 0, 0))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperLeg", (g * 0.12, -0.5, 0.87))
          .aim(f"{s}LowerLeg", (g * 0.05, -0.77, -0.64)).aim(f"{s}Foot", (g * 0.1, -0.38, 1)))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperArm", (g * 0.2, -0.55, -0.85))
          .aim(f"{s}LowerArm", (g * 0.15, -0.3, -1)))
    poses["front_near"] = b.ground().local

    b = _PoseBuilder(skeleton)  # front_far: leap
    b.euler("Spine", (-8, 0, 0)).euler("Chest", (-6, 0, 0)).euler("Head", (-10, 0, 0))
    _both(b, lambda b, s, g: b.aim(f"{s}UpperArm", (g * 0.35, 1, 0.35))
          .aim(f"{s}LowerArm", (g * 0.25, 1, 0.5)))
    b.aim("LeftUpperLeg", (0.05, -0.1, 1)).aim("LeftLowerLeg", (0.05, -1, 0.1))
    b.aim("LeftFoot", (0, -0.7, 0.7))
    b.aim("RightUpperLeg", (-0.05, -0.85, -0.5)).aim("RightLowerLeg", (-0.05, -0.5, -0.87))
    b.aim("RightFoot", (0, -0.9, -0.3))
    poses["front_far"] = b.ground().lift(0.35).local
    return poses


def random_pose(skeleton: Skeleton, rng: np.random.Generator, scale: float = 0.3) -> np.ndarray:
    """A random pose (J, 4, 4): every joint's rest rotation pre-multiplied by a rotation about a
    random axis with a normal(0, `scale`) angle in radians; rest translations kept."""
    rv = rng.normal(scale=scale, size=(skeleton.num_joints, 3)) / np.sqrt(3.0)
    r = np.tile(np.eye(4), (skeleton.num_joints, 1, 1))
    r[:, :3, :3] = np.swapaxes(Rotation.from_rotvec(rv).as_matrix(), -1, -2)
    return r @ skeleton.rest_local


# ----------------------------------------------------------------------------------------------
# Up axis and units
# ----------------------------------------------------------------------------------------------

#: Row-vector rotation taking the figure's Y-up frame to a Z-up one: x → x, y → z, z → −y
#: (the figure then faces −Y, Blender's front view, and keeps its left on +X).
Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class FigureFrame:
    """The frame the demo is built in: ``up_axis`` ``"Y"`` or ``"Z"`` and ``meters_per_unit``
    (the figure is 1.8 m tall whatever the unit). Everything the figure module makes is in its
    native frame (Y up, metres); these maps carry it into this one exactly — points by
    ``p · R · s`` (``R`` = identity or :data:`Y_TO_Z`, ``s`` = 1 / meters_per_unit), directions
    by ``R``, and transforms by the change of basis ``C⁻¹ M C`` (rotations stay rotations)."""

    up_axis: str = "Y"
    meters_per_unit: float = 1.0

    def __post_init__(self) -> None:
        if self.up_axis not in ("Y", "Z"):
            raise VdError(f"up axis {self.up_axis!r} must be Y or Z")
        m = float(self.meters_per_unit)
        if not (np.isfinite(m) and m > 0):
            raise VdError(f"metersPerUnit {self.meters_per_unit!r} must be finite and > 0")

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) row-vector rotation native (Y up) → this frame."""
        return Y_TO_Z.copy() if self.up_axis == "Z" else np.eye(3)

    @property
    def scale(self) -> float:
        """Units per metre."""
        return 1.0 / float(self.meters_per_unit)

    @property
    def up(self) -> np.ndarray:
        """The unit up direction in this frame."""
        return np.array([0.0, 1.0, 0.0]) @ self.rotation

    @property
    def native(self) -> bool:
        """True for Y up in metres (the maps are identities)."""
        return self.up_axis == "Y" and float(self.meters_per_unit) == 1.0

    def points(self, p) -> np.ndarray:
        """Native points (..., 3) in this frame (float64)."""
        return np.asarray(p, dtype=np.float64) @ self.rotation * self.scale

    def directions(self, v) -> np.ndarray:
        """Native directions (..., 3) in this frame (unit stays unit)."""
        return np.asarray(v, dtype=np.float64) @ self.rotation

    def _basis(self) -> tuple[np.ndarray, np.ndarray]:
        C = np.eye(4)
        C[:3, :3] = self.rotation * self.scale
        return C, np.linalg.inv(C)

    def transforms(self, M) -> np.ndarray:
        """Native row-vector transforms (..., 4, 4) (joint transforms, poses) as ``C⁻¹ M C``."""
        C, Ci = self._basis()
        return Ci @ np.asarray(M, dtype=np.float64) @ C

    def rigid(self, M) -> np.ndarray:
        """A native rigid camera-to-world transform (4, 4) in this frame, unscaled: the camera's
        own axes rotate with the world (``R_cam · R``) and its centre moves as a point."""
        M = np.asarray(M, dtype=np.float64)
        out = np.eye(4)
        out[:3, :3] = M[:3, :3] @ self.rotation
        out[3, :3] = self.points(M[3, :3])
        return out

    def figure(self, fig: Figure) -> Figure:
        """`fig` (native) in this frame: points, normals, skeleton rest/bind transforms."""
        if self.native:
            return fig
        sk = fig.skeleton
        skel = Skeleton(sk.joints, sk.parents, self.transforms(sk.rest_local),
                        self.transforms(sk.bind_world))
        normals = None if fig.normals is None else \
            self.directions(fig.normals).astype(np.float32)
        return Figure(self.points(fig.points).astype(np.float32), fig.face_vertex_counts,
                      fig.face_vertex_indices, normals, skel, fig.joint_indices,
                      fig.joint_weights, fig.parts, fig.part_names, fig.height * self.scale)
