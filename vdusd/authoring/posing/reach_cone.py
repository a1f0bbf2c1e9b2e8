"""Spherical joint limits with reach cones (book appendix C; Wilhelms & Van Gelder 2001).

A joint's limit lives in the joint's *rest frame*: the frame of the joint in the skeleton's rest
pose, before the joint's own rotation ``v`` (an exponential map, see
:mod:`vdusd.authoring.posing.expmap`). The joint's posed local rotation is ``R = R_rest · E(v)`` in
column-vector form, so its longitudinal segment axis ``a`` (unit, rest frame: by default the
direction to the joint's first child) points along ``L = E(v) a``.

Three kinds of joint (``JointLimit.kind``):

``ball``      3 DOF. ``L`` must lie in the reach cone (a spherical polygon with a visible point,
              C.1–C.2) and the twist about ``a`` (the swing–twist split of ``E(v)``) inside the
              twist limits interpolated at ``L`` (C.4, eq. C.7).
``universal`` 2 DOF: the twist is fixed at 0 (``v ⟂ a``); ``L`` in the reach cone if one is given.
``hinge``     1 DOF: ``v = θ h`` about the hinge axis ``h`` with θ in [min, max] — the degenerate
              cone whose boundary is an arc of the great circle ⟂ ``h`` (elbow, knee).

A limit can be switched off (``enabled = False``): the joint is then a free ball joint (its
kind's DOF reduction is dropped too, so "off" really means unconstrained).

USD storage (the array attributes of the applied API schema VdReachConeAPI on the UsdSkel
Skeleton prim, see plugInfo/schema.usda; angles in degrees, vectors in each joint's rest frame;
written by :func:`write_joint_limits`, read by :func:`read_joint_limits`):

================================  ==========  ==================================================
attribute                         type        one entry per …
================================  ==========  ==================================================
``vd:reachCone:joints``           token[]     limited joint (a path from ``joints``)
``vd:reachCone:kind``             token[]     limited joint: ``ball`` / ``universal`` / ``hinge``
``vd:reachCone:enabled``          bool[]      limited joint
``vd:reachCone:axis``             double3[]   limited joint: longitudinal axis (ball, universal)
                                              or hinge axis (hinge), unit
``vd:reachCone:hingeRange``       double2[]   limited joint: hinge angle (min, max); (0, 0) else
``vd:reachCone:visiblePoint``     double3[]   limited joint: visible point V (0 vector: no cone)
``vd:reachCone:visibleTwist``     double2[]   limited joint: twist (min, max) at V
``vd:reachCone:pointCounts``      int[]       limited joint: number of boundary points (0 = none)
``vd:reachCone:points``           double3[]   boundary point, concatenated in joint order, CCW
``vd:reachCone:pointTwist``       double2[]   boundary point: twist (min, max)
================================  ==========  ==================================================
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pxr import Sdf, Usd, Vt

from vdusd.authoring.posing import expmap
from vdusd.authoring.posing.targets import resolve_joint
from vdusd.errors import VdError
from vdusd.json_input import load_json
from vdusd.schema.classes import ReachConeAPI

__all__ = [
    "HUMANOID_PRESET",
    "KINDS",
    "JointLimit",
    "LimitsFile",
    "ReachCone",
    "ResolvedLimits",
    "automatic_visible_point",
    "cyclic_order",
    "humanoid_forward",
    "humanoid_limits",
    "humanoid_part",
    "parse_limits",
    "read_joint_limits",
    "read_limits_file",
    "resolve_limits",
    "segment_axes",
    "write_joint_limits",
]

KINDS = ("ball", "universal", "hinge")
_PREFIX = "vd:reachCone:"
#: How far (radians, roughly) a projected boundary point is pulled toward V so that it tests
#: inside despite rounding.
_INSET = 1e-9

Array = NDArray[np.float64]


def _unit(x: ArrayLike) -> Array:
    x = np.asarray(x, dtype=np.float64)
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.where(n > 0, n, 1.0)


def automatic_visible_point(points: ArrayLike) -> Array:
    """The automatic visible point of C.6: the normalised sum of the normalised boundary points."""
    v = _unit(np.sum(_unit(points), axis=0))
    if not np.all(np.isfinite(v)) or np.linalg.norm(v) < 0.5:
        raise VdError("reach cone boundary points sum to zero: no automatic visible point")
    return v


def cyclic_order(points: ArrayLike, visible: ArrayLike) -> NDArray[np.int64]:
    """Permutation putting boundary points in counter-clockwise order seen from outside the
    sphere above the visible point V (C.5): each point is stereographically projected from −V
    onto the plane tangent at V and the points are sorted by their angle about V."""
    p = _unit(points)
    v = _unit(visible)
    denom = 1.0 + p @ v
    if np.any(denom < 1e-12):
        raise VdError("a reach cone boundary point is antipodal to the visible point")
    proj = -v + (p + v) * (2.0 / denom)[:, None]  # on the plane x·V = 1
    e1 = expmap.cross(v, [1.0, 0.0, 0.0] if abs(v[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 = _unit(e1)
    e2 = expmap.cross(v, e1)
    ang = np.arctan2((proj - v) @ e2, (proj - v) @ e1)
    return np.argsort(ang, kind="stable")


@dataclass(frozen=True, eq=False)
class ReachCone:
    """A reach cone polygon: unit boundary points ``P_i`` (n, 3) in CCW order seen from outside
    above the unit visible point ``V``, with twist limits (radians) at each boundary point and
    at V. Slice planes ``S_i = V × P_i`` and boundary planes ``B_i = P_i × P_{i+1}`` (eq. C.3) are
    precomputed. Build with :meth:`create`, which checks eq. C.2."""

    points: Array
    visible: Array
    twist_min: Array
    twist_max: Array
    visible_twist: tuple[float, float]
    slice_normals: Array = field(repr=False)
    boundary_normals: Array = field(repr=False)
    det: Array = field(repr=False)  # V × P_i · P_{i+1} > 0, eq. C.2
    slice_next: Array = field(repr=False)  # S_{i+1}, rolled once
    unit_boundary: Array = field(repr=False)  # B_i / |B_i|
    convex: NDArray[np.bool_] = field(repr=False)  # P_{i-1} × P_i · P_{i+1} > 0

    @classmethod
    def create(
        cls,
        points: ArrayLike,
        visible: ArrayLike | None = None,
        *,
        twist_min: ArrayLike | float = -math.pi,
        twist_max: ArrayLike | float = math.pi,
        visible_twist: tuple[float, float] | None = None,
        reorder: bool = True,
    ) -> ReachCone:
        """A cone from ≥ 3 boundary directions (any length; normalised), an optional visible
        point (default: C.6's automatic one), per-point twist limits in radians (scalars
        broadcast) and the twist limits at V (default: the mean of the points' limits).

        With ``reorder`` the points are put in cyclic order automatically (C.5), permuting the
        twist limits with them. Raises VdError when V does not see every edge (eq. C.2)."""
        p = _unit(np.atleast_2d(np.asarray(points, dtype=np.float64)))
        n = p.shape[0]
        if p.ndim != 2 or p.shape[1] != 3 or n < 3 or not np.all(np.isfinite(p)):
            raise VdError(f"a reach cone needs at least 3 finite 3D boundary points, got "
                          f"shape {np.asarray(points).shape}")
        tmin = np.broadcast_to(np.asarray(twist_min, dtype=np.float64), (n,)).copy()
        tmax = np.broadcast_to(np.asarray(twist_max, dtype=np.float64), (n,)).copy()
        v = automatic_visible_point(p) if visible is None else _unit(visible)
        if reorder:
            order = cyclic_order(p, v)
            p, tmin, tmax = p[order], tmin[order], tmax[order]
        if visible_twist is None:
            visible_twist = (float(np.mean(tmin)), float(np.mean(tmax)))
        if np.any(tmin > tmax) or visible_twist[0] > visible_twist[1]:
            raise VdError("reach cone twist limits need min <= max at every point")
        pn = np.roll(p, -1, axis=0)
        s = expmap.cross(v, p)
        b = expmap.cross(p, pn)
        det = np.einsum("ij,ij->i", s, pn)
        if np.any(det <= 1e-12):
            bad = int(np.argmin(det))
            raise VdError(f"reach cone visible point {np.round(v, 6).tolist()} does not see edge "
                          f"{bad}-{(bad + 1) % n} (eq. C.2: V x P_i . P_i+1 must be > 0)")
        sn = np.roll(s, -1, axis=0)
        bu = _unit(b)
        convex = np.einsum("ij,ij->i", expmap.cross(np.roll(p, 1, axis=0), p), pn) > 0
        for arr in (p, v, tmin, tmax, s, b, det, sn, bu, convex):
            arr.setflags(write=False)
        return cls(p, v, tmin, tmax, (float(visible_twist[0]), float(visible_twist[1])),
                   s, b, det, sn, bu, convex)

    @classmethod
    def circular(cls, axis: ArrayLike, half_angle: float, n: int = 12, *,
                 twist: tuple[float, float] = (-math.pi, math.pi)) -> ReachCone:
        """A regular n-gon cone of angular radius ``half_angle`` (radians, < π) about ``axis``,
        with constant twist limits (radians)."""
        return cls.elliptical(axis, half_angle, half_angle, n, twist=twist)

    @classmethod
    def elliptical(cls, axis: ArrayLike, half_angle_u: float, half_angle_v: float,
                   n: int = 12, *, up: ArrayLike | None = None,
                   twist: tuple[float, float] = (-math.pi, math.pi)) -> ReachCone:
        """An elliptical cone about ``axis`` (C.6's wrist approximation): angular radii
        ``half_angle_u`` toward ``up`` (default: any direction ⟂ axis) and ``half_angle_v``
        toward ``axis × up``, sampled at n boundary points; constant twist limits."""
        a = _unit(axis)
        if up is None:
            up = expmap.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        u = _unit(np.asarray(up, dtype=np.float64) - np.dot(up, a) * a)
        w = expmap.cross(a, u)
        phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        # the boundary direction at polar angle phi, angular distance r(phi) from the axis
        r = half_angle_u * half_angle_v / np.hypot(half_angle_v * np.cos(phi),
                                                   half_angle_u * np.sin(phi))
        dirs = (np.cos(r)[:, None] * a
                + np.sin(r)[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * w))
        return cls.create(dirs, a, twist_min=twist[0], twist_max=twist[1],
                          visible_twist=twist)

    @property
    def n(self) -> int:
        """Number of boundary points."""
        return int(self.points.shape[0])

    def locate(self, L: ArrayLike) -> tuple[NDArray[np.int64], Array, Array, Array]:
        """Algorithm C.1 step 2 for directions ``L`` (m, 3) (or (3,)): the slice index i with
        ``p_i = S_i·L ≥ 0`` and ``p_{i+1} = S_{i+1}·L < 0``, and p_i, p_{i+1}, ``v_i = B_i·L``.

        Directions on V's axis (every p_i = 0) get i = 0."""
        L = np.asarray(L, dtype=np.float64)
        flat = np.atleast_2d(L)
        p = flat @ self.slice_normals.T  # (m, n)
        pn = flat @ self.slice_next.T
        scale = np.linalg.norm(flat, axis=1, keepdims=True) * 1e-14
        mask = (p >= -scale) & (pn < scale)
        # resolve ties from rounding: prefer the wedge whose triangle contains L
        i = np.argmax(mask, axis=1)
        rows = np.arange(flat.shape[0])
        pi = p[rows, i]
        pi1 = pn[rows, i]
        vi = np.einsum("ij,ij->i", flat, self.boundary_normals[i])
        if L.ndim == 1:
            return i[:1], pi[:1], pi1[:1], vi[:1]
        return i, pi, pi1, vi

    def contains(self, L: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_]:
        """Algorithm C.1: whether each direction ``L`` (m, 3) lies in the cone (inside or on the
        boundary, ``B_i·L̂ ≥ −tol``). Directions need not be unit."""
        L = np.asarray(L, dtype=np.float64)
        _, _, _, vi = self.locate(L)
        norm = np.linalg.norm(np.atleast_2d(L), axis=1)
        inside = vi >= -tol * norm
        return inside[0] if L.ndim == 1 else inside

    def _inset(self, X: Array) -> Array:
        return _unit(_unit(X) + _INSET * self.visible)

    def exit_point(self, L0: ArrayLike, L: ArrayLike) -> Array:
        """C.3: where the straight path ``L0 + t (L − L0)``, t ∈ [0, 1], from an inside
        direction ``L0`` to an outside one ``L`` first crosses a boundary plane ``B_i`` between
        slice planes ``S_i`` and ``S_{i+1}`` (eq. C.4–C.5), as a unit direction pulled a hair
        inside. Falls back to :meth:`closest_boundary_point` where the path finds no crossing
        (e.g. ``L0`` itself outside). Shapes (m, 3) or (3,)."""
        L0 = np.asarray(L0, dtype=np.float64)
        L1 = np.asarray(L, dtype=np.float64)
        one = L1.ndim == 1
        a = np.atleast_2d(L0)
        b = np.atleast_2d(L1)
        d = b - a
        num = -(a @ self.boundary_normals.T)  # (m, n)
        den = d @ self.boundary_normals.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(np.abs(den) > 1e-300, num / den, np.inf)
        X = a[:, None, :] + t[..., None] * d[:, None, :]  # (m, n, 3)
        sn = self.slice_next
        pi = np.einsum("mnk,nk->mn", X, self.slice_normals)
        pi1 = np.einsum("mnk,nk->mn", X, sn)
        tiny = 1e-12 * np.linalg.norm(X, axis=-1)
        ok = (t >= 0) & (t <= 1) & (pi >= -tiny) & (pi1 <= tiny) & np.isfinite(t)
        tt = np.where(ok, t, np.inf)
        first = np.argmin(tt, axis=1)
        found = np.isfinite(tt[np.arange(a.shape[0]), first])
        pts = X[np.arange(a.shape[0]), first]
        out = np.empty_like(b)
        if np.any(found):
            out[found] = self._inset(pts[found])
        if np.any(~found):
            out[~found] = self.closest_boundary_point(b[~found])
        return out[0] if one else out

    def closest_boundary_point(self, L: ArrayLike) -> Array:
        """The point of the polygon's boundary (great-circle edges) nearest each direction ``L``
        (m, 3) on the sphere, as a unit direction pulled a hair inside."""
        L = np.asarray(L, dtype=np.float64)
        one = L.ndim == 1
        u = _unit(np.atleast_2d(L))
        bn = self.unit_boundary
        # foot of u on each edge's great circle
        foot = u[:, None, :] - (u @ bn.T)[..., None] * bn[None, :, :]
        foot = _unit(foot)
        p = self.points
        pn = np.roll(p, -1, axis=0)
        # on the arc P_i -> P_i+1 iff it is a nonnegative combination of the two
        on_arc = ((np.einsum("mnk,nk->mn", expmap.cross(p[None], foot), bn) >= 0)
                  & (np.einsum("mnk,nk->mn", expmap.cross(foot, pn[None]), bn) >= 0))
        cand_edge = np.where(on_arc[..., None], foot, p[None, :, :])
        cands = np.concatenate([cand_edge, np.broadcast_to(p, (u.shape[0], *p.shape))], axis=1)
        best = np.argmax(np.einsum("mck,mk->mc", cands, u), axis=1)
        out = self._inset(cands[np.arange(u.shape[0]), best])
        return out[0] if one else out

    def clamp(self, L: ArrayLike, L0: ArrayLike | None = None, *,
              slide: float = 1e-6) -> Array:
        """Directions ``L`` (m, 3) moved into the cone: unchanged (normalised) when inside, else
        the C.3 exit point of the straight path from the previous valid direction ``L0``.

        When there is no ``L0``, or the exit point is within ``slide`` radians of ``L0`` (``L0``
        already on the boundary and the path leaving at once, where C.3 would freeze the
        segment), the closest boundary point of ``L`` is used instead, so the segment slides
        along the boundary (a projected step)."""
        L = np.asarray(L, dtype=np.float64)
        one = L.ndim == 1
        b = _unit(np.atleast_2d(L))
        inside = np.atleast_1d(self.contains(b))
        out = b.copy()
        if not np.all(inside):
            out_idx = ~inside
            if L0 is None:
                out[out_idx] = self.closest_boundary_point(b[out_idx])
            else:
                a = _unit(np.atleast_2d(np.asarray(L0, dtype=np.float64)))
                a = np.broadcast_to(a, b.shape)[out_idx]
                ex = self.exit_point(a, b[out_idx])
                stuck = np.linalg.norm(ex - a, axis=1) < slide
                if np.any(stuck):
                    ex[stuck] = self.closest_boundary_point(b[out_idx][stuck])
                out[out_idx] = ex
        return out[0] if one else out

    def locate_one(self, L: Array) -> tuple[int, float, float, float]:
        """:meth:`locate` for a single direction (3,), returning Python scalars (fast path)."""
        p = self.slice_normals @ L
        pn = self.slice_next @ L
        scale = 1e-14 * math.sqrt(float(L @ L))
        mask = (p >= -scale) & (pn < scale)
        i = int(np.argmax(mask))
        return i, float(p[i]), float(pn[i]), float(self.boundary_normals[i] @ L)

    def inside_and_twist(self, L: ArrayLike, tol: float = 0.0) -> tuple[bool, float, float]:
        """For one direction ``L`` (3,): (inside the cone, twist min, twist max at L) with a
        single slice search — :meth:`contains` and :meth:`twist_limits` together."""
        L = np.asarray(L, dtype=np.float64)
        i, pi, pi1, vi = self.locate_one(L)
        inside = vi >= -tol * math.sqrt(float(L @ L))
        w_next, w_this, w_v = max(pi, 0.0), max(-pi1, 0.0), max(vi, 0.0)
        tot = w_next + w_this + w_v
        if tot <= 0:
            w_next = w_this = 0.0
            w_v = tot = 1.0
        j = (i + 1) % self.n
        vmin, vmax = self.visible_twist
        lo = (w_this * self.twist_min[i] + w_next * self.twist_min[j] + w_v * vmin) / tot
        hi = (w_this * self.twist_max[i] + w_next * self.twist_max[j] + w_v * vmax) / tot
        return bool(inside), float(lo), float(hi)

    def _twist_from(self, i, pi, pi1, vi) -> tuple[Array, Array]:
        w_next = np.maximum(pi, 0.0)
        w_this = np.maximum(-pi1, 0.0)
        w_v = np.maximum(vi, 0.0)
        s = w_next + w_this + w_v
        zero = s <= 0
        s = np.where(zero, 1.0, s)
        w_v = np.where(zero, 1.0, w_v)
        inext = (i + 1) % self.n
        vmin, vmax = self.visible_twist
        lo = (w_this * self.twist_min[i] + w_next * self.twist_min[inext] + w_v * vmin) / s
        hi = (w_this * self.twist_max[i] + w_next * self.twist_max[inext] + w_v * vmax) / s
        return lo, hi

    def twist_limits(self, L: ArrayLike) -> tuple[Array, Array]:
        """Twist limits (min, max), radians, interpolated at directions ``L`` (m, 3) inside the
        cone (C.4, eq. C.7): the weights of V, P_i and P_{i+1} are ``L``'s barycentric
        coordinates in the spherical triangle (V, P_i, P_{i+1}), proportional to
        ``B_i·L``, ``−S_{i+1}·L`` and ``S_i·L``. (The book's eq. C.7 pairs ``p_i`` with ``P_i``;
        ``p_i = S_i·L`` vanishes on the V–P_i side, so it is the weight of ``P_{i+1}``.)
        Directions outside are evaluated at the clamped weights (≥ 0)."""
        L = np.asarray(L, dtype=np.float64)
        lo, hi = self._twist_from(*self.locate(L))
        if L.ndim == 1:
            return lo[0], hi[0]
        return lo, hi


@dataclass(frozen=True, eq=False)
class JointLimit:
    """The limit of one joint, in the joint's rest frame (see the module docstring).

    kind:        ``ball``, ``universal`` or ``hinge``.
    axis:        unit longitudinal segment axis ``a`` (ball, universal) or hinge axis ``h``.
    cone:        the reach cone (ball, universal), or None for no swing limit.
    hinge_range: (min, max) hinge angle in radians (hinge only).
    enabled:     False switches the limit off: the joint is then a free 3-DOF joint.
    """

    kind: str
    axis: Array
    cone: ReachCone | None = None
    hinge_range: tuple[float, float] = (-math.pi, math.pi)
    enabled: bool = True

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise VdError(f"joint limit kind {self.kind!r} is not one of {', '.join(KINDS)}")
        a = np.asarray(self.axis, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
            raise VdError(f"joint limit axis {a.tolist()} is not a finite nonzero 3-vector")
        object.__setattr__(self, "axis", a / np.linalg.norm(a))
        lo, hi = (float(x) for x in self.hinge_range)
        if self.kind == "hinge" and not (-math.pi <= lo <= hi <= math.pi):
            raise VdError(f"hinge range ({math.degrees(lo):g}, {math.degrees(hi):g}) degrees "
                          "must satisfy -180 <= min <= max <= 180")
        object.__setattr__(self, "hinge_range", (lo, hi))

    @classmethod
    def ball(cls, axis: ArrayLike, cone: ReachCone | None, *, enabled: bool = True) -> JointLimit:
        """A 3-DOF joint with a reach cone and twist limits (the cone's)."""
        return cls("ball", np.asarray(axis, dtype=np.float64), cone, enabled=enabled)

    @classmethod
    def universal(cls, axis: ArrayLike, cone: ReachCone | None = None, *,
                  enabled: bool = True) -> JointLimit:
        """A 2-DOF joint (no twist about ``axis``), optionally with a reach cone."""
        return cls("universal", np.asarray(axis, dtype=np.float64), cone, enabled=enabled)

    @classmethod
    def hinge(cls, axis: ArrayLike, lo: float, hi: float, *, enabled: bool = True) -> JointLimit:
        """A 1-DOF joint rotating ``lo``..``hi`` radians about ``axis``."""
        return cls("hinge", np.asarray(axis, dtype=np.float64), None, (lo, hi), enabled=enabled)

    @property
    def dof_basis(self) -> Array:
        """(3, k) orthonormal basis of the joint's exponential-map subspace: I (ball or
        disabled), two vectors ⟂ ``axis`` (universal: ``v ⟂ a`` is a pure swing), ``axis``
        (hinge)."""
        if not self.enabled or self.kind == "ball":
            return np.eye(3)
        if self.kind == "hinge":
            return self.axis[:, None].copy()
        a = self.axis
        e1 = _unit(expmap.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0]))
        return np.stack([e1, expmap.cross(a, e1)], axis=1)

    def _state(self, v: Array) -> tuple[Array, Array, float]:
        """(quaternion, segment axis L = E(v) a, twist about a) of one exponential map, in
        scalar arithmetic (the hot path of every IK step)."""
        x, y, z = float(v[0]), float(v[1]), float(v[2])
        theta = math.sqrt(x * x + y * y + z * z)
        sh = 0.5 - theta * theta / 48.0 if theta <= expmap.SMALL_ANGLE else (
            math.sin(0.5 * theta) / theta)
        qx, qy, qz, qw = sh * x, sh * y, sh * z, math.cos(0.5 * theta)
        ax, ay, az = float(self.axis[0]), float(self.axis[1]), float(self.axis[2])
        # L = a + 2w (u × a) + 2 u × (u × a)
        tx, ty, tz = 2 * (qy * az - qz * ay), 2 * (qz * ax - qx * az), 2 * (qx * ay - qy * ax)
        L = np.array([ax + qw * tx + (qy * tz - qz * ty), ay + qw * ty + (qz * tx - qx * tz),
                      az + qw * tz + (qx * ty - qy * tx)])
        sign = -1.0 if qw < 0 else 1.0
        proj, w = sign * (qx * ax + qy * ay + qz * az), sign * qw
        twist = 0.0 if math.hypot(proj, w) < 1e-12 else 2.0 * math.atan2(proj, w)
        if twist > math.pi:
            twist -= 2 * math.pi
        return np.array([qx, qy, qz, qw]), L, twist

    def enforce(self, v: ArrayLike, v_prev: ArrayLike | None = None) -> Array:
        """The exponential map ``v`` (radians, rest frame) moved into the limit: for a hinge the
        angle about h is clamped; otherwise the swing direction ``L = E(v) a`` is clamped to the
        cone (C.3, along the path from ``E(v_prev) a`` when given) and the twist clamped to the
        limits interpolated at ``L`` (C.4); a universal joint's twist is 0. Unchanged when the
        limit is off or already satisfied."""
        v = np.asarray(v, dtype=np.float64)
        if not self.enabled:
            return v.copy()
        if self.kind == "hinge":
            theta = float(v @ self.axis)
            theta = (theta + math.pi) % (2 * math.pi) - math.pi if abs(theta) > math.pi else theta
            lo, hi = self.hinge_range
            return self.axis * min(max(theta, lo), hi)
        _, L, twist = self._state(v)
        changed = False
        lo = hi = 0.0
        if self.cone is not None:
            inside, lo, hi = self.cone.inside_and_twist(L)
            if not inside:
                L0 = None
                if v_prev is not None:
                    L0 = expmap.quat_rotate(expmap.expmap_to_quat(v_prev), self.axis)
                    if not self.cone.contains(L0):
                        L0 = None
                L = self.cone.clamp(L, L0)
                _, lo, hi = self.cone.inside_and_twist(L)
                changed = True
        if self.kind == "universal":
            changed = changed or abs(float(twist)) > 0.0
            twist = 0.0
        elif self.cone is not None:
            clipped = min(max(float(twist), float(lo)), float(hi))
            changed = changed or clipped != float(twist)
            twist = clipped
        if not changed:
            return v.copy()
        out = expmap.quat_to_expmap(expmap.from_swing_twist(L, twist, self.axis))
        if self.kind == "universal":  # remove rounding along a
            out = out - (out @ self.axis) * self.axis
        return out

    def constraints(self, v: ArrayLike, tol: float = 1e-3) -> list[tuple[Array, float]]:
        """The limit constraints ``g(v) ≤ 0`` within ``tol`` of being active at ``v``, each as
        (outward normal ``∂g/∂v`` (3,) in exponential-map space, gap ``−g(v) ≥ 0``), for a
        solver that linearises them (``n·Δv ≤ gap``): the hinge bounds (``g = θ − max`` or
        ``min − θ``), the reach cone edge of L's slice (``g = −B̂_i·L``, with ``∂L/∂v`` from
        eq. B.6–B.8) together with up to two further edges on each side across convex
        vertices, and the twist bounds (``g = τ − max`` or ``min − τ``, limits interpolated at
        L)."""
        v = np.asarray(v, dtype=np.float64)
        if not self.enabled:
            return []
        if self.kind == "hinge":
            theta = float(v @ self.axis)
            lo, hi = self.hinge_range
            out_h = []
            if hi - theta <= tol:
                out_h.append((self.axis.copy(), max(hi - theta, 0.0)))
            if theta - lo <= tol:
                out_h.append((-self.axis, max(theta - lo, 0.0)))
            return out_h
        out: list[tuple[Array, float]] = []
        q, L, tw = self._state(v)
        if self.cone is not None:
            cone = self.cone
            bn = cone.unit_boundary
            i = cone.locate_one(L)[0]
            n = cone.n
            near = []
            if float(bn[i] @ L) <= tol:
                near.append(i)
                # the next edges on either side across convex vertices, so that a step sliding
                # along edge i stops at its vertex instead of cutting the corner (at a reflex
                # vertex the next edge's plane passes through the inside: not a constraint)
                for step in (-1, 1):
                    j = i
                    for _ in range(2):
                        vertex = j if step < 0 else (j + 1) % n
                        if not cone.convex[vertex]:
                            break
                        j = (j + step) % n
                        near.append(j)
            if near:
                dL = np.einsum("ijn,j->in", expmap.dmatrix_dexpmap(v), self.axis)  # ∂L/∂v
                out += [(-(bn[j] @ dL), max(float(bn[j] @ L), 0.0))
                        for j in dict.fromkeys(near)]
        if self.kind == "ball" and self.cone is not None:
            _, lo, hi = self.cone.inside_and_twist(L)
            qq = q if q[3] >= 0 else -q
            s_, w_ = float(qq[:3] @ self.axis), float(qq[3])
            den = s_ * s_ + w_ * w_
            if den > 1e-24 and (hi - tw <= tol or tw - lo <= tol):
                dtau_dq = np.concatenate([2 * w_ / den * self.axis, [-2 * s_ / den]])
                if q[3] < 0:
                    dtau_dq = -dtau_dq
                grad = dtau_dq @ expmap.dquat_dexpmap(v)
                if hi - tw <= tol:
                    out.append((grad, max(hi - tw, 0.0)))
                if tw - lo <= tol:
                    out.append((-grad, max(tw - lo, 0.0)))
        return out

    def active_normals(self, v: ArrayLike, tol: float = 1e-7) -> list[Array]:
        """Outward normals (exponential-map space) of the constraints active at ``v`` within
        ``tol`` (see :meth:`constraints`). A solver keeps its step tangent to these."""
        return [nrm for nrm, _ in self.constraints(v, tol)]

    def violation(self, v: ArrayLike, tol: float = 1e-7) -> str | None:
        """None when ``v`` satisfies the limit (within ``tol`` radians), else a short reason."""
        v = np.asarray(v, dtype=np.float64)
        if not self.enabled:
            return None
        if self.kind == "hinge":
            off = np.linalg.norm(v - (v @ self.axis) * self.axis)
            theta = float(v @ self.axis)
            lo, hi = self.hinge_range
            if off > tol:
                return f"rotation {off:.3g} rad off the hinge axis"
            if not (lo - tol <= theta <= hi + tol):
                return f"hinge angle {theta:.6g} outside [{lo:.6g}, {hi:.6g}]"
            return None
        _, L, twist = self._state(v)
        if self.cone is not None and not self.cone.contains(L, tol=tol):
            return "segment axis outside the reach cone"
        if self.kind == "universal":
            if abs(float(twist)) > tol:
                return f"universal joint twisted by {float(twist):.3g} rad"
            return None
        if self.cone is not None:
            lo, hi = self.cone.twist_limits(L)
            if not (float(lo) - tol <= float(twist) <= float(hi) + tol):
                return f"twist {float(twist):.6g} outside [{float(lo):.6g}, {float(hi):.6g}]"
        return None


def segment_axes(parents: ArrayLike, rest_local: ArrayLike) -> Array:
    """Default longitudinal segment axis of every joint, unit, in the joint's rest frame:
    the direction to its first child (the child's rest translation, ``rest_local[c][3, :3]``
    of USD row-vector transforms); for a leaf, the direction of its own bone from its parent
    expressed in its frame; +Y for an isolated root."""
    parents = np.asarray(parents, dtype=np.int64)
    M = np.asarray(rest_local, dtype=np.float64)
    J = parents.shape[0]
    axes = np.tile([0.0, 1.0, 0.0], (J, 1))
    have = np.zeros(J, dtype=bool)
    for c in range(J):  # first child wins
        p = parents[c]
        if p >= 0 and not have[p]:
            t = M[c, 3, :3]
            if np.linalg.norm(t) > 1e-12:
                axes[p] = t / np.linalg.norm(t)
                have[p] = True
    for j in range(J):
        if not have[j] and parents[j] >= 0:
            t = M[j, 3, :3] @ M[j, :3, :3].T  # parent-frame direction into the joint's frame
            if np.linalg.norm(t) > 1e-12:
                axes[j] = t / np.linalg.norm(t)
    return axes


# ----------------------------------------------------------------------------------- USD I/O

def _deg2(pairs: Array) -> Vt.Vec2dArray:
    return Vt.Vec2dArray.FromNumpy(np.degrees(np.asarray(pairs, dtype=np.float64)).reshape(-1, 2))


def write_joint_limits(skeleton_prim: Usd.Prim, limits: Mapping[str, JointLimit]) -> None:
    """Author ``limits`` (joint path → JointLimit) as the ``vd:reachCone:*`` array attributes on
    the Skeleton prim, in the stage's current edit target (replacing earlier values). Joint
    paths must be in the skeleton's ``joints``; they are written in ``joints`` order."""
    joints = _skeleton_joints(skeleton_prim)
    file = skeleton_prim.GetStage().GetRootLayer().identifier
    for name in limits:
        if name not in joints:
            raise VdError(f"joint limit for {name!r}, which is not in the skeleton's joints",
                          file=file, prim=str(skeleton_prim.GetPath()))
    names = [j for j in joints if j in limits]
    items = [limits[j] for j in names]
    counts, points, ptwist, vis, vtwist, hinge = [], [], [], [], [], []
    for lim in items:
        cone = lim.cone
        if cone is None:
            counts.append(0)
            vis.append(np.zeros(3))
            vtwist.append((0.0, 0.0))
        else:
            counts.append(cone.n)
            points.append(cone.points)
            ptwist.append(np.stack([cone.twist_min, cone.twist_max], axis=1))
            vis.append(cone.visible)
            vtwist.append(cone.visible_twist)
        hinge.append(lim.hinge_range if lim.kind == "hinge" else (0.0, 0.0))
    pts = np.concatenate(points) if points else np.zeros((0, 3))
    ptw = np.concatenate(ptwist) if ptwist else np.zeros((0, 2))
    T = Sdf.ValueTypeNames
    values = [
        ("joints", T.TokenArray, Vt.TokenArray(names)),
        ("kind", T.TokenArray, Vt.TokenArray([lim.kind for lim in items])),
        ("enabled", T.BoolArray, Vt.BoolArray([bool(lim.enabled) for lim in items])),
        ("axis", T.Double3Array,
         Vt.Vec3dArray.FromNumpy(np.array([lim.axis for lim in items]).reshape(-1, 3))),
        ("hingeRange", T.Double2Array, _deg2(np.array(hinge))),
        ("visiblePoint", T.Double3Array, Vt.Vec3dArray.FromNumpy(np.array(vis).reshape(-1, 3))),
        ("visibleTwist", T.Double2Array, _deg2(np.array(vtwist))),
        ("pointCounts", T.IntArray, Vt.IntArray([int(c) for c in counts])),
        ("points", T.Double3Array, Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(pts))),
        ("pointTwist", T.Double2Array, _deg2(ptw)),
    ]
    ReachConeAPI.Apply(skeleton_prim)  # declares the vd:reachCone:* attributes
    with Sdf.ChangeBlock():
        for short, typ, val in values:
            attr = skeleton_prim.CreateAttribute(_PREFIX + short, typ, custom=False,
                                                 variability=Sdf.VariabilityUniform)
            attr.Set(val)


