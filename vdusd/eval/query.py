"""ViewSpaceQuery: read a VdViewSpace once into numpy (like UsdSkel.SkeletonQuery).

Reads the settings, key views, tuple lists, the driven meshes (:attr:`ViewSpaceQuery.targets`)
and every pose variant's points — what USD composes for each variant, read straight from the
variant specs where they are plain and local, never by switching the caller's selections
(:func:`vdusd.schema.pose_variants.read_variant_values`) — into a
:class:`~vdusd.eval.data.ViewSpaceData`, validating as it goes: every problem is a one-line
VdError naming the layer, prim path and value.

The per-prim reads (targets, key views, pose samples, sketches) are the schema-level queries of
:mod:`vdusd.schema.query`, re-exported here, which the validators use too;
:func:`key_camera_matrix` is the one rule for which camera a key view's P comes from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.camera.matrix import camera_matrix_from_usd
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import pose_sample_apertures
from vdusd.eval.data import BlendSettings, ViewSpaceData
from vdusd.schema import ViewSpace
from vdusd.schema.query import (
    KeyViewQuery,
    PoseSampleQuery,
    TargetProblem,
    TargetQuery,
    TargetResolution,
    read_key_views,
    resolve_sketch,
    resolve_targets,
    shared_look_at,
)
from vdusd.schema.query import authoring_layer as _file_of
from vdusd.schema.rules import read_blend_settings

__all__ = ["KeyViewQuery", "PoseSampleQuery", "SampleInfo", "TargetProblem", "TargetQuery",
           "TargetResolution", "ViewSpaceQuery", "find_view_spaces", "key_camera_matrix",
           "read_key_views", "resolve_sketch", "resolve_targets", "resolve_view_space"]


@dataclass(frozen=True)
class SampleInfo:
    """Where a pose sample came from (for inspect, guides and error messages)."""

    path: str
    key_view: str
    pose: str
    camera: str | None


def _finite_positive(value: float | None, name: str, prim: Usd.Prim) -> float:
    if value is None or not np.isfinite(value) or value <= 0:
        raise VdError(f"{name} {value!r} must be finite and > 0", file=_file_of(prim, name),
                      prim=str(prim.GetPath()))
    return float(value)


def _target_error(problem: TargetProblem, **here: str) -> VdError:
    got = "no prim" if problem.type_name is None else problem.type_name or "an untyped prim"
    return VdError(f"vd:target {problem.target} must be a Mesh, found {got}", **here)


class ViewSpaceQuery:
    """A view space read once: ``data`` (ViewSpaceData), the driven meshes (``targets``), its
    key views (``key_views``), sample provenance, and the view space frame's world transform at
    any time code.

    Several driven meshes: ``data.poses`` holds every target's points side by side, target i's
    at ``data.poses[:, point_ranges[i]]``, so one blend poses them all. The single-mesh
    accessors ``mesh``, ``target``, ``variant_set`` and ``base_points`` are for a view space
    with exactly one target and raise a VdError naming the view space otherwise.

    `mesh_descendants` (see :func:`vdusd.schema.query.resolve_targets`) lets a ``vd:target`` name
    a group: every Mesh with pose variants under it is driven."""

    def __init__(self, prim: Usd.Prim | ViewSpace, *, mesh_descendants: bool = False) -> None:
        prim = prim.GetPrim() if isinstance(prim, ViewSpace) else prim
        if not prim or not prim.IsValid():
            raise VdError("no prim at this path (expected a VdViewSpace)")
        stage = prim.GetStage()
        here = dict(file=_file_of(prim), prim=str(prim.GetPath()))
        if not prim.IsA("VdViewSpace"):
            if not Usd.SchemaRegistry().FindConcretePrimDefinition("VdViewSpace"):
                raise VdError("the vdusd schema plugin is not registered: import vdusd first or "
                              "set PXR_PLUGINPATH_NAME to vdusd.plugin_path()", **here)
            raise VdError(f"expected a VdViewSpace, found {prim.GetTypeName() or 'untyped'}",
                          **here)
        self.prim = prim
        self.stage = stage
        vs = ViewSpace(prim)
        resolution = resolve_targets(prim, mesh_descendants=mesh_descendants)
        if resolution.problems:
            raise _target_error(resolution.problems[0], **here)
        if not resolution.targets:
            raise VdError("vd:target must name a Mesh, has 0 targets", **here)
        self.targets: tuple[TargetQuery, ...] = resolution.targets
        self.settings = self._read_settings(vs)
        shared = shared_look_at(vs)
        self.key_views: tuple[KeyViewQuery, ...] = read_key_views(vs)

        directions, look_ats = [], []
        s_key, s_dist, s_focal, s_time, s_pose_name, infos = [], [], [], [], [], []
        for k, kv in enumerate(self.key_views):
            kp = kv.prim
            dv = kv.direction if kv.direction is not None else np.full(3, np.nan)
            n = float(np.linalg.norm(dv)) if np.all(np.isfinite(dv)) else float("nan")
            if not np.isfinite(n) or n < 1e-12:
                raise VdError(f"vd:direction {dv.tolist()} must be a finite non-zero unit "
                              "vector", file=_file_of(kp, "vd:direction"), prim=str(kv.path))
            la = kv.look_at
            if la is None or la.shape != (3,) or not np.all(np.isfinite(la)):
                raise VdError(f"vd:lookAt {None if la is None else la.tolist()} is not finite "
                              "(expected a point, on the key view or the view space)",
                              file=_file_of(kp, "vd:lookAt"), prim=str(kv.path))
            directions.append(dv / n)
            look_ats.append(la)
            seen: dict[tuple[float, float, float], str] = {}
            if not kv.samples:
                raise VdError("key view has no VdPoseSample children (expected at least one)",
                              file=_file_of(kp, "vd:direction"), prim=str(kv.path))
            for sp in kv.samples:
                sprim = sp.prim
                dist = _finite_positive(sp.distance, "vd:distance", sprim)
                foc = _finite_positive(sp.focal_length, "vd:focalLength", sprim)
                t = sp.sampling_time if sp.sampling_time is not None else 0.0
                if not np.isfinite(t):
                    raise VdError(f"vd:samplingTime {t} is not finite", prim=str(sp.path),
                                  file=_file_of(sprim, "vd:samplingTime"))
                key = (dist, foc, t)
                if key in seen:
                    raise VdError(f"samples {seen[key]} and {sp.name} both have distance "
                                  f"{dist}, focal length {foc}, sampling time {t}; expected unique "
                                  "tuples", file=_file_of(sprim), prim=str(kv.path))
                seen[key] = sp.name
                if not sp.pose:
                    raise VdError("vd:pose is empty (expected a pose variant name)",
                                  file=_file_of(sprim, "vd:pose"), prim=str(sp.path))
                s_key.append(k)
                s_dist.append(dist)
                s_focal.append(foc)
                s_time.append(t)
                s_pose_name.append(sp.pose)
                cam = sp.camera or kv.camera
                infos.append(SampleInfo(str(sp.path), kv.name, sp.pose,
                                        str(cam) if cam else None))
        if not directions:
            raise VdError("view space has no VdKeyView children (expected at least one)", **here)

        pose_names = list(dict.fromkeys(s_pose_name))
        for target in self.targets:
            available = set(target.variant_names)
            for info in infos:
                if info.pose not in available:
                    raise VdError(f"vd:pose {info.pose!r} names no variant of "
                                  f"{target.variant_set!r} on {target.path} (has: "
                                  f"{', '.join(sorted(available)) or 'none'})",
                                  file=_file_of(stage.GetPrimAtPath(info.path), "vd:pose"),
                                  prim=info.path)
        blocks = [t.pose_points(pose_names) for t in self.targets]
        for target, block in zip(self.targets, blocks, strict=True):
            _check_finite(block, pose_names, target)
        ends = np.cumsum([b.shape[1] for b in blocks])
        self.point_ranges: tuple[slice, ...] = tuple(
            slice(int(e - b.shape[1]), int(e)) for e, b in zip(ends, blocks, strict=True))
        poses = blocks[0] if len(blocks) == 1 else np.ascontiguousarray(
            np.concatenate(blocks, axis=1))
        index = {n: i for i, n in enumerate(pose_names)}
        la_arr = np.asarray(look_ats, dtype=np.float64)
        ref = np.asarray(shared, dtype=np.float64) if shared is not None else la_arr.mean(axis=0)
        self.samples = tuple(infos)
        self.key_paths = tuple(str(kv.path) for kv in self.key_views)
        self.key_cameras = tuple(str(kv.camera) if kv.camera else None for kv in self.key_views)
        self.data = ViewSpaceData(
            directions=np.asarray(directions, dtype=np.float64),
            look_ats=la_arr,
            sample_key=np.asarray(s_key, dtype=np.int64),
            sample_distance=np.asarray(s_dist, dtype=np.float64),
            sample_focal=np.asarray(s_focal, dtype=np.float64),
            sample_time=np.asarray(s_time, dtype=np.float64),
            sample_pose=np.asarray([index[n] for n in s_pose_name], dtype=np.int64),
            poses=poses,
            pose_names=tuple(pose_names),
            key_names=tuple(kv.name for kv in self.key_views),
            reference_look_at=ref,
            settings=self.settings,
            sample_aperture=pose_sample_apertures(stage, [i.path for i in infos], s_focal),
        )

    @staticmethod
    def _read_settings(vs: ViewSpace) -> BlendSettings:
        """The settings through the one rule set (vdusd.schema.rules); a VdError names the layer
        authoring the offending attribute."""
        prim = vs.GetPrim()
        return read_blend_settings(prim, file_of=lambda name: _file_of(prim, name))

    # -- the single driven mesh (today's callers) ---------------------------------------------
    @property
    def target(self) -> TargetQuery:
        """The one driven mesh; VdError when the view space drives several."""
        if len(self.targets) != 1:
            raise VdError(f"vd:target must name exactly one Mesh here, the view space drives "
                          f"{len(self.targets)} ({', '.join(str(t.path) for t in self.targets)})",
                          file=_file_of(self.prim, "vd:target"), prim=str(self.prim.GetPath()))
        return self.targets[0]

    @property
    def mesh(self) -> UsdGeom.Mesh:
        """The one driven Mesh (see :attr:`target`)."""
        return self.target.mesh

    @property
    def variant_set(self) -> str:
        """The pose variant set of the one driven mesh (see :attr:`target`)."""
        return self.target.variant_set

    @property
    def base_points(self) -> np.ndarray:
        """The one driven mesh's points as composed now, (N,3) float32 (see :attr:`target`)."""
        return self.target.composed_points

    def target_points(self, points: np.ndarray) -> list[np.ndarray]:
        """Split (..., N_total, 3) points laid out like ``data.poses`` into one array per
        target (views, no copy)."""
        return [points[..., r, :] for r in self.point_ranges]

    # -- key cameras ----------------------------------------------------------------------------
    def key_camera_matrix(self, k: int, frame_xform: np.ndarray | None = None,
                          image_size: tuple[int, int] | None = None
                          ) -> tuple[np.ndarray, tuple[int, int]]:
        """P and image size of key view `k` (:func:`key_camera_matrix`)."""
        return key_camera_matrix(self.key_views[k], frame_xform, image_size)

    def frame_to_world(self, time: Usd.TimeCode | float = Usd.TimeCode.Default(),
                       cache: UsdGeom.XformCache | None = None) -> np.ndarray:
        """4x4 row-vector transform from the view space frame to world at `time`."""
        c = cache or UsdGeom.XformCache(time if isinstance(time, Usd.TimeCode)
                                        else Usd.TimeCode(time))
        return np.asarray(c.GetLocalToWorldTransform(self.prim), dtype=np.float64)


