"""Guides: a USD layer of visual aids (purpose = guide) showing what a view space is and what a
shot camera does on it, for usdview or any Hydra viewer (book Fig. 2.8, 2.9, 3.13, 4.9, 4.10).

For every VdViewSpace of a stage, under ``<view space>/vdGuides`` (so everything lives in the
view space frame, the character's frame, and moves with it):

* ``KeyViewpoints/<key>_<sample>``: a small Sphere at each key camera centre
  C = l_k − d_s v_k, one colour per key view; per frame (time-sampled) ``displayColor`` is the
  key view's colour while the key view is among the r-closest selection and grey otherwise, and
  the primvar ``primvars:vd:weight`` (VdKeyViewWeightAPI) holds its blend weight (eq. 3.14).
* ``ViewDirections``: BasisCurves (linear), one segment per key viewpoint from C to l_k.
* ``Envelope/Sphere_<i>``: translucent view spheres (``displayOpacity`` 0.12), one per distinct
  look-at point, radius = the mean distance of the key samples looking at it (book §2.2: the
  union of the view spheres is the envelope).
* ``CameraPath/Trail``: the shot camera's centres over the frames — the trail of q_v at its
  distances (Fig. 4.10); ``CameraPath/OnEnvelope``: its projection on the envelope, l − R v
  with l, R the view sphere of the nearest selected key view; ``CameraPath/Current``: a sphere
  at the camera centre and ``CameraPath/CurrentDirection`` the current view direction, both
  time-sampled (the green sphere and line of Fig. 4.9).
* ``Provenance/<key>``: a translucent halo around each key view's first key viewpoint, coloured
  by the method that made the key view (:data:`METHOD_COLORS`: sketch, video, mocap, ...;
  VdProvenanceAPI), with the method, source file and frame range in its customData
  ``vdusd:provenance`` and in the displayName of the key viewpoint spheres, so key views from
  sketches, video and motion capture composed into one view space tell themselves apart.
* ``Sketches/<key>``: where a key view has ``vd:sketch`` and a key camera, a textured card
  (UsdPreviewSurface + UsdUVTexture, 50 % opaque) filling the key camera's frustum just in
  front of the key pose, so looking through the key camera shows the sketch over the mesh.

Every Imageable prim authored here has ``purpose = guide``, so final renders ignore it.
"""

from __future__ import annotations

import colorsys
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

import vdusd  # noqa: F401  (registers the schema plugin)
from vdusd.atomic import check_output_path, export_layer
from vdusd.errors import VdError
from vdusd.layer_metadata import copy_stage_metadata
from vdusd.schema.classes import KeyViewWeightAPI

GUIDES = "vdGuides"
UNSELECTED = (0.35, 0.35, 0.38)
TRAIL_COLOR = (0.1, 0.85, 0.2)
ENVELOPE_PATH_COLOR = (0.95, 0.85, 0.1)
ENVELOPE_COLOR = (0.55, 0.7, 0.95)
ENVELOPE_OPACITY = 0.12
CARD_OPACITY = 0.5
METHOD_COLORS = {"manual": (0.9, 0.9, 0.9), "sketch": (1.0, 0.55, 0.1),
                 "video": (0.15, 0.55, 1.0), "mocap": (0.85, 0.2, 0.85),
                 "transplant": (0.2, 0.8, 0.7), "extend": (0.6, 0.8, 0.2),
                 "seam": (0.8, 0.75, 0.3)}
"""Halo colour per VdProvenanceAPI method (``Provenance/<key>`` guides)."""
HALO_OPACITY = 0.35


def key_colors(k: int) -> np.ndarray:
    """(k, 3) distinct saturated RGB colours in [0, 1] (golden-ratio hues), one per key view."""
    hues = (np.arange(k) * 0.61803398875 + 0.02) % 1.0
    return np.array([colorsys.hsv_to_rgb(h, 0.75, 0.95) for h in hues]).reshape(-1, 3)


