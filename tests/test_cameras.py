"""Tests of vdusd.camera: P <-> UsdGeomCamera, decomposition, look-at rule, the CameraMatrix
value type and the conform-window policy.

Ground truth is built here from known intrinsics/poses; USD projections go through Gf only
(Gf.Frustum view and projection matrices to NDC), an independent path from the P matrices."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pxr import Gf, Usd, UsdGeom
from scipy.spatial.transform import Rotation

import vdusd
from vdusd.camera import USDVIEW_POLICY, CameraMatrix, ConformWindowPolicy
from vdusd.camera import matrix as C  # noqa: N812
from vdusd.camera.conform import conformed_window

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
    """A camera at the origin looking down -Z: fx = f/hA*W, principal point from offsets.

    The 40 x 25 aperture (aspect 1.6) on a 2000 x 1000 image (aspect 2): without conforming,
    the window maps onto the image with non-square pixels; with usdview's policy (fit, the
    default) the window widens to 50 x 25 about its centre (offsets kept)."""
    stage = _in_memory()
    cam = _author_camera(stage, "/cam", focalLength=50.0, horizontalAperture=40.0,
                         verticalAperture=25.0, horizontalApertureOffset=4.0,
                         verticalApertureOffset=2.0)
    P = C.camera_matrix_from_usd(cam, image_size=(2000, 1000), conform="dontConform")
    d = C.decompose(P)
    assert d.focal_px == pytest.approx((50 / 40 * 2000, 50 / 25 * 1000))
    # An offset window to the right/up moves the principal point left/down in pixels.
    np.testing.assert_allclose(d.principal_point, [1000 - 4 / 40 * 2000, 500 + 2 / 25 * 1000])
    np.testing.assert_allclose(d.view_direction, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(d.center, 0, atol=1e-12)
    d = C.decompose(C.camera_matrix_from_usd(cam, image_size=(2000, 1000)))
    assert d.focal_px == pytest.approx((50 / 50 * 2000, 50 / 25 * 1000))  # square pixels
    np.testing.assert_allclose(d.principal_point, [1000 - 4 / 50 * 2000, 500 + 2 / 25 * 1000])


def test_not_a_camera_is_a_vderror():
    stage = _in_memory()
    prim = stage.DefinePrim("/notcam", "Xform")
    with pytest.raises(vdusd.VdError, match="/notcam"):
        C.camera_matrix_from_usd(prim)


# --------------------------------------------------------------------- P -> USD camera -> P

@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), aspect=st.sampled_from([1.0, 0.9, 1.25]))
@example(seed=117403, aspect=1.25)
def test_perspective_round_trip_through_gf(seed, aspect):
    rng = np.random.default_rng(seed)
    _, _, _, P = _random_perspective(rng, aspect)
    X = _cloud(rng)
    stage = _in_memory()
    cam = C.define_usd_camera_from_matrix(stage, "/cam", P, (W, H), points=X)
    got = C.project_with_usd_camera(cam, X, (W, H))
    # float32 UsdGeomCamera attributes: the measured bound (seed 117403 gave 2.2e-6 px)
    assert np.abs(got - C.project(P, X)).max() < FLOAT32_BOUND_PER_PIXEL * max(W, H)
    P2 = C.camera_matrix_from_usd(cam, image_size=(W, H))
    assert C.relative_difference(P, P2) < 1e-8
    params = C.usd_camera_params(P, (W, H), points=X)
    assert params.quantization_error_px < FLOAT32_BOUND_PER_PIXEL * max(W, H)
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


# ============================================================================================
# CameraMatrix, the one camera value type
# ============================================================================================


def _krc(rng, aspect=1.0, skew=0.0):
    target = np.array([0.0, 1.0, 0.0]) + rng.normal(size=3) * 0.2
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    center = target - d * rng.uniform(2.0, 8.0)
    # A rotation built by hand (Gram-Schmidt of the view direction and a tilted up), not by
    # the look-at rule under test.
    z = d
    x = np.cross(z, np.array([0.0, 1.0, 0.0]) + rng.normal(size=3) * 0.2)
    x /= np.linalg.norm(x)
    R = np.vstack([x, np.cross(z, x), z])
    f = rng.uniform(250.0, 450.0) * np.linalg.norm(center - target)
    K = np.array([[f, skew, W / 2 + rng.uniform(-200, 200)],
                  [0.0, f * aspect, H / 2 + rng.uniform(-150, 150)],
                  [0.0, 0.0, 1.0]])
    return K, R, center


def _pixels_by_hand(K, R, C, X):
    """x = K R (X - C), dehomogenised: the textbook pinhole, computed without P."""
    cam = (X - C) @ R.T
    h = cam @ K.T
    return h[..., :2] / h[..., 2:3], cam[..., 2]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), aspect=st.sampled_from([1.0, 0.93, 1.2]),
       skew=st.sampled_from([0.0, 2.5]), scale=st.sampled_from([1.0, -0.02, 350.0]))
def test_from_krc_decomposes_to_its_parts(seed, aspect, skew, scale):
    rng = np.random.default_rng(seed)
    K, R, center = _krc(rng, aspect, skew)
    cam = CameraMatrix.from_krc(K, R, center)
    scaled = CameraMatrix.from_matrix(cam.matrix * scale)  # same camera, any scale or sign
    for c in (cam, scaled):
        d = c.decompose()
        np.testing.assert_allclose(d.K, K, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(c.K, K, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(c.R, R, atol=1e-10)
        np.testing.assert_allclose(c.center, center, atol=1e-9)
        np.testing.assert_allclose(c.view_direction, R[2], atol=1e-12)
        assert not c.is_affine
    np.testing.assert_allclose(scaled.matrix, cam.matrix * scale)  # kept as given
    # The normal form: det M > 0, |m3| = 1, so w is the depth in frame units.
    n = scaled.normalized().matrix
    assert np.linalg.det(n[:, :3]) > 0 and np.linalg.norm(n[2, :3]) == pytest.approx(1.0)
    X = _cloud(rng)
    want_px, want_depth = _pixels_by_hand(K, R, center, X)
    np.testing.assert_allclose(X @ n[2, :3] + n[2, 3], want_depth, rtol=1e-10)
    for c in (cam, scaled, scaled.normalized()):
        np.testing.assert_allclose(c.project(X), want_px, atol=1e-7)
        np.testing.assert_allclose(c.depths(X), want_depth, rtol=1e-10)


def test_affine_constructor_and_decomposition():
    R = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])  # looking along -X
    cam = CameraMatrix.from_affine(300.0, 280.0, R, (0.1, -0.2), skew=1.5,
                                   offset_px=(W / 2, H / 2), image_size=(W, H))
    assert cam.is_affine and cam.center is None
    d = cam.decompose()
    assert d.pixels_per_unit == pytest.approx((300.0, 280.0)) and d.skew == pytest.approx(1.5)
    np.testing.assert_allclose(cam.view_direction, [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(cam.center_h, [-1.0, 0.0, 0.0, 0.0], atol=1e-12)
    # pixel of (x, y, z): u = 300 (-z + 0.1) + 1.5 (-y - 0.2) + W/2, v = 280 (-y - 0.2) + H/2
    X = np.array([[5.0, 0.3, -0.4], [-2.0, -1.0, 0.0]])
    u = 300 * (-X[:, 2] + 0.1) + 1.5 * (-X[:, 1] - 0.2) + W / 2
    v = 280 * (-X[:, 1] - 0.2) + H / 2
    np.testing.assert_allclose(cam.project(X), np.column_stack([u, v]), atol=1e-9)
    np.testing.assert_allclose(cam.depths(X), -X[:, 0])
    n = CameraMatrix.from_matrix(cam.matrix * -4.0).normalized().matrix
    np.testing.assert_allclose(n, cam.matrix, atol=1e-12)
    assert np.all(n[2] == [0.0, 0.0, 0.0, 1.0])


def test_look_at_constructor_frames_the_target():
    cam = CameraMatrix.look_at([3.0, 2.0, 4.0], [0.0, 1.0, 0.0], focal_px=900.0,
                               image_size=(640, 480))
    np.testing.assert_allclose(cam.project(np.array([0.0, 1.0, 0.0])), [320.0, 240.0],
                               atol=1e-9)
    assert cam.depths(np.array([0.0, 1.0, 0.0])) == pytest.approx(np.sqrt(9 + 1 + 16))
    # world +Y goes up the image (smaller v); the image x axis is horizontal
    above = cam.project(np.array([0.0, 1.5, 0.0]))
    assert above[1] < 240.0 and abs(above[0] - 320.0) < 320.0
    assert cam.R[0] @ [0.0, 1.0, 0.0] == pytest.approx(0.0, abs=1e-12)
    assert cam.image_size == (640, 480)


def test_one_look_at_rule_for_cv_rotations_and_usd_transforms():
    from vdusd.authoring.viewspace import look_at_matrix as usd_look_at
    from vdusd.camera.projection import look_at_rotation, look_at_transform

    rng = np.random.default_rng(8)
    for _ in range(20):
        c, d = rng.normal(size=3) * 3, rng.normal(size=3)
        d /= np.linalg.norm(d)
        R = look_at_rotation(d)
        M = look_at_transform(c, d)
        np.testing.assert_allclose(np.array(usd_look_at(c, d)), M, atol=1e-12)
        np.testing.assert_allclose(C.look_at_matrix(c, c + 2 * d), R, atol=1e-12)
        # USD camera axes are x, -y, -z of the computer-vision rotation; rows orthonormal
        np.testing.assert_allclose(M[:3, :3], np.diag([1.0, -1.0, -1.0]) @ R, atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[2], d, atol=1e-12)
        assert R[1] @ [0.0, 1.0, 0.0] <= 1e-12  # image down is never world up
    # Looking straight down: up falls back to -Z (image x = +X, image down = +Z).
    np.testing.assert_allclose(look_at_rotation([0.0, -1.0, 0.0]),
                               [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)
    # Looking straight up: up falls back to +Z (image x = +X, image down = -Z).
    np.testing.assert_allclose(look_at_rotation([0.0, 1.0, 0.0]),
                               [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    # An up along the view and along ±Z too: +Y is used (x = z × Y, y = z × x).
    np.testing.assert_allclose(look_at_rotation([0.0, 0.0, -1.0], up=(0.0, 0.0, 1.0)),
                               [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31), affine=st.booleans())
def test_rays_back_project_what_project_projects(seed, affine):
    rng = np.random.default_rng(seed)
    if affine:
        R = _krc(rng)[1]
        cam = CameraMatrix.from_affine(400.0, 380.0, R, rng.normal(size=2) * 0.1, skew=2.0,
                                       offset_px=(W / 2, H / 2))
    else:
        cam = CameraMatrix.from_krc(*_krc(rng, 1.07, 1.0))
    pixels = rng.uniform(0, 1, size=(3, 5, 2)) * [W, H]  # a (3, 5) stack of pixels
    origins, dirs = cam.rays(pixels)
    assert origins.shape == dirs.shape == (3, 5, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    for lam in (0.5, 3.0, 9.0):
        np.testing.assert_allclose(cam.project(origins + lam * dirs), pixels, atol=1e-6)
    # the directions point into the scene: depth grows along them
    assert np.all(cam.depths(origins + dirs) > cam.depths(origins))
    if not affine:
        np.testing.assert_allclose(origins, np.broadcast_to(cam.center, origins.shape),
                                   atol=1e-9)
    # nearest_on_rays: on the ray, and the offset to the given point is perpendicular to it
    E = rng.normal(size=(3, 5, 3)) + [0.0, 1.0, 0.0]
    Xs = cam.nearest_on_rays(pixels, E)
    np.testing.assert_allclose(cam.project(Xs), pixels, atol=1e-6)
    np.testing.assert_allclose(np.einsum("...i,...i", E - Xs, dirs), 0.0, atol=1e-9)


def test_methods_keep_the_shape_of_point_stacks():
    rng = np.random.default_rng(9)
    K, R, center = _krc(rng)
    cam = CameraMatrix.from_krc(K, R, center)
    X = rng.normal(size=(4, 6, 3)) + [0.0, 1.0, 0.0]
    want_px, want_depth = _pixels_by_hand(K, R, center, X)
    np.testing.assert_allclose(cam.project(X), want_px, atol=1e-7)
    np.testing.assert_allclose(cam.depths(X), want_depth, rtol=1e-10)
    xy, dep = cam.project_with_depth(X)
    assert xy.shape == (4, 6, 2) and dep.shape == (4, 6)
    one = X[2, 3]
    assert cam.project(one).shape == (2,) and np.ndim(cam.depths(one)) == 0
    np.testing.assert_allclose(cam.project(one), want_px[2, 3], atol=1e-7)
    # np.asarray gives P, so every function taking a plain P takes the camera too
    np.testing.assert_allclose(C.project(cam, X.reshape(-1, 3)), want_px.reshape(-1, 2),
                               atol=1e-7)
    # a frame change: P' = P F^T for points given in a child frame
    F = np.eye(4)
    F[:3, :3] = C.look_at_matrix([0, 0, 0], [1.0, 0.2, 0.3])
    F[3, :3] = [0.5, -0.2, 1.0]
    child = rng.normal(size=(7, 3))
    np.testing.assert_allclose(cam.in_frame(F).project(child),
                               cam.project(child @ F[:3, :3] + F[3, :3]), atol=1e-7)


def test_bad_matrices_are_vderrors():
    with pytest.raises(vdusd.VdError, match="expected a finite 3x4"):
        CameraMatrix.from_matrix(np.zeros((3, 3)))
    with pytest.raises(vdusd.VdError, match="non-finite"):
        CameraMatrix.from_matrix(np.full((3, 4), np.nan))
    singular = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [1.0, 1.0, 0, 1.0]])
    with pytest.raises(vdusd.VdError, match="not a camera"):
        CameraMatrix.from_matrix(singular)
    cam = CameraMatrix.look_at([0, 0, 5], [0, 0, 0], focal_px=500.0, image_size=(100, 80))
    with pytest.raises(vdusd.VdError, match="points have shape"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(vdusd.VdError, match="image size"):
        CameraMatrix.from_matrix(cam.matrix).to_usd(_in_memory(), "/c")
    stage = _in_memory()
    with pytest.raises(vdusd.VdError, match="conform-window policy 'stretch'"):
        CameraMatrix.from_usd(_author_camera(stage, "/c"), image_size=(10, 10),
                              conform="stretch")


# ----------------------------------------------------------------- P -> USD camera -> P


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31), aspect=st.sampled_from([1.0, 0.9, 1.25]))
@example(seed=10635, aspect=1.0)
def test_camera_matrix_round_trip_through_a_usd_file(tmp_path_factory, seed, aspect):
    """P -> UsdGeomCamera in a file -> fresh stage -> P, for non-square pixels too: the
    camera records the image it was made for, and is read back with that pixel grid."""
    rng = np.random.default_rng(seed)
    K, R, center = _krc(rng, aspect)
    cam = CameraMatrix.from_krc(K, R, center, image_size=(W, H))
    X = _cloud(rng)
    path = tmp_path_factory.mktemp("rt") / "cam.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/World").AddTranslateOp().Set(Gf.Vec3d(1.0, -2.0, 0.5))
    UsdGeom.Scope.Define(stage, "/World/Cams")
    cam.to_usd(stage, "/World/Cams/key", points=X)
    stage.GetRootLayer().Save()
    fresh = Usd.Stage.Open(str(path))
    prim = fresh.GetPrimAtPath("/World/Cams/key")
    frame = np.array(UsdGeom.Xformable(fresh.GetPrimAtPath("/World"))
                     .ComputeLocalToWorldTransform(0), dtype=float)
    back = CameraMatrix.from_usd(prim, image_size=(W, H), frame_xform=frame)
    assert back.image_size == (W, H)
    assert back.relative_difference(cam) < 1e-8
    want, _ = _pixels_by_hand(K, R, center, X)
    # float32 UsdGeomCamera attributes: the measured bound (seed 10635 gave 1.3e-6 px)
    assert np.abs(back.project(X) - want).max() < FLOAT32_BOUND_PER_PIXEL * max(W, H)
    np.testing.assert_allclose(back.K, K, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back.center, center, atol=1e-6)


def test_usdview_error_of_non_square_pixels_is_reported_and_measured():
    """fx != fy cannot be shown by usdview with square pixels: the reported usdview_error_px
    is what the fit policy moves the points by."""
    rng = np.random.default_rng(21)
    K, R, center = _krc(rng, aspect=1.02)
    cam = CameraMatrix.from_krc(K, R, center, image_size=(W, H))
    X = _cloud(rng)
    params = cam.usd_params(points=X)
    stage = _in_memory()
    usd = cam.to_usd(stage, "/cam", points=X)
    fit = C.project_with_usd_camera(usd, X, (W, H), conform="fit")
    moved = np.abs(fit - cam.project(X)).max()
    assert moved == pytest.approx(params.usdview_error_px, rel=1e-3)
    assert params.usdview_error_px > 1.0  # 2 % of the vertical extent of the points
    assert usd.GetPrim().GetCustomDataByKey("vdusd:cameraFromMatrix")["usdviewErrorPx"] == \
        pytest.approx(params.usdview_error_px)
    square = CameraMatrix.from_krc(_krc(rng, aspect=1.0)[0], R, center, image_size=(W, H))
    assert square.usd_params(points=X).usdview_error_px < 1e-3
    # Read at another aspect ratio than it was made for, the camera is conformed by fit.
    assert C.camera_conform_policy(usd, (W, H)) is ConformWindowPolicy.DONT_CONFORM
    assert C.camera_conform_policy(usd, (2 * W, 2 * H)) is ConformWindowPolicy.DONT_CONFORM
    assert C.camera_conform_policy(usd, (W, W)) is ConformWindowPolicy.FIT
    assert C.camera_conform_policy(usd, (W, H), "crop") is ConformWindowPolicy.CROP


# ------------------------------------------------------------------ conform-window policy

#: (policy, image narrower than the aperture?) -> which extent of the aperture is kept,
#: written out from the CameraUtil documentation's pictures, not from the code.
_KEEPS_HEIGHT = {
    ("matchVertically", False): True, ("matchVertically", True): True,
    ("matchHorizontally", False): False, ("matchHorizontally", True): False,
    ("fit", False): True, ("fit", True): False,  # wider image: widen; narrower: heighten
    ("crop", False): False, ("crop", True): True,  # wider image: cut height; narrower: width
}


def _conformed_apertures(hA, vA, W_, H_, policy):
    if policy == "dontConform":
        return hA, vA
    if _KEEPS_HEIGHT[(policy, hA / vA > W_ / H_)]:
        return vA * W_ / H_, vA
    return hA, hA * H_ / W_


def _film_pixels(X_cam, fl, hA, vA, hO, vO, W_, H_, ortho):
    """Pixels of camera-space points (USD: -Z forward) on the film window of apertures
    (hA, vA) and offsets (hO, vO), in mm: perspective film = fl * (x, y) / depth;
    orthographic film = 10 * (x, y) (apertures in tenths of a unit)."""
    film = 10.0 * X_cam[:, :2] if ortho else fl * X_cam[:, :2] / -X_cam[:, 2:3]
    u = W_ * (film[:, 0] - (hO - hA / 2)) / hA
    v = H_ * ((vO + vA / 2) - film[:, 1]) / vA
    return np.column_stack([u, v])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31),
       policy=st.sampled_from(["fit", "crop", "matchVertically", "matchHorizontally",
                               "dontConform"]),
       image=st.sampled_from([(1000, 1000), (1920, 800), (640, 480), (720, 1280)]),
       ortho=st.booleans())
def test_conform_window_with_mismatched_aspect_matches_hand_projection(seed, policy, image,
                                                                       ortho):
    rng = np.random.default_rng(seed)
    fl, hA, vA = rng.uniform(20, 80), 36.0, rng.uniform(18.0, 30.0)  # aspect 1.2 - 2
    hO, vO = rng.uniform(-3, 3), rng.uniform(-2, 2)
    stage = _in_memory()
    cam = _author_camera(stage, "/cam", focalLength=fl, horizontalAperture=hA,
                         verticalAperture=vA, horizontalApertureOffset=hO,
                         verticalApertureOffset=vO,
                         projection="orthographic" if ortho else "perspective")
    T = np.eye(4)  # rigid camera-to-world (row vectors)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[3, :3] = rng.normal(size=3) * 3
    cam.AddTransformOp().Set(Gf.Matrix4d(T.tolist()))
    X_cam = np.column_stack([rng.uniform(-1, 1, (25, 2)), -rng.uniform(2, 9, 25)])
    X_world = X_cam @ T[:3, :3] + T[3, :3]
    W_, H_ = image
    hA2, vA2 = _conformed_apertures(hA, vA, W_, H_, policy)
    want = _film_pixels(X_cam, fl, hA2, vA2, hO, vO, W_, H_, ortho)
    got = CameraMatrix.from_usd(cam, image_size=image, conform=policy).project(X_world)
    np.testing.assert_allclose(got, want, atol=1e-6 * max(image))
    # The same through Gf only: the frustum with its window conformed by hand.
    frustum = cam.GetCamera(Usd.TimeCode.Default()).frustum
    scale = 0.1 if ortho else 1.0 / fl
    frustum.SetWindow(Gf.Range2d(Gf.Vec2d((hO - hA2 / 2) * scale, (vO - vA2 / 2) * scale),
                                 Gf.Vec2d((hO + hA2 / 2) * scale, (vO + vA2 / 2) * scale)))
    m = np.array(frustum.ComputeViewMatrix()) @ np.array(frustum.ComputeProjectionMatrix())
    h = np.hstack([X_world, np.ones((25, 1))]) @ m
    ndc = h[:, :2] / h[:, 3:4]
    gf = np.column_stack([(ndc[:, 0] + 1) * W_ / 2, (1 - ndc[:, 1]) * H_ / 2])
    np.testing.assert_allclose(got, gf, atol=1e-6 * max(image))
    np.testing.assert_allclose(C.project_with_usd_camera(cam, X_world, image, conform=policy),
                               gf, atol=1e-6 * max(image))


def test_default_policy_is_usdviews_fit_and_written_to_a_file(tmp_path):
    """A hand-authored 36 x 24 camera on a square image, saved and reopened: the default P is
    usdview's (fit: the whole 36 mm width is visible, the height grows to 36 mm)."""
    path = tmp_path / "shot.usda"
    stage = Usd.Stage.CreateNew(str(path))
    _author_camera(stage, "/Shot", focalLength=50.0, horizontalAperture=36.0,
                   verticalAperture=24.0)
    stage.GetRootLayer().Save()
    fresh = Usd.Stage.Open(str(path))
    cam = fresh.GetPrimAtPath("/Shot")
    assert USDVIEW_POLICY is ConformWindowPolicy.FIT
    X = np.array([[0.36, 0.24, -5.0], [-0.1, 0.3, -2.0]])  # film (3.6, 2.4) and (-2.5, 7.5) mm
    got = CameraMatrix.from_usd(cam, image_size=(900, 900)).project(X)
    # window 36 x 36 mm onto 900 px: 25 px per mm, centre (450, 450)
    np.testing.assert_allclose(got, [[450 + 3.6 * 25, 450 - 2.4 * 25],
                                     [450 - 2.5 * 25, 450 - 7.5 * 25]], atol=1e-9)
    # without conforming the vertical scale is 900 / 24 px per mm (non-square pixels)
    raw = CameraMatrix.from_usd(cam, image_size=(900, 900), conform="dontConform").project(X)
    np.testing.assert_allclose(raw[0], [450 + 3.6 * 25, 450 - 2.4 * 900 / 24], atol=1e-9)
    # UsdRenderSettings' and CameraUtil's spellings of the same policy
    for name in ("expandAperture", "Fit", ConformWindowPolicy.FIT):
        np.testing.assert_allclose(
            CameraMatrix.from_usd(cam, image_size=(900, 900), conform=name).project(X), got)


