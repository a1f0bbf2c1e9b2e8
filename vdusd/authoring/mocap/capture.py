"""A motion capture as UsdSkel data: a Skeleton and a SkelAnimation (``vdusd import-bvh``), and
the one in-memory type the retargeting reads, from a BVH file or from a SkelAnimation already in
USD (a TD's mocap).

Layout of a capture layer written by :func:`write_capture`::

    /Capture             SkelRoot (defaultPrim)
    /Capture/Skeleton    Skeleton: joints (BVH names made valid identifiers, end sites as
                         ``<parent>_end`` leaves), jointNames (the names as written in the BVH),
                         restTransforms (the offsets), bindTransforms (their world transforms),
                         skel:animationSource -> /Capture/Animation; custom ``bvh:channels``
                         (string[], each joint's channel list) and ``bvh:endSite`` (bool[])
    /Capture/Animation   SkelAnimation: translations (float3), rotations (quatf), scales (half3)
                         time-sampled at time codes 1..F (BVH frame k at time code k); custom
                         ``bvh:motion`` (double[], the frame's channel values exactly as read)
                         and ``bvh:frameTime`` (double, seconds)

The layer states upAxis and metersPerUnit (the capture's length unit), timeCodesPerSecond =
framesPerSecond = 1 / Frame Time, and start/end time codes 1 and F. The lossless ``bvh:*``
values make BVH -> USD -> BVH exact; UsdSkel's own float values give the joint transforms.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt
from scipy.spatial.transform import Rotation

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.mocap.bvh import Bvh, BvhJoint
from vdusd.errors import VdError

__all__ = ["UNITS", "Capture", "capture_from_bvh", "parse_units", "read_capture",
           "write_capture"]

UNITS = {"mm": 0.001, "cm": 0.01, "dm": 0.1, "m": 1.0, "in": 0.0254, "ft": 0.3048}
"""Length units --units accepts by name (metres per unit); a positive number is taken as is."""
CAPTURE_ROOT = "/Capture"
SKELETON = "/Capture/Skeleton"
ANIMATION = "/Capture/Animation"


def parse_units(text: str | float) -> float:
    """Metres per unit of a --units value: a name of :data:`UNITS` or a positive number."""
    if isinstance(text, str) and text.strip().lower() in UNITS:
        return UNITS[text.strip().lower()]
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value) or value <= 0:
        raise VdError(f"--units {text!r} is not one of {', '.join(UNITS)} or a positive number "
                      "of metres per unit")
    return value


@dataclass
class Capture:
    """A capture's skeleton and motion, whatever file it came from.

    joints: UsdSkel joint paths (parents first). names: the joints' names in the source.
    parents: (J,) int, -1 for roots. rest_local: (J, 4, 4) row-vector rest transforms (the
    pose retargeting aligns to). end_sites: (J,) bool. frame_time: seconds per frame.
    times: the time code of every frame (F,), frame k (from 1) at ``times[k-1]``. up_axis and
    meters_per_unit: the capture's frame. file: the source file. bvh: the parsed BVH when the
    capture came from one (or carries its lossless values)."""

    joints: tuple[str, ...]
    names: tuple[str, ...]
    parents: np.ndarray
    rest_local: np.ndarray
    end_sites: np.ndarray
    frame_time: float
    times: np.ndarray
    up_axis: str
    meters_per_unit: float
    file: str
    bvh: Bvh | None = None
    _stage: Usd.Stage | None = None
    _anim: str | None = None
    to_world: np.ndarray | None = None
    """Row-vector 4×4 from skeleton space to the capture's world (the Skeleton prim's
    local-to-world transform in a USD capture, e.g. an exporter's armature rotation); None:
    identity (a BVH)."""

    @property
    def num_frames(self) -> int:
        """Number of frames F."""
        return len(self.times)

    def check_frames(self, frames: Sequence[int]) -> np.ndarray:
        """`frames` (counted from 1) as 0-based rows; VdError naming the file for a frame
        outside 1..F."""
        f = np.asarray(frames, dtype=np.int64).reshape(-1)
        bad = f[(f < 1) | (f > self.num_frames)]
        if bad.size:
            raise VdError(f"key frame {int(bad[0])} is outside the capture's frames 1.."
                          f"{self.num_frames} (BVH frames are counted from 1)", file=self.file)
        return f - 1

    def local_transforms(self, frames: Sequence[int]) -> np.ndarray:
        """Row-vector local transforms (K, J, 4, 4) of the capture frames `frames` (from 1)."""
        rows = self.check_frames(frames)
        if self.bvh is not None:
            return self.bvh.local_transforms(rows)
        anim = UsdSkel.Animation(self._stage.GetPrimAtPath(self._anim))
        query = UsdSkel.Cache().GetAnimQuery(anim)
        mapper = UsdSkel.AnimMapper(Vt.TokenArray([str(j) for j in anim.GetJointsAttr().Get()]),
                                    Vt.TokenArray(list(self.joints)))
        out = np.empty((len(rows), len(self.joints), 4, 4))
        rest = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(self.rest_local))
        for k, r in enumerate(rows):
            values = query.ComputeJointLocalTransforms(Usd.TimeCode(float(self.times[r])))
            out[k] = np.asarray(mapper.RemapTransforms(values, rest), dtype=np.float64)
        return out

    def world_transforms(self, frames: Sequence[int] | None = None,
                         local: np.ndarray | None = None) -> np.ndarray:
        """Row-vector capture-space transforms (K, J, 4, 4) of `frames` (or of `local`; the rest
        pose when both are None)."""
        if local is None:
            local = self.rest_local[None] if frames is None else self.local_transforms(frames)
        world = np.empty_like(local)
        for j, p in enumerate(self.parents):
            world[..., j, :, :] = local[..., j, :, :] if p < 0 else \
                local[..., j, :, :] @ world[..., p, :, :]
        return world if self.to_world is None else world @ self.to_world


def _joint_paths(bvh: Bvh) -> tuple[str, ...]:
    """UsdSkel joint paths of the BVH joints: each name made a valid identifier, unique among
    its siblings, joined to its parent's path."""
    paths: list[str] = []
    taken: set[str] = set()
    for joint in bvh.joints:
        base = Tf.MakeValidIdentifier(joint.name)
        parent = paths[joint.parent] + "/" if joint.parent >= 0 else ""
        name, k = base, 1
        while parent + name in taken:
            name, k = f"{base}_{k}", k + 1
        taken.add(parent + name)
        paths.append(parent + name)
    return tuple(paths)


