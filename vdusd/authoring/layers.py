"""Write a view space as separate layers a shot composes, and augment an existing one.

A shot folder holds (strongest first in ``shot.usda``'s subLayers)::

    bake.usdc        output of `vdusd bake` (added by the bake, not here)
    camera.usdc      the shot camera
    viewspace.usda   VdViewSpace / VdKeyView / VdPoseSample prims and the key cameras
    character.usdc   the base Mesh (optionally UsdSkel-bound) with the ``vdPose`` variant set

Every file is written through a temporary file renamed into place.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, Vt

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.viewspace import (
    DIRECTION_TOLERANCE_DEG,
    KEY_CAMERAS,
    add_pose_sample,
    define_key_view,
    define_look_at_camera,
    define_view_space,
    find_key_view,
    finite_point,
    look_at_matrix,
    positive,
    unit_direction,
)
from vdusd.errors import VdError
from vdusd.eval.data import BlendSettings
from vdusd.eval.normals import VertexNormals
from vdusd.layer_metadata import copy_stage_metadata
from vdusd.schema import KeyView
from vdusd.schema.pose_variants import (
    DEFAULT_VARIANT_SET,
    check_points,
    make_rest_variant,
    mesh_point_count,
    write_pose_variant,
)
from vdusd.stage_io import open_layer_for_update

CHARACTER = "character.usdc"
VIEWSPACE = "viewspace.usda"
CAMERA = "camera.usdc"
"""Layers with large arrays or many time samples are crate (.usdc): ASCII layers holding arrays
longer than 64 elements or long time sample lists are flagged by omni_asset_validate
(UsdAsciiPerformanceChecker). The view space layer stays ASCII: it is small and meant to be read."""
SHOT = "shot.usda"
DEFAULT_VIEW_SPACE = "/Character/ViewSpace"
DEFAULT_MESH = "/Character/Body"


@dataclass
class MeshData:
    """Base mesh topology and rest points (view space frame, Y up)."""

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    normals: np.ndarray | None = None
    path: str = DEFAULT_MESH
    write_normals: bool = True
    """Author vertex normals (computed when `normals` is None). Meshes with normals get
    recomputed normals in every pose variant and bake frame."""


@dataclass
class KeySample:
    """One key pose seen from one key viewpoint: view direction (camera centre -> look-at),
    distance d of the camera centre from the look-at point, focal length (mm), sampling time.

    The key camera centre is ``look_at - distance * direction``."""

    pose_name: str
    points: np.ndarray
    direction: Sequence[float]
    distance: float
    focal_length: float = 50.0
    sampling_time: float = 0.0
    look_at: Sequence[float] = (0.0, 0.0, 0.0)
    key_view: str | None = None
    normals: np.ndarray | None = None
    camera_matrix: np.ndarray | None = None
    image_size: tuple[int, int] | None = None
    projection: str = "perspective"
    sketch: str | None = None

    @classmethod
    def from_camera(cls, pose_name: str, points: np.ndarray, camera_to_frame: np.ndarray,
                    focal_length: float, look_at: Sequence[float], **kw) -> KeySample:
        """A sample from a camera pose: `camera_to_frame` is the camera's 4x4 row-vector
        transform in the view space frame; its −Z axis is the view direction and the distance is
        |C − look_at|."""
        m = np.asarray(camera_to_frame, dtype=np.float64)
        center = m[3, :3]
        la = np.asarray(look_at, dtype=np.float64)
        fwd = -m[2, :3] / np.linalg.norm(m[2, :3])
        return cls(pose_name=pose_name, points=points, direction=fwd,
                   distance=float(np.linalg.norm(la - center)), focal_length=focal_length,
                   look_at=la, **kw)


@dataclass
class ShotFiles:
    """Paths of a shot folder's layers."""

    folder: Path
    character: Path
    viewspace: Path
    camera: Path
    shot: Path
    extra: dict[str, Path] = field(default_factory=dict)

    @classmethod
    def in_folder(cls, folder: str | os.PathLike[str], extension: str | None = None,
                  ) -> ShotFiles:
        """The layer paths in `folder`. `extension` None: crate character/camera and ASCII
        viewspace (the default layout); ".usda" or ".usdc": every layer but shot.usda in that
        format. For an existing folder, whatever character/viewspace/camera files exist win."""
        f = Path(folder).absolute()
        names = {"character": CHARACTER, "viewspace": VIEWSPACE, "camera": CAMERA}
        if extension is not None:
            if extension not in (".usda", ".usdc"):
                raise VdError(f"layer extension {extension!r} must be .usda or .usdc",
                              file=str(f))
            names = {k: Path(v).stem + extension for k, v in names.items()}
        else:
            for key, name in names.items():
                for ext in (".usdc", ".usda", ".usd"):
                    if (f / (Path(name).stem + ext)).exists():
                        names[key] = Path(name).stem + ext
                        break
        return cls(f, f / names["character"], f / names["viewspace"], f / names["camera"],
                   f / SHOT)


