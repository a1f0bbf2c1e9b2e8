"""Kalman active-contour tracking (book §4.3.2, issue 14 part 2): B-splines, shape spaces, the
information-form update, the 2D skeleton, tracking accuracy against ground truth and the
`vdusd track-contours` command with its bad inputs.

Ground truth is built here from first principles: shapes are B-spline curves of known control
points moved by known similarity / affine maps (or per-point drifts), drawn anti-aliased by 8x8
supersampling over cluttered, noisy backgrounds; the demo character is rasterised through known
pinhole cameras and its joints projected with them. Pixels are vdusd's throughout: the top-left
pixel's centre at (0.5, 0.5) (OpenCV's pixel indices + 0.5).
Errors per frame are printed (run with -s to see them).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import look_at_pinhole
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from vdusd.authoring.video.contours import (
    SplineContour,
    basis_matrices,
    dense_curve,
    shape_space,
)
from vdusd.authoring.video.kalman_contour import ContourFilter, Dynamics, information_update
from vdusd.authoring.video.skeleton2d import joint_positions, tie_joint
from vdusd.authoring.video.synthetic import clutter as synthetic_clutter
from vdusd.authoring.video.synthetic import paint_polygon
from vdusd.authoring.video.track_contours import ContourSpec, JointSpec, TrackSpec, track
from vdusd.cli import main as cli_main

W, H = 200, 160
SS = 8


# ------------------------------------------------------------------------------------------
# ground-truth images


def fill(img: np.ndarray, boundary: np.ndarray, value: float) -> None:
    """Composite the polygon `boundary` (K, 2) in vdusd pixels (top-left pixel centre at
    (0.5, 0.5)) in `value` over `img` with exact-ish area coverage (8x8 supersampling)."""
    paint_polygon(img, boundary, value, SS)


def clutter(rng: np.random.Generator, count: int = 14) -> np.ndarray:
    """A gray background (110) with random rectangles, discs and lines of random gray."""
    return synthetic_clutter(rng, (W, H), count)


def similarity(theta: float, s: float, t, c) -> np.ndarray:
    """3x3 map: rotate by theta and scale by s about c, then translate by t."""
    R = s * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return affine(R, t, c)


def affine(A, t, c) -> np.ndarray:
    """3x3 map x -> A (x - c) + c + t."""
    A = np.asarray(A, float)
    M = np.eye(3)
    M[:2, :2] = A
    M[:2, 2] = np.asarray(c, float) - A @ np.asarray(c, float) + np.asarray(t, float)
    return M


def apply(M: np.ndarray, P) -> np.ndarray:
    P = np.asarray(P, float)
    return P @ M[:2, :2].T + M[:2, 2]


_t = np.linspace(0, 2 * np.pi, 8, endpoint=False)
_r = 1 + 0.15 * np.cos(2 * _t) + 0.12 * np.sin(3 * _t)
BLOB = np.c_[60 + 25 * np.cos(_t) * _r, 80 + 30 * np.sin(_t) * _r]
ARM = np.array([[126, 36], [142, 36], [143, 60], [146, 76], [170, 78], [172, 94], [140, 96],
                [127, 90], [125, 60]], float)
BLOB_JOINT = BLOB.mean(axis=0) + [5.0, -10.0]
ARM_JOINT = np.array([135.0, 70.0])


def rigid_sequence(seed: int, n: int = 25, noise: float = 6.0):
    """A bright blob moving by a similarity and a dark bent 'arm' by an affine map over
    clutter; frames, true control points per frame {name: (N, 2)}, true joints {name: (2,)}."""
    rng = np.random.default_rng(seed)
    bg = clutter(rng)
    cb, ca = BLOB.mean(axis=0), ARM.mean(axis=0)
    frames, ctrl, joints = [], [], []
    for k in range(n):
        Mb = similarity(0.01 * k, 1 + 0.004 * k, [1.2 * k, 2 * np.sin(0.3 * k)], cb)
        Ma = affine([[1 + 0.006 * k, 0.01 * k], [0.004 * k, 1 - 0.003 * k]], [0.3 * k, 0.7 * k],
                    ca)
        b, a = apply(Mb, BLOB), apply(Ma, ARM)
        img = bg.copy()
        fill(img, dense_curve(b, 3, True, 32), 220)
        fill(img, dense_curve(a, 3, True, 32), 30)
        img += rng.normal(0, noise, img.shape).astype(np.float32)
        frames.append(np.clip(img, 0, 255))
        ctrl.append({"body": b, "arm": a})
        joints.append({"Chest": apply(Mb, [BLOB_JOINT])[0], "Hand": apply(Ma, [ARM_JOINT])[0]})
    spec = TrackSpec(W, H, [ContourSpec("body", True, BLOB, "similarity"),
                            ContourSpec("arm", True, ARM, "affine")],
                     [JointSpec("Chest", "body", BLOB_JOINT), JointSpec("Hand", "arm", ARM_JOINT)])
    return frames, ctrl, joints, spec


def contour_error(est_ctrl, true_ctrl, degree: int = 3, closed: bool = True) -> float:
    """Mean distance (px) from the estimated curve's samples to the true curve (dense)."""
    true = dense_curve(true_ctrl, degree, closed, 64)
    est = dense_curve(est_ctrl, degree, closed, 8)
    return float(cKDTree(true).query(est)[0].mean())


