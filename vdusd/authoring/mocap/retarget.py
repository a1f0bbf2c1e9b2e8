"""Retarget a motion capture onto a character's skeleton (book §6.2).

**Joint map.** A map pairs character (target) joints with capture (source) joints. Names match
a joint when they equal its name (the last component of its UsdSkel path, or the BVH name) or
are a suffix of it (``LeftArm`` matches ``mixamorig:LeftArm``); an exact name wins over a
suffix, and a suffix that matches several joints is ambiguous (VdError). Without ``--map``
the built-in maps of :data:`SCHEMES` (CMU BVH, Mixamo, the demo figure, over one canonical
vocabulary) are tried on both skeletons and the scheme matching the most joints is used on
each side. A JSON map is ``{"joints": {"<character joint>": "<capture joint>", ...}}``; a
name that matches no joint of its skeleton is a VdError.

**Frames.** The capture's frame is carried into the character's skeleton space by the
similarity ``x_t = k · A · x_s``: ``A`` rotates the capture's up axis onto the character's
(Y up to Z up is +90° about X, so the capture's +Z, its usual facing, becomes −Y), ``k`` is
the scale: ``"auto"`` (default) the ratio of the top mapped joint's rest height above the
lowest rest joint, character over capture (so legs of another length still reach the
ground; where that joint is the lowest, the ratio of the mapped joints' rest heights),
``"units"`` the ratio of metres per unit, or a number.

**Rest-pose alignment and bone directions.** For each mapped character joint ``j`` with
capture joint ``s`` the world rotation is ``Q_j = W · D_s · O_j · T_j``: ``T_j`` the character's
rest world rotation, ``O_j`` the rotation carrying the character's rest bones of ``j`` (to its
mapped children) onto the capture's rest bones (minimal rotation for one bone, the
least-squares rotation for several; the rest poses may differ, T-pose against A-pose), ``D_s``
the capture joint's world rotation change from its rest pose (``A``-conjugated), and ``W`` the
rotation that turns the result onto the capture's posed bone directions (minimal for one bone,
least squares for several). So every mapped bone whose capture bone is not of zero length keeps
the capture's world direction exactly when it is its joint's only such bone (and when several
agree, as they do between skeletons of one shape); the twist about it is the capture's. A
mapped joint without mapped children gets a bone to its skin centroid when ``leaf_targets``
gives one (:func:`retarget`). Bone lengths stay the character's; unmapped joints keep their
rest local rotation. The topmost
mapped joint follows the capture's root motion (``k · A`` times its position).

Everything is vectorised over frames (one loop over joints).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from vdusd.authoring.mocap.capture import Capture
from vdusd.authoring.posing.skeleton import Skeleton
from vdusd.errors import VdError

__all__ = ["SCHEMES", "JointMap", "RetargetResult", "load_joint_map", "resolve_joint_map",
           "retarget", "skin_centroids", "up_alignment"]

_CANON = ("Hips", "Spine", "Chest", "Neck", "Head", "LeftClavicle", "LeftUpperArm",
          "LeftLowerArm", "LeftHand", "RightClavicle", "RightUpperArm", "RightLowerArm",
          "RightHand", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe", "RightUpperLeg",
          "RightLowerLeg", "RightFoot", "RightToe")


def _sided(spec: Mapping[str, str]) -> dict[str, str]:
    out = {}
    for k, v in spec.items():
        if k.startswith("Side"):
            for side in ("Left", "Right"):
                out[k.replace("Side", side)] = v.replace("Side", side)
        else:
            out[k] = v
    return out


SCHEMES: dict[str, dict[str, str]] = {
    "demo": {c: c for c in _CANON},
    "cmu": _sided({"Hips": "Hips", "Spine": "Spine", "Chest": "Spine1", "Neck": "Neck1",
                   "Head": "Head", "SideClavicle": "SideShoulder", "SideUpperArm": "SideArm",
                   "SideLowerArm": "SideForeArm", "SideHand": "SideHand",
                   "SideUpperLeg": "SideUpLeg", "SideLowerLeg": "SideLeg",
                   "SideFoot": "SideFoot", "SideToe": "SideToeBase"}),
    "mixamo": _sided({"Hips": "Hips", "Spine": "Spine", "Chest": "Spine2", "Neck": "Neck",
                      "Head": "Head", "SideClavicle": "SideShoulder", "SideUpperArm": "SideArm",
                      "SideLowerArm": "SideForeArm", "SideHand": "SideHand",
                      "SideUpperLeg": "SideUpLeg", "SideLowerLeg": "SideLeg",
                      "SideFoot": "SideFoot", "SideToe": "SideToeBase"}),
}
"""Built-in joint names per naming scheme, keyed by one canonical vocabulary (the demo
figure's joint names): CMU BVH (the cgspeed conversion), Mixamo (``mixamorig:`` prefixes match
by suffix) and the demo."""


def _find(names: Sequence[str], wanted: str) -> list[int]:
    """Indices of the joints `wanted` names: the exact name, else every suffix match."""
    exact = [i for i, n in enumerate(names) if n == wanted]
    if exact:
        return exact
    return [i for i, n in enumerate(names) if n.endswith(wanted)]


def _leaf(path: str) -> str:
    return path.rsplit("/", 1)[-1]


@dataclass
class JointMap:
    """Resolved pairs (character joint index, capture joint index), the map's origin (a file,
    or ``"scheme:<character>/<capture>"``) and the character joints left unmapped."""

    pairs: list[tuple[int, int]]
    origin: str
    unmapped: list[str] = field(default_factory=list)


def load_joint_map(path: str | os.PathLike[str]) -> dict[str, str]:
    """Read a joint map JSON ``{"joints": {"<character joint>": "<capture joint>"}}`` (through
    :func:`vdusd.json_input.load_json`); VdError naming the file for any other shape."""
    from vdusd.json_input import load_json

    doc = load_json(path, what="a joint map JSON")
    joints = doc.get("joints") if isinstance(doc, dict) else None
    if not isinstance(joints, dict) or not joints or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in joints.items()):
        raise VdError('a joint map must be {"joints": {"<character joint>": "<capture joint>", '
                      "...}} with at least one pair of names", file=str(path))
    return dict(joints)


def _detect(names: Sequence[str]) -> tuple[str, dict[str, int]]:
    """The scheme matching the most of `names`, and canonical name -> joint index under it."""
    best, found = "demo", {}
    for scheme, table in SCHEMES.items():
        got = {}
        for canon, name in table.items():
            hits = _find(names, name)
            if len(hits) == 1:
                got[canon] = hits[0]
        if len(got) > len(found):
            best, found = scheme, got
    return best, found


def resolve_joint_map(target: Skeleton, capture: Capture,
                      joint_map: Mapping[str, str] | None = None, *,
                      file: str | None = None) -> JointMap:
    """Pair the character's joints with the capture's: through `joint_map` (character name ->
    capture name, module doc for the matching; VdError naming `file` for a name matching no
    joint or several), else through the best built-in scheme on each side. VdError when fewer
    than two joints pair up."""
    tnames = [_leaf(j) for j in target.joints]
    snames = list(capture.names)
    pairs: list[tuple[int, int]] = []
    if joint_map is not None:
        for tn, sn in joint_map.items():
            for side, names, name in (("character", tnames, tn), ("capture", snames, sn)):
                hits = _find(names, name)
                if not hits:
                    raise VdError(f"joint map names {side} joint {name!r}, which is not a "
                                  f"joint of the {side} (its joints: {', '.join(names)})",
                                  file=file)
                if len(hits) > 1:
                    raise VdError(f"joint map name {name!r} matches {len(hits)} {side} joints "
                                  f"({', '.join(names[h] for h in hits)}); give a longer name",
                                  file=file)
            pairs.append((_find(tnames, tn)[0], _find(snames, sn)[0]))
        origin = file or "joint map"
    else:
        tscheme, tfound = _detect(tnames)
        sscheme, sfound = _detect(snames)
        pairs = [(tfound[c], sfound[c]) for c in _CANON if c in tfound and c in sfound]
        origin = f"scheme:{tscheme}/{sscheme}"
    seen: dict[int, int] = {}
    for t, s in pairs:
        if t in seen:
            raise VdError(f"character joint {tnames[t]!r} is mapped twice", file=file)
        seen[t] = s
    if len(pairs) < 2:
        raise VdError(f"only {len(pairs)} joint(s) of the character pair with the capture's "
                      f"({origin}); give a joint map with --map", file=file or capture.file)
    mapped = {t for t, _ in pairs}
    return JointMap(sorted(pairs, key=lambda p: p[0]), origin,
                    [target.joints[j] for j in range(target.num_joints) if j not in mapped])


def up_alignment(source_up: str, target_up: str) -> np.ndarray:
    """Rotation (3, 3), column-vector, carrying the source frame's up axis onto the target's:
    identity, +90° about X (Y up -> Z up) or −90° about X (Z up -> Y up)."""
    if source_up == target_up:
        return np.eye(3)
    if (source_up, target_up) == ("Y", "Z"):
        return np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    if (source_up, target_up) == ("Z", "Y"):
        return np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    raise VdError(f"up axes {source_up!r} and {target_up!r} must be Y or Z")


def _minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) taking unit vectors a (..., 3) onto unit vectors b by the
    smallest angle (180° about an axis perpendicular to a when they are opposite)."""
    v = np.cross(a, b)
    c = np.einsum("...i,...i->...", a, b)
    vx = np.zeros(a.shape[:-1] + (3, 3))
    vx[..., 0, 1], vx[..., 0, 2], vx[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    vx[..., 1, 0], vx[..., 2, 0], vx[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    opposite = c < -1 + 1e-12
    denom = np.where(opposite, 1.0, 1.0 + c)
    R = np.eye(3) + vx + (vx @ vx) / denom[..., None, None]
    if np.any(opposite):
        aa = a[opposite]
        perp = np.cross(aa, np.where(np.abs(aa[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
        R[opposite] = 2 * perp[:, :, None] * perp[:, None, :] - np.eye(3)
    return R


def _fit_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) taking the unit vectors a (..., n, 3) onto b (..., n, 3): minimal
    for n = 1, least squares (Kabsch) for n > 1; identity for n = 0."""
    n = a.shape[-2]
    if n == 0:
        return np.broadcast_to(np.eye(3), a.shape[:-2] + (3, 3)).copy()
    if n == 1:
        return _minimal_rotation(a[..., 0, :], b[..., 0, :])
    H = np.swapaxes(a, -1, -2) @ b  # (..., 3, 3) = sum a_i b_i^T
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    # nearly parallel bones leave the fit ill-posed about their common axis: fall back to the
    # minimal rotation of their mean
    spread = np.linalg.svd(a, compute_uv=False)
    flat = spread[..., 1] < 1e-6 if spread.shape[-1] > 1 else np.ones(a.shape[:-2], bool)
    if np.any(flat):
        ma = a.sum(-2)
        mb = b.sum(-2)
        ma /= np.linalg.norm(ma, axis=-1, keepdims=True)
        mb /= np.linalg.norm(mb, axis=-1, keepdims=True)
        R[flat] = _minimal_rotation(ma[flat], mb[flat])
    return R


@dataclass
class RetargetResult:
    """Retargeted poses: local (K, J, 4, 4) row-vector transforms of the character's joints at
    the K capture frames asked for; the similarity (scale, rotation A) from the capture frame
    to the character's skeleton space; the joint map; the bones whose direction is kept
    exactly (pairs of character joint indices, parent joint first)."""

    local: np.ndarray
    scale: float
    rotation: np.ndarray
    joint_map: JointMap
    bones: list[tuple[int, int]]
    warnings: list[str] = field(default_factory=list)

    def to_target(self, points: np.ndarray) -> np.ndarray:
        """Capture-frame points (..., 3) in the character's skeleton space."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def skin_centroids(skeleton: Skeleton, bindings: Sequence[tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]]
                   ) -> dict[int, np.ndarray]:
    """Per joint, the skin-weighted centroid of the points it moves, in the rest pose's
    skeleton space: `bindings` holds (points (N, 3) in skeleton space at the bind pose, joint
    indices (N, k), joint weights (N, k)) per mesh; each joint's centroid is carried from the
    bind pose to the rest pose rigidly with that joint. Joints moving no point are left out."""
    J = skeleton.num_joints
    acc = np.zeros((J, 3))
    wsum = np.zeros(J)
    for pts, idx, w in bindings:
        pts = np.asarray(pts, dtype=np.float64)
        idx = np.asarray(idx, dtype=np.int64)
        w = np.asarray(w, dtype=np.float64)
        ok = (idx >= 0) & (idx < J) & (w > 0)
        rows = np.broadcast_to(np.arange(len(pts))[:, None], idx.shape)[ok]
        np.add.at(acc, idx[ok], w[ok][:, None] * pts[rows])
        np.add.at(wsum, idx[ok], w[ok])
    rest_world = skeleton.rest_world()
    out = {}
    for j in np.flatnonzero(wsum > 0):
        c = np.append(acc[j] / wsum[j], 1.0) @ np.linalg.inv(skeleton.bind_world[j]) \
            @ rest_world[j]
        out[int(j)] = c[:3]
    return out


def _height(world_pos: np.ndarray, joint: int, up: int) -> float:
    return float(world_pos[joint, up] - world_pos[:, up].min())


def retarget(capture: Capture, frames: Sequence[int], target: Skeleton, *,
             target_up: str = "Y", target_meters_per_unit: float = 1.0,
             joint_map: JointMap | None = None, scale: str | float = "auto",
             leaf_targets: Mapping[int, np.ndarray] | None = None) -> RetargetResult:
    """Retarget capture frames `frames` (counted from 1) onto `target` (module doc): local
    transforms (K, J, 4, 4) of the character's joints. `leaf_targets` (character joint index ->
    a rest skeleton-space point, e.g. :func:`skin_centroids` of the points it moves) gives mapped
    joints without mapped children a bone too: from the joint to that point, turned onto the
    capture joint's direction to the centroid of its own descendants (a hand follows the
    capture's hand, an arm whose joint is a leaf hangs as the capture's arm does). VdError for
    frames outside the capture, an unusable joint map or scale."""
    jm = joint_map or resolve_joint_map(target, capture)
    A = up_alignment(capture.up_axis, target_up)
    up_t = 1 if target_up == "Y" else 2
    up_s = 1 if capture.up_axis == "Y" else 2
    s_rest = capture.world_transforms()[0]
    s_pose = capture.world_transforms(frames)
    t_rest_local = np.asarray(target.rest_local)
    t_rest = target.rest_world()
    tmap = dict(jm.pairs)
    parents = np.asarray(target.parents)

    def top_mapped(j: int) -> bool:
        p = parents[j]
        while p >= 0:
            if int(p) in tmap:
                return False
            p = parents[p]
        return True

    tops = [t for t in tmap if top_mapped(t)]
    if isinstance(scale, str) and scale == "auto":
        t0 = tops[0]
        hs = _height(s_rest[:, 3, :3], tmap[t0], up_s)
        ht = _height(t_rest[:, 3, :3], t0, up_t)
        if hs <= 1e-9 * max(float(np.ptp(s_rest[:, 3, :3])), 1e-300) or \
                ht <= 1e-9 * max(float(np.ptp(t_rest[:, 3, :3])), 1e-300):
            # the top mapped joint is at the bottom of a rest pose (legs as leaf joints at the
            # hips): the ratio of the mapped joints' rest heights instead
            ts = np.array([t for t, _ in jm.pairs])
            ss = np.array([s for _, s in jm.pairs])
            hs = float(np.ptp(s_rest[ss, 3, up_s]))
            ht = float(np.ptp(t_rest[ts, 3, up_t]))
        if hs <= 1e-12 or ht <= 1e-12:
            raise VdError("cannot scale by height: the mapped joints lie level in a rest pose "
                          "(give --scale units or a number)", file=capture.file)
        k = ht / hs
    elif isinstance(scale, str) and scale == "units":
        k = capture.meters_per_unit / float(target_meters_per_unit)
    else:
        k = float(scale)
        if not np.isfinite(k) or k <= 0:
            raise VdError(f"scale {scale!r} must be auto, units or a number > 0")
    # column-vector rotations and positions, everything in the character's skeleton space
    def rotations(world: np.ndarray) -> np.ndarray:
        """Column-vector world rotations, a uniform scale (a USD capture's world transform)
        divided out."""
        R = np.swapaxes(world[..., :3, :3], -1, -2)
        return R / np.cbrt(np.linalg.det(R))[..., None, None]

    Rs_rest = A @ rotations(s_rest) @ A.T                              # (J, 3, 3)
    Rs_pose = A @ rotations(s_pose) @ A.T                              # (K, J, 3, 3)
    Ps_rest = k * s_rest[:, 3, :3] @ A.T
    Ps_pose = k * s_pose[..., 3, :3] @ A.T
    Tr = np.swapaxes(t_rest[:, :3, :3], -1, -2)
    Pt = t_rest[:, 3, :3]
    K, J = s_pose.shape[0], target.num_joints
    children = {j: [int(c) for c in np.flatnonzero(parents == j) if int(c) in tmap]
                for j in range(J)}
    s_desc: dict[int, list[int]] = {}
    for sj in range(len(capture.parents)):
        anc = int(capture.parents[sj])
        while anc >= 0:
            s_desc.setdefault(anc, []).append(sj)
            anc = int(capture.parents[anc])

    def leaf_bone(j: int, s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(character rest bone, capture rest bone, capture posed bones (K, 3)) of a mapped
        joint without mapped children, or None."""
        if children[j] or not leaf_targets or j not in leaf_targets or s not in s_desc:
            return None
        d = s_desc[s]
        bt = np.asarray(leaf_targets[j], dtype=np.float64) - Pt[j]
        bs = Ps_rest[d].mean(0) - Ps_rest[s]
        if np.linalg.norm(bt) < 1e-12 or np.linalg.norm(bs) < 1e-9 * max(k, 1e-12):
            return None
        return bt, bs, Ps_pose[:, d].mean(1) - Ps_pose[:, s]
    Q = np.empty((K, J, 3, 3))
    P = np.empty((K, J, 3))
    bones: list[tuple[int, int]] = []
    for j in range(J):
        p = int(parents[j])
        Lrest = t_rest_local[j, :3, :3].T
        if j not in tmap:
            Q[:, j] = Lrest if p < 0 else Q[:, p] @ Lrest
        else:
            s = tmap[j]
            used = []
            for c in children[j]:
                bs = Ps_rest[tmap[c]] - Ps_rest[s]
                bt = Pt[c] - Pt[j]
                if np.linalg.norm(bs) > 1e-9 * max(k, 1e-12) and np.linalg.norm(bt) > 1e-12:
                    used.append(c)
            bt = np.array([Pt[c] - Pt[j] for c in used]).reshape(-1, 3)
            bs = np.array([Ps_rest[tmap[c]] - Ps_rest[s] for c in used]).reshape(-1, 3)
            want = np.stack([Ps_pose[:, tmap[c]] - Ps_pose[:, s] for c in used], axis=1) \
                if used else np.zeros((K, 0, 3))
            leaf = leaf_bone(j, s)
            if leaf is not None:
                bt, bs, want = leaf[0][None], leaf[1][None], leaf[2][:, None, :]
            bt_u = _unit_rows(bt) if len(bt) else bt
            bs_u = _unit_rows(bs) if len(bs) else bs
            Orest = _fit_rotation(bt_u, bs_u)
            D = Rs_pose[:, s] @ Rs_rest[s].T
            base = D @ Orest @ Tr[j]                                       # (K, 3, 3)
            if len(bt):
                cur = np.einsum("kab,nb->kna", D @ Orest, bt_u)
                want = want / np.maximum(np.linalg.norm(want, axis=-1, keepdims=True), 1e-300)
                base = _fit_rotation(cur, want) @ base
                if len(used) == 1:
                    bones.append((j, used[0]))
            Q[:, j] = base
        if j in tmap and j in tops:
            P[:, j] = Ps_pose[:, tmap[j]]
        else:
            t_local = t_rest_local[j, 3, :3]
            P[:, j] = t_local if p < 0 else P[:, p] + np.einsum("kab,b->ka", Q[:, p], t_local)
    local = np.zeros((K, J, 4, 4))
    local[..., 3, 3] = 1.0
    for j in range(J):
        p = int(parents[j])
        L = Q[:, j] if p < 0 else np.swapaxes(Q[:, p], -1, -2) @ Q[:, j]
        t = P[:, j] if p < 0 else np.einsum("kba,kb->ka", Q[:, p], P[:, j] - P[:, p])
        local[:, j, :3, :3] = np.swapaxes(L, -1, -2)
        local[:, j, 3, :3] = t
    warnings = []
    if jm.unmapped:
        warnings.append(f"{len(jm.unmapped)} character joint(s) have no capture joint and "
                        f"keep their rest rotation: {', '.join(_leaf(u) for u in jm.unmapped)}")
    return RetargetResult(local, float(k), A, jm, bones, warnings)