def capture_from_bvh(bvh: Bvh, *, meters_per_unit: float = 0.01, up_axis: str = "Y") -> Capture:
    """The :class:`Capture` of a parsed BVH, in its file's unit and up axis as given."""
    if up_axis not in ("Y", "Z"):
        raise VdError(f"up axis {up_axis!r} must be Y or Z", file=bvh.file)
    return Capture(_joint_paths(bvh), tuple(bvh.names), bvh.parents, bvh.rest_local(),
                   np.array([j.end_site for j in bvh.joints]), bvh.frame_time,
                   np.arange(1, bvh.num_frames + 1, dtype=np.float64), up_axis,
                   float(meters_per_unit), bvh.file or "", bvh)


def _vt_matrices(m: np.ndarray) -> Vt.Matrix4dArray:
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(m, dtype=np.float64))


def write_capture(capture: Capture, output: str | os.PathLike[str], *,
                  comment: str = "vdusd import-bvh") -> Path:
    """Write `capture` (from a BVH) as a capture layer (module doc) at `output` (.usda, .usdc
    or .usd), atomically through the output guard. Returns the path written."""
    if capture.bvh is None:
        raise VdError("only a capture read from a BVH file can be written as a capture layer",
                      file=capture.file)
    out = check_output_path(output)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise VdError("the capture layer must end in .usda, .usdc or .usd", file=str(out))
    bvh = capture.bvh
    layer = Sdf.Layer.CreateAnonymous(out.suffix)
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, capture.up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, capture.meters_per_unit)
    root = UsdSkel.Root.Define(stage, CAPTURE_ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, SKELETON)
    skel.CreateJointsAttr(Vt.TokenArray(list(capture.joints)))
    skel.CreateJointNamesAttr(Vt.TokenArray(list(capture.names)))
    skel.CreateRestTransformsAttr(_vt_matrices(capture.rest_local))
    skel.CreateBindTransformsAttr(_vt_matrices(capture.world_transforms()[0]))
    prim = skel.GetPrim()
    prim.CreateAttribute("bvh:channels", Sdf.ValueTypeNames.StringArray, custom=True).Set(
        [" ".join(j.channels) for j in bvh.joints])
    prim.CreateAttribute("bvh:endSite", Sdf.ValueTypeNames.BoolArray, custom=True).Set(
        [bool(j.end_site) for j in bvh.joints])
    anim = UsdSkel.Animation.Define(stage, ANIMATION)
    anim.CreateJointsAttr(Vt.TokenArray(list(capture.joints)))
    UsdSkel.BindingAPI.Apply(prim).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    local = bvh.local_transforms()
    trans = local[..., 3, :3].astype(np.float32)
    quats = Rotation.from_matrix(np.swapaxes(local[..., :3, :3], -1, -2).reshape(-1, 3, 3)) \
        .as_quat().reshape(bvh.num_frames, len(capture.joints), 4).astype(np.float32)
    scales = Vt.Vec3hArray.FromNumpy(np.ones((len(capture.joints), 3), dtype=np.float16))
    t_attr, r_attr = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr()
    anim.CreateScalesAttr(scales)
    m_attr = anim.GetPrim().CreateAttribute("bvh:motion", Sdf.ValueTypeNames.DoubleArray,
                                            custom=True)
    anim.GetPrim().CreateAttribute("bvh:frameTime", Sdf.ValueTypeNames.Double,
                                   custom=True).Set(float(bvh.frame_time))
    for f, tc in enumerate(capture.times):
        t = Usd.TimeCode(float(tc))
        t_attr.Set(Vt.Vec3fArray.FromNumpy(trans[f]), t)
        r_attr.Set(Vt.QuatfArray.FromNumpy(quats[f]), t)
        m_attr.Set(Vt.DoubleArray.FromNumpy(bvh.motion[f]), t)
    layer.startTimeCode, layer.endTimeCode = 1.0, float(bvh.num_frames)
    layer.timeCodesPerSecond = layer.framesPerSecond = bvh.fps
    layer.customLayerData = {"vdusd": {"role": "capture", "source": Path(capture.file).name,
                                       "metersPerUnit": capture.meters_per_unit,
                                       "upAxis": capture.up_axis,
                                       "frameTime": float(bvh.frame_time),
                                       "frames": bvh.num_frames}}
    return export_layer(layer, out, comment=comment)