def errors(result, ctrl, joints, closed=None):
    """(frames, contours) contour errors and (frames, joints) joint errors in px."""
    ce = np.array([[contour_error(ft.contours[c], ctrl[k][c], 3,
                                  True if closed is None else closed[c])
                    for c in ctrl[k]] for k, ft in enumerate(result.frames)])
    je = np.array([[np.linalg.norm(ft.joints[j] - joints[k][j]) for j in joints[k]]
                   for k, ft in enumerate(result.frames)]) if joints and joints[0] else None
    return ce, je


def report(label: str, ce: np.ndarray, je: np.ndarray | None) -> None:
    print(f"\n{label}: frame, mean contour error (px), joint error (px)")
    for k in range(ce.shape[0]):
        j = "" if je is None else f"  joints {np.round(je[k], 2).tolist()}"
        print(f"  {k + 1:3d}  contours {np.round(ce[k], 3).tolist()}{j}")


# ------------------------------------------------------------------------------------------
# B-splines, shape spaces, skeleton, the update


def test_uniform_bspline_values_from_first_principles():
    rng = np.random.default_rng(1)
    P = rng.uniform(0, 100, size=(7, 2))
    # closed cubic: at a knot r = (P_i + 4 P_{i+1} + P_{i+2}) / 6, r' = (P_{i+2} - P_i) / 2
    B, dB = basis_matrices(7, 3, True, np.arange(7.0))
    for i in range(7):
        a, b, c = P[i], P[(i + 1) % 7], P[(i + 2) % 7]
        np.testing.assert_allclose(B[i] @ P, (a + 4 * b + c) / 6, atol=1e-9)
        np.testing.assert_allclose(dB[i] @ P, (c - a) / 2, atol=1e-9)
    # closed quadratic: at a knot r = (P_i + P_{i+1}) / 2
    B, _ = basis_matrices(7, 2, True, np.arange(7.0))
    np.testing.assert_allclose(B @ P, (P + np.roll(P, -1, axis=0)) / 2, atol=1e-9)
    # open (clamped) cubic: interpolates its end control points, tangent 3 (P1 - P0) there
    spans = 7 - 3
    B, dB = basis_matrices(7, 3, False, np.array([0.0, spans]))
    np.testing.assert_allclose(B @ P, P[[0, -1]], atol=1e-9)
    np.testing.assert_allclose(dB[0] @ P, 3 * (P[1] - P[0]), atol=1e-9)
    # the curve is continuous where a closed curve wraps around
    B, _ = basis_matrices(7, 3, True, np.array([0.0, 7.0 - 1e-9]))
    np.testing.assert_allclose(B[0] @ P, B[1] @ P, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.booleans(), st.sampled_from([2, 3]))
def test_affine_maps_move_curve_and_joints_exactly(seed, closed, degree):
    rng = np.random.default_rng(seed)
    P = rng.uniform(10, 190, size=(int(rng.integers(degree + 1, 12)), 2))
    A = np.eye(2) + rng.normal(0, 0.3, (2, 2))
    t = rng.normal(0, 20, 2)
    curve = SplineContour.build(len(P), degree, closed, 6)
    np.testing.assert_allclose(curve.points(P @ A.T + t), curve.points(P) @ A.T + t,
                               atol=1e-8)
    j = rng.uniform(0, 200, 2)
    w = tie_joint(P, j)
    np.testing.assert_allclose(joint_positions(w, P), j, atol=1e-8)
    np.testing.assert_allclose(joint_positions(w, P @ A.T + t), A @ j + t, atol=1e-7)