def _set_stage_metrics(layer: Sdf.Layer, *, default_prim: str | None = "Character",
                       source: Usd.Stage | None = None) -> None:
    """Author upAxis and metersPerUnit on `layer`: those of `source`'s layer stack
    (:func:`vdusd.layer_metadata.copy_stage_metadata`, the character's) when given and
    authored there, else vdusd's own convention for the layers it builds from scratch (Y up,
    1 m per unit)."""
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y)
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 1.0)
    if source is not None:
        copy_stage_metadata(source, layer, fields=("upAxis", "metersPerUnit"), fallbacks=False)
    if default_prim:
        layer.defaultPrim = default_prim


def write_mesh(stage: Usd.Stage, mesh: MeshData) -> str:
    """Define the base Mesh (and an Xform root `/Character` of kind component) in `stage`."""
    path = Sdf.Path(mesh.path)
    root = path.GetPrefixes()[0]
    if not stage.GetPrimAtPath(root):
        UsdGeom.Xform.Define(stage, root)
        Usd.ModelAPI(stage.GetPrimAtPath(root)).SetKind(Kind.Tokens.component)
    pts = np.asarray(mesh.points, dtype=np.float32)
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.face_vertex_counts,
                                                                  dtype=np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.face_vertex_indices,
                                                                   dtype=np.int32)))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    m.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([pts.min(0), pts.max(0)])))
    normals = mesh.normals
    if not mesh.write_normals:
        return str(path)
    if normals is None:
        normals = VertexNormals(mesh.face_vertex_counts, mesh.face_vertex_indices,
                                len(pts)).compute(pts)
    m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(normals, dtype=np.float32)))
    m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    return str(path)


def pose_normals(stage: Usd.Stage, mesh_path: str, points: np.ndarray) -> np.ndarray | None:
    """Smooth normals of `points` on the mesh's topology, in the layout of its authored normals;
    None when the mesh has no authored normals."""
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path))
    if not mesh.GetNormalsAttr().HasAuthoredValue():
        return None
    return VertexNormals(np.asarray(mesh.GetFaceVertexCountsAttr().Get()),
                         np.asarray(mesh.GetFaceVertexIndicesAttr().Get()), len(points),
                         mesh.GetNormalsInterpolation()).compute(points)


def _default_files(folder: str | os.PathLike[str]) -> tuple:
    f = Path(folder).absolute()
    return f, f / CHARACTER, f / VIEWSPACE, f / CAMERA, f / SHOT