def _skeleton_joints(prim: Usd.Prim) -> list[str]:
    attr = prim.GetAttribute("joints") if prim else None
    value = attr.Get() if attr else None
    if value is None:
        file = prim.GetStage().GetRootLayer().identifier if prim else None
        raise VdError("expected a UsdSkel Skeleton with authored joints", file=file,
                      prim=str(prim.GetPath()) if prim else None)
    return [str(j) for j in value]


def read_joint_limits(skeleton_prim: Usd.Prim) -> dict[str, JointLimit]:
    """Read the ``vd:reachCone:*`` attributes of a Skeleton prim into joint path → JointLimit
    (empty when none are authored). Raises VdError naming the attribute on inconsistent data."""
    file = skeleton_prim.GetStage().GetRootLayer().identifier
    where = str(skeleton_prim.GetPath())
    joints_attr = skeleton_prim.GetAttribute(_PREFIX + "joints")
    if not (joints_attr and joints_attr.HasAuthoredValue()):  # VdReachConeAPI has no fallbacks
        return {}
    joints = set(_skeleton_joints(skeleton_prim))

    def get(short: str, width: int | None) -> np.ndarray:
        attr = skeleton_prim.GetAttribute(_PREFIX + short)
        val = attr.Get() if attr else None
        if val is None:
            raise VdError(f"{_PREFIX}{short} is missing", file=file, prim=where)
        if width is None:
            return np.array(list(val))
        arr = np.asarray(val, dtype=np.float64)
        return arr.reshape(-1, width) if width > 1 else arr.reshape(-1)

    names = [str(x) for x in get("joints", None)]
    m = len(names)
    kinds = [str(x) for x in get("kind", None)]
    enabled = [bool(x) for x in get("enabled", None)]
    axes = get("axis", 3)
    hinge = np.radians(get("hingeRange", 2))
    vis = get("visiblePoint", 3)
    vtw = np.radians(get("visibleTwist", 2))
    counts = get("pointCounts", 1).astype(np.int64)
    pts = get("points", 3)
    ptw = np.radians(get("pointTwist", 2))
    for short, arr in (("kind", kinds), ("enabled", enabled), ("axis", axes),
                       ("hingeRange", hinge), ("visiblePoint", vis), ("visibleTwist", vtw),
                       ("pointCounts", counts)):
        if len(arr) != m:
            raise VdError(f"{_PREFIX}{short} has {len(arr)} entries, expected {m} (one per "
                          f"{_PREFIX}joints entry)", file=file, prim=where)
    if np.any(counts < 0) or counts.sum() != len(pts) or len(ptw) != len(pts):
        raise VdError(f"{_PREFIX}pointCounts sum to {int(counts.sum())} but {_PREFIX}points has "
                      f"{len(pts)} and {_PREFIX}pointTwist {len(ptw)} entries",
                      file=file, prim=where)
    out: dict[str, JointLimit] = {}
    start = 0
    for k, name in enumerate(names):
        if name not in joints:
            raise VdError(f"{_PREFIX}joints names {name!r}, which is not in joints",
                          file=file, prim=where)
        c = int(counts[k])
        try:
            cone = None
            if c:
                sl = slice(start, start + c)
                cone = ReachCone.create(pts[sl], vis[k], twist_min=ptw[sl, 0],
                                        twist_max=ptw[sl, 1],
                                        visible_twist=(float(vtw[k, 0]), float(vtw[k, 1])),
                                        reorder=False)
            out[name] = JointLimit(kinds[k], axes[k], cone,
                                   (float(hinge[k, 0]), float(hinge[k, 1])), enabled[k])
        except VdError as exc:
            raise VdError(f"joint limit of {name!r}: {exc}", file=file, prim=where) from None
        start += c
    return out


