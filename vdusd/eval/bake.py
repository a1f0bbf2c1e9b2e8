"""Bake a view-dependent animation: a camera's time samples -> a layer of blended points.

The bake layer holds an ``over`` of every driven mesh (every target of the view space, see
:class:`vdusd.eval.query.ViewSpaceQuery`; one blend poses them all) with time-sampled
``points`` and ``extent`` (and ``normals`` or ``primvars:normals``, whichever the mesh
authors, in its interpolation and with its indices: the key poses' normals blended with the
points' weights, :class:`vdusd.eval.normals.BakeNormals`), timeCodesPerSecond /
framesPerSecond / start and end time codes, and provenance in ``customLayerData['vdusd']``.
It composes as the strongest sublayer over the authoring layers and changes nothing else,
except that a driven mesh UsdSkel would skin gets its skinning made inert in the same over
(:func:`vdusd.schema.skinning.author_inert_skinning`: ``skel:skeleton`` with an explicit empty
target list), so the baked points are what usd-core composes, what UsdSkel.BakeSkinning of
the shot gives and what Blender imports: never skinned twice.
With ``weights=True`` each mesh also gets the applied API schema
VdBakeWeightsAPI: ``vd:keyViewNames`` / ``vd:keyWeights`` and ``vd:poseNames`` /
``vd:poseWeights`` (weights time-sampled), so a TD can see why a frame looks as it does. The
layer is written to a temporary file and renamed into place.
"""

from __future__ import annotations

import os
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

import vdusd
from vdusd.atomic import atomic_output, check_output_path
from vdusd.budget import check_bake
from vdusd.errors import VdError
from vdusd.eval.blend import Evaluator
from vdusd.eval.blendshapes import author_rig, write_weights
from vdusd.eval.blendshapes import check_budget as check_rig_budget
from vdusd.eval.camera_sampling import CameraSamples, default_frames, resolve_camera, sample_camera
from vdusd.eval.extent import chunk_bounds
from vdusd.eval.normals import BakeNormals, bake_normals
from vdusd.eval.query import ViewSpaceQuery
from vdusd.eval.vtarrays import vec3f_array
from vdusd.layer_metadata import copy_stage_metadata
from vdusd.progress import Progress
from vdusd.schema import CameraPath, ViewSpace
from vdusd.schema.pose_variants import read_base_normals
from vdusd.schema.skinning import author_inert_skinning, bound_skeleton, has_joint_influences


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
    meshes: list[str] = field(default_factory=list)
    """Every mesh the bake drives (one over each in the bake layer)."""
    inert_skinning: list[str] = field(default_factory=list)
    """The driven meshes whose UsdSkel skinning the bake layer made inert."""


MODES = ("points", "blendshapes")
"""Bake output modes: every frame's points, or a UsdSkel blend-shape rig plus weights."""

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
        "mesh": str(query.targets[0].path),
        "meshes": Vt.StringArray([str(t.path) for t in query.targets]),
        "settings": {"selection": s.selection, "metric": s.metric, "threshold": s.threshold,
                     "maxKeyViews": s.max_key_views, "alpha": s.alpha, "epsilon": s.epsilon,
                     "useSamplingOrder": s.use_sampling_order},
        "sourceLayers": Vt.StringArray([
            layer.realPath or layer.identifier for layer in stage.GetLayerStack()
            if not layer.anonymous and Path(layer.realPath or "").absolute() != out_path]),
        "frames": Vt.DoubleArray([float(np.nanmin(frames)), float(np.nanmax(frames))]
                                 if np.isfinite(frames).any() else []),
        "frameCount": len(frames),
    }}


