"""Camera matrices P (3×4, pixels) and their UsdGeomCamera equivalent (book appendix A, §3.6.1):
decomposition, USD camera -> P (with the conform-window policy) and P -> USD camera. The value
type over these functions is :class:`vdusd.camera.CameraMatrix`; projection, depth, the normal
form and the look-at rule live in :mod:`vdusd.camera.projection` and are re-exported here.

Conventions (shared by all of vdusd):

* A camera matrix ``P`` maps homogeneous points of a *frame* (the view space frame, by default
  the world) to pixels: ``x ~ P @ [X, 1]``. Pixel coordinates are continuous with the origin at
  the **top-left corner** of the image, x to the right, y down; the image spans
  ``[0, W] × [0, H]`` and the centre of the top-left pixel is (0.5, 0.5).
* ``decompose`` writes a finite camera as ``P = λ K [R | t]`` with ``K`` upper triangular,
  positive diagonal, ``K[2, 2] = 1``, and ``R`` a rotation whose rows are the camera axes in the
  frame in the computer-vision convention (x right, y down, z forward = the view direction).
* USD cameras look down −Z with +Y up; a USD camera's axes in the frame are therefore
  ``x = r1, y = −r2, z = −r3``. USD matrices are row-vector matrices:
  ``p_frame = p_cam @ M[:3, :3] + M[3, :3]``.
* Units: focal lengths and apertures of UsdGeomCamera are in tenths of a scene unit (mm by
  convention); ``focal_px`` is in pixels; positions are in frame units.

UsdGeomCamera stores focal length, apertures and offsets as 32-bit floats. A naive conversion
loses up to ~1e-4 px on a 1920-pixel image; for perspective cameras
:func:`usd_camera_params` therefore searches among the float32 horizontal apertures nearest the
requested one (within ±2 mm of 36 mm) for the value whose rounded companions (focal length,
vertical aperture, offsets) reproduce ``K`` best, which brings the error to about
2e-9 × max(W, H) px (under 1e-6 px up to about 2000 px wide; ~3e-6 px at 3000 px). An
orthographic camera has a single float per axis (the aperture *is* the scale), so its error is
that float's rounding (≲ 3e-8 relative, ≲ 3e-5 px at W = 1920). The residual is returned as
``UsdCameraParams.quantization_error_px``. Skew (K[0, 1]) cannot be represented by a USD camera;
it is dropped and the largest pixel displacement this causes is ``skew_error_px``.

When the image's aspect ratio differs from the apertures', the window is conformed to it
(:mod:`vdusd.camera.conform`; usdview's ``fit`` by default, see :func:`camera_conform_policy`).
A camera this module wrote for a W×H image is read back at that aspect without conforming (its
apertures encode K's pixel aspect fy/fx); ``usdview_error_px`` says how far usdview's
square-pixel picture of it is from P.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pxr import Gf, Usd, UsdGeom

from vdusd.camera.conform import (
    USDVIEW_POLICY,
    ConformWindowPolicy,
    conform_policy,
    conformed_window,
)
from vdusd.camera.projection import (
    CV_TO_USD,
    affine_direction,
    as_points,
    compose,
    compose_affine,
    depths,
    is_affine,
    look_at_matrix,
    look_at_rotation,
    look_at_transform,
    normalize_matrix,
    project,
    relative_difference,
)
from vdusd.errors import VdError

#: Model names accepted everywhere, mapped to the ``vd:projection`` token of VdKeyView.
MODEL_TOKENS: dict[str, str] = {
    "perspective": "perspective",
    "projective": "perspective",
    "affine": "affine",
    "weakPerspective": "weakPerspective",
    "weak-perspective": "weakPerspective",
    "scaledOrthographic": "scaledOrthographic",
    "scaled-orthographic": "scaledOrthographic",
    "orthographic": "orthographic",
    "pinhole": "perspective",
    "calibrated": "perspective",
}
#: Tokens of the affine family (camera centre at infinity, written as orthographic USD cameras).
AFFINE_TOKENS = frozenset({"affine", "weakPerspective", "scaledOrthographic", "orthographic"})

_CV_TO_USD = CV_TO_USD  # camera axes: computer vision (y down, z fwd) -> USD
_as_points = as_points
_affine_direction = affine_direction


def model_token(model: str) -> str:
    """The ``vd:projection`` token of a model name (CLI spelling or token); VdError if unknown."""
    try:
        return MODEL_TOKENS[model]
    except KeyError:
        raise VdError(
            f"unknown camera model {model!r}; expected one of "
            "projective, affine, weak-perspective, scaled-orthographic, orthographic, pinhole, "
            "calibrated") from None


# --------------------------------------------------------------------------------------------
# Decomposition
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraDecomposition:
    """What a camera matrix says about the camera (book appendix A.2, A.3, eq. 3.12).

    K:                3×3 intrinsics, upper triangular, positive diagonal, K[2,2] = 1. For the
                      affine family K = [[ax, s, 0], [0, ay, 0], [0, 0, 1]] (pixels per frame
                      unit), the principal point being meaningless there.
    R:                3×3 rotation; rows are the camera x (right), y (down), z (forward) axes in
                      the frame.
    t:                translation (3,) with P ∝ K [R | t] (affine: t[2] = 0, t[:2] in frame
                      units).
    scale:            λ with P = λ K [R | t] (finite) or P = λ P̂, P̂[2,3] = 1 (affine).
    is_affine:        camera centre at infinity.
    center:           finite camera centre (3,) in the frame, or None at infinity.
    center_h:         right null vector of P (4,), homogeneous; (d, 0) at infinity.
    view_direction:   unit principal-axis vector v = det(M) m³ normalised (eq. 3.12), pointing
                      from the camera into the scene; for affine cameras the direction of
                      projection oriented the same way (R's third row).
    principal_point:  (2,) pixels; None for the affine family.
    focal_px:         (fx, fy) in pixels for finite cameras; None for the affine family.
    pixels_per_unit:  (ax, ay) for the affine family (pixels per frame unit); None otherwise.
    skew:             K[0, 1] in pixels (finite) or pixels per unit (affine).
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    scale: float
    is_affine: bool
    center: np.ndarray | None
    center_h: np.ndarray
    view_direction: np.ndarray
    principal_point: np.ndarray | None
    focal_px: tuple[float, float] | None
    pixels_per_unit: tuple[float, float] | None
    skew: float


def rq(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RQ decomposition M = K R with K upper triangular with positive diagonal and R orthogonal
    (det R = sign det M)."""
    K, R = scipy.linalg.rq(np.asarray(M, dtype=np.float64))
    D = np.diag(np.where(np.diag(K) < 0, -1.0, 1.0))
    return K @ D, D @ R


def decompose(P: np.ndarray) -> CameraDecomposition:
    """Decompose a 3×4 camera matrix (finite projective or affine) — see CameraDecomposition.

    Raises ValueError for a matrix that is not a camera (rank of M below 2, or a finite camera
    whose M is singular)."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise ValueError(f"camera matrix must be a finite 3x4 array, got shape {P.shape}")
    # Right null space (eq. 3.2): the last right singular vector.
    _, _, vt = np.linalg.svd(P)
    center_h = vt[-1]
    if is_affine(P):
        lam = P[2, 3]
        A = P / lam
        m1, m2 = A[0, :3], A[1, :3]
        ay = float(np.linalg.norm(m2))
        if ay == 0:
            raise ValueError("affine camera matrix has a zero second row")
        r2 = m2 / ay
        s = float(m1 @ r2)
        m1p = m1 - s * r2
        ax = float(np.linalg.norm(m1p))
        if ax <= 1e-12 * ay:
            raise ValueError("affine camera matrix has rank < 2")
        r1 = m1p / ax
        r3 = np.cross(r1, r2)
        R = np.vstack([r1, r2, r3])
        K = np.array([[ax, s, 0.0], [0.0, ay, 0.0], [0.0, 0.0, 1.0]])
        t2 = np.linalg.solve(K[:2, :2], A[:2, 3])
        d = r3
        center_h = np.concatenate([d, [0.0]])
        return CameraDecomposition(
            K=K, R=R, t=np.array([t2[0], t2[1], 0.0]), scale=float(lam), is_affine=True,
            center=None, center_h=center_h, view_direction=d, principal_point=None,
            focal_px=None, pixels_per_unit=(ax, ay), skew=s)
    M = P[:, :3]
    det = np.linalg.det(M)
    if abs(det) <= 1e-14 * np.linalg.norm(M) ** 3:
        raise ValueError("camera matrix has a singular left 3x3 block but is not affine")
    sgn = np.sign(det)
    Kr, R = rq(M * sgn)  # det(M * sgn) > 0 so det R = +1
    lam = Kr[2, 2]
    K = Kr / lam
    t = np.linalg.solve(Kr, P[:, 3] * sgn)
    center = -R.T @ t
    v = det * M[2]
    v = v / np.linalg.norm(v)
    return CameraDecomposition(
        K=K, R=R, t=t, scale=float(lam * sgn), is_affine=False, center=center,
        center_h=center_h, view_direction=v, principal_point=K[:2, 2].copy(),
        focal_px=(float(K[0, 0]), float(K[1, 1])), pixels_per_unit=None, skew=float(K[0, 1]))


def _central_ray(P: np.ndarray, image_size: tuple[int, int] | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the principal ray: through the centre and the principal
    point for finite cameras; for affine cameras the ray of points that project to the image
    centre (or to the image of the frame origin when image_size is None)."""
    dec = decompose(P)
    if not dec.is_affine:
        return dec.center, dec.view_direction
    A = P / P[2, 3]
    target = (np.asarray(image_size, float) / 2.0 if image_size is not None else A[:2, 3])
    X0 = np.linalg.pinv(A[:2, :3]) @ (target - A[:2, 3])
    return X0, dec.view_direction


def look_at_point(P: np.ndarray, points3d: np.ndarray,
                  image_size: tuple[int, int] | None = None) -> tuple[np.ndarray, float | None]:
    """Look-at point l = C + λ v (eq. 3.13) and the viewing distance |C − l|.

    Rule: l is the point of the principal ray nearest the centroid of ``points3d`` (n, 3), so
    λ = (centroid − C)·v. For the affine family the "principal ray" is the ray of points that
    project to the image centre (``image_size`` = (W, H); the image of the frame origin when
    None) and the distance is None (infinite)."""
    X = _as_points(points3d, 3)
    p0, v = _central_ray(P, image_size)
    centroid = X.mean(axis=0)
    lam = float((centroid - p0) @ v)
    look = p0 + lam * v
    if is_affine(P):
        return look, None
    return look, abs(lam)


# --------------------------------------------------------------------------------------------
# USD camera -> P
# --------------------------------------------------------------------------------------------

def _as_camera(camera: UsdGeom.Camera | Usd.Prim) -> UsdGeom.Camera:
    cam = camera if isinstance(camera, UsdGeom.Camera) else UsdGeom.Camera(camera)
    if not cam or not cam.GetPrim().IsValid():
        path = camera.GetPrim().GetPath() if hasattr(camera, "GetPrim") else camera
        raise VdError("not a UsdGeomCamera prim", prim=str(path))
    return cam


def _gf_to_np(m: Gf.Matrix4d) -> np.ndarray:
    return np.array(m, dtype=np.float64).reshape(4, 4)


def frustum_matrix(frustum: Gf.Frustum, image_size: tuple[int, int]) -> np.ndarray:
    """3×4 matrix mapping homogeneous *eye-space* points of a Gf.Frustum (USD camera space,
    −Z forward, +Y up) to pixels of a W×H image: the frustum's window maps onto the full
    image, top edge at y = 0."""
    W, H = float(image_size[0]), float(image_size[1])
    win = frustum.window
    xmin, ymin = win.min
    xmax, ymax = win.max
    wx, wy = xmax - xmin, ymax - ymin
    if frustum.projectionType == Gf.Frustum.Perspective:
        return np.array([
            [W / wx, 0.0, xmin * W / wx, 0.0],
            [0.0, -H / wy, -ymax * H / wy, 0.0],
            [0.0, 0.0, -1.0, 0.0],
        ])
    return np.array([
        [W / wx, 0.0, 0.0, -xmin * W / wx],
        [0.0, -H / wy, 0.0, ymax * H / wy],
        [0.0, 0.0, 0.0, 1.0],
    ])


def check_usd_camera(cam: UsdGeom.Camera, time: Usd.TimeCode,
                     image_size: tuple[int, int]) -> None:
    """VdError (naming the layer, prim and value) unless the camera's apertures, its focal length
    (perspective) and the image size are finite and > 0, so a projection exists."""
    prim = cam.GetPrim()
    file = prim.GetStage().GetRootLayer().identifier
    values = {"horizontalAperture": cam.GetHorizontalApertureAttr().Get(time),
              "verticalAperture": cam.GetVerticalApertureAttr().Get(time)}
    if cam.GetProjectionAttr().Get(time) != UsdGeom.Tokens.orthographic:
        values["focalLength"] = cam.GetFocalLengthAttr().Get(time)
    for name, value in values.items():
        if value is None or not np.isfinite(value) or value <= 0:
            raise VdError(f"{name} {value!r} must be finite and > 0 (no projection exists)",
                          file=file, prim=str(prim.GetPath()))
    w, h = image_size
    if not (np.isfinite(w) and np.isfinite(h) and w > 0 and h > 0):
        raise VdError(f"image size {[float(w), float(h)]} must be positive", file=file,
                      prim=str(prim.GetPath()))


#: customData key under which :func:`define_usd_camera_from_matrix` records the image it made
#: the camera for (and its error bounds).
FROM_MATRIX_KEY = "vdusd:cameraFromMatrix"


def camera_conform_policy(
    camera: UsdGeom.Camera | Usd.Prim,
    image_size: tuple[int, int],
    conform: ConformWindowPolicy | str | None = None,
) -> ConformWindowPolicy:
    """The conform-window policy vdusd applies to ``camera`` on a W×H image.

    ``conform`` when given (a ConformWindowPolicy or any spelling :func:`conform_policy`
    accepts). Otherwise the camera's own: a camera written by
    :func:`define_usd_camera_from_matrix` records in customData (``vdusd:cameraFromMatrix``)
    the image it was made for, and its apertures *are* that image's window, with the pixel
    aspect ratio of its K (fy/fx, not always 1); on an image of that aspect ratio it is
    ``dontConform``. Every other case gets usdview's policy, ``fit`` (the whole aperture is
    visible; UsdRenderSettings' default ``expandAperture``)."""
    if conform is not None:
        return conform_policy(conform)
    prim = camera.GetPrim() if hasattr(camera, "GetPrim") else camera
    info = prim.GetCustomDataByKey(FROM_MATRIX_KEY) if prim and prim.IsValid() else None
    made_for = info.get("imageSize") if isinstance(info, dict) else None
    if made_for is not None and len(made_for) == 2:
        w0, h0 = int(made_for[0]), int(made_for[1])
        if w0 > 0 and h0 > 0 and w0 * int(image_size[1]) == h0 * int(image_size[0]):
            return ConformWindowPolicy.DONT_CONFORM
    return USDVIEW_POLICY


def conformed_frustum(
    camera: UsdGeom.Camera | Usd.Prim,
    time: Usd.TimeCode | float = Usd.TimeCode.Default(),
    image_size: tuple[int, int] = (1920, 1080),
    conform: ConformWindowPolicy | str | None = None,
) -> Gf.Frustum:
    """The Gf.Frustum of a UsdGeomCamera at ``time`` (UsdGeomCamera.GetCamera().frustum: world
    transform without scale or shear, window from apertures, offsets and focal length) with
    its window conformed to the W×H image's aspect by :func:`camera_conform_policy`. VdError
    (naming the layer and prim) for a camera without a projection."""
    cam = _as_camera(camera)
    if not isinstance(time, Usd.TimeCode):
        time = Usd.TimeCode(time)
    check_usd_camera(cam, time, image_size)
    frustum = cam.GetCamera(time).frustum
    policy = camera_conform_policy(cam, image_size, conform)
    if policy is not ConformWindowPolicy.DONT_CONFORM:
        aspect = float(image_size[0]) / float(image_size[1])
        frustum.SetWindow(conformed_window(frustum.GetWindow(), policy, aspect))
    return frustum


def camera_matrix_from_usd(
    camera: UsdGeom.Camera | Usd.Prim,
    time: Usd.TimeCode | float = Usd.TimeCode.Default(),
    image_size: tuple[int, int] = (1920, 1080),
    frame_xform: np.ndarray | None = None,
    conform: ConformWindowPolicy | str | None = None,
) -> np.ndarray:
    """The 3×4 camera matrix of a UsdGeomCamera at ``time`` for a W×H image, mapping points of
    the frame whose 4×4 row-vector world transform is ``frame_xform`` (identity = world) to
    pixels (origin top-left, y down): the picture usdview shows through that camera in a
    W×H viewport.

    Computed exactly as Gf.Camera / Gf.Frustum do: the camera's local-to-world transform with
    scale and shear removed (Gf.Frustum keeps only position and rotation), the window from the
    apertures, offsets and focal length, perspective or orthographic projection; the window is
    conformed to the image's aspect W/H by ``conform`` (default: the camera's own policy, see
    :func:`camera_conform_policy`, usdview's ``fit`` for any camera vdusd did not write for
    an image of this aspect) and then mapped onto the whole image. The result is a finite
    camera in the normal form (det M > 0, ‖m³‖ = 1) or an affine one with last row
    (0, 0, 0, 1)."""
    frustum = conformed_frustum(camera, time, image_size, conform)
    view = _gf_to_np(frustum.ComputeViewMatrix())  # world -> eye (row vectors)
    F = np.eye(4) if frame_xform is None else np.asarray(frame_xform, dtype=np.float64)
    frame_to_eye = (F @ view).T  # column-vector form
    return frustum_matrix(frustum, image_size) @ frame_to_eye


def project_with_usd_camera(
    camera: UsdGeom.Camera | Usd.Prim,
    points_world: np.ndarray,
    image_size: tuple[int, int],
    time: Usd.TimeCode | float = Usd.TimeCode.Default(),
    conform: ConformWindowPolicy | str | None = None,
) -> np.ndarray:
    """Pixels (n, 2) of world points through a USD camera using only Gf: the (conformed, see
    :func:`conformed_frustum`) frustum's view and projection matrices
    (Gf.Frustum.ComputeViewMatrix / ComputeProjectionMatrix) to NDC, then NDC [-1, 1]² onto
    the W×H image (top-left origin, y down). An independent path from
    :func:`camera_matrix_from_usd` (which builds P from the window), used to check it."""
    frustum = conformed_frustum(camera, time, image_size, conform)
    m = _gf_to_np(frustum.ComputeViewMatrix()) @ _gf_to_np(frustum.ComputeProjectionMatrix())
    X = _as_points(points_world, 3)
    h = np.hstack([X, np.ones((len(X), 1))]) @ m
    ndc = h[:, :2] / h[:, 3:4]
    W, H = float(image_size[0]), float(image_size[1])
    return np.column_stack([(ndc[:, 0] + 1.0) * 0.5 * W, (1.0 - ndc[:, 1]) * 0.5 * H])


# --------------------------------------------------------------------------------------------
# P -> USD camera
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class UsdCameraParams:
    """UsdGeomCamera attribute values reproducing a camera matrix on a W×H pixel grid.

    projection:            "perspective" or "orthographic" (the USD token).
    focal_length, horizontal_aperture, vertical_aperture, horizontal_aperture_offset,
    vertical_aperture_offset: float32-representable values in tenths of a scene unit.
    clipping_range:        (near, far) in frame units.
    camera_to_frame:       4×4 row-vector transform of the USD camera (−Z forward) in the frame.
    skew_error_px:         largest pixel displacement caused by dropping the skew, over the
                           given points (else over the image).
    quantization_error_px: bound on the pixel error caused by storing the attributes as
                           float32 (over the image).
    usdview_error_px:      largest pixel displacement between P and the camera's picture in a
                           W×H usdview viewport (``fit`` conform policy, square pixels), over
                           the given points (else over the image): not zero when K's pixels
                           are not square (fx ≠ fy), since the apertures then have another
                           aspect ratio than the image. vdusd itself reads the camera back
                           with its own pixel grid (see camera_conform_policy).
    """

    projection: str
    focal_length: float
    horizontal_aperture: float
    vertical_aperture: float
    horizontal_aperture_offset: float
    vertical_aperture_offset: float
    clipping_range: tuple[float, float]
    camera_to_frame: np.ndarray
    skew_error_px: float
    quantization_error_px: float
    usdview_error_px: float = 0.0


def _f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _quantized_perspective(fx: float, fy: float, cx: float, cy: float, W: float, H: float,
                           nominal_aperture: float, extent: tuple[float, float] = (0.0, 0.0),
                           candidates: int = 1 << 20
                           ) -> tuple[tuple[float, float, float, float, float], float]:
    """Float32 (focalLength, hAperture, vAperture, hOffset, vOffset) reproducing the pixel
    intrinsics best, searching up to ``candidates`` float32 horizontal apertures nearest
    ``nominal_aperture`` (±2^19 ulps, ±2 mm at 36 mm; stopping at the first chunk whose best
    error is below 1e-7 px); also returns the pixel error bound over the image and over
    the normalised image coordinates up to ``extent`` = (max |x/z|, max |y/z|)."""
    a = fx / W  # focalLength / hAperture
    b = fy / H  # focalLength / vAperture
    c = (W / 2.0 - cx) / W  # hOffset / hAperture
    d = (cy - H / 2.0) / H  # vOffset / vAperture
    # Largest |normalised image coordinate| in the image (or among the points).
    xn = max(abs(cx) / fx, abs(W - cx) / fx, extent[0])
    yn = max(abs(cy) / fy, abs(H - cy) / fy, extent[1])
    bits0 = int(np.float32(nominal_aperture).view(np.int32))
    # Candidates ordered by distance from the nominal aperture: 0, +1, -1, +2, ... ulps.
    k = np.arange(candidates, dtype=np.int64)
    offsets = np.where(k % 2 == 1, (k + 1) // 2, -(k // 2))
    best = None
    chunk = 1 << 17
    for start in range(0, candidates, chunk):
        bits = (bits0 + offsets[start:start + chunk]).astype(np.int32)
        hA = bits.view(np.float32).astype(np.float64)
        fl = _f32(a * hA)
        vA = _f32(fl / b)
        hO = _f32(c * hA)
        vO = _f32(d * vA)
        # Pixel intrinsics the rounded values produce, in double as Gf computes them.
        efx = np.abs(fl * W / hA - fx)
        efy = np.abs(fl * H / vA - fy)
        ecx = np.abs(W / 2.0 - hO * W / hA - cx)
        ecy = np.abs(H / 2.0 + vO * H / vA - cy)
        err = np.maximum(efx * xn + ecx, efy * yn + ecy)
        i = int(np.argmin(err))
        if best is None or err[i] < best[1]:
            best = ((float(fl[i]), float(hA[i]), float(vA[i]), float(hO[i]), float(vO[i])),
                    float(err[i]))
        if best[1] < 1e-7:
            break
    assert best is not None
    return best


def _usdview_error(h_aperture: float, v_aperture: float, W: float, H: float,
                   pixels: np.ndarray | None) -> float:
    """Largest displacement (px) of ``pixels`` (else of the image corners) when the window of
    apertures (h_aperture, v_aperture), mapped exactly onto the W×H image, is instead conformed
    to the image by ``fit``: the too-narrow extent grows about the window centre (W/2, H/2)."""
    a = (h_aperture / v_aperture) / (W / H)  # aperture aspect relative to the image's
    if a >= 1.0:  # window too wide: its height grows by a; pixels move toward y = H/2
        axis, half, shrink = 1, H / 2.0, 1.0 - 1.0 / a
    else:  # window too tall: its width grows by 1/a
        axis, half, shrink = 0, W / 2.0, 1.0 - a
    if pixels is not None and len(pixels):
        extent = float(np.max(np.abs(pixels[:, axis] - half)))
    else:
        extent = half
    return extent * shrink


def _clipping(depth: np.ndarray | None, default: tuple[float, float]) -> tuple[float, float]:
    if depth is None or len(depth) == 0:
        return default
    near = max(float(depth.min()) * 0.5, 1e-4)
    far = max(float(depth.max()) * 2.0, near * 10.0)
    return near, far


def usd_camera_params(
    P: np.ndarray,
    image_size: tuple[int, int],
    model: str = "perspective",
    *,
    points: np.ndarray | None = None,
    horizontal_aperture: float = 36.0,
    clipping_range: tuple[float, float] | None = None,
    ortho_distance: float | None = None,
    clip_points: np.ndarray | None = None,
) -> UsdCameraParams:
    """UsdGeomCamera values reproducing camera matrix P on a W×H image (see UsdCameraParams).

    Perspective: focal length and apertures from K (``horizontal_aperture`` sets the film back,
    tenths of a scene unit, default 36 = a 35 mm full-frame back; the float32 search may move
    it by up to ±2 mm), principal point via the aperture offsets. Affine family (model token in
    AFFINE_TOKENS, or an affine P): orthographic USD camera; the apertures encode pixels per
    unit (aperture = 10·W/ax), offsets are zero and the translation goes into the camera
    position, placed along the central ray at ``ortho_distance`` before the look-at point
    (default: three times the radius of ``points`` about it, else 10 units).

    ``points`` (n, 3, frame units), when given, set the clipping range (half the nearest depth
    to twice the farthest) and the points over which skew_error_px is measured;
    ``clip_points`` (m, 3, frame units; e.g. the corners of the character's bounding box) only
    widen the clipping range."""
    P = np.asarray(P, dtype=np.float64)
    W, H = float(image_size[0]), float(image_size[1])
    if W <= 0 or H <= 0:
        raise ValueError(f"image size must be positive, got {image_size}")
    token = model_token(model)
    pts = None if points is None else _as_points(points, 3)
    extra = None if clip_points is None else _as_points(clip_points, 3)
    dec = decompose(P)
    if token in AFFINE_TOKENS or dec.is_affine:
        if not dec.is_affine:
            raise ValueError(f"model {token!r} needs an affine camera matrix (last row 0 0 0 1)")
        ax, ay = dec.pixels_per_unit
        R = dec.R
        look = (look_at_point(P, pts, image_size)[0] if pts is not None
                else _central_ray(P, image_size)[0])
        if ortho_distance is None:
            if pts is not None:
                radius = float(np.max(np.linalg.norm(pts - look, axis=1)))
                ortho_distance = 3.0 * radius if radius > 0 else 10.0
            else:
                ortho_distance = 10.0
        C = look - ortho_distance * dec.view_direction
        hA, vA = float(_f32(10.0 * W / ax)), float(_f32(10.0 * H / ay))
        ex, ey = W / 2.0 / ax, H / 2.0 / ay  # half image extent, frame units
        if pts is not None:
            ex = max(ex, float(np.abs((pts - look) @ R[0]).max()))
            ey = max(ey, float(np.abs((pts - look) @ R[1]).max()))
        qerr = max(abs(10.0 * W / hA - ax) * ex, abs(10.0 * H / vA - ay) * ey)
        if pts is not None:
            skew_err = float(np.max(np.abs(dec.skew * ((pts - look) @ R[1]))))
            depth = (pts - C) @ dec.view_direction
        else:
            skew_err = abs(dec.skew) * (H / 2.0) / ay
            depth = None
        if extra is not None and len(extra):
            more = (extra - C) @ dec.view_direction
            depth = more if depth is None else np.concatenate([depth, more])
        clip = clipping_range or _clipping(depth, (ortho_distance * 0.1, ortho_distance * 10.0))
        fl = 50.0
        hO = vO = 0.0
        projection = "orthographic"
    else:
        K, R, C = dec.K, dec.R, dec.center
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        extent = (0.0, 0.0)
        if pts is not None:
            cam = (pts - C) @ R.T
            depth = cam[:, 2]
            front = depth > 0
            normalised = cam[front, :2] / depth[front, None]
            if len(normalised):
                extent = tuple(np.abs(normalised).max(axis=0))
            skew_err = float(np.max(np.abs(dec.skew * normalised[:, 1]), initial=0.0))
            depth = depth[front]
        else:
            skew_err = abs(dec.skew) * max(abs(cy), abs(H - cy)) / fy
            depth = None
        if extra is not None and len(extra):
            more = ((extra - C) @ R.T)[:, 2]
            more = more[more > 0]
            depth = more if depth is None else np.concatenate([depth, more])
        (fl, hA, vA, hO, vO), qerr = _quantized_perspective(fx, fy, cx, cy, W, H,
                                                             horizontal_aperture, extent)
        clip = clipping_range or _clipping(depth, (1.0, 1.0e6))
        projection = "perspective"
    M = np.eye(4)
    M[:3, :3] = _CV_TO_USD @ R  # rows: USD camera axes in the frame
    M[3, :3] = C
    seen = None
    if pts is not None:
        seen = project(P, pts)
        seen = seen[np.all(np.isfinite(seen), axis=1)]
    return UsdCameraParams(
        projection=projection, focal_length=float(fl), horizontal_aperture=float(hA),
        vertical_aperture=float(vA), horizontal_aperture_offset=float(hO),
        vertical_aperture_offset=float(vO),
        clipping_range=(float(clip[0]), float(clip[1])), camera_to_frame=M,
        skew_error_px=float(skew_err), quantization_error_px=float(qerr),
        usdview_error_px=_usdview_error(float(hA), float(vA), W, H, seen))


def define_usd_camera_from_matrix(
    stage: Usd.Stage,
    path: str,
    P: np.ndarray,
    image_size: tuple[int, int],
    model: str = "perspective",
    *,
    points: np.ndarray | None = None,
    horizontal_aperture: float = 36.0,
    clipping_range: tuple[float, float] | None = None,
    ortho_distance: float | None = None,
    clip_points: np.ndarray | None = None,
    frame_xform: np.ndarray | None = None,
) -> UsdGeom.Camera:
    """Define (or redefine) a UsdGeomCamera at ``path`` whose projection reproduces P on the
    W×H pixel grid; see :func:`usd_camera_params` for the arguments and what cannot be
    represented (skew; float32 rounding). Authors focalLength, horizontalAperture,
    verticalAperture, both aperture offsets, projection, clippingRange and a single
    ``xformOp:transform``. P maps points of the frame whose 4×4 row-vector world transform is
    ``frame_xform`` (default identity), which must also be the world transform of the camera's
    parent prim (e.g. a Scope below the view space prim).

    The camera is rigid and unscaled in the world, whatever ``frame_xform`` holds (a
    centimetre asset's scale 100 on its root, say): its parameters are those of P's world
    camera P·F⁻¹ (F the column-vector frame-to-world map), its local transform is that camera's
    rigid camera-to-world pose times frame_xform⁻¹ (compensating the ancestors' scale), and its
    clippingRange is in world units (the camera's own, as renderers use it), from the depths of
    ``points`` and ``clip_points`` mapped to the world. A frame_xform with shear or unequal
    axis scales gives P·F⁻¹ skew or non-square pixels; skew is then dropped (skew_error_px) and
    unequal scales give usdview_error_px. ``camera_matrix_from_usd(camera, frame_xform=F)``
    gives P back.

    The image size and the error bounds (skew_error_px, quantization_error_px,
    usdview_error_px) are also stored in the prim's customData under
    ``vdusd:cameraFromMatrix``: for provenance, and because the recorded image size makes
    :func:`camera_matrix_from_usd` read the camera back with the pixel grid it was made for
    (:func:`camera_conform_policy`)."""
    F = None if frame_xform is None else np.asarray(frame_xform, dtype=np.float64)
    if F is not None and np.allclose(F, np.eye(4), rtol=0.0, atol=1e-15):
        F = None
    if F is None:
        P_cam, pts, extra = np.asarray(P, dtype=np.float64), points, clip_points
    else:
        if F.shape != (4, 4) or not np.all(np.isfinite(F)) or abs(np.linalg.det(F)) < 1e-300:
            raise ValueError(f"frame_xform must be an invertible 4x4 transform, got {F!r}")

        def to_world(X):
            return None if X is None else _as_points(X, 3) @ F[:3, :3] + F[3, :3]
        P_cam = normalize_matrix(np.asarray(P, dtype=np.float64) @ np.linalg.inv(F.T)) \
            if not is_affine(P) else np.asarray(P, dtype=np.float64) @ np.linalg.inv(F.T)
        pts, extra = to_world(points), to_world(clip_points)
    params = usd_camera_params(P_cam, image_size, model, points=pts,
                               horizontal_aperture=horizontal_aperture,
                               clipping_range=clipping_range, ortho_distance=ortho_distance,
                               clip_points=extra)
    local = params.camera_to_frame if F is None else params.camera_to_frame @ np.linalg.inv(F)
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateProjectionAttr().Set(params.projection)
    cam.CreateFocalLengthAttr().Set(params.focal_length)
    cam.CreateHorizontalApertureAttr().Set(params.horizontal_aperture)
    cam.CreateVerticalApertureAttr().Set(params.vertical_aperture)
    cam.CreateHorizontalApertureOffsetAttr().Set(params.horizontal_aperture_offset)
    cam.CreateVerticalApertureOffsetAttr().Set(params.vertical_aperture_offset)
    cam.CreateClippingRangeAttr().Set(Gf.Vec2f(*params.clipping_range))
    cam.ClearXformOpOrder()
    cam.AddTransformOp().Set(Gf.Matrix4d(local.tolist()))
    cam.GetPrim().SetCustomDataByKey(FROM_MATRIX_KEY, {
        "imageSize": Gf.Vec2i(int(image_size[0]), int(image_size[1])),
        "skewErrorPx": params.skew_error_px,
        "quantizationErrorPx": params.quantization_error_px,
        "usdviewErrorPx": params.usdview_error_px,
    })
    return cam


__all__ = [
    "AFFINE_TOKENS",
    "FROM_MATRIX_KEY",
    "MODEL_TOKENS",
    "USDVIEW_POLICY",
    "CameraDecomposition",
    "ConformWindowPolicy",
    "UsdCameraParams",
    "camera_conform_policy",
    "camera_matrix_from_usd",
    "compose",
    "compose_affine",
    "conform_policy",
    "conformed_frustum",
    "conformed_window",
    "decompose",
    "define_usd_camera_from_matrix",
    "depths",
    "frustum_matrix",
    "is_affine",
    "look_at_matrix",
    "look_at_point",
    "look_at_rotation",
    "look_at_transform",
    "model_token",
    "normalize_matrix",
    "project",
    "project_with_usd_camera",
    "relative_difference",
    "rq",
    "usd_camera_params",
]
