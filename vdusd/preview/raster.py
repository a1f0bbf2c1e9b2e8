"""A z-buffered, flat Lambert-shaded triangle rasteriser in vectorised numpy.

The preview renderer of vdusd: no GPU, no extra package. A 3×4 camera matrix P maps homogeneous
points (in whatever frame the points are given, usually world space) to pixels with the origin
at the top-left corner of the image, x right, y down (`x ~ P @ [X, 1]`); the image spans
[0, W] × [0, H] and pixel (i, j) (column i, row j) is sampled at its centre (i + 0.5, j + 0.5),
the convention of `vdusd.camera.projection`; P is first brought to the package's normal form
(det M > 0, ‖m³‖ = 1), so w is the depth in frame units.

Occlusion is exact per pixel: every triangle is scan-converted over its screen bounding box
(all triangles at once, in chunks bounded in memory), the depth 1/w is interpolated linearly in
screen space (it is affine there), and the nearest fragment of each pixel wins
(`np.maximum.at` on 1/w). For an affine camera (last row of P = (0, 0, 0, p34), centre at
infinity) the depth along the projection direction is used instead, also affine in screen
space. Triangles with a vertex behind a finite camera (w <= near) are dropped rather than
clipped: fine for a preview whose camera looks at the character.

Shading is flat per triangle: ``ambient + diffuse * |n · l|`` with ``l`` the unit vector from
the triangle's centroid toward the camera centre (a head light, two-sided), times the base colour
(one RGB or one per triangle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vdusd.camera import CameraMatrix
from vdusd.camera.projection import is_affine, normalize_matrix, project_with_depth
from vdusd.errors import VdError
from vdusd.mesh_topology import fan_triangulate

#: Upper bound on (triangle, pixel) candidates processed at once; about 150 MB of temporaries.
CHUNK_CANDIDATES = 1_000_000


def triangulate(face_vertex_counts, face_vertex_indices) -> np.ndarray:
    """Fan-triangulate polygon faces (UsdGeomMesh faceVertexCounts / faceVertexIndices).

    A face with n vertices (v0, v1, ..., v{n-1}) becomes the n - 2 triangles (v0, vi, vi+1).
    Faces with fewer than 3 vertices are skipped. Returns a (T, 3) int64 array of point
    indices (:func:`vdusd.mesh_topology.fan_triangulate`). Raises VdError when the counts do
    not add up to the number of indices."""
    return fan_triangulate(face_vertex_counts, face_vertex_indices)[0]


def normalize_camera_matrix(P) -> np.ndarray:
    """P as a (3, 4) float64 array in the package's one normal form
    (:func:`vdusd.camera.projection.normalize_matrix`): a finite camera has det M > 0 and
    ‖m³‖ = 1, so the third homogeneous coordinate w of a point is its depth in frame units,
    positive in front of the camera; an affine camera has last row (0, 0, 0, 1). Raises
    VdError for a wrong shape or non-finite entries."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise VdError(f"camera matrix has shape {P.shape}, expected (3, 4)")
    if not np.all(np.isfinite(P)):
        raise VdError("camera matrix has non-finite entries")
    return normalize_matrix(P)


def camera_centre(P) -> tuple[np.ndarray, bool]:
    """The camera centre of P as (point, finite) (:attr:`vdusd.camera.CameraMatrix.center`).
    For an affine camera (centre at infinity) returns the unit direction of projection, toward
    the scene, and finite=False."""
    cam = CameraMatrix.from_matrix(normalize_camera_matrix(P))
    if cam.is_affine:
        return cam.view_direction, False
    return cam.center, True


@dataclass
class RenderResult:
    """One rendered frame.

    rgb:      (H, W, 3) float32 in [0, 1], linear-ish display values (no colour management).
    depth:    (H, W) float32, depth of the nearest surface: the depth along the principal
              axis in frame units (w of P in its normal form) for a finite camera, the
              coordinate along the projection direction for an affine one;
              +inf where no triangle covers the pixel.
    triangle: (H, W) int64, index of the visible triangle, -1 for background.
    """

    rgb: np.ndarray
    depth: np.ndarray
    triangle: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool, true where a triangle is visible."""
        return self.triangle >= 0

    def bbox(self) -> tuple[int, int, int, int] | None:
        """Pixel bounding box (xmin, ymin, xmax, ymax), inclusive, of the covered pixels, or
        None for an empty frame."""
        ys, xs = np.nonzero(self.mask)
        if xs.size == 0:
            return None
        return int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())


def project_points(P, points) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) points through a 3×4 P in the normal form (:func:`normalize_camera_matrix`).
    Returns (xy (N, 2) pixels, w (N,)): w is the depth in frame units for a finite camera
    (:func:`vdusd.camera.projection.project_with_depth`) and 1 for an affine one."""
    xy, depth = project_with_depth(P, np.asarray(points, dtype=np.float64).reshape(-1, 3))
    return xy, (np.ones_like(depth) if is_affine(P) else depth)