@dataclass
class ViewSpaceScene:
    """Everything a picture of one view space needs, in its frame (see module doc).

    K key views, S pose samples, G view spheres, F frames of the shot camera (F = 0 without
    one). Positions in view space units; directions unit."""

    path: str
    key_names: list[str]
    directions: np.ndarray          # (K, 3)
    look_ats: np.ndarray            # (K, 3)
    colors: np.ndarray              # (K, 3)
    sample_key: np.ndarray          # (S,)
    sample_names: list[str]
    sample_centres: np.ndarray      # (S, 3)  l_k - d_s v_k
    sphere_centres: np.ndarray      # (G, 3)
    sphere_radii: np.ndarray        # (G,)
    key_sphere: np.ndarray          # (K,) index of each key view's view sphere
    key_cameras: list[str | None]
    sketches: list[str | None]      # resolved sketch file per key view
    camera: str | None = None
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))        # (F,)
    cam_centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cam_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    envelope_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    key_weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (F, K)
    settings: object = None
    # per key view with a sketch: its first sample's key pose, every driven mesh, in the view
    # space frame (where the sketch card goes just in front of it); None without a sketch
    sketch_poses: list[np.ndarray | None] = field(default_factory=list)
    # per key view: what VdProvenanceAPI records (vdusd.schema.provenance.Provenance), or None
    provenance: list = field(default_factory=list)

    @property
    def scale(self) -> float:
        """A characteristic length: the largest view sphere radius (for glyph sizes)."""
        return float(self.sphere_radii.max()) if self.sphere_radii.size else 1.0

    def selected(self) -> np.ndarray:
        """(F, K) bool: key view k is in frame f's r-closest selection (weight > 0)."""
        return self.key_weights > 0


def find_shot_camera(stage: Usd.Stage, view_space: Usd.Prim) -> Usd.Prim | None:
    """The shot camera of a view space, or None: the camera named by a bake layer's provenance
    for this view space; else a VdCameraPath whose vd:viewSpace targets it; else the first
    animated (then the first) Camera that is no key camera (not a vd:camera target and not under
    a KeyCameras scope)."""
    from vdusd.schema import CameraPath, KeyView, PoseSample
    from vdusd.schema.validators import bake_provenance

    vs_path = view_space.GetPath()
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        prov = bake_provenance(layer)
        if prov and str(prov.get("viewSpace", vs_path)) == str(vs_path):
            cam = stage.GetPrimAtPath(str(prov.get("camera", "")))
            if cam and (cam.IsA(UsdGeom.Camera) or cam.IsA("VdCameraPath")):
                return cam
    key_cams: set[Sdf.Path] = set()
    paths = []
    cams = []
    for p in stage.Traverse():
        for schema in (KeyView, PoseSample):
            if p.IsA(schema.schemaType):
                rel = schema(p).GetCameraRel()
                if rel:
                    key_cams.update(rel.GetForwardedTargets())
        if p.IsA(CameraPath.schemaType):
            rel = CameraPath(p).GetViewSpaceRel()
            if rel and vs_path in rel.GetForwardedTargets():
                paths.append(p)
        if p.IsA(UsdGeom.Camera):
            cams.append(p)
    if paths:
        return paths[0]
    shot = [c for c in cams if c.GetPath() not in key_cams
            and "KeyCameras" not in [a.name for a in c.GetPath().GetPrefixes()]]
    if not shot:
        return None

    def animated(c: Usd.Prim) -> bool:
        p = c
        while p and not p.IsPseudoRoot():
            x = UsdGeom.Xformable(p)
            if x and x.GetTimeSamples():
                return True
            p = p.GetParent()
        return bool(UsdGeom.Camera(c).GetFocalLengthAttr().GetTimeSamples())

    moving = [c for c in shot if animated(c)]
    return (moving or shot)[0]