def test_shape_spaces_span_what_they_claim():
    c = BLOB.mean(axis=0)
    sim = apply(similarity(0.3, 1.2, [5, -3], c), BLOB)
    aff = apply(affine([[1.1, 0.2], [-0.1, 0.9]], [2, 4], c), BLOB)
    s = shape_space("similarity", BLOB)
    a = shape_space("affine", BLOB)
    f = shape_space("free", BLOB)
    assert (s.dim, a.dim, f.dim) == (4, 6, 16)
    np.testing.assert_allclose(s.control_points(s.project(sim)), sim, atol=1e-9)
    np.testing.assert_allclose(a.control_points(a.project(aff)), aff, atol=1e-9)
    assert np.abs(s.control_points(s.project(aff)) - aff).max() > 1.0  # a shear is not similar
    bent = BLOB.copy()
    bent[2] += [4, 1]
    assert np.abs(a.control_points(a.project(bent)) - bent).max() > 1.0
    np.testing.assert_allclose(f.control_points(f.project(bent)), bent, atol=1e-9)
    np.testing.assert_allclose(s.control_points(np.zeros(4)), BLOB)


def test_information_update_equals_the_kalman_gain_form():
    rng = np.random.default_rng(4)
    d, m, sigma = 6, 40, 0.7
    L = rng.normal(size=(2 * d, 2 * d))
    P = L @ L.T + 0.1 * np.eye(2 * d)
    x = rng.normal(size=2 * d)
    H = rng.normal(size=(m, d))
    nu = rng.normal(size=m)
    x1, P1 = information_update(x, P, H, nu, sigma)
    C = np.hstack([np.zeros((m, d)), H])
    K = P @ C.T @ np.linalg.inv(C @ P @ C.T + sigma ** 2 * np.eye(m))
    np.testing.assert_allclose(x1, x + K @ nu, atol=1e-9)
    np.testing.assert_allclose(P1, (np.eye(2 * d) - K @ C) @ P, atol=1e-9)


def _filter(kind: str, **dyn) -> ContourFilter:
    space = shape_space(kind, BLOB)
    return ContourFilter(space, SplineContour.build(len(BLOB), 3, True, 8), Dynamics(**dyn))


def _similarity_fit(X: np.ndarray, template: np.ndarray) -> np.ndarray:
    """The least-squares similarity image (translation, rotation, scale) of `template` nearest
    to the control points `X` (first principles: x' = a x - b y + tx, y' = b x + a y + ty)."""
    x, y = template[:, 0], template[:, 1]
    one, zero = np.ones(len(x)), np.zeros(len(x))
    M = np.vstack([np.c_[x, -y, one, zero], np.c_[y, x, zero, one]])
    p = np.linalg.lstsq(M, np.r_[X[:, 0], X[:, 1]], rcond=None)[0]
    return (M @ p).reshape(2, -1).T


def test_dynamics_extrapolate_velocity_and_pull_shape_toward_the_template():
    """eq. 4.2: with β = 1, α = 0 a constant-velocity motion continues exactly; with α > 0 and
    no velocity the deformation decays and the shape converges to the similarity image of the
    template nearest to it (position, orientation and size kept), in every shape space."""
    f = _filter("similarity", velocity=1.0, template_bias=0.0)
    f.reset(np.zeros(4))
    f.state.x = np.r_[[1.0, -2.0, 0.01, 0.0], [2.0, -1.0, 0.02, 0.005]]
    for _ in range(5):
        f.predict()
    np.testing.assert_allclose(f.Q, [7.0, 4.0, 0.07, 0.03], atol=1e-12)
    # the similarity space is rigid already: the bias leaves it alone
    g = _filter("similarity", velocity=0.0, template_bias=0.5)
    Q = np.array([5.0, -3.0, 0.1, -0.05])
    g.reset(Q)
    for _ in range(5):
        g.predict()
    np.testing.assert_allclose(g.Q, Q, atol=1e-12)
    rng = np.random.default_rng(2)
    sheared = apply(affine([[1.1, 0.25], [0.05, 0.9]], [6.0, -4.0], BLOB.mean(axis=0)), BLOB)
    bent = sheared + rng.normal(0, 2.0, BLOB.shape)
    for kind, X in (("affine", sheared), ("free", bent)):
        h = _filter(kind, velocity=0.0, template_bias=0.25)
        h.reset(h.space.project(X))
        np.testing.assert_allclose(h.control_points(), X, atol=1e-9)
        h.predict()
        first = h.control_points()
        for _ in range(100):
            h.predict()
        target = _similarity_fit(X, BLOB)
        assert np.abs(X - target).max() > 1.0
        np.testing.assert_allclose(h.control_points(), target, atol=1e-6)
        # one frame removes a quarter of the deformation
        np.testing.assert_allclose(first - target, 0.75 * (X - target), atol=1e-9)


# ------------------------------------------------------------------------------------------
# tracking accuracy


