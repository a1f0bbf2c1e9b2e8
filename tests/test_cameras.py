"""Tests of vdusd.camera.matrix: P <-> UsdGeomCamera, decomposition, look-at rule.

Ground truth is built here from known intrinsics/poses; USD projections go through Gf only
(Gf.Frustum view and projection matrices to NDC), an independent path from the P matrices."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Usd, UsdGeom

import vdusd
from vdusd.camera import matrix as C  # noqa: N812

W, H = 1920, 1080


def _random_perspective(rng: np.random.Generator, aspect: float = 1.0):
    target = np.array([0.0, 1.0, 0.0]) + rng.normal(size=3) * 0.2
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    center = target - direction * rng.uniform(2.0, 8.0)
    R = C.look_at_matrix(center, target, up=(0.0, 1.0, 0.0) + rng.normal(size=3) * 0.2)
    fx = rng.uniform(250.0, 450.0) * np.linalg.norm(center - target)  # cloud fills the image
    K = np.array([[fx, 0.0, W / 2 + rng.uniform(-200, 200)],
                  [0.0, fx * aspect, H / 2 + rng.uniform(-150, 150)],
                  [0.0, 0.0, 1.0]])
    return K, R, center, C.compose(K, R, -R @ center)


def _cloud(rng, n=30):
    return np.array([0.0, 1.0, 0.0]) + rng.normal(size=(n, 3)) * [0.3, 0.6, 0.2]


def _in_memory():
    return Usd.Stage.CreateInMemory()


# ---------------------------------------------------------------------------- decomposition

def test_decompose_recovers_known_finite_camera():
    rng = np.random.default_rng(1)
    K, R, center, P = _random_perspective(rng, aspect=1.1)
    K[0, 1] = 3.5
    P = C.compose(K, R, -R @ center) * -2.7  # arbitrary (negative) scale
    d = C.decompose(P)
    np.testing.assert_allclose(d.K, K, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(d.R, R, atol=1e-12)
    np.testing.assert_allclose(d.center, center, atol=1e-10)
    np.testing.assert_allclose(d.view_direction, R[2], atol=1e-12)
    np.testing.assert_allclose(d.principal_point, K[:2, 2], atol=1e-9)
    assert d.focal_px == pytest.approx((K[0, 0], K[1, 1]))
    assert d.skew == pytest.approx(3.5)
    # Right null space: P C = 0 (eq. 3.2).
    np.testing.assert_allclose(P @ d.center_h, 0.0, atol=1e-9 * np.abs(P).max())
    # eq. 3.12: v = det(M) m3, normalised, independent of the sign of P.
    M = P[:, :3]
    v = np.linalg.det(M) * M[2]
    np.testing.assert_allclose(d.view_direction, v / np.linalg.norm(v), atol=1e-12)
    assert np.linalg.det(d.R) == pytest.approx(1.0)


def test_decompose_affine_camera():
    R = C.look_at_matrix([1.0, 2.0, 6.0], [0.0, 1.0, 0.0])
    P = C.compose_affine(420.0, 400.0, 2.0, R, [0.3, -0.1]) * 3.0
    d = C.decompose(P)
    assert d.is_affine and d.center is None and d.focal_px is None
    np.testing.assert_allclose(d.R, R, atol=1e-12)
    assert d.pixels_per_unit == pytest.approx((420.0, 400.0))
    assert d.skew == pytest.approx(2.0)
    np.testing.assert_allclose(d.view_direction, R[2], atol=1e-12)
    np.testing.assert_allclose(P @ d.center_h, 0.0, atol=1e-9)
    assert d.center_h[3] == 0.0


def test_project_and_depths():
    K = np.diag([1000.0, 1000.0, 1.0])
    K[:2, 2] = [960, 540]
    P = C.compose(K, np.eye(3), [0.0, 0.0, 5.0])  # camera at (0,0,-5) looking +z
    X = np.array([[0.0, 0.0, 0.0], [1.0, -0.5, 5.0], [0.0, 0.0, -10.0]])
    np.testing.assert_allclose(C.project(P, X)[:2], [[960, 540], [1060, 490]])
    np.testing.assert_allclose(C.depths(P, X), [5.0, 10.0, -5.0])
    np.testing.assert_allclose(C.depths(-3 * P, X), [5.0, 10.0, -5.0])


def test_look_at_point_rule():
    K = np.diag([1000.0, 1000.0, 1.0])
    K[:2, 2] = [960, 540]
    P = C.compose(K, np.eye(3), [0.0, 0.0, 5.0])
    pts = np.array([[1.0, 2.0, 3.0], [-1.0, 0.0, 1.0]])  # centroid (0, 1, 2)
    look, dist = C.look_at_point(P, pts)
    np.testing.assert_allclose(look, [0.0, 0.0, 2.0])  # principal ray point nearest centroid
    assert dist == pytest.approx(7.0)
    # Affine: the ray projecting to the image centre.
    A = C.compose_affine(100.0, 100.0, 0.0, np.eye(3), [0.0, 0.0])
    A[:2, 3] += [W / 2 + 100.0, H / 2]  # frame origin projects 100 px right of centre
    look, dist = C.look_at_point(A, pts, (W, H))
    assert dist is None
    np.testing.assert_allclose(look, [-1.0, 0.0, 2.0])
    np.testing.assert_allclose(C.project(A, look[None]), [[W / 2, H / 2]])


# --------------------------------------------------------------------- USD camera -> P (Gf)

def _author_camera(stage, path, **attrs):
    cam = UsdGeom.Camera.Define(stage, path)
    for name, value in attrs.items():
        cam.GetPrim().GetAttribute(name).Set(value)
    return cam


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_camera_matrix_from_usd_matches_gf(projection):
    stage = _in_memory()
    parent = UsdGeom.Xform.Define(stage, "/Char")
    parent.AddTransformOp().Set(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 1, 0), 30))
                                * Gf.Matrix4d().SetTranslate(Gf.Vec3d(2, 0, -1)))
    UsdGeom.Scope.Define(stage, "/Char/Cams")
    cam = _author_camera(stage, "/Char/Cams/cam", projection=projection, focalLength=35.0,
                         horizontalAperture=36.0, verticalAperture=20.25 * 1.07,
                         horizontalApertureOffset=1.5, verticalApertureOffset=-0.75)
    xf = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 1, 0).GetNormalized(), 20))
    xf.SetTranslateOnly(Gf.Vec3d(0.5, 1.2, 6.0))
    cam.AddTransformOp().Set(xf)
    cam.AddTranslateOp(opSuffix="time").Set(Gf.Vec3d(0.0, 0.0, 1.0), 10.0)
    frame = np.array(parent.ComputeLocalToWorldTransform(0), dtype=float)
    rng = np.random.default_rng(2)
    X_frame = _cloud(rng)
    X_world = X_frame @ frame[:3, :3] + frame[3, :3]
    for time in (Usd.TimeCode.Default(), 10.0):
        P = C.camera_matrix_from_usd(cam, time, (W, H), frame_xform=frame)
        got = C.project(P, X_frame)
        want = C.project_with_usd_camera(cam, X_world, (W, H), time)
        assert np.abs(got - want).max() < 1e-6
    # Prim argument and world frame.
    P = C.camera_matrix_from_usd(cam.GetPrim(), 10.0, (W, H))
    want = C.project_with_usd_camera(cam, X_world, (W, H), 10.0)
    assert np.abs(C.project(P, X_world) - want).max() < 1e-6


def test_camera_matrix_from_usd_analytic_values():
    """A camera at the origin looking down -Z: fx = f/hA*W, principal point from offsets."""
    stage = _in_memory()
    cam = _author_camera(stage, "/cam", focalLength=50.0, horizontalAperture=40.0,
                         verticalAperture=25.0, horizontalApertureOffset=4.0,
                         verticalApertureOffset=2.0)
    P = C.camera_matrix_from_usd(cam, image_size=(2000, 1000))
    d = C.decompose(P)
    assert d.focal_px == pytest.approx((50 / 40 * 2000, 50 / 25 * 1000))
    # An offset window to the right/up moves the principal point left/down in pixels.
    np.testing.assert_allclose(d.principal_point, [1000 - 4 / 40 * 2000, 500 + 2 / 25 * 1000])
    np.testing.assert_allclose(d.view_direction, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(d.center, 0, atol=1e-12)


def test_not_a_camera_is_a_vderror():
    stage = _in_memory()
    prim = stage.DefinePrim("/notcam", "Xform")
    with pytest.raises(vdusd.VdError, match="/notcam"):
        C.camera_matrix_from_usd(prim)


# --------------------------------------------------------------------- P -> USD camera -> P

@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), aspect=st.sampled_from([1.0, 0.9, 1.25]))
def test_perspective_round_trip_through_gf(seed, aspect):
    rng = np.random.default_rng(seed)
    _, _, _, P = _random_perspective(rng, aspect)
    X = _cloud(rng)
    stage = _in_memory()
    cam = C.define_usd_camera_from_matrix(stage, "/cam", P, (W, H), points=X)
    got = C.project_with_usd_camera(cam, X, (W, H))
    assert np.abs(got - C.project(P, X)).max() < 1e-6
    P2 = C.camera_matrix_from_usd(cam, image_size=(W, H))
    assert C.relative_difference(P, P2) < 1e-8
    params = C.usd_camera_params(P, (W, H), points=X)
    assert params.quantization_error_px < 1e-6
    assert params.skew_error_px < 1e-9
    near, far = cam.GetClippingRangeAttr().Get()
    depth = C.depths(P, X)
    assert near < depth.min() and far > depth.max()


#: Measured bound of the float32 UsdGeomCamera attributes, relative to the image size: the
#: worst of 400 random cameras (images 64-8192 px, focal lengths 0.2-3 x W) was 1.4e-9 x
#: max(W, H) px. So 1e-6 px holds for 1920-pixel images, not for large ones (docs).
FLOAT32_BOUND_PER_PIXEL = 2e-9


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31), w=st.integers(64, 8192), h=st.integers(64, 8192),
       f=st.floats(0.2, 3.0))
def test_perspective_round_trip_bound_grows_with_image_size(seed, w, h, f):
    rng = np.random.default_rng(seed)
    target = np.array([0.0, 1.0, 0.0])
    d = rng.normal(size=3)
    center = target - 4.0 * d / np.linalg.norm(d)
    R = C.look_at_matrix(center, target, up=(0.0, 1.0, 0.0) + rng.normal(size=3) * 0.2)
    K = np.array([[f * w, 0.0, w * rng.uniform(0.3, 0.7)],
                  [0.0, f * w * rng.uniform(0.8, 1.25), h * rng.uniform(0.3, 0.7)],
                  [0.0, 0.0, 1.0]])
    P = C.compose(K, R, -R @ center)
    # points whose pixels spread over the whole image, 2-8 units deep
    px = rng.uniform(0.0, 1.0, size=(40, 2)) * [w, h]
    depth = rng.uniform(2.0, 8.0, size=40)
    cam = (np.column_stack([px, np.ones(40)]) @ np.linalg.inv(K).T) * depth[:, None]
    X = (cam + R @ center) @ R
    np.testing.assert_allclose(C.project(P, X), px, atol=1e-6)
    stage = _in_memory()
    usd = C.define_usd_camera_from_matrix(stage, "/cam", P, (w, h), points=X)
    err = np.abs(C.project_with_usd_camera(usd, X, (w, h)) - C.project(P, X)).max()
    assert err <= FLOAT32_BOUND_PER_PIXEL * max(w, h)
    assert err <= C.usd_camera_params(P, (w, h), points=X).quantization_error_px + 1e-9


def test_large_images_exceed_one_micro_pixel_but_not_the_bound():
    """The documented bound, not "1e-6 px", is what holds on large images (8192 x 8192)."""
    rng = np.random.default_rng(12)
    errors = []
    for _ in range(6):
        target = np.array([0.0, 1.0, 0.0])
        d = rng.normal(size=3)
        center = target - 3.0 * d / np.linalg.norm(d)
        R = C.look_at_matrix(center, target)
        f = 8192 * rng.uniform(0.2, 2.0)
        K = np.array([[f, 0.0, 4096 + rng.uniform(-1500, 1500)],
                      [0.0, f * rng.uniform(0.9, 1.1), 4096 + rng.uniform(-1500, 1500)],
                      [0.0, 0.0, 1.0]])
        P = C.compose(K, R, -R @ center)
        errors.append(C.usd_camera_params(P, (8192, 8192)).quantization_error_px)
    assert max(errors) > 1e-6
    assert max(errors) <= FLOAT32_BOUND_PER_PIXEL * 8192


@pytest.mark.parametrize("model", ["affine", "weakPerspective", "scaledOrthographic",
                                   "orthographic"])
def test_affine_round_trip_through_gf(model):
    rng = np.random.default_rng(5)
    R = C.look_at_matrix([3.0, 2.0, 8.0], [0.0, 1.0, 0.0])
    ax, ay = (300.0, 300.0) if model in ("scaledOrthographic", "orthographic") else (300.0, 280.0)
    P = C.compose_affine(ax, ay, 0.0, R, [0.2, -0.3])
    P[:2, 3] += [W / 2 + 40.0, H / 2 - 25.0]
    X = _cloud(rng)
    stage = _in_memory()
    cam = C.define_usd_camera_from_matrix(stage, "/cam", P, (W, H), model=model, points=X)
    assert cam.GetProjectionAttr().Get() == "orthographic"
    params = C.usd_camera_params(P, (W, H), model, points=X)
    # One float32 aperture per axis is the scale: the rounding bound is all we can reach.
    assert params.quantization_error_px < 5e-5
    got = C.project_with_usd_camera(cam, X, (W, H))
    assert np.abs(got - C.project(P, X)).max() <= params.quantization_error_px + 1e-9
    P2 = C.camera_matrix_from_usd(cam, image_size=(W, H))
    assert C.relative_difference(P, P2) < 1e-7
    # The camera sits in front of the points (USD -Z towards them) and clips none.
    depth = (X - params.camera_to_frame[3, :3]) @ C.decompose(P).view_direction
    near, far = cam.GetClippingRangeAttr().Get()
    assert near < depth.min() and far > depth.max()


def test_skew_is_dropped_and_reported():
    rng = np.random.default_rng(3)
    K, R, center, _ = _random_perspective(rng)
    K[0, 1] = 5.0
    P = C.compose(K, R, -R @ center)
    X = _cloud(rng)
    params = C.usd_camera_params(P, (W, H), points=X)
    stage = _in_memory()
    cam = C.define_usd_camera_from_matrix(stage, "/cam", P, (W, H), points=X)
    err = np.abs(C.project_with_usd_camera(cam, X, (W, H)) - C.project(P, X)).max()
    assert err == pytest.approx(params.skew_error_px, abs=1e-5)
    assert params.skew_error_px > 0.1
    assert cam.GetPrim().GetCustomDataByKey("vdusd:cameraFromMatrix")["skewErrorPx"] == \
        pytest.approx(params.skew_error_px)


def test_written_camera_reopens_in_fresh_stage(tmp_path):
    rng = np.random.default_rng(4)
    _, _, _, P = _random_perspective(rng, 1.1)
    X = _cloud(rng)
    path = tmp_path / "cam.usda"
    stage = Usd.Stage.CreateNew(str(path))
    view = UsdGeom.Xform.Define(stage, "/Character/ViewSpace")
    view.AddTranslateOp().Set(Gf.Vec3d(3.0, 0.0, -2.0))
    UsdGeom.Scope.Define(stage, "/Character/ViewSpace/KeyCameras")
    C.define_usd_camera_from_matrix(stage, "/Character/ViewSpace/KeyCameras/front", P, (W, H),
                                    points=X)
    stage.GetRootLayer().Save()
    fresh = Usd.Stage.Open(str(path), load=Usd.Stage.LoadNone)
    cam = UsdGeom.Camera(fresh.GetPrimAtPath("/Character/ViewSpace/KeyCameras/front"))
    frame = np.array(UsdGeom.Xformable(fresh.GetPrimAtPath("/Character/ViewSpace"))
                     .ComputeLocalToWorldTransform(0), dtype=float)
    P2 = C.camera_matrix_from_usd(cam, image_size=(W, H), frame_xform=frame)
    assert C.relative_difference(P, P2) < 1e-8
    X_world = X @ frame[:3, :3] + frame[3, :3]
    got = C.project_with_usd_camera(cam, X_world, (W, H))
    assert np.abs(got - C.project(P, X)).max() < 1e-6
    assert cam.GetXformOpOrderAttr().Get() == ["xformOp:transform"]


def test_bad_model_and_shapes():
    with pytest.raises(vdusd.VdError, match="unknown camera model"):
        C.model_token("fisheye")
    with pytest.raises(ValueError):
        C.decompose(np.zeros((3, 3)))
    P = _random_perspective(np.random.default_rng(0))[3]
    with pytest.raises(ValueError, match="affine"):
        C.usd_camera_params(P, (W, H), "affine")