def limits_summary(limits: Mapping[str, JointLimit]) -> list[str]:
    """One human-readable line per limit (kind, on/off, cone size)."""
    lines = []
    for name, lim in limits.items():
        extra = f"{lim.cone.n} boundary points" if lim.cone is not None else "no cone"
        if lim.kind == "hinge":
            lo, hi = lim.hinge_range
            extra = f"{math.degrees(lo):.1f}..{math.degrees(hi):.1f} deg"
        lines.append(f"{name}: {lim.kind} ({'on' if lim.enabled else 'off'}), {extra}")
    return lines



# ------------------------------------------------------------------------ default humanoid limits

#: Body part of a normalised joint name (see :func:`humanoid_part`). Limb parts need a side.
_PARTS: dict[str, str] = {
    **dict.fromkeys(("upperarm", "uparm", "arm"), "upper_arm"),
    **dict.fromkeys(("lowerarm", "forearm", "elbow", "lowerarmroll"), "lower_arm"),
    **dict.fromkeys(("hand", "wrist"), "hand"),
    **dict.fromkeys(("clavicle", "collar", "collarbone", "shoulder"), "clavicle"),
    **dict.fromkeys(("upperleg", "upleg", "thigh", "hip"), "upper_leg"),
    **dict.fromkeys(("lowerleg", "leg", "shin", "knee", "calf"), "lower_leg"),
    **dict.fromkeys(("foot", "ankle"), "foot"),
    **dict.fromkeys(("toe", "toes", "toebase"), "toe"),
    **dict.fromkeys(("spine", "chest", "upperchest", "torso"), "spine"),
    "neck": "neck",
    "head": "head",
}
_CENTRAL = ("spine", "neck", "head")
_SIDES = {"left": "L", "l": "L", "right": "R", "r": "R"}
#: Leading name tokens of rig conventions that say nothing about the body part.
_RIG_PREFIXES = ("b", "def", "org", "mch", "bip", "jnt", "j", "bn", "mixamorig")
_TOKEN = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")


