"""Transplant a camera path tracked in a foreign frame onto a view space (book 4.6.2, Alg. 4.2).

Registration (all of it one similarity X ↦ s·R·(X − A) + A′ + offset, with R a rotation):

* **Scale** s, isotropic, from a known true dimension: a length in the source's units and the
  same length in the shot's units (its stage units, what a TD measures in the shot: 181 for a
  1.81 m character in a centimetre stage; ``known_dimension=(source, character)``), or two
  source points and their true distance in the shot's units. Without one, the ratio of the
  stages' metersPerUnit is used and said so in the warnings. In the view space frame the scale
  is divided by the frame's own isotropic scale (a view space under the character's root,
  which a centimetre export scales by 100, has metre-sized frame units).
* **Source frame.** O is the source's origin, A the character's average ground position there
  (a point, or the mean of tracked ground points), B the average camera centre over the path.
* **Character frame.** A′ is the character's average ground position: the centroid of the rest
  points of every mesh the view space drives, in the view space frame, moved along the stage's
  up axis to the level of the lowest point. O is shifted to A and O′ to A′.
* **Placement.** The path goes where O′B′ = OB (scaled): B′ = A′ + s·R·(B − A), with R the
  rotation that takes the source stage's up axis onto the shot's (Y up to Z up is +90° about X)
  followed by world → view space frame, so the up axes agree and the average
  character-to-camera vector keeps its orientation. A camera directly above the character
  (B − A along up) is no special case: nothing is derived from the horizontal part of AB.
* **Animator override** (the book: "the animator can choose to place the path interactively"):
  a rotation by ``rotate_about_up`` degrees about the up axis through A′ and then ``offset``
  (a vector in the shot's world axes and units, carried into the view space frame) compose on
  top.

The output layer holds an animated UsdGeomCamera (the source's time codes, roll and focal-length
animation kept, clipping range scaled, the source's ``vd:samplingTime`` carried over where it is
authored) and its VdCameraPath in the view space's frame, both with
VdProvenanceAPI (method ``transplant``, the source file, the source camera's frame range and the
registration as JSON in the detail).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.camera_path import camera_path_from_camera
from vdusd.authoring.layers import relative_asset
from vdusd.authoring.paths.splines import rotation_exp
from vdusd.authoring.paths.track import (
    CameraTrack,
    editing_stage,
    finish_layer,
    frame_up,
    orthonormal,
    read_sampling_times,
    read_track,
    require_animated,
    stage_up,
    write_track,
)
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import resolve_camera
from vdusd.eval.query import ViewSpaceQuery, find_view_spaces
from vdusd.schema.pose_variants import base_value
from vdusd.schema.provenance import record_provenance

DEFAULT_CAMERA = "/TransplantedCamera"


@dataclass(frozen=True)
class Registration:
    """The similarity taking source coordinates to the view space frame:
    X′ = scale · rotation @ (X − A) + A′ + offset (rotation column-vector, the animator's
    rotation about up included). A, B in source units; A′, B′, offset in view space frame
    units; `frame` the view space frame's row-vector local-to-world matrix (default time), so
    the shot's world units are ``stage_scale`` per source unit."""

    scale: float
    A: np.ndarray
    B: np.ndarray
    A_prime: np.ndarray
    B_prime: np.ndarray
    rotation: np.ndarray
    offset: np.ndarray
    rotate_about_up: float
    up: np.ndarray
    scale_from: str = "known dimension"
    frame: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def frame_scale(self) -> float:
        """The view space frame's isotropic scale (shot world units per frame unit)."""
        return float(abs(np.linalg.det(self.frame[:3, :3]))) ** (1.0 / 3.0)

    @property
    def stage_scale(self) -> float:
        """The registration's scale in the shot's world units per source unit."""
        return self.scale * self.frame_scale

    def to_world(self, X: np.ndarray) -> np.ndarray:
        """View space frame points (..., 3) in the shot's world coordinates."""
        return np.asarray(X, np.float64) @ self.frame[:3, :3] + self.frame[3, :3]

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Source points (..., 3) in the view space frame."""
        X = np.asarray(X, dtype=np.float64)
        return (X - self.A) @ (self.scale * self.rotation).T + self.A_prime + self.offset

    @property
    def matrix(self) -> np.ndarray:
        """4×4 row-vector matrix of the similarity (USD's convention: X′ = [X 1] · M)."""
        M = np.eye(4)
        M[:3, :3] = (self.scale * self.rotation).T
        M[3, :3] = self.A_prime + self.offset - self.A @ M[:3, :3]
        return M

    def as_dict(self) -> dict:
        """A JSON-able summary (what ``--json`` and the provenance detail report)."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "A'": self.A_prime.tolist(),
                "B'": self.B_prime.tolist(), "scale": self.scale, "scaleFrom": self.scale_from,
                "rotation": self.rotation.tolist(), "offset": self.offset.tolist(),
                "rotateAboutUp": self.rotate_about_up, "up": self.up.tolist(),
                "matrix": self.matrix.tolist(), "stageScale": self.stage_scale,
                "A'World": self.to_world(self.A_prime).tolist(),
                "B'World": self.to_world(self.B_prime).tolist(),
                "offsetWorld": (self.offset @ self.frame[:3, :3]).tolist(),
                "worldMatrix": (self.matrix @ self.frame).tolist()}


@dataclass
class TransplantResult:
    """What :func:`transplant` wrote."""

    path: Path
    camera: str
    camera_path: str
    registration: Registration
    frames: np.ndarray
    source: CameraTrack
    warnings: list[str] = field(default_factory=list)


def up_alignment(src_up: np.ndarray, dst_up: np.ndarray) -> np.ndarray:
    """The rotation taking axis `src_up` onto axis `dst_up` by a quarter turn about their cross
    product (identity when equal): the usual Y-up <-> Z-up conversion."""
    src_up, dst_up = np.asarray(src_up, float), np.asarray(dst_up, float)
    if np.allclose(src_up, dst_up):
        return np.eye(3)
    axis = np.cross(src_up, dst_up)
    n = np.linalg.norm(axis)
    if n < 1e-12:
        raise VdError("the source and shot up axes are opposite (expected X, Y or Z up)")
    angle = np.arctan2(n, float(src_up @ dst_up))
    return rotation_exp(axis / n * angle)


def character_ground_point(query: ViewSpaceQuery, up: np.ndarray) -> np.ndarray:
    """A′: the centroid of the rest points of every mesh the view space drives (its own points
    outside the pose variant set, else its ``rest`` variant's, else as composed at the default
    time: the selected pose does not matter), in the view space frame, moved along unit `up` to
    the level of the lowest point along up."""
    cache = UsdGeom.XformCache()
    frame = np.asarray(cache.GetLocalToWorldTransform(query.prim), dtype=np.float64)
    to_frame = np.linalg.inv(frame)
    pts = []
    for t in query.targets:
        rest = base_value(t.prim, t.variant_set, UsdGeom.Tokens.points)
        p = np.asarray(rest.value if rest is not None and rest.value is not None
                       else t.composed_points, dtype=np.float64).reshape(-1, 3)
        M = np.asarray(cache.GetLocalToWorldTransform(t.prim), dtype=np.float64) @ to_frame
        pts.append(p @ M[:3, :3] + M[3, :3])
    P = np.concatenate(pts) if pts else np.zeros((0, 3))
    if not len(P) or not np.isfinite(P).all():
        raise VdError("the character has no finite rest points to place the path by",
                      prim=str(query.prim.GetPath()))
    c = P.mean(axis=0)
    low = float((P @ up).min())
    return c - (float(c @ up) - low) * up


def scale_from_points(p1, p2, length: float) -> float:
    """The isotropic scale that makes source points `p1`, `p2` `length` apart."""
    d = float(np.linalg.norm(np.asarray(p1, float) - np.asarray(p2, float)))
    if not np.isfinite(d) or d <= 0:
        raise VdError(f"the two known points {list(p1)} and {list(p2)} coincide (expected two "
                      "distinct source points)")
    if not np.isfinite(length) or length <= 0:
        raise VdError(f"known length {length!r} must be > 0 (the true distance of the two "
                      "points in the character's units)")
    return length / d


def scale_from_dimension(source_length: float, character_length: float) -> float:
    """CHARACTER_LENGTH / SOURCE_LENGTH; VdError unless both are finite and > 0."""
    for name, v in (("source", source_length), ("character", character_length)):
        if not np.isfinite(v) or v <= 0:
            raise VdError(f"known dimension: the {name} length {v!r} must be a finite number "
                          "> 0 (SOURCE_LENGTH=CHARACTER_LENGTH)")
    return float(character_length) / float(source_length)


def register(track: CameraTrack, *, A, scale: float, A_prime: np.ndarray,
             base_rotation: np.ndarray, up: np.ndarray, offset=(0.0, 0.0, 0.0),
             rotate_about_up: float = 0.0, scale_from: str = "known dimension",
             frame: np.ndarray | None = None) -> Registration:
    """The Registration of Algorithm 4.2 for a source `track` (source coordinates): B is the mean
    of its centres; `base_rotation` takes source axes to the view space frame's (up aligned);
    the animator's rotation (degrees, about `up` through A′) and `offset` compose on top."""
    A = np.asarray(A, dtype=np.float64).reshape(3)
    if not np.isfinite(A).all():
        raise VdError(f"ground point {A.tolist()} is not finite")
    if not (np.isfinite(scale) and scale > 0):
        raise VdError(f"scale {scale!r} must be a finite number > 0")
    off = np.asarray(offset, dtype=np.float64).reshape(3)
    R = rotation_exp(up * np.deg2rad(float(rotate_about_up))) @ base_rotation
    B = track.centers.mean(axis=0)
    B_prime = A_prime + scale * R @ (B - A) + off
    return Registration(float(scale), A, B, A_prime, B_prime, R, off, float(rotate_about_up),
                        up, scale_from, np.eye(4) if frame is None else np.asarray(frame, float))


def apply_registration(track: CameraTrack, reg: Registration) -> CameraTrack:
    """The track moved by the registration: centres mapped, rotations turned by R (roll kept),
    focal lengths and film backs unchanged, clipping range scaled into the shot's world units
    (the written camera carries no scale)."""
    return CameraTrack(track.camera, track.times.copy(),
                       orthonormal(reg.rotation @ track.rotations), reg.apply(track.centers),
                       track.focals.copy(), track.h_apertures.copy(),
                       track.v_apertures.copy(),
                       (track.clipping[0] * reg.stage_scale, track.clipping[1] * reg.stage_scale))


def mean_ground_point(points) -> np.ndarray:
    """The mean of (n, 3) tracked ground points; VdError unless n >= 1 finite 3-vectors."""
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0 or not np.isfinite(P).all():
        raise VdError(f"ground points have shape {P.shape}, expected one or more finite "
                      "X, Y, Z points")
    return P.mean(axis=0)



def transplant(source: Usd.Stage, camera: str | Sdf.Path, shot: Usd.Stage,
               out: str | os.PathLike[str], *, view_space: str | None = None,
               ground_point=None, ground_points=None,
               known_dimension: tuple[float, float] | None = None,
               known_points: tuple[tuple, tuple, float] | None = None,
               offset=(0.0, 0.0, 0.0), rotate_about_up: float = 0.0,
               name: str = DEFAULT_CAMERA, frames: list[float] | None = None
               ) -> TransplantResult:
    """Transplant `camera` of the `source` stage onto the view space of `shot` (module doc) and
    write the layer `out` holding the transplanted Camera at `name` and its VdCameraPath at
    ``name + "_path"``. A is `ground_point` or the mean of `ground_points` (source units); the
    scale comes from `known_dimension` (SOURCE_LENGTH, CHARACTER_LENGTH in the shot's units),
    `known_points` (P1, P2, LENGTH in the shot's units) or the stages' metersPerUnit; `offset`
    is in the shot's world axes and units. `frames` default to the camera's own time
    samples (at least two)."""
    src_file = source.GetRootLayer().realPath or source.GetRootLayer().identifier
    shot_file = shot.GetRootLayer().realPath or shot.GetRootLayer().identifier
    out_path = check_output_path(out, stage=source)
    check_output_path(out_path, stage=shot)
    if out_path.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("output must end in .usd, .usda or .usdc", file=str(out_path))
    cam_prim = resolve_camera(source, camera)
    times = require_animated(cam_prim, src_file)
    if frames is not None:
        times = sorted(float(f) for f in frames)
        if len(times) < 2:
            raise VdError(f"{len(times)} frame(s) given, expected at least 2", file=src_file,
                          prim=str(camera))
    else:
        times = sorted(set(times) | {float(f) for f in np.arange(np.ceil(times[0]),
                                                                  np.floor(times[-1]) + 1)})
    if not find_view_spaces(shot) and view_space is None:
        raise VdError("--onto stage has no VdViewSpace (expected a shot with a view space to "
                      "transplant the path onto)", file=shot_file)
    from vdusd.eval.query import resolve_view_space

    vs_prim = resolve_view_space(shot, view_space)
    if not vs_prim.IsA("VdViewSpace"):
        raise VdError(f"expected a VdViewSpace, found {vs_prim.GetTypeName() or 'untyped'}",
                      file=shot_file, prim=str(vs_prim.GetPath()))
    if ground_point is not None:
        A = np.asarray(ground_point, dtype=np.float64).reshape(3)
    elif ground_points is not None:
        A = mean_ground_point(ground_points)
    else:
        raise VdError("no ground point for the character in the source: give ground_point "
                      "(--ground-point X,Y,Z) or ground_points (--ground-points FILE)",
                      file=src_file)
    warnings: list[str] = []
    vs_world = np.asarray(UsdGeom.XformCache().GetLocalToWorldTransform(vs_prim), np.float64)
    frame_scale = float(abs(np.linalg.det(vs_world[:3, :3]))) ** (1.0 / 3.0)
    if abs(np.linalg.det(vs_world[:3, :3])) < 1e-300:
        raise VdError("the view space's world transform is singular", file=shot_file,
                      prim=str(vs_prim.GetPath()))
    if known_dimension is not None:
        s, how = scale_from_dimension(*known_dimension) / frame_scale, "known dimension"
    elif known_points is not None:
        s, how = scale_from_points(*known_points) / frame_scale, "known points"
    else:
        from vdusd.layer_metadata import stage_meters_per_unit

        m_src, m_shot = stage_meters_per_unit(source), stage_meters_per_unit(shot)
        s = m_src / m_shot / frame_scale
        how = "metersPerUnit"
        warnings.append(f"no known dimension: scale {s:g} from the stages' metersPerUnit "
                        f"({m_src:g} m -> {m_shot:g} m per unit)")
    track = read_track(cam_prim, source.GetPseudoRoot(), times)
    query = ViewSpaceQuery(vs_prim, mesh_descendants=True)
    up = frame_up(shot, vs_prim)
    to_frame = orthonormal(np.linalg.inv(vs_world[:3, :3]).T)
    base = to_frame @ up_alignment(stage_up(source), stage_up(shot))
    off_frame = np.linalg.solve(vs_world[:3, :3].T, np.asarray(offset, np.float64).reshape(3))
    reg = register(track, A=A, scale=s, A_prime=character_ground_point(query, up),
                   base_rotation=base, up=up, offset=off_frame,
                   rotate_about_up=rotate_about_up, scale_from=how, frame=vs_world)
    moved = apply_registration(track, reg)

    work, layer = editing_stage(shot)
    vs_work = work.GetPrimAtPath(vs_prim.GetPath())
    cam_path = str(Sdf.Path(name))
    path_path = cam_path + "_path"
    cam = write_track(work, cam_path, moved, vs_work,
                      sampling_times=read_sampling_times(cam_prim, moved.times))
    cp = camera_path_from_camera(work, cam_path, vs_work.GetPath(), path_path, moved.times)
    detail = json.dumps({"camera": str(cam_prim.GetPath()), **reg.as_dict()})
    rng = (float(times[0]), float(times[-1]))
    for prim in (cam.GetPrim(), cp.GetPrim()):
        record_provenance(prim, "transplant", relative_asset(src_file, out_path.parent),
                          detail=detail, frame_range=rng)
    finish_layer(layer, shot, moved.times,
                 f"camera {cam_prim.GetPath()} of {Path(src_file).name} transplanted onto "
                 f"{vs_prim.GetPath()} (Algorithm 4.2); compose over {Path(shot_file).name}")
    export_layer(layer, out_path, comment="written by vdusd transplant", stage=shot)
    return TransplantResult(out_path, cam_path, path_path, reg, moved.times, track, warnings)