def test_conformed_window_keeps_the_centre():
    win = Gf.Range2d(Gf.Vec2d(-1.0, 0.0), Gf.Vec2d(3.0, 1.0))  # 4 x 1, centre (1, 0.5)
    fit = conformed_window(win, "fit", 2.0)  # narrower target: height grows to 2
    assert (tuple(fit.GetMin()), tuple(fit.GetMax())) == ((-1.0, -0.5), (3.0, 1.5))
    crop = conformed_window(win, "crop", 2.0)  # width shrinks to 2
    assert (tuple(crop.GetMin()), tuple(crop.GetMax())) == ((0.0, 0.0), (2.0, 1.0))
    assert tuple(conformed_window(Gf.Vec2d(36, 24), "matchHorizontally", 1.0)) == (36, 36)
    assert tuple(conformed_window(Gf.Vec2d(36, 24), "matchVertically", 1.0)) == (24, 24)
    assert tuple(conformed_window(Gf.Vec2d(36, 24), "dontConform", 1.0)) == (36, 24)


def test_rasteriser_depth_is_in_frame_units_for_any_scale_of_p():
    from vdusd.preview.raster import camera_centre, rasterize

    cam = CameraMatrix.look_at([0.0, 0.0, 4.0], [0.0, 0.0, 0.0], focal_px=200.0,
                               image_size=(100, 100))
    quad = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    for s in (1.0, -3.0, 0.01):
        res = rasterize(quad, tris, cam.matrix * s, 100, 100)
        assert res.depth[50, 50] == pytest.approx(4.0, abs=1e-5)
        centre, finite = camera_centre(cam.matrix * s)
        assert finite and np.allclose(centre, [0.0, 0.0, 4.0])


def test_from_usd_names_the_layer_prim_and_time_of_a_broken_camera():
    stage = _in_memory()
    cam = _author_camera(stage, "/Cam", focalLength=35.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, float("nan"), 0.0), 4.0)  # no camera at t = 4
    with pytest.raises(vdusd.VdError, match=r"/Cam: the camera's projection at time 4 is not"):
        CameraMatrix.from_usd(cam, 4.0, (64, 48))