def humanoid_part(joint: str) -> tuple[str, str | None] | None:
    """(body part, side ``"L"``/``"R"``/None) of a joint named after a usual convention, or
    None when the name is not recognised. Only the last path component counts, after its
    namespace (``mixamorig:LeftArm`` → ``LeftArm``). It is split into words (camelCase, ``_``,
    ``.``, ``-``, spaces, digits); a side word (``Left``/``Right``/``L``/``R``, anywhere), a
    leading rig prefix (``B``, ``DEF``, ``ORG``, ``MCH``, ``Bip01``, ``mixamorig`` as USD
    exporters write ``mixamorig_LeftArm``, ...) and numbers are dropped and the rest, joined
    in lower case, must be one of the known names exactly, so that ``LeftHandIndex1`` (a
    finger) is not a hand.

    Parts: ``upper_arm`` (UpperArm, upper_arm, Mixamo Arm), ``lower_arm`` (LowerArm, ForeArm,
    forearm, Elbow), ``hand`` (Hand, Wrist), ``clavicle`` (Clavicle, Collar, and Shoulder as
    Mixamo and rigify use it), ``upper_leg`` (UpperLeg, UpLeg, thigh, B_Hip_*), ``lower_leg``
    (LowerLeg, Mixamo Leg, shin, Knee, Calf), ``foot`` (Foot, Ankle), ``toe`` (Toe, ToeBase),
    and, with no side, ``spine`` (Spine, Spine1, spine.003, Chest, UpperChest), ``neck``,
    ``head``. Limb parts need a side; central parts must have none."""
    leaf = str(joint).rsplit("/", 1)[-1].rsplit(":", 1)[-1]
    words = _TOKEN.findall(leaf)
    if words and words[0].lower() in _RIG_PREFIXES and len(words) > 1:
        words = words[1:]
    side = None
    core = []
    for w in words:
        lw = w.lower()
        if lw in _SIDES:
            if side is not None and side != _SIDES[lw]:
                return None
            side = _SIDES[lw]
        elif not w.isdigit():
            core.append(lw)
    part = _PARTS.get("".join(core))
    if part is None or (part in _CENTRAL) != (side is None):
        return None
    return part, side


