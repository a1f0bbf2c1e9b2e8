"""Silhouette help for Algorithm 3.2: the sketch's outline, the mesh's silhouette through the key
camera, and proposed (mesh point ↔ sketch pixel) pairs, so a TD does not click every point.

* Sketch outline (:func:`sketch_mask`, :func:`outline`): the image is read with OpenImageIO
  (:func:`vdusd.preview.images.read_image`); its alpha channel is the figure when it varies,
  otherwise the grey levels are thresholded (Otsu, or a given level) and the class that covers
  less of the image border is the figure; ``cv2.findContours`` (external contours, every
  boundary pixel) gives the outline, keeping contours of at least ``min_area_fraction`` of the
  largest one.
* Mesh silhouette (:func:`mesh_silhouette`): the mesh is rasterised through P into a coverage
  mask and an id buffer (:func:`vdusd.preview.raster.rasterize`, exact z-buffer), whose external
  contours are the silhouette as the camera sees it. Contour points are mapped back to mesh
  vertices: only endpoints of *silhouette edges* (edges between a front- and a back-facing
  triangle, or boundary edges) are candidates, and each contour point takes the nearest
  candidate in the image within ``snap_px`` pixels.
* Proposed pairs (:func:`propose_pairs`): from every silhouette vertex (subsampled along the
  contour) a line along the contour's outward normal is intersected with the sketch outline's
  segments; the nearest intersection within ``max_distance_px`` whose outline normal agrees
  with the mesh normal (angle below ``max_angle_deg``) gives the sketch pixel. The pairs can be
  written to a points file (:func:`vdusd.authoring.deform.pairs.write_points_file`), edited
  and read back.

Pixels: continuous coordinates, origin at the top-left corner, x right, y down, the centre of
pixel (column i, row j) at (i + 0.5, j + 0.5) (:mod:`vdusd.camera.matrix`). ``cv2.findContours``
returns boundary pixels (inside the figure); every contour point is moved half a pixel along
its outward normal so it lies on the boundary between figure and background, the same for
sketch and mesh.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from vdusd.authoring.deform.pairs import PointPairs
from vdusd.camera import CameraMatrix
from vdusd.errors import VdError
from vdusd.preview.images import read_image
from vdusd.preview.raster import rasterize

__all__ = [
    "MeshSilhouette",
    "Outline",
    "mesh_silhouette",
    "outline",
    "outline_distance",
    "propose_pairs",
    "silhouette_edge_vertices",
    "sketch_mask",
    "sketch_outline",
]


@dataclass(frozen=True)
class Outline:
    """Closed outline curves in pixels.

    points: (K, 2) float64 outline points (all contours, one after the other); normals:
    (K, 2) unit outward normals; contour: (K,) int64 contour index of each point (points of
    one contour are consecutive and in order, the last joins the first)."""

    points: np.ndarray
    normals: np.ndarray
    contour: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(a (K, 2), b (K, 2), normal (K, 2)): each point joined to the next point of its
        contour (closing every contour), with the segment's averaged outward normal."""
        nxt = np.arange(len(self)) + 1
        last = np.r_[self.contour[1:] != self.contour[:-1], True]
        starts = np.flatnonzero(np.r_[True, self.contour[1:] != self.contour[:-1]])
        nxt[last] = starts
        nrm = self.normals + self.normals[nxt]
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm = np.where(length > 1e-12, nrm / np.where(length > 0, length, 1.0), self.normals)
        return self.points, self.points[nxt], nrm