class ShotAuthoring:
    """The layers of a shot folder opened for authoring through one composed stage.

    ``stage`` composes viewspace over character (and camera over both); use
    :meth:`edit(layer)` contexts to direct opinions, then :meth:`save` to write every changed
    layer atomically."""

    def __init__(self, files: ShotFiles, layers: dict[str, Sdf.Layer], stage: Usd.Stage) -> None:
        self.files = files
        self.layers = layers
        self.stage = stage

    @classmethod
    def new(cls, folder: str | os.PathLike[str], extension: str | None = None) -> ShotAuthoring:
        """Fresh in-memory layers for `folder` (nothing is written until :meth:`save`)."""
        files = ShotFiles.in_folder(folder, extension) if extension else \
            ShotFiles(*_default_files(folder))
        check_output_path(files.shot)
        layers = {k: Sdf.Layer.CreateAnonymous(Path(getattr(files, k)).name)
                  for k in ("camera", "viewspace", "character")}
        for layer in layers.values():
            _set_stage_metrics(layer)
        root = Sdf.Layer.CreateAnonymous("shot.usda")
        root.subLayerPaths = [layers[k].identifier for k in ("camera", "viewspace", "character")]
        _set_stage_metrics(root)
        return cls(files, layers, Usd.Stage.Open(root))

    @classmethod
    def open(cls, folder: str | os.PathLike[str]) -> ShotAuthoring:
        """Open an existing shot folder written by :func:`write_view_space` for augmentation."""
        files = ShotFiles.in_folder(folder)
        layers = {}
        for key, path in (("camera", files.camera), ("viewspace", files.viewspace),
                          ("character", files.character)):
            if not path.is_file():
                raise VdError(f"missing {path.name} (expected a vdusd shot folder)", file=str(path))
            layer = Sdf.Layer.FindOrOpen(str(path))
            if layer is None:
                raise VdError("USD could not open this layer", file=str(path))
            layers[key] = layer
        root = Sdf.Layer.CreateAnonymous("augment.usda")
        root.subLayerPaths = [layers[k].identifier for k in ("camera", "viewspace", "character")]
        return cls(files, layers, Usd.Stage.Open(root))

    def edit(self, key: str) -> Usd.EditContext:
        """An edit context targeting layer `key` ('character', 'viewspace' or 'camera')."""
        return Usd.EditContext(self.stage, Usd.EditTarget(self.layers[key]))

    def save(self, keys: Sequence[str] = ("character", "viewspace", "camera"),
             extra_sublayers: Sequence[str] = (), *, new_shot: bool = False) -> ShotFiles:
        """Write the layers named by `keys` atomically into the folder, and shot.usda when it is
        missing, `new_shot` is set or `extra_sublayers` are given. Layers of these files that are
        already open in this process are reloaded so stages see what was written."""
        targets = {"character": self.files.character, "viewspace": self.files.viewspace,
                   "camera": self.files.camera}
        for key in keys:
            export_layer(self.layers[key], targets[key], comment="written by vdusd")
        if new_shot or not self.files.shot.exists() or extra_sublayers:
            write_shot_layer(self.files, extra_sublayers, stage=self.stage)
        return self.files


def write_shot_layer(files: ShotFiles, extra_sublayers: Sequence[str] = (), *,
                     stage: Usd.Stage | None = None,
                     time_range: tuple[float, float] | None = None, fps: float | None = None,
                     ) -> Path:
    """Write shot.usda sublayering `extra_sublayers` (strongest first, e.g. the bake), then
    camera, viewspace and character, with relative paths. Time range from `time_range` or the
    camera layer's."""
    shot = Sdf.Layer.CreateAnonymous("shot.usda")
    shot.subLayerPaths = [*extra_sublayers, f"./{files.camera.name}", f"./{files.viewspace.name}",
                          f"./{files.character.name}"]
    _set_stage_metrics(shot, source=stage)
    cam_layer = Sdf.Layer.FindOrOpen(str(files.camera)) if files.camera.exists() else None
    if time_range is None and cam_layer is not None and cam_layer.HasStartTimeCode():
        time_range = (cam_layer.startTimeCode, cam_layer.endTimeCode)
    if time_range is not None:
        shot.startTimeCode, shot.endTimeCode = float(time_range[0]), float(time_range[1])
    rate = fps or (cam_layer.timeCodesPerSecond if cam_layer is not None else 24.0)
    shot.timeCodesPerSecond = shot.framesPerSecond = rate
    shot.customLayerData = {"vdusd": {"role": "shot"}}
    return export_layer(shot, files.shot, comment="vdusd shot: composes the layers below")