def _rest_world_linear(parents: Array, M: Array) -> Array:
    """(J, 3, 3) skeleton-space linear parts of the rest frames (row-vector products)."""
    world = M[:, :3, :3].copy()
    for j in range(len(parents)):
        if parents[j] >= 0:
            world[j] = M[j, :3, :3] @ world[parents[j]]
    return world


def _rest_world_positions(parents: Array, M: Array) -> Array:
    W = M.copy()
    for j in range(len(parents)):
        if parents[j] >= 0:
            W[j] = M[j] @ W[parents[j]]
    return W[:, 3, :3]


def humanoid_forward(parents: ArrayLike, rest_local: ArrayLike, joints: Sequence[str],
                     up: ArrayLike = (0.0, 1.0, 0.0)) -> Array:
    """The direction (skeleton space, unit, ⟂ ``up``) a humanoid faces in its rest pose:
    ``left × up``, where ``left`` is the mean of (left joint − right joint) over the joint
    pairs :func:`humanoid_part` recognises on both sides, projected ⟂ ``up``. Without such
    pairs: +Z for a Y-up skeleton, −Y otherwise (Blender's front view)."""
    parents = np.asarray(parents, dtype=np.int64)
    M = np.asarray(rest_local, dtype=np.float64)
    u = _unit(up)
    pos = _rest_world_positions(parents, M)
    by: dict[tuple[str, str], list[int]] = {}
    for j, name in enumerate(joints):
        hit = humanoid_part(name)
        if hit is not None and hit[1] is not None:
            by.setdefault((hit[0], hit[1]), []).append(j)
    diffs = [pos[by[(part, "L")]].mean(axis=0) - pos[by[(part, "R")]].mean(axis=0)
             for part, side in by if side == "L" and (part, "R") in by]
    if diffs:
        left = np.mean(diffs, axis=0)
        left = left - (left @ u) * u
        if np.linalg.norm(left) > 1e-9:
            return _unit(expmap.cross(_unit(left), u))
    return np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([0.0, -1.0, 0.0])