def _group_look_ats(look_ats: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(G, 3) distinct look-at points (within tol) and the (K,) group index of each."""
    centres: list[np.ndarray] = []
    index = np.empty(len(look_ats), dtype=np.int64)
    for i, p in enumerate(look_ats):
        for g, c in enumerate(centres):
            if np.linalg.norm(p - c) <= tol:
                index[i] = g
                break
        else:
            index[i] = len(centres)
            centres.append(p)
    return np.asarray(centres).reshape(-1, 3), index


def _sketch_poses(query, sketches: list[str | None]) -> list[np.ndarray | None]:
    """For each key view with a sketch: the key pose of its first sample, every driven mesh's
    points in the view space frame (at the default time), stacked; None for the others."""
    data = query.data
    if not any(sketches):
        return [None] * len(sketches)
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    to_frame = np.linalg.inv(np.asarray(cache.GetLocalToWorldTransform(query.prim)))
    xforms = [np.asarray(cache.GetLocalToWorldTransform(t.prim)) @ to_frame
              for t in query.targets]
    out: list[np.ndarray | None] = []
    for k, sketch in enumerate(sketches):
        first = np.flatnonzero(data.sample_key == k)
        if not sketch or not first.size:
            out.append(None)
            continue
        pose = data.poses[data.sample_pose[first[0]]].astype(np.float64)
        parts = [pts @ M[:3, :3] + M[3, :3]
                 for pts, M in zip(query.target_points(pose), xforms, strict=True)]
        out.append(parts[0] if len(parts) == 1 else np.concatenate(parts))
    return out


def build_scene(stage: Usd.Stage, view_space: Usd.Prim | str, *,
                camera: Usd.Prim | str | None = None, auto_camera: bool = True,
                frames: list[float] | None = None) -> ViewSpaceScene:
    """Read view space `view_space` (a VdViewSpace prim or path) with
    :class:`vdusd.eval.query.ViewSpaceQuery` and, when a shot camera is given (or found with
    :func:`find_shot_camera` when `auto_camera`), sample it at `frames` (default: its animated
    time codes, see vdusd.eval.camera_sampling.default_frames; else the stage's start..end) and
    compute the per-frame key view weights with the view space's own selection."""
    from vdusd.eval.camera_sampling import default_frames, resolve_camera, sample_camera
    from vdusd.eval.query import ViewSpaceQuery
    from vdusd.eval.selection import KeySelector

    vs = view_space if isinstance(view_space, Usd.Prim) else stage.GetPrimAtPath(str(view_space))
    query = ViewSpaceQuery(vs, mesh_descendants=True)
    data = query.data
    k = data.num_key_views
    sk = np.asarray(data.sample_key, dtype=np.int64)
    centres = data.look_ats[sk] - data.sample_distance[:, None] * data.directions[sk]
    span = float(np.ptp(np.vstack([centres, data.look_ats]), axis=0).max()) or 1.0
    sphere_c, key_sphere = _group_look_ats(data.look_ats, 1e-6 * span)
    radii = np.empty(len(sphere_c))
    for g in range(len(sphere_c)):
        radii[g] = float(np.mean(data.sample_distance[key_sphere[sk] == g]))
    sketches = [kv.sketch for kv in query.key_views]
    scene = ViewSpaceScene(
        path=str(vs.GetPath()), key_names=list(data.key_names),
        directions=np.asarray(data.directions), look_ats=np.asarray(data.look_ats),
        colors=key_colors(k), sample_key=sk,
        sample_names=[Sdf.Path(s.path).name for s in query.samples],
        sample_centres=centres, sphere_centres=sphere_c, sphere_radii=radii,
        key_sphere=key_sphere, key_cameras=list(query.key_cameras),
        sketches=sketches, settings=data.settings,
        sketch_poses=_sketch_poses(query, sketches),
        provenance=[kv.provenance for kv in query.key_views])
    cam = None
    if camera is not None:
        cam = camera if isinstance(camera, Usd.Prim) else resolve_camera(stage, str(camera))
    elif auto_camera:
        cam = find_shot_camera(stage, vs)
    if cam is None:
        return scene
    if frames is None:
        times: list = list(default_frames(stage, cam, vs))
        if not times and stage.HasAuthoredTimeCodeRange():
            lo, hi = stage.GetStartTimeCode(), stage.GetEndTimeCode()
            times = list(np.arange(lo, hi + 0.5))
        if not times:
            times = [Usd.TimeCode.Default()]
    else:
        times = list(frames)
    samples = sample_camera(cam, vs, times)
    selector = KeySelector(data.directions, data.look_ats, data.settings)
    sel = selector.select(samples.centers, samples.directions)
    f = len(samples.times)
    kw = np.zeros((f, k))
    rows = np.repeat(np.arange(f), sel.keys.shape[1])
    keys = sel.keys.reshape(-1)
    ok = keys >= 0
    np.add.at(kw, (rows[ok], keys[ok]), sel.weights.reshape(-1)[ok])
    nearest = np.where(sel.keys[:, 0] >= 0, sel.keys[:, 0], 0)
    g = key_sphere[nearest]
    env = sphere_c[g] - radii[g][:, None] * samples.directions
    scene.camera = str(cam.GetPath())
    scene.times = np.asarray(samples.times, dtype=np.float64)
    scene.cam_centres = np.asarray(samples.centers)
    scene.cam_directions = np.asarray(samples.directions)
    scene.envelope_points = env
    scene.key_weights = kw
    return scene


# ----------------------------------------------------------------------------------------------
# authoring


def _guide(prim) -> None:
    UsdGeom.Imageable(prim).CreatePurposeAttr(UsdGeom.Tokens.guide)


def _color(gprim: UsdGeom.Gprim, rgb, opacity: float | None = None) -> None:
    gprim.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, rgb))]))
    if opacity is not None:
        gprim.CreateDisplayOpacityAttr(Vt.FloatArray([float(opacity)]))