@pytest.mark.parametrize("seed", [0, 1])
def test_rigid_and_affine_parts_over_clutter(seed):
    frames, ctrl, joints, spec = rigid_sequence(seed)
    result = track(frames, spec)
    ce, je = errors(result, ctrl, joints)
    report(f"similarity + affine, seed {seed}", ce, je)
    assert ce.max() <= 1.0, ce.max(axis=0)
    assert je.max() <= 2.0, je.max(axis=0)
    assert ce.mean() <= 0.4
    assert not result.warnings


@functools.lru_cache(maxsize=1)
def _short_sequence_and_track():
    frames, _, _, spec = rigid_sequence(0, n=8)
    return frames, spec, track(frames, spec)


@settings(max_examples=5, deadline=None)
@given(st.integers(-6, 6), st.integers(-6, 6))
def test_tracking_is_translation_equivariant(dx, dy):
    """The same sequence shifted by whole pixels (the drawing and the contours alike) gives the
    same track shifted by those pixels."""
    frames, spec, a = _short_sequence_and_track()
    pad = 8

    def shifted(img):
        big = np.pad(img, pad, mode="edge")
        return np.ascontiguousarray(big[pad - dy:pad - dy + H, pad - dx:pad - dx + W])

    moved = TrackSpec(W, H, [ContourSpec(c.name, c.closed, c.control_points + [dx, dy],
                                         c.shape_space) for c in spec.contours],
                      [JointSpec(j.name, j.contour, j.pixel + [dx, dy]) for j in spec.joints])
    b = track([shifted(f) for f in frames], moved)
    for fa, fb in zip(a.frames, b.frames, strict=True):
        for name in fa.contours:
            np.testing.assert_allclose(fb.contours[name], fa.contours[name] + [dx, dy],
                                       atol=2e-3)
        for name in fa.joints:
            np.testing.assert_allclose(fb.joints[name], fa.joints[name] + [dx, dy], atol=2e-3)


def test_free_form_deformation():
    """Every control point drifts on its own (up to 4.8 px over the sequence) while the shape
    translates: the free shape space follows; its joint keeps its weights on the control
    points (the book's definition of a tied joint)."""
    rng = np.random.default_rng(7)
    bg = clutter(rng)
    drift = rng.uniform(-0.2, 0.2, size=BLOB.shape)
    joint = BLOB.mean(axis=0) + [0.0, 8.0]
    w = tie_joint(BLOB, joint)
    frames, ctrl, joints = [], [], []
    for k in range(25):
        P = BLOB + [0.8 * k, 0.4 * k] + k * drift
        img = bg.copy()
        fill(img, dense_curve(P, 3, True, 32), 215)
        img += rng.normal(0, 5, img.shape).astype(np.float32)
        frames.append(np.clip(img, 0, 255))
        ctrl.append({"blob": P})
        joints.append({"Root": w @ P})
    spec = TrackSpec(W, H, [ContourSpec("blob", True, BLOB, "free",
                                        dynamics=Dynamics(process_noise_px=1.0))],
                     [JointSpec("Root", "blob", joint)])
    result = track(frames, spec)
    ce, je = errors(result, ctrl, joints)
    report("free shape space", ce, je)
    assert ce.max() <= 1.0
    assert je.max() <= 2.0


def test_open_contour_on_a_boundary():
    """An open cubic B-spline along the top of a region that continues past both of its ends
    (a shoulder line), moved by an affine map."""
    rng = np.random.default_rng(3)
    bg = clutter(rng, 8)
    line = np.array([[40, 100], [60, 82], [85, 75], [110, 88], [135, 80], [160, 96]], float)
    c = line.mean(axis=0)
    joint = np.array([100.0, 95.0])
    frames, ctrl, joints = [], [], []
    for k in range(25):
        M = affine([[1 + 0.004 * k, 0.0], [0.003 * k, 1.0]], [0.5 * k, -0.6 * k], c)
        P = apply(M, line)
        ends = apply(M, [[-40.0, 118.0], [240.0, 112.0], [240.0, 300.0], [-40.0, 300.0]])
        boundary = np.vstack([ends[:1], dense_curve(P, 3, False, 32), ends[1:]])
        img = bg.copy()
        fill(img, boundary, 200)
        img += rng.normal(0, 5, img.shape).astype(np.float32)
        frames.append(np.clip(img, 0, 255))
        ctrl.append({"shoulders": P})
        joints.append({"Neck": apply(M, [joint])[0]})
    spec = TrackSpec(W, H, [ContourSpec("shoulders", False, line, "affine")],
                     [JointSpec("Neck", "shoulders", joint)])
    result = track(frames, spec)
    ce, je = errors(result, ctrl, joints, closed={"shoulders": False})
    report("open affine contour", ce, je)
    assert ce.max() <= 1.0
    assert je.max() <= 2.0


