"""Small shots for the "see it" tests (render, guides, validation, plot), built with the lead's
authoring API (vdusd.authoring.layers) so they look like the demo's shots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

import vdusd  # noqa: F401
from vdusd.authoring.layers import KeySample, MeshData, orbit_camera, write_view_space

LOOK_AT = (0.0, 0.9, 0.0)
DIRECTIONS = {
    "Front": (0.0, 0.0, -1.0),
    "Back": (0.0, 0.0, 1.0),
    "Left": (1.0, 0.0, 0.0),
    "Right": (-1.0, 0.0, 0.0),
    "Top": (0.0, -1.0, 0.2),
}


def body_mesh(subdivisions: int = 2) -> MeshData:
    """An ellipsoid 'character' about 1.8 units tall standing on y = 0, quads and triangles."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    pts = (np.asarray(m.vertices) * [0.4, 0.9, 0.3] + [0.0, 0.9, 0.0]).astype(np.float32)
    faces = np.asarray(m.faces)
    return MeshData(points=pts, face_vertex_counts=np.full(len(faces), 3),
                    face_vertex_indices=faces.reshape(-1))


def pose(points: np.ndarray, i: int) -> np.ndarray:
    """Key pose i: the base points widened along x by 10 % per index."""
    p = np.asarray(points, dtype=np.float32).copy()
    p[:, 0] *= 1.0 + 0.1 * i
    return p


def make_shot(folder: Path, *, frames: tuple[int, int] = (1, 6), sketches: bool = False,
              subdivisions: int = 2, distance: float = 4.0) -> Path:
    """Write a shot folder (character, viewspace, camera, shot.usda) and return shot.usda.

    Five key views look at LOOK_AT from `distance`; the shot camera orbits over `frames`. With
    `sketches`, every key view gets a PNG sketch (a solid colour per key view) in the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    mesh = body_mesh(subdivisions)
    samples = []
    for i, (name, d) in enumerate(DIRECTIONS.items()):
        v = np.asarray(d) / np.linalg.norm(d)
        sketch = None
        if sketches:
            from vdusd.preview.images import write_image

            img = np.zeros((24, 36, 3), dtype=np.uint8)
            img[:] = (40 * i + 30, 200 - 30 * i, 120)
            write_image(folder / f"sketch_{name}.png", img)
            sketch = f"./sketch_{name}.png"
        samples.append(KeySample(pose_name=f"pose{name}", points=pose(mesh.points, i),
                                 direction=v, distance=distance, look_at=LOOK_AT,
                                 key_view=name, sketch=sketch))
    files = write_view_space(folder, samples, mesh=mesh, look_at=LOOK_AT,
                             write_camera=lambda st: orbit_camera(st, frames=frames))
    return Path(files.shot)


def bake_shot(shot: Path, *, name: str = "bake.usda", camera: str = "/ShotCamera") -> Path:
    """Bake the shot's view space along `camera` into the folder and rewrite shot.usda to
    sublayer the bake first. Returns shot.usda."""
    from pxr import Usd

    from vdusd.authoring.layers import ShotFiles, write_shot_layer
    from vdusd.eval.bake import bake

    stage = Usd.Stage.Open(str(shot))
    out = Path(shot).parent / name
    bake(stage, "/Character/ViewSpace", camera, out, weights=True)
    del stage
    files = ShotFiles.in_folder(Path(shot).parent)
    write_shot_layer(files, [f"./{name}"])
    return Path(files.shot)