def _sphere(stage: Usd.Stage, path: Sdf.Path, centre, radius: float, rgb,
            opacity: float | None = None) -> UsdGeom.Sphere:
    s = UsdGeom.Sphere.Define(stage, path)
    s.CreateRadiusAttr(float(radius))
    r = float(radius)
    s.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-r, -r, -r), Gf.Vec3f(r, r, r)]))
    s.AddTranslateOp().Set(Gf.Vec3d(*map(float, centre)))
    _color(s, rgb, opacity)
    _guide(s)
    return s


def _curves(stage: Usd.Stage, path: Sdf.Path, segments: list[np.ndarray], width: float,
            colors: np.ndarray | None = None) -> UsdGeom.BasisCurves:
    """Linear BasisCurves, one curve per (n_i, 3) polyline, uniform colour per curve."""
    c = UsdGeom.BasisCurves.Define(stage, path)
    c.CreateTypeAttr(UsdGeom.Tokens.linear)
    pts = np.vstack(segments).astype(np.float32)
    c.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    c.CreateCurveVertexCountsAttr(Vt.IntArray([len(s) for s in segments]))
    c.CreateWidthsAttr(Vt.FloatArray([float(width)]))
    c.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    c.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(c, Usd.TimeCode.Default()))
    if colors is not None:
        pv = c.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
        pv.Set(Vt.Vec3fArray.FromNumpy(np.asarray(colors, dtype=np.float32).reshape(-1, 3)))
    _guide(c)
    return c


def _frame_time(t: float) -> Usd.TimeCode:
    return Usd.TimeCode.Default() if not np.isfinite(t) else Usd.TimeCode(float(t))


def _relative_asset(path: str, out_dir: Path) -> str:
    try:
        rel = os.path.relpath(path, out_dir)
    except ValueError:
        return path
    return rel if rel.startswith("..") or rel.startswith(".") else f"./{rel}"