def _check_finite(poses: np.ndarray, names: list[str], target: TargetQuery) -> None:
    """VdError naming the first pose variant point of `target` that is not finite. One sum per
    pose (a BLAS matrix-vector product) screens the block (a non-finite sum, from a NaN, an
    inf or an overflow, triggers the exact test), so the common all-finite case costs one
    read of the array."""
    flat = poses.reshape(len(poses), -1)
    if np.isfinite(flat @ np.ones(flat.shape[1], dtype=flat.dtype)).all():  # one BLAS pass
        return
    bad = ~np.isfinite(poses).all(axis=(1, 2))
    if bad.any():
        k = int(np.argmax(bad))
        point = int(np.argmax(~np.isfinite(poses[k]).all(axis=1)))
        raise VdError(f"pose variant {names[k]!r} point {point} is "
                      f"{poses[k, point].tolist()}, expected finite numbers",
                      file=_file_of(target.prim), prim=str(target.path))


def key_camera_matrix(key_view: KeyViewQuery, frame_xform: np.ndarray | None = None,
                      image_size: tuple[int, int] | None = None,
                      time: Usd.TimeCode = Usd.TimeCode.Default(),
                      ) -> tuple[np.ndarray, tuple[int, int]]:
    """(P, (W, H)): the 3×4 camera matrix of a key view's key camera mapping points of the frame
    whose row-vector local-to-world transform is `frame_xform` (default: world) to pixels.

    Precedence: ``vd:cameraMatrix`` (P in the view space frame, as recovered from the sketch)
    when authored, for its ``vd:imageSize`` (else the given `image_size`); else the
    ``vd:camera`` target, a UsdGeomCamera, at ``vd:imageSize`` or `image_size`
    (vdusd.camera.matrix.camera_matrix_from_usd at `time`). A given `image_size` that differs
    from ``vd:imageSize`` is an error (P is only valid for its own image); so are a matrix
    without 12 values, no image size for a camera, or neither a matrix nor a camera."""
    prim = key_view.prim
    stage = prim.GetStage()
    file = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
    where = dict(file=file, prim=str(key_view.path))
    F = np.eye(4) if frame_xform is None else np.asarray(frame_xform, dtype=np.float64)
    own = key_view.image_size
    if own is not None and image_size is not None and tuple(image_size) != own:
        raise VdError(f"image size {image_size[0]}x{image_size[1]} differs from the key view's "
                      f"vd:imageSize {own[0]}x{own[1]}", **where)
    size = own or (tuple(int(v) for v in image_size) if image_size is not None else None)
    values = key_view.camera_matrix_values
    if values is not None and len(values) != 12:
        raise VdError(f"vd:cameraMatrix has {len(values)} values, expected 12", **where)
    if values is not None and size is not None:
        P_vs = np.asarray(values, dtype=np.float64).reshape(3, 4)
        parent = prim.GetParent()
        vs_world = (np.asarray(UsdGeom.Xformable(parent).ComputeLocalToWorldTransform(time),
                               dtype=np.float64)
                    if parent and parent.IsA(UsdGeom.Xformable) else np.eye(4))
        frame_to_vs = F @ np.linalg.inv(vs_world)  # row vectors: frame -> world -> view space
        return P_vs @ frame_to_vs.T, size
    if key_view.camera is None:
        raise VdError("key view has neither vd:cameraMatrix with vd:imageSize nor a vd:camera",
                      **where)
    cam = stage.GetPrimAtPath(key_view.camera)
    if not cam or not cam.IsA(UsdGeom.Camera):
        got = (cam.GetTypeName() or "a typeless prim") if cam else "no prim"
        raise VdError(f"vd:camera {key_view.camera} is {got}, expected a Camera", **where)
    if size is None:
        raise VdError("the image size of the key camera is unknown (give --image-size "
                      "WxH, an image_size in the points file or a sketch image)", file=file,
                      prim=str(key_view.camera))
    return camera_matrix_from_usd(cam, time, image_size=size, frame_xform=F), size


def find_view_spaces(stage: Usd.Stage) -> list[Usd.Prim]:
    """Every VdViewSpace prim of the stage, in traversal order."""
    return [p for p in stage.Traverse() if p.IsA("VdViewSpace")]


def resolve_view_space(stage: Usd.Stage, path: str | None) -> Usd.Prim:
    """The VdViewSpace at `path`, or the stage's only one when `path` is None; VdError naming the
    stage otherwise (none, several, or no prim there)."""
    file = stage.GetRootLayer().identifier
    if path is None:
        found = find_view_spaces(stage)
        if len(found) != 1:
            raise VdError(f"found {len(found)} VdViewSpace prims; name one with --viewspace",
                          file=file)
        return found[0]
    prim = stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None
    if not prim:
        raise VdError("no prim at the view space path (expected a VdViewSpace)", file=file,
                      prim=path)
    return prim