@dataclass
class BakePlan:
    """Everything a bake computes before it writes a frame: the view space read once, the
    camera sampled at every frame, the pose and key view weights of every frame (a few floats
    each), the normals maps and the meshes whose skinning is made inert. Any run of frames
    ``[lo, hi)`` can then be written into a layer (:func:`write_frames`): a whole bake, one
    value clip of a chunked bake, or one farm task's part."""

    stage: Usd.Stage
    out_path: Path
    query: ViewSpaceQuery
    cam: CameraSamples
    times: list
    """The time codes, as :func:`choose_frames` gives them (floats, or one default)."""
    evaluator: Evaluator
    pose_weights: np.ndarray
    """(frames, poses) blend weights of every frame (equation 2.4), each row summing to 1."""
    key_weights: np.ndarray
    """(frames, key views) key view weights w_k (equation 3.14)."""
    normals: list[BakeNormals | None]
    """Per driven mesh (``query.targets`` order), its normals map, or None (no normals)."""
    inert: list[str]
    """Paths of the driven meshes whose UsdSkel skinning the bake makes inert."""
    weights: bool
    """Whether the per-frame weights are written too (VdBakeWeightsAPI)."""
    warnings: list[str] = field(default_factory=list)
    eval_seconds: float = 0.0
    started: float = 0.0
    mode: str = "points"
    """What the layer holds: "points" (every frame's points) or "blendshapes" (a UsdSkel
    blend-shape rig and per-frame weights, :mod:`vdusd.eval.blendshapes`)."""
    provenance: dict = field(default_factory=dict)
    """Extra entries for every layer's ``customLayerData['vdusd']`` (a chunked or distributed
    bake records its chunks and workers here, :func:`bake_record`)."""

    @property
    def frame_count(self) -> int:
        return len(self.times)

    @property
    def num_points(self) -> int:
        return self.query.data.num_points


def plan_bake(view_space: ViewSpace | Usd.Prim | Usd.Stage, camera: Usd.Prim | UsdGeom.Camera |
              CameraPath | str | Sdf.Path, out: str | os.PathLike[str] | None = None,
              *legacy: str | os.PathLike[str], frames: list[float] | None = None,
              weights: bool = False, budget: bool | Callable[..., object] = True,
              mode: str = "points") -> BakePlan:
    """Check the bake's arguments and inputs and compute everything but the frames' points:
    the :class:`BakePlan` that :func:`write_frames` writes from. Nothing is written. With
    `budget` the whole bake's memory estimate is checked (a chunked bake checks its chunk:
    `budget` may be a function ``(frames, points, arrays=)`` raising VdError instead).
    `mode` is "points" or "blendshapes" (:data:`MODES`)."""
    t0 = _time.perf_counter()
    if mode not in MODES:
        raise VdError(f"bake mode {mode!r} is not one of {', '.join(MODES)}")
    if isinstance(view_space, Usd.Stage):
        if len(legacy) != 1:
            raise TypeError("bake(stage, view_space_path, camera_path, out, ...) takes four "
                            "positional arguments")
        stage, view_space, camera, out = view_space, camera, out, legacy[0]
        vs_prim = stage.GetPrimAtPath(Sdf.Path(str(view_space))) \
            if Sdf.Path.IsValidPathString(str(view_space)) else None
    else:
        if legacy or out is None:
            raise TypeError("bake(view_space, camera, out, ...) takes three positional "
                            "arguments")
        vs_prim = view_space if isinstance(view_space, Usd.Prim) else view_space.GetPrim()
        if not vs_prim or not vs_prim.IsValid():
            raise VdError("the view space prim is not valid (expected a VdViewSpace)")
        stage = vs_prim.GetStage()
    out_path = check_output_path(out, stage=stage)
    if out_path.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("output must end in .usd, .usda or .usdc", file=str(out_path))
    if not vs_prim:
        raise VdError("no prim at the view space path (expected a VdViewSpace)",
                      file=stage.GetRootLayer().identifier, prim=str(view_space))
    for layer in stage.GetUsedLayers():
        if not layer.anonymous and layer.realPath and Path(layer.realPath).absolute() == out_path:
            raise VdError("the output is a layer of the input stage (expected a new file, or a "
                          "bake layer no other opinion comes from)", file=str(out_path))
    if not isinstance(camera, str | Sdf.Path):
        cam = camera if isinstance(camera, Usd.Prim) else camera.GetPrim()
        if not cam or not cam.IsValid():
            raise VdError("the camera prim is not valid (expected a Camera or VdCameraPath)",
                          file=stage.GetRootLayer().identifier)
        if cam.GetStage() != stage:
            raise VdError("the camera is on another stage than the view space (expected both "
                          "on the shot stage)", file=stage.GetRootLayer().identifier,
                          prim=str(cam.GetPath()))
        camera = cam.GetPath()
    query = ViewSpaceQuery(vs_prim, mesh_descendants=True)
    cam_prim = resolve_camera(stage, camera)
    times, warnings = choose_frames(stage, cam_prim, vs_prim, frames)
    if budget and mode == "points":  # before any big array; normals count as a second array
        check = budget if callable(budget) else check_bake  # a chunked bake checks its chunks
        check(len(times), query.data.num_points, arrays=bake_arrays(query))
    elif budget:  # the rig's own estimate: poses x points, a few floats per frame
        check_rig_budget(query)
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
    many = evaluator.weights_many(cam.centers, cam.directions, cam.equivalent_focals,
                                  cam.sampling_times)
    eval_seconds = _time.perf_counter() - t_eval

    normals = [bake_normals(t, data.pose_names, data.poses[:, r], BLEND_CHUNK)
               for t, r in zip(query.targets, query.point_ranges, strict=True)]
    inert = []
    for t in query.targets:
        # joint influences authored: blocked whether or not the stage binds it now (an older
        # bake or a selected pose variant may block it already; the new layer must stand alone)
        if not has_joint_influences(t.prim):
            continue
        inert.append(str(t.path))
        skel = bound_skeleton(t.prim)
        by = f"skinned by {skel.GetPath()}" if skel is not None else "has joint influences"
        verb = "is " if skel is not None else ""
        warnings.append(f"{t.path} {verb}{by}: the bake layer makes its skinning inert "
                        "(skel:skeleton blocked) so its baked points are not skinned again"
                        if mode == "points" else f"{t.path} ({by}): the bake layer binds it "
                        "to the bake's blend-shape skeleton instead (identity transforms), so "
                        "its blended key poses are not skinned again")
    return BakePlan(stage, out_path, query, cam, times, evaluator, many.pose_weights,
                    many.key_weights, normals, inert, weights, warnings, eval_seconds, t0,
                    mode)