def _sketch_card(stage: Usd.Stage, root: Sdf.Path, scene: ViewSpaceScene, k: int,
                 vs_prim: Usd.Prim, out_dir: Path, pose_points: np.ndarray | None,
                 mesh_to_frame: np.ndarray | None, warnings: list[str] | None = None) -> bool:
    """Author the sketch card of key view `k` (see the module doc); False when it has no
    sketch or no key camera. A sketch whose file does not exist still gets its card (the
    texture may be put there later) and a one-line warning in `warnings`."""
    cam_path = scene.key_cameras[k]
    sketch = scene.sketches[k]
    if not cam_path or not sketch:
        return False
    cam_prim = stage.GetPrimAtPath(cam_path)
    if not cam_prim or not cam_prim.IsA(UsdGeom.Camera):
        return False
    if warnings is not None and not os.path.isfile(sketch):
        kv_path = Sdf.Path(scene.path).AppendChild(scene.key_names[k])
        what = "is a folder" if os.path.isdir(sketch) else "does not exist"
        warnings.append(f"key view {kv_path}: sketch texture {sketch} {what}; its sketch card "
                        "will show no image")
    cam = UsdGeom.Camera(cam_prim)
    gf_cam = cam.GetCamera(Usd.TimeCode.Default())
    frustum = gf_cam.frustum
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    cam_w = np.asarray(cache.GetLocalToWorldTransform(cam_prim), dtype=np.float64)
    vs_w = np.asarray(cache.GetLocalToWorldTransform(vs_prim), dtype=np.float64)
    cam_in_frame = cam_w @ np.linalg.inv(vs_w)
    # depth of the card: just in front of the key pose (or half way to the look-at point)
    centre = cam_in_frame[3, :3]
    fwd = -cam_in_frame[2, :3] / np.linalg.norm(cam_in_frame[2, :3])
    near, _far = gf_cam.clippingRange.min, gf_cam.clippingRange.max
    depth = 0.5 * float(np.linalg.norm(scene.look_ats[k] - centre))
    if pose_points is not None and mesh_to_frame is not None and len(pose_points):
        pf = pose_points @ mesh_to_frame[:3, :3] + mesh_to_frame[3, :3]
        d = (pf - centre) @ fwd
        d = d[d > 0]
        if d.size:
            depth = 0.9 * float(d.min())
    depth = max(depth, 1.5 * float(near))
    (xmin, ymin), (xmax, ymax) = frustum.window.min, frustum.window.max
    if frustum.projectionType == Gf.Frustum.Perspective:
        xmin, xmax, ymin, ymax = (v * depth for v in (xmin, xmax, ymin, ymax))
    # Gf.Camera's frustum excludes scale/shear of the camera transform; use its rigid part
    rigid = np.asarray(frustum.ComputeViewInverse(), dtype=np.float64) @ np.linalg.inv(vs_w)
    name = scene.key_names[k]
    xf = UsdGeom.Xform.Define(stage, root.AppendChild(name))
    xf.MakeMatrixXform().Set(Gf.Matrix4d(rigid.tolist()))
    _guide(xf)
    mesh = UsdGeom.Mesh.Define(stage, xf.GetPath().AppendChild("Card"))
    z = -depth
    pts = [(xmin, ymin, z), (xmax, ymin, z), (xmax, ymax, z), (xmin, ymax, z)]
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pts]))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(float(xmin), float(ymin), float(z)),
                                         Gf.Vec3f(float(xmax), float(ymax), float(z))]))
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray([Gf.Vec2f(0, 0), Gf.Vec2f(1, 0), Gf.Vec2f(1, 1), Gf.Vec2f(0, 1)]))
    _color(mesh, (1.0, 1.0, 1.0), CARD_OPACITY)
    _guide(mesh)
    looks = root.GetParentPath().AppendChild("Looks")
    if not stage.GetPrimAtPath(looks):
        _guide(UsdGeom.Scope.Define(stage, looks))
    mat = UsdShade.Material.Define(stage, looks.AppendChild(f"Sketch_{name}"))
    surf = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("PreviewSurface"))
    surf.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("Sketch"))
    tex.CreateIdAttr("UsdUVTexture")
    reader = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("StReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(
        Sdf.AssetPath(_relative_asset(sketch, out_dir)))
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        reader.ConnectableAPI(), "result")
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(CARD_OPACITY)
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    return True