def _contour_normals(c: np.ndarray, step: int) -> np.ndarray:
    """Outward unit normals of a closed contour c (k, 2) from central differences over
    `step` points (smooths the 8-connected staircase)."""
    k = len(c)
    if k < 3:
        return np.tile([0.0, -1.0], (k, 1))
    s = max(1, min(step, (k - 1) // 2))
    t = np.roll(c, -s, axis=0) - np.roll(c, s, axis=0)
    area = 0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
    n = np.column_stack([t[:, 1], -t[:, 0]]) * (1.0 if area >= 0 else -1.0)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def outline(mask: np.ndarray, *, min_area_fraction: float = 0.01, normal_step: int = 3
            ) -> Outline:
    """External outline of a binary mask (H, W): ``cv2.findContours`` (RETR_EXTERNAL,
    CHAIN_APPROX_NONE) contours whose area is at least `min_area_fraction` of the largest,
    as points on the figure/background boundary (pixel coordinates, see module docstring)
    with outward normals."""
    m = (np.asarray(mask) > 0).astype(np.uint8)
    if m.ndim != 2:
        raise VdError(f"mask has shape {m.shape}, expected (H, W)")
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return Outline(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64))
    areas = np.array([max(cv2.contourArea(c), float(len(c))) for c in contours])
    keep = np.flatnonzero(areas >= min_area_fraction * areas.max())
    pts, nrm, ids = [], [], []
    for n, i in enumerate(keep):
        c = contours[i].reshape(-1, 2).astype(np.float64) + 0.5  # pixel centres
        nn = _contour_normals(c, normal_step)
        pts.append(c + 0.5 * nn)
        nrm.append(nn)
        ids.append(np.full(len(c), n, np.int64))
    return Outline(np.concatenate(pts), np.concatenate(nrm), np.concatenate(ids))


def sketch_mask(image: np.ndarray, *, threshold: float | None = None) -> np.ndarray:
    """(H, W) bool figure mask of a sketch image (H, W, C) uint8: the alpha channel when it is
    not constant, else grey levels thresholded at `threshold` (0–255; Otsu when None), the
    figure being the class that covers less of the image border."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    c = a.shape[2]
    if c in (2, 4) and a[:, :, -1].min() != a[:, :, -1].max():
        return a[:, :, -1] >= 128
    gray = a[:, :, 0] if c in (1, 2) else cv2.cvtColor(np.ascontiguousarray(a[:, :, :3]),
                                                       cv2.COLOR_RGB2GRAY)
    if gray.min() == gray.max():
        return np.zeros(gray.shape, dtype=bool)
    if threshold is None:
        _, bw = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    else:
        _, bw = cv2.threshold(gray, float(threshold), 255, cv2.THRESH_BINARY)
    bright = bw > 0
    border = np.concatenate([bright[0], bright[-1], bright[:, 0], bright[:, -1]])
    return ~bright if border.mean() >= 0.5 else bright


def sketch_outline(path: str | os.PathLike[str], *, threshold: float | None = None,
                   min_area_fraction: float = 0.01) -> tuple[Outline, tuple[int, int]]:
    """(outline, (W, H)) of the sketch image file at `path` (read with OpenImageIO). Raises
    VdError when the image cannot be read or holds no figure."""
    img = read_image(path)
    mask = sketch_mask(img, threshold=threshold)
    out = outline(mask, min_area_fraction=min_area_fraction)
    if len(out) == 0:
        raise VdError("no figure found in the sketch (expected a figure on a plain background)",
                      file=str(path))
    return out, (int(img.shape[1]), int(img.shape[0]))


# ----------------------------------------------------------------------------------------------
# Mesh silhouette
# ----------------------------------------------------------------------------------------------


def silhouette_edge_vertices(points: np.ndarray, triangles: np.ndarray, P: np.ndarray
                             ) -> np.ndarray:
    """(n,) sorted vertex indices on silhouette edges of the mesh seen through P: edges whose
    two triangles face opposite ways in the image (sign of the projected area) or that
    belong to one triangle only (or to more than two)."""
    xy = CameraMatrix.from_matrix(P).project(points)
    tri = np.asarray(triangles, dtype=np.int64)
    a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    facing = np.sign((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                     - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    face_facing = np.tile(facing, 3)
    key = np.sort(edges, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    fmin = np.full(len(counts), np.inf)
    fmax = np.full(len(counts), -np.inf)
    np.minimum.at(fmin, inv, face_facing)
    np.maximum.at(fmax, inv, face_facing)
    sil = (counts != 2) | (fmin != fmax)
    return np.unique(key[sil[inv]].reshape(-1))


@dataclass(frozen=True)
class MeshSilhouette:
    """The mesh's silhouette through a camera.

    outline: the silhouette curves (pixels). vertex: (K,) int64 mesh vertex snapped to each
    outline point (-1: none within the snap distance). mask: (H, W) bool coverage.
    projected: (N, 2) projections of all mesh points."""

    outline: Outline
    vertex: np.ndarray
    mask: np.ndarray
    projected: np.ndarray

    def vertices(self) -> np.ndarray:
        """Distinct snapped mesh vertices in outline order (first occurrence)."""
        v = self.vertex[self.vertex >= 0]
        _, first = np.unique(v, return_index=True)
        return v[np.sort(first)]


def mesh_silhouette(points: np.ndarray, triangles: np.ndarray, P: np.ndarray,
                    image_size: tuple[int, int], *, snap_px: float = 1.5,
                    min_area_fraction: float = 0.01) -> MeshSilhouette:
    """Silhouette of the mesh (points (N, 3) in P's frame, triangles (T, 3)) through the 3×4
    camera P on a W×H image, with outline points snapped to silhouette-edge vertices
    (see module docstring)."""
    w, h = int(image_size[0]), int(image_size[1])
    res = rasterize(points, triangles, P, w, h)
    mask = res.triangle >= 0
    out = outline(mask, min_area_fraction=min_area_fraction)
    xy = CameraMatrix.from_matrix(P).project(points)
    vertex = np.full(len(out), -1, dtype=np.int64)
    cand = silhouette_edge_vertices(points, triangles, P)
    cand = cand[np.all(np.isfinite(xy[cand]), axis=1)]
    if len(out) and cand.size:
        d, j = cKDTree(xy[cand]).query(out.points, distance_upper_bound=snap_px)
        ok = np.isfinite(d)
        vertex[ok] = cand[j[ok]]
    return MeshSilhouette(out, vertex, mask, xy)


# ----------------------------------------------------------------------------------------------
# Pairs
# ----------------------------------------------------------------------------------------------


def _normal_hits(origins: np.ndarray, normals: np.ndarray, sketch: Outline,
                 max_distance: float, min_cos: float, chunk: int = 1_000_000
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance t (m,) along each normal line to the nearest admissible crossing of the
    sketch outline (NaN when none), and the crossing points (m, 2)."""
    a, b, sn = sketch.segments()
    d = b - a
    m = len(origins)
    best_t = np.full(m, np.nan)
    step = max(1, chunk // max(1, len(a)))
    for s in range(0, m, step):
        o = origins[s:s + step, None, :]
        n = normals[s:s + step, None, :]
        # o + t n = a + u d  ->  [n, -d] [t, u]^T = a - o
        rhs = a[None] - o
        det = -(n[..., 0] * d[None, :, 1] - n[..., 1] * d[None, :, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(rhs[..., 0] * d[None, :, 1] - rhs[..., 1] * d[None, :, 0]) / det
            u = (n[..., 0] * rhs[..., 1] - n[..., 1] * rhs[..., 0]) / det
        ok = (np.abs(det) > 1e-12) & (u >= 0) & (u <= 1) & (np.abs(t) <= max_distance)
        ok &= np.einsum("mkd,kd->mk", np.broadcast_to(n, (n.shape[0], len(a), 2)), sn) >= min_cos
        t = np.where(ok, t, np.inf)
        k = np.argmin(np.abs(t), axis=1)
        tk = t[np.arange(len(k)), k]
        best_t[s:s + step] = np.where(np.isfinite(tk), tk, np.nan)
    hits = origins + np.nan_to_num(best_t)[:, None] * normals
    return best_t, hits


def propose_pairs(silhouette: MeshSilhouette, sketch: Outline, *,
                  max_distance_px: float = 40.0, max_angle_deg: float = 60.0,
                  spacing_px: float = 0.0, max_pairs: int | None = None,
                  image_size: tuple[int, int] | None = None) -> PointPairs:
    """Proposed input points: for each distinct silhouette vertex (at most one per
    `spacing_px` of outline, at most `max_pairs` spread evenly along the outline), the point
    where the line through its projection along the silhouette's outward normal first meets
    the sketch outline (nearest crossing, within `max_distance_px`, outline normals within
    `max_angle_deg`). Vertices without such a crossing get no pair. Returns PointPairs with
    source "silhouette"."""
    sil = silhouette.outline
    if len(sil) == 0 or len(sketch) == 0:
        return PointPairs(np.zeros(0, np.int64), np.zeros((0, 2)), image_size=image_size)
    valid = np.flatnonzero(silhouette.vertex >= 0)
    v = silhouette.vertex[valid]
    _, first = np.unique(v, return_index=True)
    order = valid[np.sort(first)]  # outline positions of distinct vertices, in outline order
    if spacing_px > 0 and order.size:
        seg = np.linalg.norm(np.diff(sil.points, axis=0), axis=1)
        seg[sil.contour[1:] != sil.contour[:-1]] = spacing_px  # new contour: new sample
        arc = np.r_[0.0, np.cumsum(seg)][order]
        bucket = np.floor(arc / spacing_px).astype(np.int64)
        _, keep = np.unique(bucket, return_index=True)
        order = order[np.sort(keep)]
    if max_pairs is not None and order.size > max_pairs:
        order = order[np.linspace(0, order.size - 1, int(max_pairs)).round().astype(np.int64)]
    verts = silhouette.vertex[order]
    origins = silhouette.projected[verts]
    normals = sil.normals[order]
    t, hits = _normal_hits(origins, normals, sketch, float(max_distance_px),
                           float(np.cos(np.radians(max_angle_deg))))
    ok = np.isfinite(t)
    return PointPairs(verts[ok], hits[ok], image_size=image_size,
                      source=("silhouette",) * int(ok.sum()))


def outline_distance(a: Outline | np.ndarray, b: Outline | np.ndarray, *,
                     symmetric: bool = True) -> float:
    """Mean distance (pixels) from the points of outline `a` to the nearest point of `b`
    (the average of both directions when `symmetric`). Outline points are about one pixel
    apart, so this is within half a pixel of the distance to the curve."""
    pa = a.points if isinstance(a, Outline) else np.asarray(a, dtype=np.float64)
    pb = b.points if isinstance(b, Outline) else np.asarray(b, dtype=np.float64)
    if len(pa) == 0 or len(pb) == 0:
        return float("nan")
    dab = float(cKDTree(pb).query(pa)[0].mean())
    if not symmetric:
        return dab
    return 0.5 * (dab + float(cKDTree(pa).query(pb)[0].mean()))