def _find(stage: Usd.Stage, file: str, kind, what: str) -> Usd.Prim:
    found = [p for p in stage.Traverse() if p.IsA(kind)]
    if len(found) != 1:
        raise VdError(f"found {len(found)} {what} prims, expected exactly one in a capture "
                      "layer", file=file)
    return found[0]


def read_capture(path: str | os.PathLike[str]) -> Capture:
    """Read a capture from a USD file holding one Skeleton whose skel:animationSource (or the
    file's only SkelAnimation) animates it: ``vdusd import-bvh``'s output (then the lossless
    BVH values come back exactly) or any UsdSkel mocap. Frames are the animation's time
    samples in order (frame k = the k-th sample). VdError naming the file and prim when there
    is no such Skeleton/animation or the animation has no time samples."""
    from vdusd.stage_io import open_stage

    file = str(Path(path).absolute())
    stage = open_stage(file, label="capture")
    skel_prim = _find(stage, file, UsdSkel.Skeleton, "Skeleton")
    skel = UsdSkel.Skeleton(skel_prim)
    src = UsdSkel.BindingAPI(skel_prim).GetAnimationSourceRel().GetForwardedTargets() \
        if skel_prim.HasAPI(UsdSkel.BindingAPI) else []
    anim_prim = stage.GetPrimAtPath(src[0]) if src else \
        _find(stage, file, UsdSkel.Animation, "SkelAnimation")
    if not anim_prim or not anim_prim.IsA(UsdSkel.Animation):
        raise VdError("skel:animationSource names no SkelAnimation", file=file,
                      prim=str(skel_prim.GetPath()))
    from vdusd.authoring.posing.skeleton import read_skeleton

    sk = read_skeleton(stage, skel_prim.GetPath())
    anim = UsdSkel.Animation(anim_prim)
    times = sorted(set(anim.GetTranslationsAttr().GetTimeSamples())
                   | set(anim.GetRotationsAttr().GetTimeSamples()))
    if not times:
        raise VdError("the SkelAnimation has no time samples (expected one per capture frame)",
                      file=file, prim=str(anim_prim.GetPath()))
    names_attr = skel.GetJointNamesAttr().Get()
    names = tuple(str(n) for n in names_attr) if names_attr and len(names_attr) == \
        sk.num_joints else sk.names
    up = str(UsdGeom.GetStageUpAxis(stage))
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    tcps = stage.GetTimeCodesPerSecond()
    ft_attr = anim_prim.GetAttribute("bvh:frameTime")
    frame_time = float(ft_attr.Get()) if ft_attr and ft_attr.Get() else \
        (times[1] - times[0]) / tcps if len(times) > 1 else 1.0 / tcps
    end = skel_prim.GetAttribute("bvh:endSite").Get() if skel_prim.GetAttribute(
        "bvh:endSite") else None
    end_sites = np.array(end, dtype=bool) if end is not None and len(end) == sk.num_joints \
        else np.zeros(sk.num_joints, dtype=bool)
    cap = Capture(sk.joints, names, sk.parents, np.array(sk.rest_local), end_sites, frame_time,
                  np.array(times, dtype=np.float64), up, mpu, file, None, stage,
                  str(anim_prim.GetPath()))
    cap.bvh = _lossless_bvh(cap, skel_prim, anim_prim)
    to_world = np.asarray(UsdGeom.XformCache().GetLocalToWorldTransform(skel_prim),
                          dtype=np.float64)
    cap.to_world = None if np.allclose(to_world, np.eye(4), atol=1e-12) else to_world
    return cap