def author_scene(stage: Usd.Stage, scene: ViewSpaceScene, out_dir: Path) -> dict:
    """Author the guide prims of `scene` under ``<view space>/vdGuides`` in `stage`'s edit
    target. Returns a summary (prim counts, camera, frames, ``warnings``: one line per sketch
    card whose texture file is missing)."""
    warnings: list[str] = []
    vs_prim = stage.GetPrimAtPath(scene.path)
    root = Sdf.Path(scene.path).AppendChild(GUIDES)
    top = UsdGeom.Xform.Define(stage, root)
    _guide(top)
    top.GetPrim().SetCustomDataByKey("vdusd", {"role": "guides", "viewSpace": scene.path})
    glyph = 0.03 * scene.scale
    width = 0.006 * scene.scale
    sel = scene.selected() if scene.key_weights.size else None

    kp = root.AppendChild("KeyViewpoints")
    _guide(UsdGeom.Scope.Define(stage, kp))
    for s, (ki, c) in enumerate(zip(scene.sample_key, scene.sample_centres, strict=True)):
        name = f"{scene.key_names[ki]}_{scene.sample_names[s]}"
        sph = _sphere(stage, kp.AppendChild(name), c, glyph, scene.colors[ki])
        sph.GetPrim().SetCustomDataByKey("vdusd:keyView", scene.key_names[ki])
        prov = scene.provenance[ki] if ki < len(scene.provenance) else None
        if prov is not None:
            sph.GetPrim().SetDisplayName(f"{scene.key_names[ki]} ({prov.method})")
        if sel is not None:
            col = sph.GetDisplayColorAttr()
            KeyViewWeightAPI.Apply(sph.GetPrim())  # declares primvars:vd:weight
            wpv = UsdGeom.PrimvarsAPI(sph).CreatePrimvar("vd:weight", Sdf.ValueTypeNames.Float,
                                                         UsdGeom.Tokens.constant)
            for f, t in enumerate(scene.times):
                tc = _frame_time(t)
                rgb = scene.colors[ki] if sel[f, ki] else UNSELECTED
                col.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, rgb))]), tc)
                wpv.Set(float(scene.key_weights[f, ki]), tc)

    segs = [np.stack([c, scene.look_ats[ki]]) for ki, c in
            zip(scene.sample_key, scene.sample_centres, strict=True)]
    _curves(stage, root.AppendChild("ViewDirections"), segs, width,
            scene.colors[scene.sample_key])

    env = root.AppendChild("Envelope")
    _guide(UsdGeom.Scope.Define(stage, env))
    for g, (c, r) in enumerate(zip(scene.sphere_centres, scene.sphere_radii, strict=True)):
        _sphere(stage, env.AppendChild(f"Sphere_{g}"), c, r, ENVELOPE_COLOR, ENVELOPE_OPACITY)

    n_frames = len(scene.times)
    if n_frames:
        cp = root.AppendChild("CameraPath")
        _guide(UsdGeom.Scope.Define(stage, cp))
        stage.GetPrimAtPath(cp).SetCustomDataByKey("vdusd:camera", scene.camera)
        if n_frames >= 2:
            _curves(stage, cp.AppendChild("Trail"), [scene.cam_centres], 1.5 * width,
                    np.asarray([TRAIL_COLOR]))
            _curves(stage, cp.AppendChild("OnEnvelope"), [scene.envelope_points], width,
                    np.asarray([ENVELOPE_PATH_COLOR]))
        cur = _sphere(stage, cp.AppendChild("Current"), scene.cam_centres[0], 1.6 * glyph,
                      TRAIL_COLOR)
        op = cur.GetOrderedXformOps()[0]
        line = _curves(stage, cp.AppendChild("CurrentDirection"),
                       [np.stack([scene.cam_centres[0],
                                  scene.cam_centres[0] + scene.scale * 0.5
                                  * scene.cam_directions[0]])],
                       1.5 * width, np.asarray([TRAIL_COLOR]))
        if n_frames >= 2 or np.isfinite(scene.times[0]):
            for f, t in enumerate(scene.times):
                tc = _frame_time(t)
                c = scene.cam_centres[f]
                op.Set(Gf.Vec3d(*map(float, c)), tc)
                tip = c + scene.scale * 0.5 * scene.cam_directions[f]
                line.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, c)),
                                                        Gf.Vec3f(*map(float, tip))]), tc)
                line.GetExtentAttr().Set(UsdGeom.Boundable.ComputeExtentFromPlugins(line, tc),
                                         tc)

    halos = _provenance_halos(stage, root, scene, glyph)
    cards = 0
    if any(s for s in scene.sketches):
        sk_root = root.AppendChild("Sketches")
        _guide(UsdGeom.Scope.Define(stage, sk_root))
        for k in range(len(scene.key_names)):
            pts = scene.sketch_poses[k] if k < len(scene.sketch_poses) else None
            cards += _sketch_card(stage, sk_root, scene, k, vs_prim, out_dir, pts,
                                  np.eye(4), warnings)
    return {"viewSpace": scene.path, "camera": scene.camera, "keyViews": len(scene.key_names),
            "samples": len(scene.sample_key), "viewSpheres": len(scene.sphere_radii),
            "frames": n_frames, "sketchCards": cards, "provenanceHalos": halos,
            "root": str(root), "warnings": warnings}


