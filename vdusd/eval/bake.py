"""Bake a view-dependent animation: a camera's time samples -> a layer of blended points.

The bake layer holds an ``over`` of the driven mesh with time-sampled ``points`` and ``extent``
(and recomputed ``normals`` or ``primvars:normals``, whichever the mesh authors),
timeCodesPerSecond / framesPerSecond / start and end time codes, and provenance in
``customLayerData['vdusd']``. It composes as the strongest sublayer over the authoring layers
and changes nothing else. With ``weights=True`` the mesh also gets ``vd:keyViewNames`` /
``vd:keyWeights`` and ``vd:poseNames`` / ``vd:poseWeights`` (custom attributes, weights
time-sampled), so a TD can see why a frame looks as it does. The layer is written to a
temporary file and renamed into place.
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

import vdusd
from vdusd.atomic import atomic_output, check_output_path
from vdusd.budget import check_bake
from vdusd.errors import VdError
from vdusd.eval.blend import Evaluator
from vdusd.eval.camera_sampling import CameraSamples, default_frames, resolve_camera, sample_camera
from vdusd.eval.extent import chunk_bounds
from vdusd.eval.normals import VertexNormals
from vdusd.eval.query import ViewSpaceQuery
from vdusd.progress import Progress


@dataclass
class BakeResult:
    """What a bake wrote and computed."""

    path: Path
    frames: np.ndarray
    pose_weights: np.ndarray
    key_weights: np.ndarray
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    eval_seconds: float = 0.0


BLEND_CHUNK = 32
"""Frames blended per matrix product. (c, P) @ (P, 3N) in float32 reads every pose once per
chunk instead of once per frame; weights of exactly 1 and 0 reproduce a key pose bit for bit."""


def _time_label(tc: float | Usd.TimeCode) -> str:
    if isinstance(tc, Usd.TimeCode):
        return "default" if tc.IsDefault() else f"{tc.GetValue():g}"
    return f"{float(tc):g}"


def choose_frames(stage: Usd.Stage, camera: Usd.Prim, frame_prim: Usd.Prim,
                  frames: list[float] | None) -> tuple[list[float | Usd.TimeCode], list[str]]:
    """The time codes to bake and the warnings about them (see camera_sampling.default_frames).
    A camera with no time samples and no explicit frames gives the default time code."""
    warnings: list[str] = []
    if frames:
        if stage.HasAuthoredTimeCodeRange():
            lo, hi = stage.GetStartTimeCode(), stage.GetEndTimeCode()
            outside = [f for f in frames if f < lo or f > hi]
            if outside:
                warnings.append(f"{len(outside)} frame(s) ({outside[0]:g}…) lie outside the "
                                f"stage's range {lo:g}:{hi:g}; baking them anyway")
        return list(frames), warnings
    found = default_frames(stage, camera, frame_prim)
    if found:
        return list(found), warnings
    samples = default_frames(stage, camera, frame_prim, clip=False)
    if samples:
        lo, hi = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        warnings.append(f"the camera's time samples ({samples[0]:g}..{samples[-1]:g}) all lie "
                        f"outside the stage's range {lo:g}:{hi:g}; baking them anyway")
        return list(samples), warnings
    warnings.append(f"camera {camera.GetPath()} has no time samples and no --frames was given: "
                    "baking the single frame at the default time")
    return [Usd.TimeCode.Default()], warnings


def _provenance(query: ViewSpaceQuery, cam: CameraSamples, stage: Usd.Stage,
                frames: np.ndarray, out_path: Path) -> dict:
    s = query.settings
    return {"vdusd": {
        "version": vdusd.__version__,
        "viewSpace": str(query.prim.GetPath()),
        "camera": cam.camera,
        "mesh": str(query.mesh.GetPath()),
        "settings": {"selection": s.selection, "metric": s.metric, "threshold": s.threshold,
                     "maxKeyViews": s.max_key_views, "alpha": s.alpha, "epsilon": s.epsilon,
                     "useSamplingOrder": s.use_sampling_order},
        "sourceLayers": Vt.StringArray([
            layer.identifier for layer in stage.GetLayerStack()
            if not layer.anonymous and Path(layer.realPath or "").absolute() != out_path]),
        "frames": Vt.DoubleArray([float(np.nanmin(frames)), float(np.nanmax(frames))]
                                 if np.isfinite(frames).any() else []),
        "frameCount": len(frames),
    }}


def bake(stage: Usd.Stage, view_space: str | Sdf.Path, camera: str | Sdf.Path,
         out: str | os.PathLike[str], *, frames: list[float] | None = None,
         weights: bool = False, quiet: bool = True) -> BakeResult:
    """Evaluate the view space for `camera` at every frame and write the bake layer to `out`
    (.usdc/.usd crate or .usda by extension). Returns the weights and where it wrote."""
    t0 = _time.perf_counter()
    out_path = check_output_path(out, stage=stage)
    if out_path.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("output must end in .usd, .usda or .usdc", file=str(out_path))
    vs_prim = stage.GetPrimAtPath(Sdf.Path(str(view_space))) if Sdf.Path.IsValidPathString(
        str(view_space)) else None
    if not vs_prim:
        raise VdError("no prim at the view space path (expected a VdViewSpace)",
                      file=stage.GetRootLayer().identifier, prim=str(view_space))
    for layer in stage.GetUsedLayers():
        if not layer.anonymous and layer.realPath and Path(layer.realPath).absolute() == out_path:
            raise VdError("the output is a layer of the input stage (expected a new file, or a "
                          "bake layer no other opinion comes from)", file=str(out_path))
    query = ViewSpaceQuery(vs_prim)
    cam_prim = resolve_camera(stage, camera)
    times, warnings = choose_frames(stage, cam_prim, vs_prim, frames)
    check_bake(len(times), query.data.num_points, mesh=query.mesh)  # before any big array
    cam = sample_camera(cam_prim, vs_prim, times)
    data = query.data
    if data.num_key_views == 1:
        warnings.append(f"view space {query.prim.GetPath()} has a single key view: every frame "
                        "gets its pose (distance and focal samples still blend)")
    evaluator = Evaluator(data)

    dist = np.linalg.norm(data.reference_look_at - cam.centers, axis=1)
    at = np.flatnonzero(dist <= 1e-9 * max(1.0, float(np.abs(data.reference_look_at).max())))
    if at.size:
        raise VdError(f"camera is at the look-at point {data.reference_look_at.tolist()} at time "
                      f"{_time_label(times[at[0]])} (distance 0): no view direction to the "
                      "character", file=stage.GetRootLayer().identifier, prim=cam.camera)
    t_eval = _time.perf_counter()
    many = evaluator.weights_many(cam.centers, cam.directions, cam.focals, cam.sampling_times)
    pose_w, key_w = many.pose_weights, many.key_weights
    eval_seconds = _time.perf_counter() - t_eval

    mesh = query.mesh
    normals = _normals_to_recompute(mesh, data.num_points)
    with atomic_output(out_path, stage=stage) as tmp:
        tmp.unlink()  # Sdf creates the file itself; the name stays reserved in this folder
        layer = Sdf.Layer.CreateNew(str(tmp))
        if layer is None:
            raise VdError("USD could not create the bake layer", file=str(out_path))
        _fill_layer(layer, stage, query, cam, times, evaluator, pose_w, key_w, normals, weights,
                    quiet,
                    out_path)
        if not layer.Save():
            raise VdError("USD could not write the bake layer", file=str(out_path))
        del layer
    return BakeResult(out_path, cam.times, pose_w, key_w, warnings,
                      _time.perf_counter() - t0, eval_seconds)


@dataclass
class _NormalsTarget:
    """Which normals attribute the bake rewrites, and how."""

    name: str  # "normals" or "primvars:normals"
    computer: VertexNormals
    block_indices: bool  # an indexed primvar: its indices are blocked, values written flat


def _normals_to_recompute(mesh: UsdGeom.Mesh, num_points: int) -> _NormalsTarget | None:
    """The mesh's authored normals to recompute per frame: ``primvars:normals`` when authored
    (UsdGeom prefers it over ``normals``; DCC exporters write it), else ``normals``; None when
    neither is authored."""
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
    if pv and pv.HasAuthoredValue():
        return _NormalsTarget("primvars:normals",
                              VertexNormals(counts, indices, num_points, pv.GetInterpolation()),
                              pv.IsIndexed())
    if mesh.GetNormalsAttr().HasAuthoredValue():
        return _NormalsTarget("normals", VertexNormals(counts, indices, num_points,
                                                       mesh.GetNormalsInterpolation()), False)
    return None


def _fill_layer(layer: Sdf.Layer, stage: Usd.Stage, query: ViewSpaceQuery, cam: CameraSamples,
                times: list, evaluator: Evaluator, pose_w: np.ndarray, key_w: np.ndarray,
                normals: _NormalsTarget | None, weights: bool, quiet: bool,
                out_path: Path) -> None:
    """Author the bake's metadata, mesh over and per-frame samples into `layer`."""
    data = query.data
    mesh_path = query.mesh.GetPath()
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.GetStageUpAxis(stage))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, UsdGeom.GetStageMetersPerUnit(stage))
    rate = stage.GetTimeCodesPerSecond()
    layer.timeCodesPerSecond = rate
    layer.framesPerSecond = stage.GetFramesPerSecond()
    finite = cam.times[np.isfinite(cam.times)]
    if finite.size:
        layer.startTimeCode, layer.endTimeCode = float(finite.min()), float(finite.max())
    layer.customLayerData = _provenance(query, cam, stage, cam.times, out_path)
    default_prim = stage.GetDefaultPrim()
    if default_prim and mesh_path.HasPrefix(default_prim.GetPath()):
        layer.defaultPrim = default_prim.GetName()

    spec = Sdf.CreatePrimInLayer(layer, mesh_path)
    spec.specifier = Sdf.SpecifierOver
    pts_spec = Sdf.AttributeSpec(spec, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
    ext_spec = Sdf.AttributeSpec(spec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
    nrm_spec = Sdf.AttributeSpec(spec, normals.name,
                                 Sdf.ValueTypeNames.Normal3fArray) if normals else None
    if normals is not None and normals.block_indices:
        idx_spec = Sdf.AttributeSpec(spec, f"{normals.name}:indices", Sdf.ValueTypeNames.IntArray)
        idx_spec.default = Sdf.ValueBlock()
    if weights:
        kn = Sdf.AttributeSpec(spec, "vd:keyViewNames", Sdf.ValueTypeNames.TokenArray,
                               Sdf.VariabilityUniform)
        kn.custom = True
        kn.default = Vt.TokenArray(list(data.key_names))
        pn = Sdf.AttributeSpec(spec, "vd:poseNames", Sdf.ValueTypeNames.TokenArray,
                               Sdf.VariabilityUniform)
        pn.custom = True
        pn.default = Vt.TokenArray(list(data.pose_names))
        kw_spec = Sdf.AttributeSpec(spec, "vd:keyWeights", Sdf.ValueTypeNames.FloatArray)
        pw_spec = Sdf.AttributeSpec(spec, "vd:poseWeights", Sdf.ValueTypeNames.FloatArray)
        kw_spec.custom = pw_spec.custom = True

    buffer = np.empty((min(BLEND_CHUNK, len(times)), data.num_points, 3), dtype=np.float32)

    def compute(start: int) -> tuple[np.ndarray, np.ndarray]:
        """Blend frames start..start+BLEND_CHUNK as one sgemm into the reused buffer (a fresh
        38 MB array per chunk would pay its page faults every time) and take their extents."""
        rows = pose_w[start:start + BLEND_CHUNK]
        block = evaluator.blend_many(rows, out=buffer[:len(rows)])
        return block, chunk_bounds(block)

    with Progress(len(times), "bake", quiet=quiet) as progress:
        for i, tc in enumerate(times):
            j = i % BLEND_CHUNK
            if j == 0:
                block, bounds = compute(i)
            w = pose_w[i]
            pts = block[j]
            value_time = tc if isinstance(tc, Usd.TimeCode) and tc.IsDefault() else float(
                tc.GetValue() if isinstance(tc, Usd.TimeCode) else tc)
            vals = [(pts_spec, Vt.Vec3fArray.FromNumpy(pts)),
                    (ext_spec, Vt.Vec3fArray.FromNumpy(bounds[j]))]
            if nrm_spec is not None:
                vals.append((nrm_spec, Vt.Vec3fArray.FromNumpy(normals.computer.compute(pts))))
            if weights:
                vals.append((kw_spec, Vt.FloatArray.FromNumpy(key_w[i].astype(np.float32))))
                vals.append((pw_spec, Vt.FloatArray.FromNumpy(w.astype(np.float32))))
            for attr_spec, value in vals:
                if isinstance(value_time, Usd.TimeCode):
                    attr_spec.default = value
                else:
                    layer.SetTimeSample(attr_spec.path, value_time, value)
            progress.update(i + 1)