def _validate_sample(s: KeySample, count: int, file: str, character_file: str = "",
                     view_space_path: str = DEFAULT_VIEW_SPACE, mesh_path: str = DEFAULT_MESH,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Check one key sample before anything is written: VdError naming the layer it would go
    to, the prim (the key view, or the mesh for its points) and the value."""
    where = f"{view_space_path}/{s.key_view}" if s.key_view else \
        f"{view_space_path} (sample of pose {s.pose_name!r})"
    prim = where
    v = unit_direction(s.direction, file=file, prim=prim)
    la = finite_point(s.look_at, "look-at point", file=file, prim=prim)
    positive(s.distance, "distance", file=file, prim=prim)
    positive(s.focal_length, "focal length", file=file, prim=prim)
    if not np.isfinite(float(s.sampling_time)):
        raise VdError(f"sampling time {s.sampling_time!r} is not finite", file=file, prim=prim)
    check_points(s.points, count, file=character_file or file, prim=mesh_path,
                 what=f"pose {s.pose_name!r}")
    if not Sdf.Path.IsValidIdentifier(s.pose_name):
        raise VdError(f"pose name {s.pose_name!r} is not a valid variant name",
                      file=character_file or file, prim=mesh_path)
    return v, la


def add_key_sample(shot: ShotAuthoring, sample: KeySample, *,
                   view_space_path: str = DEFAULT_VIEW_SPACE, mesh_path: str = DEFAULT_MESH,
                   tolerance_deg: float = DIRECTION_TOLERANCE_DEG,
                   variant_set: str = DEFAULT_VARIANT_SET) -> tuple[str, str]:
    """Add one key sample: its pose variant (character layer), the key view it belongs to — an
    existing one whose direction is within `tolerance_deg` and whose look-at matches, else a
    new one — the pose sample and its key camera (viewspace layer).

    Validates everything first; nothing is authored on error. Returns (key view, sample) paths.
    """
    stage = shot.stage
    file = str(shot.files.viewspace)
    count = mesh_point_count(stage, mesh_path)
    v, la = _validate_sample(sample, count, file, str(shot.files.character), view_space_path,
                             mesh_path)
    existing = find_key_view(stage, view_space_path, v, la, tolerance_deg)
    prim = stage.GetPrimAtPath(mesh_path)
    vsets = prim.GetVariantSets()
    if vsets.HasVariantSet(variant_set) and \
            sample.pose_name in vsets.GetVariantSet(variant_set).GetVariantNames():
        raise VdError(f"pose variant {sample.pose_name!r} already exists", file=file,
                      prim=mesh_path)
    if existing:
        kv_path = existing.GetPath()
        for s in existing.GetPoseSamples():
            t = (s.GetDistanceAttr().Get(), s.GetFocalLengthAttr().Get(),
                 s.GetSamplingTimeAttr().Get())
            if np.allclose(t, (sample.distance, sample.focal_length, sample.sampling_time),
                           atol=1e-9, rtol=0):
                raise VdError(f"key view {kv_path.name} already has a sample with distance "
                              f"{sample.distance}, focal length {sample.focal_length} and "
                              f"sampling time {sample.sampling_time}", file=file, prim=str(kv_path))
    else:
        name = sample.key_view or f"KeyView{len(KeyViewsOf(stage, view_space_path))}"
        kv_path = Sdf.Path(view_space_path).AppendChild(name)
        if stage.GetPrimAtPath(kv_path):
            raise VdError(f"key view {name!r} exists with another direction", file=file,
                          prim=str(kv_path))
    normals = sample.normals if sample.normals is not None else pose_normals(
        stage, mesh_path, np.asarray(sample.points, dtype=np.float32))
    with shot.edit("character"):
        write_pose_variant(stage, mesh_path, sample.pose_name, sample.points,
                           normals=normals, variant_set=variant_set)
    with shot.edit("viewspace"):
        cams = Sdf.Path(view_space_path).AppendChild(KEY_CAMERAS)
        n_prev = len(KeyView(stage.GetPrimAtPath(kv_path)).GetPoseSamples()) if existing else 0
        cam_name = kv_path.name if n_prev == 0 else f"{kv_path.name}_S{n_prev}"
        cam_path = cams.AppendChild(cam_name)
        center = la - float(sample.distance) * v
        d = float(sample.distance)
        define_look_at_camera(stage, cam_path, center=center, direction=v,
                              focal_length=sample.focal_length, clipping=(d * 1e-2, d * 1e2))
        if not existing:
            define_key_view(stage, view_space_path, kv_path.name, direction=v, look_at=la,
                            camera_path=cam_path, camera_matrix=sample.camera_matrix,
                            image_size=sample.image_size, projection=sample.projection,
                            sketch=sample.sketch)
        sp = add_pose_sample(stage, kv_path, distance=sample.distance,
                             focal_length=sample.focal_length, pose=sample.pose_name,
                             sampling_time=sample.sampling_time, camera_path=cam_path)
    return str(kv_path), str(sp.GetPath())


def KeyViewsOf(stage: Usd.Stage, view_space_path: str) -> list[Usd.Prim]:
    """The VdKeyView children of the view space prim."""
    p = stage.GetPrimAtPath(view_space_path)
    return [c for c in p.GetChildren() if c.IsA("VdKeyView")] if p else []


def write_view_space(
    folder: str | os.PathLike[str],
    samples: Sequence[KeySample],
    *,
    mesh: MeshData | None = None,
    write_character: Callable[[Usd.Stage], str] | None = None,
    settings: BlendSettings | None = None,
    look_at: Sequence[float] | None = None,
    view_space_path: str = DEFAULT_VIEW_SPACE,
    write_camera: Callable[[Usd.Stage], object] | None = None,
    tolerance_deg: float = DIRECTION_TOLERANCE_DEG,
    extension: str | None = None,
) -> ShotFiles:
    """Write character.usda (base mesh via `mesh` or `write_character(stage) -> mesh path`, and
    one pose variant per sample), viewspace.usda (view space, key views, samples, key cameras),
    camera.usda (via `write_camera(stage)`, may be empty) and shot.usda into `folder`.

    Samples sharing a direction within `tolerance_deg` (and a look-at point) share a key view."""
    if (mesh is None) == (write_character is None):
        raise VdError("give exactly one of mesh= or write_character=", file=str(folder))
    if not samples:
        raise VdError("a view space needs at least one key sample", file=str(folder))
    shot = ShotAuthoring.new(folder, extension)
    with shot.edit("character"):
        mesh_path = write_mesh(shot.stage, mesh) if mesh else write_character(shot.stage)
    make_rest_variant(shot.layers["character"], mesh_path)
    count = mesh_point_count(shot.stage, mesh_path)
    names = [s.pose_name for s in samples]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise VdError(f"pose names must be unique, repeated: {sorted(dup)}", file=str(folder))
    for s in samples:
        _validate_sample(s, count, str(shot.files.viewspace), str(shot.files.character),
                         view_space_path, mesh_path)
    with shot.edit("viewspace"):
        define_view_space(shot.stage, view_space_path, mesh_path, settings=settings,
                          look_at=look_at)
    for s in samples:
        add_key_sample(shot, s, view_space_path=view_space_path, mesh_path=mesh_path,
                       tolerance_deg=tolerance_deg)
    if write_camera is not None:
        with shot.edit("camera"):
            write_camera(shot.stage)
    cam = shot.layers["camera"]
    if not cam.HasStartTimeCode() and shot.stage.GetRootLayer().HasStartTimeCode():
        cam.startTimeCode = shot.stage.GetRootLayer().startTimeCode
    return shot.save(new_shot=True)


def orbit_camera(stage: Usd.Stage, path: str = "/ShotCamera", *, frames: tuple[int, int] =
                 (1, 120), look_at: Sequence[float] = (0.0, 0.9, 0.0), radius: tuple[float, float]
                 = (5.0, 3.0), height: tuple[float, float] = (1.0, 2.5), turns: float = 1.0,
                 focal_length: float = 35.0, fps: float = 24.0) -> UsdGeom.Camera:
    """An animated UsdGeom.Camera orbiting `look_at` `turns` times over `frames` while dollying
    from radius[0] to radius[1] and rising from height[0] to height[1]; one time sample of its
    transform per frame."""
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateFocalLengthAttr(float(focal_length))
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, 500.0))
    op = cam.MakeMatrixXform()
    la = np.asarray(look_at, dtype=np.float64)
    f0, f1 = frames
    for f in range(f0, f1 + 1):
        u = (f - f0) / max(f1 - f0, 1)
        ang = 2 * np.pi * turns * u
        r = radius[0] + (radius[1] - radius[0]) * u
        h = height[0] + (height[1] - height[0]) * u
        c = la + np.array([r * np.sin(ang), h - la[1], r * np.cos(ang)])
        d = (la - c) / np.linalg.norm(la - c)
        op.Set(look_at_matrix(c, d), Usd.TimeCode(f))
    layer = stage.GetEditTarget().GetLayer()
    layer.startTimeCode, layer.endTimeCode = float(f0), float(f1)
    layer.timeCodesPerSecond = layer.framesPerSecond = fps
    return cam


def insert_sublayer(layer_file: str | os.PathLike[str], sublayer: str | os.PathLike[str]) -> Path:
    """Make the file `sublayer` the strongest sublayer of the layer file `layer_file` (by a
    path relative to it; an existing entry for the same file is moved to the front), rewriting
    `layer_file` atomically; nothing else in it changes. Returns its absolute path. VdError when
    `layer_file` is not an existing USD layer."""
    target = Path(layer_file).absolute()
    layer = Sdf.Layer.FindOrOpen(str(target)) if target.is_file() else None
    if layer is None:
        raise VdError("expected an existing USD layer file to add the sublayer to",
                      file=str(target))
    rel = Path(os.path.relpath(sublayer, target.parent)).as_posix()
    rel = rel if rel.startswith(".") else f"./{rel}"
    paths = [p for p in layer.subLayerPaths
             if Path(target.parent, p).resolve() != Path(sublayer).resolve()]
    copy = Sdf.Layer.CreateAnonymous(target.suffix)
    copy.TransferContent(layer)
    copy.subLayerPaths = [rel, *paths]
    return export_layer(copy, target, comment="")


def _is_bake_layer(layer: Sdf.Layer) -> bool:
    """A layer `vdusd bake` wrote (its provenance names a view space, camera and frames)."""
    info = dict(layer.customLayerData).get("vdusd", {})
    return isinstance(info, dict) and {"viewSpace", "camera", "frames"} <= set(info)


def _resolves_to(anchor: Sdf.Layer, asset: str, target: Path) -> bool:
    found = Sdf.Layer.FindRelativeToLayer(anchor, asset)
    real = found.realPath if found is not None else ""
    try:
        return bool(real) and Path(real).resolve() == target.resolve()
    except OSError:
        return False


def add_to_shot(shot_file: str | os.PathLike[str], layer_file: str | os.PathLike[str], *,
                strongest: bool = False, time_range: tuple[float, float] | None = None,
                ) -> Path:
    """Add the layer file `layer_file` (a command's output) to the shot `shot_file`'s
    subLayers, what ``--into SHOT.usda`` does: with `strongest` (a bake) as the first entry,
    else just below the bakes already there (so a key view, pose or sample layer is stronger
    than the rest, view space and character layers, and a bake still wins). An entry for the
    same file is moved, not repeated. Sublayer entries of `layer_file` that resolve to the shot
    (a layer written over ``STAGE`` = the shot) are removed first, so the shot does not
    sublayer itself. `time_range` (start, end) is set on the shot when it has none. Each file
    is rewritten atomically; returns the shot's absolute path. VdError when `shot_file` is not
    an existing USD layer or is `layer_file`."""
    target = Path(shot_file).absolute()
    layer = Sdf.Layer.FindOrOpen(str(target)) if target.is_file() else None
    if layer is None:
        raise VdError("--into must name an existing USD layer file (e.g. the shot.usda of "
                      "`vdusd init`)", file=str(target))
    added = Path(layer_file).absolute()
    if added.resolve() == target.resolve():
        raise VdError("--into names the command's own output", file=str(target))
    out = Sdf.Layer.FindOrOpen(str(added))
    if out is None:
        raise VdError("USD could not open the layer to add to the shot", file=str(added))
    keep = [p for p in out.subLayerPaths if not _resolves_to(out, p, target)]
    if keep != list(out.subLayerPaths):
        offsets = [o for p, o in zip(out.subLayerPaths, out.subLayerOffsets, strict=False)
                   if p in keep]
        copy = Sdf.Layer.CreateAnonymous(added.suffix)
        copy.TransferContent(out)
        copy.subLayerPaths = keep
        for i, o in enumerate(offsets):
            copy.subLayerOffsets[i] = o
        export_layer(copy, added, comment="")
    rel = Path(os.path.relpath(added, target.parent)).as_posix()
    rel = rel if rel.startswith(".") else f"./{rel}"
    paths = [p for p in layer.subLayerPaths if not _resolves_to(layer, p, added)]
    index = 0
    if not strongest:
        while index < len(paths):
            sub = Sdf.Layer.FindRelativeToLayer(layer, paths[index])
            if sub is None or not _is_bake_layer(sub):
                break
            index += 1
    copy = Sdf.Layer.CreateAnonymous(target.suffix)
    copy.TransferContent(layer)
    copy.subLayerPaths = [*paths[:index], rel, *paths[index:]]
    if time_range is not None and not (layer.HasStartTimeCode() and layer.HasEndTimeCode()):
        copy.startTimeCode, copy.endTimeCode = float(time_range[0]), float(time_range[1])
    return export_layer(copy, target, comment="")


def check_into(shot_file: str | os.PathLike[str] | None, *,
               output: str | os.PathLike[str] | None = None) -> Path | None:
    """`shot_file` (an ``--into`` argument) as an absolute path, checked before a command
    writes anything: VdError unless it is an existing USD layer file that composes, can be
    rewritten and is not the command's `output` (vdusd.stage_io.open_layer_for_update, which
    also locks it). None stays None."""
    if shot_file is None:
        return None
    target = Path(shot_file).absolute()
    if not target.is_file() or Sdf.Layer.FindOrOpen(str(target)) is None:
        raise VdError("--into must name an existing USD layer file (e.g. the shot.usda of "
                      "`vdusd init`)", file=str(target))
    # locked for the read-modify-write until the run ends; the output guard may rewrite it
    return open_layer_for_update(target, output=output)


def relative_asset(path: str | os.PathLike[str], folder: Path) -> str:
    """`path` as an asset path relative to `folder` (``./name`` or ``../x/name``, POSIX
    separators), so a layer written into `folder` keeps finding it when the shot folder moves;
    `path` itself where no relative path exists (another drive)."""
    try:
        rel = Path(os.path.relpath(path, folder)).as_posix()
    except ValueError:
        return os.fspath(path)
    return rel if rel.startswith(".") else f"./{rel}"