def _provenance_halos(stage: Usd.Stage, root: Sdf.Path, scene: ViewSpaceScene,
                      glyph: float) -> int:
    """``Provenance/<key>`` halos (module doc) for the key views that record a provenance;
    returns how many were authored."""
    made = [k for k in range(len(scene.key_names))
            if k < len(scene.provenance) and scene.provenance[k] is not None]
    if not made:
        return 0
    top = root.AppendChild("Provenance")
    _guide(UsdGeom.Scope.Define(stage, top))
    for k in made:
        prov = scene.provenance[k]
        first = int(np.flatnonzero(scene.sample_key == k)[0]) if np.any(scene.sample_key == k) \
            else None
        centre = scene.sample_centres[first] if first is not None else scene.look_ats[k]
        halo = _sphere(stage, top.AppendChild(scene.key_names[k]), centre, 2.2 * glyph,
                       METHOD_COLORS.get(prov.method, UNSELECTED), HALO_OPACITY)
        info = {"keyView": scene.key_names[k], "method": prov.method}
        if prov.source:
            info["source"] = prov.source
        if prov.detail:
            info["detail"] = prov.detail
        if prov.frame_range is not None:
            info["frameRange"] = Gf.Vec2d(*prov.frame_range)
        halo.GetPrim().SetCustomDataByKey("vdusd:provenance", info)
        halo.GetPrim().SetDisplayName(f"{scene.key_names[k]} ({prov.method})")
    return len(made)


SOURCE_PATH_COLOR = (0.95, 0.45, 0.1)
"""Guides of transplanted / extended / seamed paths: the source path (orange) and the new one
(the trail's green); an extension's new segment and a seam's frames in magenta."""
NEW_SEGMENT_COLOR = (0.9, 0.2, 0.8)


def author_path_guides(stage: Usd.Stage, view_space: Usd.Prim, root: Sdf.Path,
                       width: float) -> list[str]:
    """Draw under ``root/ProvenancePaths`` every VdCameraPath on `view_space` that a transplant,
    extension or seam made (VdProvenanceAPI), in the view space frame: its trail of camera
    centres (green); for a transplant also the source path as Algorithm 4.2 alone places it
    (the animator's rotation about up and offset undone; orange), with A' and B' as spheres;
    for an extension or a seam the new segment's or the seam's frames (magenta). Returns the
    paths drawn."""
    import json

    from vdusd.eval.camera_sampling import sample_camera
    from vdusd.schema.provenance import read_provenance

    drawn = []
    group = root.AppendChild("ProvenancePaths")
    for prim in [p for p in stage.Traverse() if p.IsA("VdCameraPath")]:
        prov = read_provenance(prim)
        targets = prim.GetRelationship("vd:viewSpace").GetForwardedTargets() \
            if prim.GetRelationship("vd:viewSpace") else []
        if prov is None or prov.method not in ("transplant", "extend", "seam") or \
                not targets or targets[0] != view_space.GetPath():
            continue
        times = sorted(prim.GetAttribute("vd:direction").GetTimeSamples())
        if len(times) < 2:
            continue
        if not drawn:
            _guide(UsdGeom.Scope.Define(stage, group))
        c = sample_camera(prim, view_space, times).centers
        g = group.AppendChild(prim.GetName())
        _guide(UsdGeom.Scope.Define(stage, g))
        stage.GetPrimAtPath(g).SetCustomDataByKey("vdusd:provenance", prov.method)
        _curves(stage, g.AppendChild("Path"), [c], 1.5 * width, np.asarray([TRAIL_COLOR]))
        t = np.asarray(times)
        try:
            detail = json.loads(prov.detail or "{}")
        except ValueError:
            detail = {}
        if prov.method == "transplant" and {"A'", "B'", "up"} <= set(detail):
            up = np.asarray(detail["up"], float)
            ap = np.asarray(detail["A'"], float)
            off = np.asarray(detail.get("offset", (0, 0, 0)), float)
            th = -np.deg2rad(float(detail.get("rotateAboutUp", 0.0)))
            K = np.array([[0, -up[2], up[1]], [up[2], 0, -up[0]], [-up[1], up[0], 0]])
            R = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
            src = (c - off - ap) @ R.T + ap
            _curves(stage, g.AppendChild("SourcePath"), [src], width,
                    np.asarray([SOURCE_PATH_COLOR]))
            _sphere(stage, g.AppendChild("A_prime"), ap, 2 * width, SOURCE_PATH_COLOR)
            _sphere(stage, g.AppendChild("B_prime"), np.asarray(detail["B'"], float), 2 * width,
                    TRAIL_COLOR)
        elif prov.frame_range is not None:
            sel = (t >= prov.frame_range[0] - 1e-9) & (t <= prov.frame_range[1] + 1e-9)
            if sel.sum() >= 2:
                name = "NewSegment" if prov.method == "extend" else "Seam"
                _curves(stage, g.AppendChild(name), [c[sel]], 2.5 * width,
                        np.asarray([NEW_SEGMENT_COLOR]))
        drawn.append(str(prim.GetPath()))
    return drawn