def humanoid_limits(parents: ArrayLike, rest_local: ArrayLike, joints: Sequence[str],
                    forward: ArrayLike | None = None, *,
                    up: ArrayLike = (0.0, 1.0, 0.0)) -> dict[str, JointLimit]:
    """Plausible human joint limits (the ``humanoid`` preset) for the joints whose names
    :func:`humanoid_part` recognises, in each joint's rest frame, for a character standing
    along ``up`` (skeleton space) and facing ``forward`` (default: :func:`humanoid_forward`):

    * ``lower_arm``: hinge 0..150° bending the forearm forward;
    * ``lower_leg``: hinge 0..150° bending the shin backward;
    * ``hand``: universal, elliptical cone 70° × 35°; ``foot``: universal, 45° × 25°;
    * ``toe``: hinge −40..60° about the lateral axis;
    * ``upper_arm``: ball, 85° cone about the rest arm, twist ±90°;
    * ``upper_leg``: ball, 80° cone about the rest leg, twist ±45°;
    * ``clavicle``: ball, 20° cone, twist ±10°;
    * ``spine``: ball, 30° cone, twist ±30°; ``neck``: 40°, ±45°; ``head``: 55°, ±60°.

    Roots and unrecognised joints get no limit. The rest pose is always inside every limit."""
    parents = np.asarray(parents, dtype=np.int64)
    M = np.asarray(rest_local, dtype=np.float64)
    axes = segment_axes(parents, M)
    up_world = _unit(up)
    fwd_world = (humanoid_forward(parents, M, joints, up_world) if forward is None
                 else _unit(forward))
    world = _rest_world_linear(parents, M)
    out: dict[str, JointLimit] = {}
    deg = math.radians
    balls = {"upper_arm": (85, 90), "upper_leg": (80, 45), "clavicle": (20, 10),
             "neck": (40, 45), "head": (55, 60), "spine": (30, 30)}
    for j, path in enumerate(joints):
        hit = humanoid_part(path)
        if parents[j] < 0 or hit is None:
            continue
        part = hit[0]
        a = axes[j]
        inv = np.linalg.inv(world[j])
        fwd = _unit(fwd_world @ inv)  # forward in the joint's frame
        if part == "lower_arm":
            out[path] = JointLimit.hinge(_unit(expmap.cross(a, fwd)), 0.0, deg(150))
        elif part == "lower_leg":
            out[path] = JointLimit.hinge(_unit(expmap.cross(a, -fwd)), 0.0, deg(150))
        elif part == "toe":
            upj = _unit(up_world @ inv)
            lateral = _unit(expmap.cross(fwd, upj) if abs(fwd @ upj) < 0.9
                            else expmap.cross(fwd, a))
            out[path] = JointLimit.hinge(lateral, -deg(40), deg(60))
        elif part == "hand":
            out[path] = JointLimit.universal(a, ReachCone.elliptical(
                a, deg(70), deg(35), 12, up=fwd, twist=(0.0, 0.0)))
        elif part == "foot":
            out[path] = JointLimit.universal(a, ReachCone.elliptical(
                a, deg(45), deg(25), 12, up=fwd, twist=(0.0, 0.0)))
        else:
            cone_deg, twist_deg = balls[part]
            cone = ReachCone.circular(a, deg(cone_deg), 12,
                                      twist=(-deg(twist_deg), deg(twist_deg)))
            out[path] = JointLimit.ball(a, cone)
    return out