def _lossless_bvh(cap: Capture, skel_prim: Usd.Prim, anim_prim: Usd.Prim) -> Bvh | None:
    """The BVH a capture layer carries in its ``bvh:*`` values, or None when it has none (or
    they do not match the skeleton)."""
    ch_attr = skel_prim.GetAttribute("bvh:channels")
    m_attr = anim_prim.GetAttribute("bvh:motion")
    if not ch_attr or not m_attr or not m_attr.GetNumTimeSamples():
        return None
    channels = ch_attr.Get()
    if channels is None or len(channels) != len(cap.joints):
        return None
    joints = [BvhJoint(n, int(p), np.array(r[3, :3]), tuple(str(c).split()), bool(e))
              for n, p, r, c, e in zip(cap.names, cap.parents, cap.rest_local, channels,
                                       cap.end_sites, strict=True)]
    rows = [np.asarray(m_attr.Get(Usd.TimeCode(float(t))), dtype=np.float64) for t in cap.times]
    width = sum(len(j.channels) for j in joints)
    if any(len(r) != width for r in rows):
        return None
    return Bvh(joints, cap.frame_time, np.stack(rows), cap.file)


def bvh_from_capture(cap: Capture) -> Bvh:
    """The BVH of a capture: its lossless BVH values when it has them, else one made from the
    SkelAnimation (rotation channels ``Zrotation Yrotation Xrotation`` on every joint, position
    channels where the translation moves away from the rest translation, end sites where the
    capture marks them)."""
    if cap.bvh is not None:
        return cap.bvh
    frames = np.arange(1, cap.num_frames + 1)
    local = cap.local_transforms(frames)
    offsets = cap.rest_local[:, 3, :3]
    joints, columns = [], []
    for j in range(len(cap.joints)):
        if cap.end_sites[j]:
            joints.append(BvhJoint(cap.names[j], int(cap.parents[j]), offsets[j], (), True))
            continue
        chans: list[str] = []
        moved = local[:, j, 3, :3] - offsets[j]
        if cap.parents[j] < 0 or np.abs(moved).max() > 1e-9:
            chans += ["Xposition", "Yposition", "Zposition"]
            columns.append(moved)
        chans += ["Zrotation", "Yrotation", "Xrotation"]
        R = np.swapaxes(local[:, j, :3, :3], -1, -2)
        columns.append(Rotation.from_matrix(R).as_euler("ZYX", degrees=True))
        joints.append(BvhJoint(cap.names[j], int(cap.parents[j]), offsets[j], tuple(chans)))
    return Bvh(joints, cap.frame_time, np.concatenate(columns, axis=1), cap.file)