def write_guides(stage: Usd.Stage, out: str | os.PathLike[str], *,
                 camera: str | None = None, frames: list[float] | None = None,
                 sublayer_stage: bool = True,
                 warn: Callable[[str], None] | None = None) -> tuple[Path, list[dict]]:
    """Write the guides layer for every VdViewSpace of `stage` to `out` (.usda/.usdc/.usd),
    atomically. With `sublayer_stage` the layer sublayers the stage's root layer (relative
    path), so opening it shows the shot with its guides; without, it holds the guide opinions
    only, to be added to a shot's subLayers. Returns (path, per view space summaries).

    Each warning (a sketch card whose texture file is missing, naming the key view and the
    path) is listed in its summary's ``warnings`` and, when given, passed to `warn` as it
    happens; nothing is printed (``vdusd guides`` prints them)."""
    from vdusd.eval.query import find_view_spaces

    out_path = check_output_path(out, stage=stage)
    if out_path.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("guides output must end in .usda, .usdc or .usd", file=str(out_path))
    src = stage.GetRootLayer()
    if not src.anonymous and Path(src.realPath).absolute() == out_path:
        raise VdError("the guides layer would overwrite the input stage", file=str(out_path))
    spaces = find_view_spaces(stage)
    if not spaces:
        raise VdError("stage has no VdViewSpace prims (nothing to draw guides for)",
                      file=src.identifier)
    layer = Sdf.Layer.CreateAnonymous(out_path.suffix)
    layer.subLayerPaths = [src.identifier]
    work = Usd.Stage.Open(layer)
    work.SetEditTarget(Usd.EditTarget(layer))
    summaries = []
    for vs in spaces:
        scene = build_scene(stage, vs, camera=camera, frames=frames)
        summaries.append(author_scene(work, scene, out_path.parent))
        summaries[-1]["provenancePaths"] = author_path_guides(  # issue 15
            work, work.GetPrimAtPath(vs.GetPath()), Sdf.Path(summaries[-1]["root"]),
            0.006 * scene.scale)
        for w in summaries[-1]["warnings"] if warn is not None else ():
            warn(w)
    copy_stage_metadata(stage, layer)
    if stage.GetDefaultPrim():
        layer.defaultPrim = stage.GetDefaultPrim().GetName()
    layer.customLayerData = {"vdusd": {
        "role": "guides", "viewSpaces": Vt.StringArray([s["viewSpace"] for s in summaries])}}
    del work  # no stage may recompose while the sublayer path is made relative
    if sublayer_stage and not src.anonymous:
        layer.subLayerPaths = [_relative_asset(src.realPath, out_path.parent)]
    else:
        layer.subLayerPaths = []
    export_layer(layer, out_path, comment="vdusd guides (purpose = guide)", stage=stage)
    return out_path, summaries
