"""Synthetic videos with known cameras: ground truth for camera and contour tracking.

A scene of textured rectangles (a floor, two walls and a box) is ray-cast through a known
pinhole for each frame, with supersampling (area-averaged sub-pixel samples), so a point X of
the scene appears at exactly ``K (R X + t)`` in vdusd's pixel convention (origin at the
top-left corner of the image, the top-left pixel's centre at (0.5, 0.5), y down). A textured
*figure* (an image-space polygon that moves across the frame, in front of everything) plays
the moving character that a mask must cover. Degradations: JPEG compression (a quality) and
motion blur (the average of renders at sub-frame camera poses across the shutter).

For the contour tracker: :func:`polygon_coverage` / :func:`paint_polygon` draw a polygon (a
densely sampled B-spline) with exact-ish area coverage in vdusd pixels, and :func:`clutter` makes
a cluttered background.

Everything is numpy / OpenCV, seeded, and small enough for tests (320×240, a few dozen frames
render in about a second).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

Array = np.ndarray


@dataclass(frozen=True)
class Rect:
    """A textured rectangle: the points ``origin + a·u + b·v`` for a, b in [0, 1] (world
    units); ``texture`` index into the scene's textures; ``cull``: not drawn when seen from
    behind (u × v points away from the camera)."""

    origin: Array
    u: Array
    v: Array
    texture: int
    cull: bool = False


@dataclass
class Scene:
    """Rectangles and their grey textures (float32 images in [0, 1])."""

    rects: list[Rect]
    textures: list[Array]
    points: Array = field(default_factory=lambda: np.zeros((0, 3)))
    """A few scene points (n, 3) on the rectangles, for checks (e.g. a known distance)."""


def _texture(rng: np.random.Generator, size: int = 256) -> Array:
    """A grey texture rich in corners: blobs at three scales plus a few hard-edged squares."""
    import cv2

    img = np.zeros((size, size), np.float32)
    for cells, weight in ((8, 0.5), (24, 0.35), (64, 0.15)):
        coarse = rng.random((cells, cells)).astype(np.float32)
        img += weight * cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
    for _ in range(12):
        x, y = rng.integers(0, size - 24, 2)
        s = int(rng.integers(8, 24))
        img[y:y + s, x:x + s] = rng.random()
    return np.clip(img, 0.0, 1.0)


def _rect(origin, u, v, texture, cull=False) -> Rect:
    return Rect(np.asarray(origin, float), np.asarray(u, float), np.asarray(v, float), texture,
                cull)


def default_scene(seed: int = 0) -> Scene:
    """A room corner: floor (y = 0), back wall (z = -3), left wall (x = -3) and a box of
    0.8 units standing on the floor near the origin. World units, +Y up."""
    rng = np.random.default_rng(seed)
    rects = [
        _rect([-3, 0, -3], [6, 0, 0], [0, 0, 6], 0),        # floor
        _rect([-3, 0, -3], [6, 0, 0], [0, 3, 0], 1),        # back wall
        _rect([-3, 0, 3], [0, 0, -6], [0, 3, 0], 2),        # left wall
    ]
    b0, s = np.array([-0.4, 0.0, -0.6]), 0.8
    rects += [
        _rect(b0 + [0, 0, s], [s, 0, 0], [0, s, 0], 3, True),     # box front (+z)
        _rect(b0 + [s, 0, s], [0, 0, -s], [0, s, 0], 4, True),    # box right (+x)
        _rect(b0 + [0, 0, 0], [0, 0, s], [0, s, 0], 4, True),     # box left (-x)
        _rect(b0 + [0, s, s], [s, 0, 0], [0, 0, -s], 5, True),    # box top (+y)
    ]
    textures = [_texture(rng) for _ in range(6)]
    points = np.array([[-2.0, 2.0, -3.0], [1.0, 2.0, -3.0]])  # on the back wall, 3 apart
    return Scene(rects, textures, points)


def look_at_rt(center: Array, target: Array, up=(0.0, 1.0, 0.0)) -> tuple[Array, Array]:
    """(R, t) of a camera at `center` looking at `target` (rows of R: camera x right, y down,
    z forward in the world; t = −R C)."""
    c = np.asarray(center, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c


def render(scene: Scene, K: Array, R: Array, t: Array, size: tuple[int, int],
           supersample: int = 2, background: float = 0.3) -> Array:
    """Float32 (H, W) grey image in [0, 1] of `scene` through P = K [R | t] on a W×H image.

    Each rectangle is a plane, so its texture maps to the image by the homography
    P [u v origin] (texture coordinates (a, b, 1) to pixels); it is warped with
    ``cv2.warpPerspective`` on a grid `supersample` times finer and area-averaged down.
    Back-facing rectangles are skipped and the others painted in the scene's order (the
    room before the box: correct for :func:`default_scene` seen from inside the room).
    ValueError when a rectangle reaches behind the camera."""
    import cv2

    w, h = size
    s = int(supersample)
    P = K @ np.c_[R, t]
    C = -R.T @ t
    S = np.array([[s, 0, -0.5], [0, s, -0.5], [0, 0, 1.0]])  # vdusd pixels -> fine grid
    img = np.full((h * s, w * s), background, np.float32)
    for rect in scene.rects:
        normal = np.cross(rect.u, rect.v)
        if rect.cull and np.dot(C - rect.origin, normal) <= 0:
            continue  # a back face
        corners = rect.origin + np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) @ \
            np.stack([rect.u, rect.v])
        if np.any((corners @ R.T + t)[:, 2] <= 1e-3):
            raise ValueError("a rectangle of the scene reaches behind the camera")
        tex = scene.textures[rect.texture]
        n = tex.shape[0] - 1
        T = np.diag([1.0 / n, 1.0 / n, 1.0])
        M = np.zeros((4, 3))
        M[:3, 0], M[:3, 1], M[:3, 2], M[3, 2] = rect.u, rect.v, rect.origin, 1.0
        H = S @ P @ M @ T  # texel (column, row, 1) -> fine-grid pixel
        warped = cv2.warpPerspective(tex, H, (w * s, h * s), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        cover = cv2.warpPerspective(np.ones_like(tex), H, (w * s, h * s),
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                    borderValue=0)
        img = img * (1.0 - cover) + warped
    if s > 1:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return img.astype(np.float32)


@dataclass
class Figure:
    """A moving textured polygon in image space (pixels), drawn in front of the scene: its
    vertices at frame i (counted from 0) are ``base + start + i·velocity``."""

    base: Array
    start: Array
    velocity: Array
    texture: Array

    def polygon(self, i: float) -> Array:
        """Vertices (n, 2) in pixels at frame index `i` (0-based)."""
        return self.base + self.start + i * self.velocity


def default_figure(size: tuple[int, int], frames: int, seed: int = 1) -> Figure:
    """A figure about a third of the image tall crossing it left to right over `frames`."""
    rng = np.random.default_rng(seed)
    w, h = size
    a = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    r = (0.16 + 0.04 * rng.random(14)) * h
    base = np.c_[0.6 * r * np.cos(a), 1.4 * r * np.sin(a)]
    start = np.array([0.25 * w, 0.55 * h])
    vel = np.array([0.5 * w / max(frames - 1, 1), 0.0])
    return Figure(base, start, vel, _texture(rng))


def polygon_coverage(polygon: Array, size: tuple[int, int], supersample: int = 8, *,
                     antialias: bool = False) -> Array:
    """Float32 (H, W) in [0, 1]: the fraction of each pixel of a W×H image inside `polygon`
    (n, 2) in vdusd pixels (pixel (i, j) covers [i, i + 1] × [j, j + 1]), filled on a grid
    `supersample` times finer (anti-aliased lines with `antialias`) and area-averaged down."""
    import cv2

    from vdusd.authoring.video.video_io import cv_pixels

    w, h = size
    s = int(supersample)
    m = np.zeros((h * s, w * s), np.uint8)
    fine = cv_pixels(np.asarray(polygon, np.float64) * s)  # the fine grid in OpenCV pixels
    cv2.fillPoly(m, [np.round(fine * 16).astype(np.int32)], 255,
                 cv2.LINE_AA if antialias else cv2.LINE_8, shift=4)
    return cv2.resize(m.astype(np.float32) / 255.0, (w, h), interpolation=cv2.INTER_AREA)


def paint_polygon(img: Array, polygon: Array, value: float, supersample: int = 8) -> Array:
    """Composite `polygon` (vdusd pixels) in the grey `value` over the float image `img`
    (H, W), in place, weighted by :func:`polygon_coverage`; returns `img`."""
    h, w = img.shape
    cov = polygon_coverage(polygon, (w, h), supersample)
    img *= 1.0 - cov
    img += cov * value
    return img


def clutter(rng: np.random.Generator, size: tuple[int, int], count: int = 14,
            level: float = 110.0) -> Array:
    """A float32 (H, W) grey background (0..255) of `level` with `count` random rectangles,
    discs and 2 px lines of random grey (40..200): clutter for contour tracking."""
    import cv2

    w, h = size
    img = np.full((h, w), level, np.float32)
    for _ in range(count):
        col = float(rng.uniform(40, 200))
        kind = rng.integers(3)
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        if kind == 0:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(5, 40)),
                                        y + int(rng.integers(5, 40))), col, -1)
        elif kind == 1:
            cv2.circle(img, (x, y), int(rng.integers(3, 15)), col, -1)
        else:
            cv2.line(img, (x, y), (int(rng.integers(0, w)), int(rng.integers(0, h))), col, 2)
    return img


def draw_figure(img: Array, fig: Figure, i: float) -> Array:
    """`img` (H, W float) with the figure at frame index `i` painted over it (antialiased,
    its texture moving with it)."""
    import cv2

    h, w = img.shape
    alpha = polygon_coverage(fig.polygon(i), (w, h), 4, antialias=True)
    off = fig.start + i * fig.velocity
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ts = fig.texture.shape[0]
    tex = cv2.remap(fig.texture, (xx - off[0] + ts / 2).astype(np.float32),
                    (yy - off[1] + ts / 2).astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REFLECT)
    return (1 - alpha) * img + alpha * tex


@dataclass
class SyntheticVideo:
    """A rendered video and its ground truth.

    frames: uint8 (N, H, W) grey; K (3, 3); R (N, 3, 3), t (N, 3) world-to-camera (x_c = R X
    + t); centers (N, 3); scene; figure (or None); mask_doc: a MASK.json document covering the
    figure (keys on every `mask_every`-th frame, counted from 1)."""

    frames: Array
    K: Array
    R: Array
    t: Array
    centers: Array
    scene: Scene
    figure: Figure | None
    mask_doc: dict | None


def camera_path(frames: int, *, kind: str = "orbit", amplitude: float = 1.0
                ) -> tuple[Array, Array]:
    """(centers (N, 3), targets (N, 3)) of a camera path over `frames` frames. ``orbit``:
    a sideways arc with a little rise, looking at the box; ``rotate``: a fixed centre panning
    (pure rotation, no baseline)."""
    s = np.linspace(0.0, 1.0, frames)
    if kind == "rotate":
        centers = np.tile([0.0, 1.4, 4.5], (frames, 1))
        targets = np.c_[-0.8 + 1.6 * s, 0.6 + 0.2 * s, np.zeros(frames)]
        return centers, targets
    ang = np.deg2rad(-12.0 + 24.0 * s) * amplitude
    centers = np.c_[4.2 * np.sin(ang), 1.5 + 0.3 * s * amplitude, 4.2 * np.cos(ang)]
    targets = np.c_[-0.2 + 0.3 * s, 0.5 + 0.1 * np.sin(3 * s), -0.6 * np.ones(frames)]
    return centers, targets


def make_video(frames: int = 24, size: tuple[int, int] = (320, 240), *, focal_px: float = 280.0,
               kind: str = "orbit", figure: bool = True, jpeg_quality: int | None = None,
               motion_blur: int = 0, noise_sigma: float = 0.0, seed: int = 0,
               mask_every: int = 6, supersample: int = 2) -> SyntheticVideo:
    """Render a synthetic video (see the module docstring): `frames` frames of `size` (W, H)
    through a pinhole of focal `focal_px` pixels with the principal point at the image centre,
    along :func:`camera_path` `kind`; with the moving figure (and its mask document), JPEG
    compression at `jpeg_quality`, motion blur over `motion_blur` sub-frame renders spanning
    half a frame interval (0: none), and Gaussian noise of `noise_sigma` grey levels."""
    import cv2

    w, h = size
    K = np.array([[focal_px, 0, w / 2], [0, focal_px, h / 2], [0, 0, 1.0]])
    scene = default_scene(seed)
    centers, targets = camera_path(frames, kind=kind)
    Rs, ts = zip(*(look_at_rt(c, g) for c, g in zip(centers, targets, strict=True)),
                 strict=True)
    R, t = np.stack(Rs), np.stack(ts)
    fig = default_figure(size, frames, seed + 1) if figure else None
    rng = np.random.default_rng(seed + 2)
    out = np.empty((frames, h, w), np.uint8)
    for i in range(frames):
        if motion_blur > 1:
            # sub-frame poses across a half-frame shutter centred on the frame
            j = min(i + 1, frames - 1) if i + 1 < frames else i - 1
            rot = Rotation.from_matrix(np.stack([R[i], R[j]]))
            rel = (rot[1] * rot[0].inv()).as_rotvec()
            img = np.zeros((h, w), np.float32)
            sign = 1.0 if j > i else -1.0
            for a in np.linspace(-0.25, 0.25, motion_blur):
                Ra = (Rotation.from_rotvec(sign * a * rel) * rot[0]).as_matrix()
                ca = centers[i] + sign * a * (centers[j] - centers[i])
                img += render(scene, K, Ra, -Ra @ ca, size, supersample)
            img /= motion_blur
        else:
            img = render(scene, K, R[i], t[i], size, supersample)
        if fig is not None:
            img = draw_figure(img, fig, i)
        img = img * 255.0
        if noise_sigma > 0:
            img = img + rng.normal(0.0, noise_sigma, img.shape)
        frame = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        if jpeg_quality is not None:
            _, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            frame = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        out[i] = frame
    mask_doc = None
    if fig is not None:
        keys = sorted({*range(0, frames, mask_every), frames - 1})
        c0 = fig.base.mean(axis=0)
        grown = c0 + 1.25 * (fig.base - c0)  # a margin, as an animator would draw
        mask_doc = {"image": {"width": w, "height": h},
                    "keys": [{"frame": k + 1,
                              "polygons": [(grown + fig.start + k * fig.velocity).tolist()]}
                             for k in keys]}
    return SyntheticVideo(out, K, R, t, centers, scene, fig, mask_doc)


def pose_errors(video: SyntheticVideo, R: Array, centers: Array) -> dict[str, float]:
    """Errors of estimated world-to-camera rotations R (N, 3, 3; rows x right, y down, z
    forward) and centres (N, 3) against the video's cameras, after the similarity that
    aligns the poses (rotation: the chordal mean of R_gt,iᵀ R_i; scale and translation: least
    squares on the centres): ``rot_median_deg``, ``rot_max_deg``, ``centre_max_pct`` and
    ``centre_rms_pct`` (percent of the true path's extent)."""
    M = np.einsum("nji,njk->ik", video.R, R)
    U, _, Vt = np.linalg.svd(M)
    A = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    P = centers @ A.T
    P0, G0 = P - P.mean(0), video.centers - video.centers.mean(0)
    s = float(np.sum(P0 * G0) / max(np.sum(P0 ** 2), 1e-300))
    err = np.linalg.norm(s * P0 - G0, axis=1)
    ext = float(np.linalg.norm(video.centers.max(0) - video.centers.min(0)))
    rot = np.degrees(Rotation.from_matrix(video.R @ np.swapaxes(R @ A.T, 1, 2)).magnitude())
    return {"rot_median_deg": float(np.median(rot)), "rot_max_deg": float(rot.max()),
            "centre_max_pct": 100 * float(err.max()) / ext,
            "centre_rms_pct": 100 * float(np.sqrt(np.mean(err ** 2))) / ext}


__all__ = ["Figure", "Rect", "Scene", "SyntheticVideo", "camera_path", "clutter",
           "default_figure", "default_scene", "draw_figure", "look_at_rt", "make_video",
           "paint_polygon", "polygon_coverage", "pose_errors", "render"]