# ------------------------------------------------------------------------------ LIMITS.json

#: ``--limits`` value naming the built-in preset instead of a file.
HUMANOID_PRESET = "humanoid"


@dataclass(frozen=True)
class LimitsFile:
    """A parsed, shape-checked LIMITS.json (format in docs/posing.md; see
    :func:`read_limits_file`). preset: ``"humanoid"`` or None. frame: ``"joint"`` or
    ``"skeleton"``, the frame of every vector. joints: joint key → entry dict (or None: no
    limit), in file order. file: where it was read from."""

    preset: str | None
    frame: str
    joints: dict[str, dict | None]
    file: str | None = None


@dataclass
class ResolvedLimits:
    """Joint limits ready for the IK and the Skeleton: limits (joint path → JointLimit, in
    the skeleton's joint order), preset (joint path → humanoid part, e.g. ``"upper_arm L"``,
    for the joints the preset mapped), from_file (joint paths the file's ``joints`` set)."""

    limits: dict[str, JointLimit]
    preset: dict[str, str] = field(default_factory=dict)
    from_file: list[str] = field(default_factory=list)


class _Strict:
    """Checks of one JSON document, each error naming the file and the JSON path."""

    def __init__(self, file: str | None) -> None:
        self.file = file

    def fail(self, where: str, message: str) -> VdError:
        return VdError(f"{where}: {message}" if where else message, file=self.file)

    def obj(self, value: object, where: str, allowed: Sequence[str]) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected an object, got {_show(value)}")
        extra = [k for k in value if k not in allowed]
        if extra:
            raise self.fail(where, f"unknown key {extra[0]!r} (expected {', '.join(allowed)})")
        return value

    def number(self, value: object, where: str, lo: float = -math.inf, hi: float = math.inf,
               *, open_lo: bool = False, open_hi: bool = False) -> float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        x = float(value) if ok else math.nan
        if not ok or not math.isfinite(x):
            raise self.fail(where, f"expected a finite number, got {_show(value)}")
        if x < lo or x > hi or (open_lo and x == lo) or (open_hi and x == hi):
            brackets = ("(" if open_lo else "[", ")" if open_hi else "]")
            raise self.fail(where, f"{x:g} is outside {brackets[0]}{lo:g}, {hi:g}{brackets[1]}")
        return x

    def vector(self, value: object, where: str) -> list[float]:
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(where, f"expected [x, y, z], got {_show(value)}")
        v = [self.number(c, f"{where}[{i}]") for i, c in enumerate(value)]
        if math.hypot(*v) < 1e-12:
            raise self.fail(where, "the zero vector has no direction")
        return v

    def range_deg(self, value: object, where: str, lo: float = -180.0,
                  hi: float = 180.0) -> tuple[float, float]:
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(where, f"expected [min, max] in degrees, got {_show(value)}")
        a = self.number(value[0], f"{where}[0]", lo, hi)
        b = self.number(value[1], f"{where}[1]", lo, hi)
        if a > b:
            raise self.fail(where, f"min {a:g} is greater than max {b:g}")
        return a, b


def _show(value: object) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _key(where: str, name: str) -> str:
    return f"{where}[{json.dumps(name)}]"


_ENTRY_KEYS = ("kind", "enabled", "axis", "cone", "twist_deg", "range_deg")
_CONE_KEYS = ("axis", "half_angle_deg", "half_angles_deg", "up", "points", "boundary",
              "visible", "twist_deg")


def _check_entry(s: _Strict, value: object, where: str) -> dict | None:
    """Shape-check one ``joints`` entry (every number finite, every angle in range)."""
    if value is None:
        return None
    e = s.obj(value, where, _ENTRY_KEYS)
    kind = e.get("kind", "ball")
    if kind not in KINDS:
        raise s.fail(f"{where}.kind", f"{_show(kind)} is not one of {', '.join(KINDS)}")
    if "enabled" in e and not isinstance(e["enabled"], bool):
        raise s.fail(f"{where}.enabled", f"expected true or false, got {_show(e['enabled'])}")
    if "axis" in e:
        s.vector(e["axis"], f"{where}.axis")
    if kind == "hinge":
        if "axis" not in e or "range_deg" not in e:
            raise s.fail(where, "a hinge needs 'axis' (the hinge axis) and 'range_deg'")
        for bad in ("cone", "twist_deg"):
            if bad in e:
                raise s.fail(f"{where}.{bad}", "a hinge has no cone or twist limits")
        s.range_deg(e["range_deg"], f"{where}.range_deg")
        return e
    if "range_deg" in e:
        raise s.fail(f"{where}.range_deg", f"only a hinge has a range ({kind} joint)")
    if "twist_deg" in e:
        if kind == "universal":
            raise s.fail(f"{where}.twist_deg", "a universal joint has no twist (it is 0)")
        if "cone" not in e:
            raise s.fail(f"{where}.twist_deg", "twist limits need a cone")
        s.range_deg(e["twist_deg"], f"{where}.twist_deg")
    if "cone" in e:
        w = f"{where}.cone"
        c = s.obj(e["cone"], w, _CONE_KEYS)
        shapes = [k for k in ("half_angle_deg", "half_angles_deg", "boundary") if k in c]
        if len(shapes) != 1:
            raise s.fail(w, "give exactly one of half_angle_deg, half_angles_deg, boundary")
        for k in ("axis", "up", "visible"):
            if k in c:
                s.vector(c[k], f"{w}.{k}")
        if "half_angle_deg" in c:
            s.number(c["half_angle_deg"], f"{w}.half_angle_deg", 0.0, 180.0, open_lo=True,
                     open_hi=True)
        if "half_angles_deg" in c:
            h = c["half_angles_deg"]
            if not isinstance(h, list) or len(h) != 2:
                raise s.fail(f"{w}.half_angles_deg", f"expected [u, v], got {_show(h)}")
            for i, x in enumerate(h):
                s.number(x, f"{w}.half_angles_deg[{i}]", 0.0, 180.0, open_lo=True, open_hi=True)
        if "points" in c and (not isinstance(c["points"], int) or isinstance(c["points"], bool)
                              or not 3 <= c["points"] <= 360):
            raise s.fail(f"{w}.points", f"expected an integer 3..360, got {_show(c['points'])}")
        if "boundary" in c:
            b = c["boundary"]
            if not isinstance(b, list) or len(b) < 3:
                raise s.fail(f"{w}.boundary", f"expected at least 3 [x, y, z] directions, got "
                             f"{_show(b)}")
            for i, p in enumerate(b):
                s.vector(p, f"{w}.boundary[{i}]")
            for k in ("up", "points"):
                if k in c:
                    raise s.fail(f"{w}.{k}", "only a circular or elliptical cone has it")
            if "twist_deg" in c:
                t = c["twist_deg"]
                if not isinstance(t, list) or len(t) != len(b):
                    raise s.fail(f"{w}.twist_deg", f"expected one [min, max] per boundary point "
                                 f"({len(b)}), got {_show(t)}")
                if kind == "universal":
                    raise s.fail(f"{w}.twist_deg", "a universal joint has no twist (it is 0)")
                for i, pair in enumerate(t):
                    s.range_deg(pair, f"{w}.twist_deg[{i}]")
        elif "visible" in c or "twist_deg" in c:
            raise s.fail(w, "visible and twist_deg go with a boundary cone")
    return e