def _fit_closed_spline(mask: np.ndarray, n: int) -> np.ndarray:
    """Least-squares closed cubic B-spline (n control points, vdusd pixels) through a mask's
    outline (the centres of its boundary pixels)."""
    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=len)[:, 0, :].astype(float) + 0.5
    loop = np.r_[c, c[:1]]
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(loop, axis=0), axis=1))]
    s = np.linspace(0, arc[-1], 200, endpoint=False)
    pts = np.c_[np.interp(s, arc, loop[:, 0]), np.interp(s, arc, loop[:, 1])]
    B, _ = basis_matrices(n, 3, True, s / arc[-1] * n)
    return np.linalg.lstsq(B, pts, rcond=None)[0]


def test_demo_character_rendered_along_a_moving_camera():
    """The demo figure, its left arm rising 23 degrees (skinned), rasterised through 20 known
    pinhole cameras (orbiting 10 degrees while the look-at point moves); contours fitted to the
    head and the left arm with its hand (rigid: similarity) and the torso (affine, biased
    toward its template) on frame 1; joints = the projected skeleton joints. The contour error
    is the mean distance of the curve's samples to the part's outline where it borders the
    background (internal junctions have no image edge)."""
    from vdusd.demo.figure import build_figure
    from vdusd.preview.raster import rasterize

    fig = build_figure("small")
    names = list(fig.part_names)
    tri_part = fig.parts[fig.triangles[:, 0]]
    rng = np.random.default_rng(0)

    def camera(k):
        ang = np.radians(-6 + 0.5 * k)
        tgt = np.array([0.012 * k, 1.25 + 0.004 * k, 0.0])
        return look_at_pinhole(tgt + [3.0 * np.sin(ang), 0.1, 3.0 * np.cos(ang)], tgt,
                               [0, 1, 0], f=330, w=W, h=H)

    def project(P, X):
        x = np.c_[X, np.ones(len(X))] @ P.T
        return x[:, :2] / x[:, 2:]

    parts = {"head": (["Head", "Nose"], 8, "similarity"),
             "left_arm": (["LeftArm", "LeftHand", "LeftThumb"], 12, "similarity"),
             "torso": (["Torso"], 10, "affine")}
    tied = {"Head": "head", "LeftLowerArm": "left_arm", "Chest": "torso"}
    upper_arm = fig.skeleton.names.index("LeftUpperArm")
    frames, labels, cams, joints3d = [], [], [], []
    for k in range(20):
        # the left arm rises 1.2 degrees a frame about its shoulder (linear blend skinning)
        local = fig.skeleton.rest_local.copy()
        a = np.radians(1.2 * k)
        R = np.eye(4)
        R[:2, :2] = [[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]
        local[upper_arm] = R @ local[upper_arm]
        points, _ = fig.posed(local)
        joints3d.append(fig.skeleton.joint_positions(local))
        P = camera(k)
        r = rasterize(points, fig.triangles, P, W, H)
        gray = cv2.cvtColor(r.rgb.astype(np.float32), cv2.COLOR_RGB2GRAY) * 255.0
        frames.append(np.clip(gray + rng.normal(0, 3, gray.shape), 0, 255).astype(np.float32))
        labels.append(np.where(r.triangle >= 0, tri_part[np.maximum(r.triangle, 0)], -1))
        cams.append(P)
    ids = {c: [names.index(p) for p in ps] for c, (ps, _, _) in parts.items()}
    contours = [ContourSpec(c, True, _fit_closed_spline(np.isin(labels[0], ids[c]), n), space,
                            dynamics=Dynamics(template_bias=0.5))
                for c, (_, n, space) in parts.items()]
    j1 = project(cams[0], joints3d[0])
    joints = [JointSpec(j, c, j1[fig.skeleton.names.index(j)]) for j, c in tied.items()]
    result = track(frames, TrackSpec(W, H, contours, joints))
    ce, je = [], []
    kernel = np.ones((3, 3), np.uint8)
    for k, ft in enumerate(result.frames):
        jt = project(cams[k], joints3d[k])
        row = []
        for c in parts:
            part = np.isin(labels[k], ids[c]).astype(np.uint8)
            outline = part - cv2.erode(part, kernel)
            silhouette = outline & cv2.dilate((labels[k] < 0).astype(np.uint8), kernel)
            d_all = cv2.distanceTransform(1 - outline, cv2.DIST_L2, 5)
            d_sil = cv2.distanceTransform(1 - silhouette, cv2.DIST_L2, 5)
            # sampled at OpenCV's pixel coordinates (vdusd's - 0.5)
            pts = (dense_curve(ft.contours[c], 3, True, 8) - 0.5).astype(np.float32)
            mx, my = pts[:, :1].copy(), pts[:, 1:].copy()
            a = cv2.remap(d_all, mx, my, cv2.INTER_LINEAR)[:, 0]
            s = cv2.remap(d_sil, mx, my, cv2.INTER_LINEAR)[:, 0]
            on_silhouette = s <= a + 0.5
            row.append(float(s[on_silhouette].mean()))
        ce.append(row)
        je.append([float(np.linalg.norm(ft.joints[j] - jt[fig.skeleton.names.index(j)]))
                   for j in tied])
    ce, je = np.array(ce), np.array(je)
    report("demo character (head, left arm, torso)", ce, je)
    # a rendered figure is not a B-spline: the frame-1 fit alone is ~0.9 px off on the torso
    assert ce[:, :2].max() <= 1.0 and ce.max() <= 1.25, ce.max(axis=0)
    assert je.max() <= 2.5, je.max(axis=0)


# ------------------------------------------------------------------------------------------
# the command


def write_sequence(folder: Path, frames) -> str:
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames, start=1):
        cv2.imwrite(str(folder / f"frame.{i:04d}.png"), np.clip(np.round(f), 0, 255)
                    .astype(np.uint8))
    return str(folder / "frame.%04d.png")