def bake_arrays(query: ViewSpaceQuery) -> int:
    """Per-frame arrays of points' size a points bake writes: 2 when any driven mesh authors
    normals (points and normals), else 1."""
    return 2 if any(read_base_normals(t.prim, t.variant_set) is not None
                    for t in query.targets) else 1


def bake(view_space: ViewSpace | Usd.Prim | Usd.Stage, camera: Usd.Prim | UsdGeom.Camera |
         CameraPath | str | Sdf.Path, out: str | os.PathLike[str] | None = None,
         *legacy: str | os.PathLike[str], frames: list[float] | None = None,
         weights: bool = False, quiet: bool = True, mode: str = "points") -> BakeResult:
    """Evaluate `view_space` (a VdViewSpace prim or its schema object) for `camera` (a
    UsdGeomCamera or VdCameraPath prim, or its schema object) at every frame and write the bake
    layer to `out` (.usdc/.usd crate or .usda by extension), like
    ``UsdSkel.BakeSkinning(root, interval)``. Returns the weights and where it wrote.

    `mode` "blendshapes" writes a UsdSkel blend-shape rig and per-frame weights instead of
    every frame's points (:mod:`vdusd.eval.blendshapes`).

    The older form ``bake(stage, view_space_path, camera_path, out, ...)`` (paths as strings)
    is accepted too."""
    plan = plan_bake(view_space, camera, out, *legacy, frames=frames, weights=weights,
                     mode=mode)
    write_bake_layer(plan, 0, plan.frame_count, quiet=quiet)
    return result_of(plan)


def result_of(plan: BakePlan, path: Path | None = None) -> BakeResult:
    """The :class:`BakeResult` of a written plan (timed from :func:`plan_bake`)."""
    return BakeResult(path or plan.out_path, plan.cam.times, plan.pose_weights,
                      plan.key_weights, plan.warnings, _time.perf_counter() - plan.started,
                      plan.eval_seconds, [str(t.path) for t in plan.query.targets],
                      list(plan.inert))


