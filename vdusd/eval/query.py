"""ViewSpaceQuery: read a VdViewSpace once into numpy (like UsdSkel.SkeletonQuery).

Reads the settings, key views, tuple lists and every pose variant's points — the latter straight
from the variant specs with Sdf, never by switching selections — into a
:class:`~vdusd.eval.data.ViewSpaceData`, validating as it goes: every problem is a one-line
VdError naming the layer, prim path and value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.errors import VdError
from vdusd.eval.camera_sampling import pose_sample_apertures
from vdusd.eval.data import BlendSettings, ViewSpaceData
from vdusd.schema import ViewDependentAPI, ViewSpace
from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET, read_pose_variants
from vdusd.schema.rules import read_blend_settings


@dataclass(frozen=True)
class SampleInfo:
    """Where a pose sample came from (for inspect, guides and error messages)."""

    path: str
    key_view: str
    pose: str
    camera: str | None


def _file_of(prim: Usd.Prim, prop: str | None = None) -> str:
    """Identifier of the strongest layer with an opinion on `prim` (or its property `prop`)."""
    if prop:
        p = prim.GetProperty(prop)
        if p:
            stack = p.GetPropertyStack(Usd.TimeCode.Default())
            if stack:
                return stack[0].layer.identifier
    stack = prim.GetPrimStack()
    defining = [s for s in stack if s.specifier == Sdf.SpecifierDef]
    if defining:  # the layer that defines the prim, where its type comes from
        return defining[0].layer.identifier
    return stack[0].layer.identifier if stack else prim.GetStage().GetRootLayer().identifier


def _finite_positive(prim: Usd.Prim, name: str, what: str) -> float:
    value = prim.GetAttribute(name).Get()
    if value is None or not np.isfinite(value) or value <= 0:
        raise VdError(f"{what} {value!r} must be finite and > 0", file=_file_of(prim, name),
                      prim=str(prim.GetPath()))
    return float(value)


class ViewSpaceQuery:
    """A view space read once: ``data`` (ViewSpaceData), the driven mesh, sample provenance, and
    the view space frame's world transform at any time code."""

    def __init__(self, prim: Usd.Prim | ViewSpace) -> None:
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
        targets = vs.GetTargetRel().GetForwardedTargets()
        if len(targets) != 1:
            raise VdError(f"vd:target must name exactly one Mesh, has {len(targets)} targets",
                          **here)
        mesh = stage.GetPrimAtPath(targets[0])
        if not mesh or not mesh.IsA(UsdGeom.Mesh):
            got = (mesh.GetTypeName() or "an untyped prim") if mesh else "no prim"
            raise VdError(f"vd:target {targets[0]} must be a Mesh, found {got}", **here)
        self.mesh = UsdGeom.Mesh(mesh)
        api = ViewDependentAPI(mesh)
        self.variant_set = (api.GetPoseVariantSetAttr().Get() if api else None) \
            or DEFAULT_VARIANT_SET
        self.settings = self._read_settings(vs)
        shared = vs.GetLookAtAttr().Get() if vs.GetLookAtAttr().HasAuthoredValue() else None

        directions, look_ats, key_names, key_paths, key_cameras = [], [], [], [], []
        s_key, s_dist, s_focal, s_time, s_pose_name, infos = [], [], [], [], [], []
        for k, kv in enumerate(vs.GetKeyViews()):
            kp = kv.GetPrim()
            kh = dict(file=_file_of(kp, "vd:direction"), prim=str(kp.GetPath()))
            d = kv.GetDirectionAttr().Get()
            dv = np.asarray(d, dtype=np.float64) if d is not None else np.full(3, np.nan)
            n = float(np.linalg.norm(dv)) if np.all(np.isfinite(dv)) else float("nan")
            if not np.isfinite(n) or n < 1e-12:
                raise VdError(f"vd:direction {dv.tolist()} must be a finite non-zero unit "
                              "vector", **kh)
            la = np.asarray(kv.ComputeLookAt(), dtype=np.float64)  # unset: the view space's
            if not np.all(np.isfinite(la)):
                raise VdError(f"vd:lookAt {la.tolist()} is not finite", **kh)
            directions.append(dv / n)
            look_ats.append(la)
            key_names.append(kp.GetName())
            key_paths.append(str(kp.GetPath()))
            cams = kv.GetCameraRel().GetForwardedTargets() if kv.GetCameraRel() else []
            key_cameras.append(str(cams[0]) if cams else None)
            seen: dict[tuple[float, float, float], str] = {}
            samples = kv.GetPoseSamples()
            if not samples:
                raise VdError("key view has no VdPoseSample children (expected at least one)",
                              **kh)
            for sp in samples:
                sprim = sp.GetPrim()
                dist = _finite_positive(sprim, "vd:distance", "vd:distance")
                foc = _finite_positive(sprim, "vd:focalLength", "vd:focalLength")
                t = sp.GetSamplingTimeAttr().Get()
                t = float(t) if t is not None else 0.0
                if not np.isfinite(t):
                    raise VdError(f"vd:samplingTime {t} is not finite", prim=str(sprim.GetPath()),
                                  file=_file_of(sprim, "vd:samplingTime"))
                key = (dist, foc, t)
                if key in seen:
                    raise VdError(f"samples {seen[key]} and {sprim.GetName()} both have distance "
                                  f"{dist}, focal length {foc}, sampling time {t}; expected unique "
                                  "tuples", file=_file_of(sprim), prim=str(kp.GetPath()))
                seen[key] = sprim.GetName()
                pose = sp.GetPoseAttr().Get() or ""
                if not pose:
                    raise VdError("vd:pose is empty (expected a pose variant name)",
                                  file=_file_of(sprim, "vd:pose"), prim=str(sprim.GetPath()))
                scams = sp.GetCameraRel().GetForwardedTargets() if sp.GetCameraRel() else []
                s_key.append(k)
                s_dist.append(dist)
                s_focal.append(foc)
                s_time.append(t)
                s_pose_name.append(pose)
                infos.append(SampleInfo(str(sprim.GetPath()), kp.GetName(), pose,
                                        str(scams[0]) if scams else key_cameras[-1]))
        if not directions:
            raise VdError("view space has no VdKeyView children (expected at least one)", **here)

        pose_names = list(dict.fromkeys(s_pose_name))
        available = set(mesh.GetVariantSets().GetVariantSet(self.variant_set).GetVariantNames()) \
            if mesh.GetVariantSets().HasVariantSet(self.variant_set) else set()
        for info in infos:
            if info.pose not in available:
                raise VdError(f"vd:pose {info.pose!r} names no variant of {self.variant_set!r} on "
                              f"{mesh.GetPath()} (has: {', '.join(sorted(available)) or 'none'})",
                              file=_file_of(stage.GetPrimAtPath(info.path), "vd:pose"),
                              prim=info.path)
        names, poses = read_pose_variants(mesh, pose_names, self.variant_set)
        bad = ~np.isfinite(poses).all(axis=(1, 2))
        if bad.any():
            k = int(np.argmax(bad))
            point = int(np.argmax(~np.isfinite(poses[k]).all(axis=1)))
            raise VdError(f"pose variant {names[k]!r} point {point} is "
                          f"{poses[k, point].tolist()}, expected finite numbers",
                          file=_file_of(mesh), prim=str(mesh.GetPath()))
        index = {n: i for i, n in enumerate(names)}
        la_arr = np.asarray(look_ats, dtype=np.float64)
        ref = np.asarray(shared, dtype=np.float64) if shared is not None else la_arr.mean(axis=0)
        self.samples = tuple(infos)
        self.key_paths = tuple(key_paths)
        self.key_cameras = tuple(key_cameras)
        self.data = ViewSpaceData(
            directions=np.asarray(directions, dtype=np.float64),
            look_ats=la_arr,
            sample_key=np.asarray(s_key, dtype=np.int64),
            sample_distance=np.asarray(s_dist, dtype=np.float64),
            sample_focal=np.asarray(s_focal, dtype=np.float64),
            sample_time=np.asarray(s_time, dtype=np.float64),
            sample_pose=np.asarray([index[n] for n in s_pose_name], dtype=np.int64),
            poses=poses,
            pose_names=tuple(names),
            key_names=tuple(key_names),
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

    def frame_to_world(self, time: Usd.TimeCode | float = Usd.TimeCode.Default(),
                       cache: UsdGeom.XformCache | None = None) -> np.ndarray:
        """4x4 row-vector transform from the view space frame to world at `time`."""
        c = cache or UsdGeom.XformCache(time if isinstance(time, Usd.TimeCode)
                                        else Usd.TimeCode(time))
        return np.asarray(c.GetLocalToWorldTransform(self.prim), dtype=np.float64)

    @property
    def base_points(self) -> np.ndarray:
        """The mesh's base (unselected) points as (N,3) float32."""
        return np.asarray(self.mesh.GetPointsAttr().Get(), dtype=np.float32)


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