def parse_limits(data: object, file: str | None = None) -> LimitsFile:
    """Shape-check a LIMITS.json document already loaded with :func:`json.load` (format in
    docs/posing.md). VdError naming `file` and the JSON path of the first bad value."""
    s = _Strict(file)
    doc = s.obj(data, "", ("preset", "frame", "joints"))
    preset = doc.get("preset")
    if preset is not None and preset != HUMANOID_PRESET:
        raise s.fail("preset", f"{_show(preset)} is not a known preset (expected "
                     f"{HUMANOID_PRESET!r})")
    frame = doc.get("frame", "joint")
    if frame not in ("joint", "skeleton"):
        raise s.fail("frame", f"{_show(frame)}: expected \"joint\" or \"skeleton\"")
    joints = doc.get("joints", {})
    if not isinstance(joints, dict):
        raise s.fail("joints", f"expected an object joint -> limit, got {_show(joints)}")
    if not joints and preset is None:
        raise s.fail("joints", "no joint limits (and no preset)")
    entries = {str(k): _check_entry(s, v, _key("joints", str(k))) for k, v in joints.items()}
    return LimitsFile(preset, frame, entries, file)


def read_limits_file(path: str | os.PathLike[str]) -> LimitsFile:
    """Read and shape-check a LIMITS.json file (format in docs/posing.md). Raises VdError
    naming the file (and the JSON path of the first bad value) on a missing file, invalid JSON
    (NaN and Infinity included), unknown keys, non-finite numbers or angles out of range."""
    file = str(path)

    data = load_json(file, what="a joint limits JSON file or 'humanoid'")
    return parse_limits(data, file)


def _entry_limit(e: dict, axis_default: Array, to_joint: Array) -> JointLimit:
    """The JointLimit of one shape-checked entry. ``to_joint`` (3, 3) maps the file's frame to
    the joint's rest frame (row vectors); ``axis_default`` is the segment axis (joint frame)."""
    def vec(v: Sequence[float]) -> Array:
        return _unit(np.asarray(v, dtype=np.float64) @ to_joint)

    kind = e.get("kind", "ball")
    enabled = bool(e.get("enabled", True))
    axis = vec(e["axis"]) if "axis" in e else axis_default
    if kind == "hinge":
        lo, hi = (math.radians(x) for x in e["range_deg"])
        return JointLimit.hinge(axis, lo, hi, enabled=enabled)
    cone = None
    if "cone" in e:
        c = e["cone"]
        twist = (0.0, 0.0) if kind == "universal" else tuple(
            math.radians(x) for x in e.get("twist_deg", (-180.0, 180.0)))
        caxis = vec(c["axis"]) if "axis" in c else axis
        n = int(c.get("points", 12))
        if "half_angle_deg" in c:
            cone = ReachCone.circular(caxis, math.radians(c["half_angle_deg"]), n, twist=twist)
        elif "half_angles_deg" in c:
            hu, hv = (math.radians(x) for x in c["half_angles_deg"])
            cone = ReachCone.elliptical(caxis, hu, hv, n, twist=twist,
                                        up=vec(c["up"]) if "up" in c else None)
        else:
            pts = np.array([vec(p) for p in c["boundary"]])
            tw = np.radians(np.array(c["twist_deg"], dtype=np.float64)) if "twist_deg" in c \
                else np.tile(twist, (len(pts), 1))
            cone = ReachCone.create(pts, vec(c["visible"]) if "visible" in c else None,
                                    twist_min=tw[:, 0], twist_max=tw[:, 1])
    if kind == "universal":
        return JointLimit.universal(axis, cone, enabled=enabled)
    return JointLimit.ball(axis, cone, enabled=enabled)


def resolve_limits(spec: LimitsFile | str, parents: ArrayLike, rest_local: ArrayLike,
                   joints: Sequence[str], *, up: ArrayLike = (0.0, 1.0, 0.0)
                   ) -> ResolvedLimits:
    """The joint limits a LIMITS.json (or the preset name ``"humanoid"``) gives a skeleton
    (``parents``, ``rest_local`` (J, 4, 4) row-vector local rest transforms, ``joints``
    paths; ``up`` its up direction in skeleton space, for the preset). The preset comes
    first; each ``joints`` entry, keyed by joint path or unique path suffix
    (:func:`vdusd.authoring.posing.targets.resolve_joint`), then replaces that joint's limit
    (null removes it). VdError naming the file and JSON path for an unknown or ambiguous
    joint, or a cone that does not fit together (e.g. eq. C.2)."""
    if isinstance(spec, str):
        if spec != HUMANOID_PRESET:
            raise VdError(f"unknown joint limits preset {spec!r} (expected {HUMANOID_PRESET!r})")
        spec = LimitsFile(HUMANOID_PRESET, "joint", {}, None)
    parents = np.asarray(parents, dtype=np.int64)
    M = np.asarray(rest_local, dtype=np.float64)
    joints = [str(j) for j in joints]
    out: dict[str, JointLimit] = {}
    preset: dict[str, str] = {}
    if spec.preset == HUMANOID_PRESET:
        out.update(humanoid_limits(parents, M, joints, up=up))
        for name in out:
            part, side = humanoid_part(name)  # type: ignore[misc]
            preset[name] = part if side is None else f"{part} {side}"
    axes = segment_axes(parents, M)
    world = _rest_world_linear(parents, M)
    s = _Strict(spec.file)
    from_file: list[str] = []
    for key, entry in spec.joints.items():
        where = _key("joints", key)
        try:
            j = resolve_joint(joints, key)
        except VdError as exc:
            raise s.fail(where, str(exc)) from None
        name = joints[j]
        if name in from_file:
            raise s.fail(where, f"names joint {name!r} again")
        from_file.append(name)
        if entry is None:
            out.pop(name, None)
            continue
        to_joint = np.linalg.inv(world[j]) if spec.frame == "skeleton" else np.eye(3)
        try:
            out[name] = _entry_limit(entry, axes[j], to_joint)
        except VdError as exc:
            raise s.fail(where, str(exc)) from None
    order = {n: i for i, n in enumerate(joints)}
    ordered = dict(sorted(out.items(), key=lambda kv: order[kv[0]]))
    return ResolvedLimits(ordered, preset, from_file)