def write_bake_layer(plan: BakePlan, lo: int, hi: int, *, out_path: Path | None = None,
                     quiet: bool = True) -> Path:
    """Write frames ``[lo, hi)`` of `plan` as one complete bake layer at `out_path` (default
    the plan's output) through the output guard: a temporary file renamed into place."""
    out_path = plan.out_path if out_path is None else out_path
    with atomic_output(out_path, stage=plan.stage) as tmp:
        tmp.unlink()  # Sdf creates the file itself; the name stays reserved in this folder
        layer = Sdf.Layer.CreateNew(str(tmp))
        if layer is None:
            raise VdError("USD could not create the bake layer", file=str(out_path))
        write_header(layer, plan, lo, hi, out_path)
        if plan.mode == "blendshapes":
            write_weights(layer, plan, author_rig(layer, plan), lo, hi, quiet=quiet)
        else:
            specs = author_overs(layer, plan)
            write_frames(layer, plan, specs, lo, hi, quiet=quiet)
        if not layer.Save():
            raise VdError("USD could not write the bake layer", file=str(out_path))
        del layer
    return out_path


@dataclass
class _MeshSpecs:
    """The attribute specs of one driven mesh's over in the bake layer."""

    points: Sdf.AttributeSpec
    extent: Sdf.AttributeSpec
    normals: Sdf.AttributeSpec | None
    key_weights: Sdf.AttributeSpec | None
    pose_weights: Sdf.AttributeSpec | None


def _mesh_over(layer: Sdf.Layer, data, mesh_path: Sdf.Path, normals: BakeNormals | None,
               weights: bool, inert: bool) -> _MeshSpecs:
    """Author the over of one driven mesh (its attribute specs, the BakeWeightsAPI names and,
    when `inert`, the inert skinning) and return the specs the frames are written to."""
    spec = Sdf.CreatePrimInLayer(layer, mesh_path)
    spec.specifier = Sdf.SpecifierOver
    pts_spec = Sdf.AttributeSpec(spec, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
    ext_spec = Sdf.AttributeSpec(spec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
    nrm_spec = normals.author_spec(spec) if normals is not None else None
    kw_spec = pw_spec = None
    if weights:  # declared by VdBakeWeightsAPI, applied in the over's apiSchemas
        spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["VdBakeWeightsAPI"]))
        kn = Sdf.AttributeSpec(spec, "vd:keyViewNames", Sdf.ValueTypeNames.TokenArray,
                               Sdf.VariabilityUniform)
        kn.default = Vt.TokenArray(list(data.key_names))
        pn = Sdf.AttributeSpec(spec, "vd:poseNames", Sdf.ValueTypeNames.TokenArray,
                               Sdf.VariabilityUniform)
        pn.default = Vt.TokenArray(list(data.pose_names))
        kw_spec = Sdf.AttributeSpec(spec, "vd:keyWeights", Sdf.ValueTypeNames.FloatArray)
        pw_spec = Sdf.AttributeSpec(spec, "vd:poseWeights", Sdf.ValueTypeNames.FloatArray)
    if inert:
        author_inert_skinning(spec)
    return _MeshSpecs(pts_spec, ext_spec, nrm_spec, kw_spec, pw_spec)


def write_header(layer: Sdf.Layer, plan: BakePlan, lo: int, hi: int,
                 out_path: Path | None = None) -> None:
    """Author the bake layer's metadata for frames ``[lo, hi)``: up axis, units and rates of
    the stage, the time range of those frames, the provenance and the default prim."""
    stage, query, cam = plan.stage, plan.query, plan.cam
    copy_stage_metadata(stage, layer, fields=("upAxis", "metersPerUnit", "timeCodesPerSecond",
                                              "framesPerSecond"))
    times = cam.times[lo:hi]
    finite = times[np.isfinite(times)]
    if finite.size:
        layer.startTimeCode, layer.endTimeCode = float(finite.min()), float(finite.max())
    prov = _provenance(query, cam, stage, cam.times[lo:hi],
                       plan.out_path if out_path is None else out_path)
    prov["vdusd"].update(bake_record(plan, lo, hi))
    layer.customLayerData = prov
    default_prim = stage.GetDefaultPrim()
    if default_prim and all(t.path.HasPrefix(default_prim.GetPath()) for t in query.targets):
        layer.defaultPrim = default_prim.GetName()


