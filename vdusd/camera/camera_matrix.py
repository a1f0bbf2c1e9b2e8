"""``CameraMatrix``: one camera value type for recovery, posing, deformation and preview.

In the style of :class:`scipy.spatial.transform.Rotation`: build a camera with one of several
constructors (:meth:`CameraMatrix.from_matrix`, :meth:`~CameraMatrix.from_krc`,
:meth:`~CameraMatrix.from_krt`, :meth:`~CameraMatrix.from_affine`,
:meth:`~CameraMatrix.look_at`, :meth:`~CameraMatrix.from_usd`), then ask it: :meth:`project`,
:meth:`depths`, :meth:`rays` (back-projection, eq. 3.7), :meth:`nearest_on_rays` (eq. 3.8),
:meth:`decompose`, :attr:`center`, :meth:`look_at_point` (eq. 3.13), :meth:`to_usd`. The
methods work on stacks of points of any shape (..., 3) and keep that shape.

The value is a 3×4 matrix P mapping homogeneous points of a frame (the view-space frame; the
world unless said otherwise) to pixels of a W×H image with the origin at the top-left corner,
x right, y down (:mod:`vdusd.camera.projection`). A finite camera has its centre in the frame;
an affine one (last row (0, 0, 0, p34)) has it at infinity. The object keeps P as given
(:attr:`matrix`); :meth:`normalized` gives the normal form. ``image_size`` is optional: the
W×H image P is meant for (set by :meth:`from_usd`), used by :meth:`to_usd` and by the
look-at rule of affine cameras.

The functions of :mod:`vdusd.camera.matrix` and :mod:`vdusd.camera.rays` take a plain P; a
CameraMatrix can be passed wherever they expect one (``np.asarray(camera)`` is P).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pxr import Usd, UsdGeom

from vdusd.camera import matrix as _m
from vdusd.camera import projection as _p
from vdusd.camera import rays as _r
from vdusd.camera.conform import ConformWindowPolicy
from vdusd.errors import VdError

__all__ = ["CameraMatrix"]

Array = NDArray[np.float64]


def _stack(X: ArrayLike, dim: int, what: str) -> tuple[Array, tuple[int, ...]]:
    """X (..., dim) flattened to (n, dim), and the leading shape to restore."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 0 or X.shape[-1] != dim:
        raise VdError(f"{what} have shape {X.shape}, expected (..., {dim})")
    return X.reshape(-1, dim), X.shape[:-1]


def _size(image_size: Sequence[int] | None) -> tuple[int, int] | None:
    if image_size is None:
        return None
    w, h = (int(v) for v in image_size)
    if w <= 0 or h <= 0:
        raise VdError(f"image size {w}x{h} is not positive")
    return w, h