def shade_triangles(points, triangles, P, *, base_color=(0.8, 0.8, 0.8), ambient: float = 0.2,
                    diffuse: float = 0.8) -> np.ndarray:
    """Flat two-sided Lambert shade of each triangle, (T, 3) float32 RGB in [0, 1].

    The light sits at the camera centre of P (or, for an affine P, shines along its principal
    ray): intensity = ambient + diffuse * |n · l| with n the unit face normal and l the unit
    vector from the face centroid to the light. `base_color` is one RGB or (T, 3)."""
    X = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    a, b, c = X[tri[:, 0]], X[tri[:, 1]], X[tri[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    n = n / np.where(nn > 0, nn, 1.0)[:, None]
    centre, finite = camera_centre(P)
    if finite:
        lv = centre[None, :] - (a + b + c) / 3.0
        ln = np.linalg.norm(lv, axis=1)
        lv = lv / np.where(ln > 0, ln, 1.0)[:, None]
    else:
        lv = np.broadcast_to(-centre, n.shape)
    lam = np.abs(np.einsum("ij,ij->i", n, lv))
    inten = np.clip(ambient + diffuse * lam, 0.0, 1.0)
    base = np.asarray(base_color, dtype=np.float64)
    base = np.broadcast_to(base, (tri.shape[0], 3)) if base.ndim == 1 else base
    return (base * inten[:, None]).astype(np.float32)


def rasterize(points, triangles, P, width: int, height: int, *,
              face_colors=None, base_color=(0.8, 0.8, 0.8),
              background=(0.12, 0.12, 0.14), ambient: float = 0.2, diffuse: float = 0.8,
              near: float = 1e-6) -> RenderResult:
    """Render triangles of `points` (N, 3) through the 3×4 camera matrix `P` into a W×H image.

    points are in P's frame (world/view space frame units). `triangles` is (T, 3) indices (see
    :func:`triangulate`). `face_colors` (T, 3), when given, replaces the computed flat Lambert
    shading (values in [0, 1]); otherwise each face gets :func:`shade_triangles` of
    `base_color`. Pixels no triangle covers get `background`. Exact per-pixel z-buffer."""
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise VdError(f"image size {width}x{height} is not positive")
    P = normalize_camera_matrix(P)
    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if tri.size and (tri.min() < 0 or tri.max() >= X.shape[0]):
        raise VdError(f"triangle indices reach {int(tri.max())} but the mesh has "
                      f"{X.shape[0]} points")
    npix = width * height
    zbuf = np.full(npix, -np.inf, dtype=np.float64)  # 1/w, larger is nearer
    tbuf = np.full(npix, -1, dtype=np.int64)
    affine = is_affine(P)
    if tri.shape[0]:
        xy, depth = project_with_depth(P, X)
        if affine:
            # nearness = -(depth along the projection direction), affine in screen space
            nearness = -depth
            valid = np.ones(X.shape[0], dtype=bool)
        else:
            with np.errstate(divide="ignore"):
                nearness = 1.0 / depth
            valid = depth > near
        _scan_convert(xy, nearness, valid, tri, width, height, zbuf, tbuf)
    if face_colors is None:
        colors = (shade_triangles(X, tri, P, base_color=base_color, ambient=ambient,
                                  diffuse=diffuse) if tri.shape[0]
                  else np.zeros((0, 3), np.float32))
    else:
        colors = np.asarray(face_colors, dtype=np.float32).reshape(-1, 3)
        if colors.shape[0] != tri.shape[0]:
            raise VdError(f"{colors.shape[0]} face colours for {tri.shape[0]} triangles")
    rgb = np.empty((npix, 3), dtype=np.float32)
    rgb[:] = np.asarray(background, dtype=np.float32)
    hit = tbuf >= 0
    rgb[hit] = colors[tbuf[hit]]
    depth = np.full(npix, np.inf, dtype=np.float32)
    depth[hit] = ((-zbuf[hit]) if affine else (1.0 / zbuf[hit])).astype(np.float32)
    return RenderResult(rgb.reshape(height, width, 3), depth.reshape(height, width),
                        tbuf.reshape(height, width))


def _scan_convert(xy: np.ndarray, nearness: np.ndarray, valid: np.ndarray, tri: np.ndarray,
                  width: int, height: int, zbuf: np.ndarray, tbuf: np.ndarray) -> None:
    """Z-buffer every triangle into `zbuf` (per pixel the largest `nearness`, a per-vertex value
    affine in screen space) and `tbuf` (triangle id), in place. Pixel centres are at +0.5."""
    ok = np.all(valid[tri], axis=1) & np.all(np.isfinite(xy[tri]).reshape(-1, 6), axis=1)
    ids = np.nonzero(ok)[0]
    if ids.size == 0:
        return
    t = tri[ids]
    x0, y0 = xy[t[:, 0], 0], xy[t[:, 0], 1]
    x1, y1 = xy[t[:, 1], 0], xy[t[:, 1], 1]
    x2, y2 = xy[t[:, 2], 0], xy[t[:, 2], 1]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    # pixel i covers [i, i + 1) and is sampled at i + 0.5
    xmin = np.maximum(np.ceil(np.minimum(np.minimum(x0, x1), x2) - 0.5), 0)
    xmax = np.minimum(np.floor(np.maximum(np.maximum(x0, x1), x2) - 0.5), width - 1)
    ymin = np.maximum(np.ceil(np.minimum(np.minimum(y0, y1), y2) - 0.5), 0)
    ymax = np.minimum(np.floor(np.maximum(np.maximum(y0, y1), y2) - 0.5), height - 1)
    keep = (np.abs(area) > 1e-12) & (xmax >= xmin) & (ymax >= ymin)
    if not np.any(keep):
        return
    sel = np.nonzero(keep)[0]
    ids, area = ids[sel], area[sel]
    x0, y0, x1, y1, x2, y2 = x0[sel], y0[sel], x1[sel], y1[sel], x2[sel], y2[sel]
    xmin, xmax, ymin, ymax = xmin[sel], xmax[sel], ymin[sel], ymax[sel]
    t = tri[ids]
    inv = 1.0 / area
    # Barycentric l_k(x, y) = A_k x + B_k y + C_k (edge function opposite vertex k / area).
    A0, B0 = (y1 - y2) * inv, (x2 - x1) * inv
    C0 = (x1 * y2 - x2 * y1) * inv
    A1, B1 = (y2 - y0) * inv, (x0 - x2) * inv
    C1 = (x2 * y0 - x0 * y2) * inv
    A2, B2 = (y0 - y1) * inv, (x1 - x0) * inv
    C2 = (x0 * y1 - x1 * y0) * inv
    # nearness (1/w) is affine in screen space: iw(x, y) = sum_k l_k(x, y) * iw_k.
    iw0, iw1, iw2 = nearness[t[:, 0]], nearness[t[:, 1]], nearness[t[:, 2]]
    ZA = A0 * iw0 + A1 * iw1 + A2 * iw2
    ZB = B0 * iw0 + B1 * iw1 + B2 * iw2
    ZC = C0 * iw0 + C1 * iw1 + C2 * iw2
    coeffs = np.stack([A0, B0, C0, A1, B1, C1, ZA, ZB, ZC], axis=1)
    bw = (xmax - xmin + 1).astype(np.int64)
    bh = (ymax - ymin + 1).astype(np.int64)
    counts = bw * bh
    ixmin, iymin = xmin.astype(np.int64), ymin.astype(np.int64)
    # Chunk triangles so each chunk has at most CHUNK_CANDIDATES (triangle, pixel) pairs
    # (a single triangle larger than that is its own chunk).
    csum = np.cumsum(counts)
    n = ids.size
    start = 0
    eps = -1e-9
    while start < n:
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + CHUNK_CANDIDATES, side="right"))
        stop = max(stop, start + 1)
        c = counts[start:stop]
        total = int(c.sum())
        local = np.repeat(np.arange(start, stop), c)
        first = np.cumsum(c) - c
        off = np.arange(total, dtype=np.int64) - np.repeat(first, c)
        bwl = bw[local]
        px = ixmin[local] + off % bwl
        py = iymin[local] + off // bwl
        fx, fy = px + 0.5, py + 0.5
        k = coeffs[local]
        l0 = k[:, 0] * fx + k[:, 1] * fy + k[:, 2]
        l1 = k[:, 3] * fx + k[:, 4] * fy + k[:, 5]
        inside = (l0 >= eps) & (l1 >= eps) & (1.0 - l0 - l1 >= eps)
        iw = k[:, 6] * fx + k[:, 7] * fy + k[:, 8]
        pix = (py * width + px)[inside]
        iw = iw[inside]
        owner = ids[local[inside]]
        np.maximum.at(zbuf, pix, iw)
        win = iw >= zbuf[pix]
        tbuf[pix[win]] = owner[win]
        start = stop


def render(points, triangles, P, width: int, height: int, **kwargs) -> RenderResult:
    """Alias of :func:`rasterize` (the name the render commands use)."""
    return rasterize(points, triangles, P, width, height, **kwargs)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float in [0, 1] → uint8 (rounded, clipped)."""
    return np.clip(np.rint(np.asarray(rgb, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