def bake_record(plan: BakePlan, lo: int, hi: int) -> dict:
    """How a bake layer of frames ``[lo, hi)`` was made, for ``customLayerData['vdusd']``
    beside the view space, camera and settings (``vdusd inspect`` reads it, ``vdusd stitch``
    checks it): ``mode`` (points | blendshapes), ``frameStep`` (the spacing of its frames in
    time codes; 0 when irregular or a single frame), ``weights``, ``layout`` ("layer": one
    complete layer; a value-clip set's root says "clipSet"), ``chunks`` / ``chunkSize`` (1 and
    its frame count), ``workers`` (1), then the plan's :attr:`BakePlan.provenance`."""
    times = np.asarray(plan.cam.times[lo:hi], dtype=float)
    step = 0.0
    if times.size >= 2 and np.isfinite(times).all():
        d = np.diff(times)
        if np.all(np.abs(d - d[0]) <= 1e-9 * max(1.0, float(np.abs(times).max()))):
            step = float(d[0])
    record = {"mode": getattr(plan, "mode", "points"), "frameStep": step,
              "weights": bool(plan.weights), "layout": "layer", "chunks": 1,
              "chunkSize": int(hi - lo), "workers": 1}
    record.update(plan.provenance)
    return record


def author_overs(layer: Sdf.Layer, plan: BakePlan) -> list[_MeshSpecs]:
    """Author one over per driven mesh (attribute specs, weights API, inert skinning) and
    return the specs :func:`write_frames` writes the samples to."""
    inert = set(plan.inert)
    return [_mesh_over(layer, plan.query.data, t.path, n, plan.weights, str(t.path) in inert)
            for t, n in zip(plan.query.targets, plan.normals, strict=True)]


def write_frames(layer: Sdf.Layer, plan: BakePlan, specs: list[_MeshSpecs], lo: int, hi: int,
                 *, quiet: bool = True) -> None:
    """Write the time samples of frames ``[lo, hi)`` of `plan` into `layer`: every mesh's
    points are its slice (``query.point_ranges``) of one blend, with its extent, normals and
    (when the plan says so) weights."""
    query, evaluator, times = plan.query, plan.evaluator, plan.times
    pose_w, key_w, normals, weights = plan.pose_weights, plan.key_weights, plan.normals, \
        plan.weights
    data = query.data
    ranges = query.point_ranges
    buffer = np.empty((max(1, min(BLEND_CHUNK, hi - lo)), data.num_points, 3), dtype=np.float32)

    def compute(start: int) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray | None]]:
        """Blend frames start..start+BLEND_CHUNK as one sgemm into the reused buffer (a fresh
        38 MB array per chunk would pay its page faults every time) and take every mesh's
        extents and normals."""
        rows = pose_w[start:min(start + BLEND_CHUNK, hi)]
        block = evaluator.blend_many(rows, out=buffer[:len(rows)])
        nblocks = [nb.blend_many(rows) if nb is not None else None for nb in normals]
        return block, [chunk_bounds(block[:, r]) for r in ranges], nblocks

    with Progress(hi - lo, "bake", quiet=quiet) as progress:
        for i in range(lo, hi):
            tc = times[i]
            j = (i - lo) % BLEND_CHUNK
            if j == 0:
                block, bounds, nblocks = compute(i)
            w = pose_w[i]
            value_time = tc if isinstance(tc, Usd.TimeCode) and tc.IsDefault() else float(
                tc.GetValue() if isinstance(tc, Usd.TimeCode) else tc)
            vals = []
            for m, (ms, r) in enumerate(zip(specs, ranges, strict=True)):
                pts = block[j, r]
                vals += [(ms.points, vec3f_array(pts)),
                         (ms.extent, vec3f_array(bounds[m][j]))]
                if ms.normals is not None:
                    vals.append((ms.normals, vec3f_array(nblocks[m][j])))
                if weights:
                    vals.append((ms.key_weights,
                                 Vt.FloatArray.FromNumpy(key_w[i].astype(np.float32))))
                    vals.append((ms.pose_weights, Vt.FloatArray.FromNumpy(w.astype(np.float32))))
            for attr_spec, value in vals:
                if isinstance(value_time, Usd.TimeCode):
                    attr_spec.default = value
                else:
                    layer.SetTimeSample(attr_spec.path, value_time, value)
            progress.update(i - lo + 1)