class CameraMatrix:
    """A pinhole camera as its 3×4 matrix P (module docstring). Immutable.

    Build with a ``from_*`` constructor or :meth:`look_at`; ``CameraMatrix(P)`` is
    :meth:`from_matrix`. VdError for a matrix that is not a finite 3×4 camera (M = P[:, :3]
    singular but P not affine, or an affine P of rank < 3)."""

    __slots__ = ("_P", "_dec", "_size")

    def __init__(self, P: ArrayLike, image_size: Sequence[int] | None = None) -> None:
        P = np.array(P, dtype=np.float64)  # a copy
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise VdError(f"camera matrix has shape {P.shape}"
                          f"{'' if P.shape != (3, 4) else ' with non-finite entries'}, "
                          "expected a finite 3x4 matrix")
        try:
            dec = _m.decompose(P)
        except ValueError as exc:
            raise VdError(f"matrix is not a camera: {exc}") from None
        P.flags.writeable = False
        self._P = P
        self._dec = dec
        self._size = _size(image_size)

    # ------------------------------------------------------------------------ constructors

    @classmethod
    def from_matrix(cls, P: ArrayLike, image_size: Sequence[int] | None = None
                    ) -> CameraMatrix:
        """The camera of a 3×4 matrix P (any scale or sign; e.g. a DLT's result), for a W×H
        image when ``image_size`` is given. A CameraMatrix is accepted too."""
        if isinstance(P, CameraMatrix):
            return cls(P._P, image_size if image_size is not None else P._size)
        return cls(P, image_size)

    @classmethod
    def from_krt(cls, K: ArrayLike, R: ArrayLike, t: ArrayLike,
                 image_size: Sequence[int] | None = None) -> CameraMatrix:
        """P = K [R | t]: intrinsics K (3×3, pixels), rotation R (rows: camera x right,
        y down, z forward in the frame), translation t (3,) in frame units."""
        return cls(_p.compose(K, R, t), image_size)

    @classmethod
    def from_krc(cls, K: ArrayLike, R: ArrayLike, C: ArrayLike,
                 image_size: Sequence[int] | None = None) -> CameraMatrix:
        """P = K R [I | −C]: intrinsics K, rotation R (as in :meth:`from_krt`) and the
        camera centre C (3,) in the frame."""
        R = np.asarray(R, dtype=np.float64)
        return cls(_p.compose(K, R, -R @ np.asarray(C, dtype=np.float64).reshape(3)),
                   image_size)

    @classmethod
    def from_affine(cls, ax: float, ay: float, R: ArrayLike, t2: ArrayLike = (0.0, 0.0), *,
                    skew: float = 0.0, offset_px: Sequence[float] = (0.0, 0.0),
                    image_size: Sequence[int] | None = None) -> CameraMatrix:
        """The affine camera of eq. A.8, [[ax, s, 0], [0, ay, 0], [0, 0, 1]] [r1 t1; r2 t2;
        0 1] (ax, ay in pixels per frame unit, R's first two rows, t2 in frame units), with
        ``offset_px`` added to the pixels (e.g. the image centre)."""
        P = _p.compose_affine(ax, ay, skew, R, t2)
        P[:2, 3] += np.asarray(offset_px, dtype=np.float64).reshape(2)
        return cls(P, image_size)

    @classmethod
    def look_at(cls, center: ArrayLike, target: ArrayLike, K: ArrayLike | None = None, *,
                focal_px: float | None = None, image_size: Sequence[int] | None = None,
                up: ArrayLike | None = None) -> CameraMatrix:
        """A finite camera at ``center`` looking at ``target`` (frame units), the image's up
        as close to ``up`` as possible (default +Y; the rule of
        :func:`vdusd.camera.projection.look_at_rotation`). Intrinsics ``K``, or a focal
        length ``focal_px`` (pixels) with the principal point at the centre of the
        ``image_size`` image."""
        if K is None:
            if focal_px is None or image_size is None:
                raise VdError("look_at needs K, or focal_px and image_size")
            w, h = _size(image_size)
            K = np.array([[focal_px, 0.0, w / 2.0], [0.0, focal_px, h / 2.0], [0.0, 0.0, 1.0]])
        c = np.asarray(center, dtype=np.float64).reshape(3)
        R = _p.look_at_rotation(np.asarray(target, dtype=np.float64).reshape(3) - c, up)
        return cls.from_krc(K, R, c, image_size)

    @classmethod
    def from_usd(cls, camera: UsdGeom.Camera | Usd.Prim,
                 time: Usd.TimeCode | float = Usd.TimeCode.Default(),
                 image_size: Sequence[int] = (1920, 1080),
                 frame_xform: ArrayLike | None = None,
                 conform: ConformWindowPolicy | str | None = None) -> CameraMatrix:
        """The camera of a UsdGeomCamera at ``time`` on a W×H image, for points of the frame
        whose 4×4 row-vector world transform is ``frame_xform`` (default: the world): the
        picture usdview shows, its window conformed to the image by ``conform`` (default the
        camera's policy: usdview's ``fit``, or the pixel grid a vdusd-written camera was made
        for; see :func:`vdusd.camera.matrix.camera_conform_policy`)."""
        size = _size(image_size)
        P = _m.camera_matrix_from_usd(camera, time, size,
                                      None if frame_xform is None else np.asarray(frame_xform),
                                      conform)
        try:
            return cls(P, size)
        except VdError as exc:  # e.g. a non-finite transform: name the layer, prim and time
            prim = camera.GetPrim()
            t = time if isinstance(time, Usd.TimeCode) else Usd.TimeCode(time)
            when = "default" if t.IsDefault() else f"{t.GetValue():g}"
            raise VdError(f"the camera's projection at time {when} is not a camera ({exc})",
                          file=prim.GetStage().GetRootLayer().identifier,
                          prim=str(prim.GetPath())) from None

    # ------------------------------------------------------------------------ the value

    @property
    def matrix(self) -> Array:
        """P (3×4, a new writable array), as given to the constructor."""
        return self._P.copy()

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        if copy is False and dtype not in (None, np.float64):
            raise ValueError("a CameraMatrix converts to float64 without a copy only")
        out = self._P if dtype is None else self._P.astype(dtype)
        return out.copy() if copy else out

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(W, H) of the image P is meant for, or None."""
        return self._size

    def with_image_size(self, image_size: Sequence[int] | None) -> CameraMatrix:
        """The same P for a W×H image (metadata only; P is unchanged)."""
        return CameraMatrix(self._P, image_size)

    def normalized(self) -> CameraMatrix:
        """The camera in its normal form (:func:`vdusd.camera.projection.normalize_matrix`):
        finite cameras det M > 0 and ‖m³‖ = 1 (then w = depth in frame units), affine ones
        P[2] = (0, 0, 0, 1)."""
        return CameraMatrix(_p.normalize_matrix(self._P), self._size)

    def in_frame(self, frame_xform: ArrayLike) -> CameraMatrix:
        """The camera for points of another frame, whose 4×4 row-vector transform into this
        camera's frame is ``frame_xform`` (e.g. a mesh's local-to-world when P is in the
        world): P' = P Fᵀ."""
        F = np.asarray(frame_xform, dtype=np.float64)
        if F.shape != (4, 4) or not np.all(np.isfinite(F)):
            raise VdError(f"frame transform has shape {F.shape}, expected a finite 4x4 matrix")
        return CameraMatrix(self._P @ F.T, self._size)

    @property
    def is_affine(self) -> bool:
        """True for a camera at infinity (the affine family)."""
        return self._dec.is_affine

    @property
    def center(self) -> Array | None:
        """The camera centre (3,) in the frame, or None for an affine camera."""
        c = self._dec.center
        return None if c is None else c.copy()

    @property
    def center_h(self) -> Array:
        """The homogeneous centre (4,), the right null vector of P: (C, 1)·s for a finite
        camera, (d, 0) with d the direction of projection for an affine one."""
        return self._dec.center_h.copy()

    @property
    def view_direction(self) -> Array:
        """Unit principal-axis direction (3,) from the camera into the scene (eq. 3.12); the
        direction of projection for an affine camera."""
        return self._dec.view_direction.copy()

    def decompose(self) -> _m.CameraDecomposition:
        """K, R, t, centre, view direction, focal lengths … (see CameraDecomposition)."""
        return self._dec

    @property
    def K(self) -> Array:
        """Intrinsics (3×3, K[2, 2] = 1) of :meth:`decompose`."""
        return self._dec.K.copy()

    @property
    def R(self) -> Array:
        """Rotation (3×3, rows: camera x right, y down, z forward in the frame)."""
        return self._dec.R.copy()

    # ------------------------------------------------------------------------ image formation

    def project(self, X: ArrayLike) -> Array:
        """Pixels (..., 2) of frame points X (..., 3); inf/nan (no warning) on the principal
        plane."""
        pts, lead = _stack(X, 3, "points")
        return _p.project(self._P, pts).reshape(*lead, 2)

    def depths(self, X: ArrayLike) -> Array:
        """Signed depths (...,) of frame points X (..., 3): frame units along the principal
        axis, > 0 in front (finite); the coordinate along the direction of projection
        (affine). See :func:`vdusd.camera.projection.depths`."""
        pts, lead = _stack(X, 3, "points")
        return _p.depths(self._P, pts).reshape(lead)

    def project_with_depth(self, X: ArrayLike) -> tuple[Array, Array]:
        """(:meth:`project`, :meth:`depths`) of X in one pass."""
        pts, lead = _stack(X, 3, "points")
        xy, d = _p.project_with_depth(self._P, pts)
        return xy.reshape(*lead, 2), d.reshape(lead)

    def rays(self, pixels: ArrayLike) -> tuple[Array, Array]:
        """Back-projected rays of pixels (..., 2) (eq. 3.7): (origins (..., 3), unit
        directions (..., 3)) in the frame, oriented toward the points in front of the
        camera (see :func:`vdusd.camera.rays.pixel_rays`)."""
        e, lead = _stack(pixels, 2, "pixels")
        o, d = _r.pixel_rays(self._P, e)
        return o.reshape(*lead, 3), d.reshape(*lead, 3)

    def nearest_on_rays(self, pixels: ArrayLike, points: ArrayLike) -> Array:
        """For each pixel (..., 2) and frame point (..., 3), the point of the pixel's ray
        nearest the given point (eq. 3.8 in closed form,
        :func:`vdusd.camera.rays.nearest_point_on_ray`)."""
        e, lead = _stack(pixels, 2, "pixels")
        E, lead_e = _stack(points, 3, "points")
        if lead_e != lead:
            raise VdError(f"{lead_e} points for pixels of shape {lead}")
        return _r.nearest_point_on_ray(self._P, e, E).reshape(*lead, 3)

    def look_at_point(self, points: ArrayLike, image_size: Sequence[int] | None = None
                      ) -> tuple[Array, float | None]:
        """Look-at point l = C + λ v (eq. 3.13) nearest the centroid of ``points`` and the
        viewing distance (None for an affine camera, whose principal ray is the one through
        the centre of ``image_size``, default this camera's); see
        :func:`vdusd.camera.matrix.look_at_point`."""
        pts, _ = _stack(points, 3, "points")
        size = _size(image_size) if image_size is not None else self._size
        return _m.look_at_point(self._P, pts, size)

    def relative_difference(self, other: CameraMatrix | ArrayLike) -> float:
        """Scale-free distance between two cameras (:func:`relative_difference`)."""
        return _p.relative_difference(self._P, np.asarray(other, dtype=np.float64))

    # ------------------------------------------------------------------------ to USD

    def _need_size(self, image_size: Sequence[int] | None) -> tuple[int, int]:
        size = _size(image_size) if image_size is not None else self._size
        if size is None:
            raise VdError("the image size of the camera matrix is unknown (give image_size)")
        return size

    def usd_params(self, image_size: Sequence[int] | None = None,
                   model: str = "perspective", **kwargs) -> _m.UsdCameraParams:
        """UsdGeomCamera attribute values reproducing P on the W×H image (default this
        camera's image size); keyword arguments and limits as
        :func:`vdusd.camera.matrix.usd_camera_params`."""
        return _m.usd_camera_params(self._P, self._need_size(image_size), model, **kwargs)

    def to_usd(self, stage: Usd.Stage, path: str, image_size: Sequence[int] | None = None,
               model: str = "perspective", **kwargs) -> UsdGeom.Camera:
        """Define a UsdGeomCamera at ``path`` reproducing P on the W×H image (default this
        camera's image size); see :func:`vdusd.camera.matrix.define_usd_camera_from_matrix`.
        ``CameraMatrix.from_usd(camera, image_size=...)`` gives P back (up to float32
        rounding and the dropped skew)."""
        return _m.define_usd_camera_from_matrix(stage, path, self._P,
                                                self._need_size(image_size), model, **kwargs)

    def __repr__(self) -> str:
        kind = "affine" if self.is_affine else "finite"
        size = "" if self._size is None else f", image_size={self._size}"
        return f"CameraMatrix({kind}, P={np.array2string(self._P, precision=6)}{size})"