def contours_doc(spec: TrackSpec) -> dict:
    return {"image": {"width": spec.width, "height": spec.height},
            "contours": [{"name": c.name, "closed": c.closed,
                          "control_points": c.control_points.tolist(),
                          "shape_space": c.shape_space} for c in spec.contours],
            "joints": [{"name": j.name, "contour": j.contour, "pixel": j.pixel.tolist()}
                       for j in spec.joints]}


def jump_sequence(n: int = 20, at: int = 11):
    """The blob translating 1 px a frame, jumping 30 px right at frame `at` (beyond any
    search): the tracker loses it unless corrected there."""
    rng = np.random.default_rng(11)
    bg = clutter(rng, 8)
    frames, ctrl = [], []
    for k in range(1, n + 1):
        P = BLOB + [1.0 * k + (30.0 if k >= at else 0.0), 0.3 * k]
        img = bg.copy()
        fill(img, dense_curve(P, 3, True, 32), 220)
        img += rng.normal(0, 4, img.shape).astype(np.float32)
        frames.append(np.clip(img, 0, 255))
        ctrl.append(P)
    return frames, ctrl


def test_cli_image_sequence_with_a_correction(tmp_path, capsys):
    frames, ctrl = jump_sequence()
    video = write_sequence(tmp_path / "seq", frames)
    spec = TrackSpec(W, H, [ContourSpec("body", True, BLOB + [1.0, 0.3], "similarity")],
                     [JointSpec("Chest", "body", BLOB_JOINT + [1.0, 0.3])])
    init = tmp_path / "contours.json"
    init.write_text(json.dumps(contours_doc(spec)))
    out = tmp_path / "track.json"
    assert cli_main(["track-contours", video, "--init", str(init), "-o", str(out),
                     "--quiet"]) == 0
    lost = json.loads(out.read_text())
    err = capsys.readouterr().err
    assert "contour 'body' found edges on fewer than" in err
    lost_errs = [contour_error(np.array(f["contours"]["body"]), ctrl[k])
                 for k, f in enumerate(lost["frames"])]
    assert lost_errs[10] > 5.0
    # the animator corrects frame 11 (control points within half a pixel) and restarts
    fix = tmp_path / "fix.json"
    fix.write_text(json.dumps({"frame": 11, "contours": {"body": (ctrl[10] + 0.4).tolist()}}))
    assert cli_main(["track-contours", video, "--init", str(init), "--correct", str(fix),
                     "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 20 and summary["corrections"] == [11]
    assert 0 < summary["residual_px_mean"]["body"] < 0.5
    doc = json.loads(out.read_text())
    assert doc["image"] == {"width": W, "height": H}
    assert [f["frame"] for f in doc["frames"]] == list(range(1, 21))
    assert set(doc["frames"][0]) == {"frame", "contours", "joints", "residual_px"}
    errs = [contour_error(np.array(f["contours"]["body"]), ctrl[k])
            for k, f in enumerate(doc["frames"])]
    print("\nuncorrected: contour error per frame", np.round(lost_errs, 2).tolist())
    print("corrected at 11: contour error per frame", np.round(errs, 2).tolist())
    assert max(errs[:10]) <= 1.0 and max(errs[10:]) <= 1.0
    joint_true = BLOB_JOINT + (ctrl[-1] - BLOB)[0]  # a translation moves the joint with it
    assert np.linalg.norm(np.array(doc["frames"][-1]["joints"]["Chest"]) - joint_true) <= 2.0
    assert all(v is not None and v < 1.0 for f in doc["frames"]
               for v in f["residual_px"].values())


def test_cli_movie_file(tmp_path, capsys):
    frames, ctrl, joints, spec = rigid_sequence(2, n=12)
    movie = tmp_path / "take.avi"
    writer = cv2.VideoWriter(str(movie), cv2.VideoWriter_fourcc(*"MJPG"), 24.0, (W, H))
    assert writer.isOpened()
    for f in frames:
        writer.write(cv2.cvtColor(np.clip(np.round(f), 0, 255).astype(np.uint8),
                                  cv2.COLOR_GRAY2BGR))
    writer.release()
    init = tmp_path / "contours.json"
    init.write_text(json.dumps(contours_doc(spec)))
    out = tmp_path / "track.json"
    assert cli_main(["track-contours", str(movie), "--init", str(init), "-o", str(out),
                     "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["image"]["fps"] == pytest.approx(24.0)
    assert len(doc["frames"]) == 12
    for k, f in enumerate(doc["frames"]):
        for name in ("body", "arm"):
            assert contour_error(np.array(f["contours"][name]), ctrl[k][name]) <= 1.0
        for j in ("Chest", "Hand"):
            assert np.linalg.norm(np.array(f["joints"][j]) - joints[k][j]) <= 2.0


def test_cli_exr_sequence_matches_png(tmp_path, capsys):
    """An EXR image sequence (the linear light of the PNG frames, read with OpenImageIO and
    given the sRGB curve, as every float frame) tracks like the same frames as 8-bit PNG."""
    from vdusd.preview.images import write_image

    frames, ctrl, _, spec = rigid_sequence(1, n=6)
    (tmp_path / "exr").mkdir()
    for i, f in enumerate(frames, start=1):
        v = np.round(f)[:, :, None] / 255.0
        linear = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
        write_image(tmp_path / "exr" / f"f_{i:03d}.exr", linear)
    png = write_sequence(tmp_path / "png", frames)
    init = tmp_path / "contours.json"
    init.write_text(json.dumps(contours_doc(spec)))
    docs = []
    for video, out in ((str(tmp_path / "exr" / "f_%03d.exr"), "a.json"), (png, "b.json")):
        assert cli_main(["track-contours", video, "--init", str(init), "-o",
                         str(tmp_path / out), "--quiet"]) == 0
        docs.append(json.loads((tmp_path / out).read_text()))
    for fa, fb, truth in zip(docs[0]["frames"], docs[1]["frames"], ctrl, strict=True):
        for name in ("body", "arm"):
            a, b = np.array(fa["contours"][name]), np.array(fb["contours"][name])
            assert np.abs(a - b).max() <= 0.05
            assert contour_error(a, truth[name]) <= 1.0


# ------------------------------------------------------------------------------------------
# bad input: exit 2, one line, inputs unchanged, no file left


def _snapshot(folder: Path) -> dict[str, str]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            out[str(p.relative_to(folder))] = "dir" if p.is_dir() else \
                hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def bad_base(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("contours_bad")
    frames, _, _, spec = rigid_sequence(0, n=3)
    write_sequence(root / "seq", frames)
    write_sequence(root / "one", frames[:1])
    (root / "contours.json").write_text(json.dumps(contours_doc(spec)))
    (root / "empty.mp4").write_bytes(b"")
    (root / "text.avi").write_text("not a movie\n")
    return root


def _doc(base: Path) -> dict:
    return json.loads((base / "contours.json").read_text())


def _case_off_image(d):
    d["contours"][0]["control_points"][2] = [250.0, 40.0]
    return "off the 200x160 image"


def _case_few_points(d):
    d["contours"][1]["control_points"] = d["contours"][1]["control_points"][:3]
    return "needs at least 4"


def _case_quadratic_few(d):
    d["contours"][1]["degree"] = 2
    d["contours"][1]["control_points"] = d["contours"][1]["control_points"][:2]
    return "quadratic B-spline (order 3) needs at least 3"


def _case_unknown_contour(d):
    d["joints"][1]["contour"] = "left_arn"
    return "references unknown contour 'left_arn'"


def _case_shape_space(d):
    d["contours"][0]["shape_space"] = "projective"
    return "expected one of similarity, affine, free"


def _case_size(d):
    d["image"]["width"] = 320
    return "the video is 200x160"


def _case_collinear(d):
    d["contours"][0]["control_points"] = [[10.0 + 10 * i, 50.0] for i in range(6)]
    d["contours"][0]["closed"] = False
    return "collinear"


def _case_bad_setting(d):
    d["contours"][1]["dynamics"] = {"template_bias": 2}
    return "$.contours[1].dynamics.template_bias: got 2, expected a number in [0, 0.99]"


def _case_duplicate_name(d):
    d["contours"][1]["name"] = d["contours"][0]["name"]
    return "contour 'body' is given twice"


JSON_CASES = [_case_bad_setting, _case_duplicate_name, _case_off_image, _case_few_points,
              _case_quadratic_few, _case_unknown_contour, _case_shape_space, _case_size,
              _case_collinear]


def _run_bad(ws: Path, argv: list[str], capsys, expect: str) -> None:
    before = _snapshot(ws)
    rc = cli_main(argv)
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert rc == 2, captured.err
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("vdusd track-contours: error: "), lines[0]
    assert expect in lines[0], lines[0]
    assert _snapshot(ws) == before
    assert not (ws / "track.json").exists()


@pytest.mark.parametrize("case", JSON_CASES, ids=lambda f: f.__name__[6:])
def test_bad_contours_file(case, bad_base, tmp_path, capsys):
    import shutil

    ws = tmp_path / "ws"
    shutil.copytree(bad_base, ws)
    doc = _doc(ws)
    expect = case(doc)
    (ws / "contours.json").write_text(json.dumps(doc))
    _run_bad(ws, ["track-contours", str(ws / "seq" / "frame.%04d.png"), "--init",
                  str(ws / "contours.json"), "-o", str(ws / "track.json")], capsys, expect)


BAD_ARGS = {
    "empty_video": (["empty.mp4"], "the video file is empty"),
    "unreadable_video": (["text.avi"], "cannot open the video"),
    "no_frames": (["seq/take.%04d.png"], "no frame matches"),
    "single_frame": (["one/frame.%04d.png"], "has 1 frame; tracking needs at least 2"),
    "missing_video": (["nothing.mov"], "no such file"),
    "malformed_json": (["seq/frame.%04d.png", "--init", "broken.json"], "not valid JSON"),
    "nan_json": (["seq/frame.%04d.png", "--init", "nan.json"], "JSON has no NaN"),
    "correction_unknown": (["seq/frame.%04d.png", "--correct", "fix.json"],
                           "unknown contour 'leg'"),
    "correction_count": (["seq/frame.%04d.png", "--correct", "fix_count.json"],
                         "$.corrections[0].contours.body: has 1 control points; contour 'body' "
                         "has 8"),
    "output_is_input": (["seq/frame.%04d.png", "-o", "contours.json"], "contours.json"),
}


@pytest.mark.parametrize("name", sorted(BAD_ARGS))
def test_bad_video_and_files(name, bad_base, tmp_path, capsys, monkeypatch):
    import shutil

    ws = tmp_path / "ws"
    shutil.copytree(bad_base, ws)
    (ws / "broken.json").write_text('{"image": {"width": 200, "height": 160}, "contours": [')
    (ws / "nan.json").write_text('{"image": {"width": 200, "height": NaN}, "contours": []}')
    (ws / "fix.json").write_text(json.dumps({"frame": 2, "contours": {"leg": [[1, 2]]}}))
    (ws / "fix_count.json").write_text(json.dumps(
        {"corrections": [{"frame": 2, "contours": {"body": [[1, 2]]}}]}))
    args, expect = BAD_ARGS[name]
    argv = ["track-contours", args[0]]
    rest = list(args[1:])
    if "--init" not in rest:
        rest += ["--init", "contours.json"]
    if "-o" not in rest:
        rest += ["-o", "track.json"]
    monkeypatch.chdir(ws)
    _run_bad(ws, argv + rest, capsys, expect)


def test_unreadable_movie_in_a_fresh_process(bad_base, tmp_path):
    """The real console script: OpenCV's and FFmpeg's own diagnostics on file descriptor 2 do
    not reach the user; one line, exit 2, nothing written."""
    import shutil
    import subprocess
    import sys

    from conftest import REPO

    ws = tmp_path / "ws"
    shutil.copytree(bad_base, ws)
    before = _snapshot(ws)
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run([sys.executable, "-m", "vdusd.cli", "track-contours", "text.avi",
                           "--init", "contours.json", "-o", "track.json"], cwd=ws, env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("vdusd track-contours: error: text.avi: cannot open the video")
    assert _snapshot(ws) == before
