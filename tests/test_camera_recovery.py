"""Tests of camera recovery from correspondences (vdusd.authoring.camera_recovery.estimate,
vdusd.authoring.camera_recovery.correspondences, `vdusd recover-camera`).

Ground truth: known cameras built here project known 3D points; the estimators must recover
them. USD outputs are reopened in fresh stages and checked through Gf."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio  # noqa: N813
import pytest
from conftest import look_at_pinhole
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

import vdusd
from vdusd.authoring.camera_recovery import estimate as cr
from vdusd.authoring.camera_recovery.correspondences import load_correspondences
from vdusd.camera import matrix as C  # noqa: N812
from vdusd.cli import main as cli_main

W, H = 1920, 1080
MODELS = list(cr.MODELS)

# A mannequin-like skeleton in a non-planar pose: name -> (parent, offset from parent).
JOINTS = {
    "Hips": (None, (0.0, 1.0, 0.0)), "Spine": ("Hips", (0.0, 0.25, 0.02)),
    "Chest": ("Spine", (0.0, 0.25, -0.02)), "Neck": ("Chest", (0.0, 0.2, 0.0)),
    "Head": ("Neck", (0.0, 0.15, 0.05)), "LShoulder": ("Chest", (0.18, 0.12, 0.0)),
    "LElbow": ("LShoulder", (0.1, -0.25, 0.12)), "LWrist": ("LElbow", (0.05, -0.05, 0.25)),
    "RShoulder": ("Chest", (-0.18, 0.12, 0.0)), "RElbow": ("RShoulder", (-0.2, -0.2, -0.05)),
    "RWrist": ("RElbow", (-0.1, -0.25, 0.05)), "LHip": ("Hips", (0.1, -0.05, 0.0)),
    "LKnee": ("LHip", (0.0, -0.42, 0.15)), "LAnkle": ("LKnee", (0.0, -0.42, -0.05)),
    "RHip": ("Hips", (-0.1, -0.05, 0.0)), "RKnee": ("RHip", (0.0, -0.45, -0.05)),
    "RAnkle": ("RKnee", (0.0, -0.4, -0.12)),
}


def _joint_paths() -> list[str]:
    paths = {}
    for name, (parent, _) in JOINTS.items():
        paths[name] = name if parent is None else f"{paths[parent]}/{name}"
    return [paths[n] for n in JOINTS]


def _skeleton_points() -> tuple[np.ndarray, np.ndarray]:
    pos: dict[str, np.ndarray] = {}
    for name, (parent, off) in JOINTS.items():
        pos[name] = np.asarray(off, float) + (pos[parent] if parent else 0.0)
    X = np.array([pos[n] for n in JOINTS])
    bone = np.array([np.linalg.norm(off) for _, off in JOINTS.values()])
    return X, bone


def _camera(rng, model: str, X: np.ndarray, skew: float = 0.0) -> np.ndarray:
    """A random camera of `model` framing the points X on the W x H image (projective: with
    the given skew, zero by default -- the camera a UsdGeomCamera can hold)."""
    d = rng.normal(size=3)
    d[1] *= 0.4
    d /= np.linalg.norm(d)
    target = X.mean(axis=0)
    dist = rng.uniform(2.5, 6.0)
    center = target - d * dist
    R = C.look_at_matrix(center, target, up=np.array([0.0, 1.0, 0.0]) + rng.normal(size=3) * .1)
    f = dist * rng.uniform(350, 450)
    if model in cr.FIXED_INTRINSICS_MODELS:  # zero skew, square pixels, centred
        K = np.array([[f, 0.0, W / 2], [0.0, f, H / 2], [0.0, 0.0, 1.0]])
        return C.compose(K, R, -R @ center)
    if model == "projective":
        K = np.array([[f, skew, W / 2 + rng.uniform(-60, 60)],
                      [0.0, f * rng.uniform(0.95, 1.05), H / 2 + rng.uniform(-60, 60)],
                      [0.0, 0.0, 1.0]])
        return C.compose(K, R, -R @ center)
    k = f / dist
    ax, ay, s = {"affine": (k, k * 0.97, 2.0), "weak-perspective": (k, k * 1.04, 0.0)}.get(
        model, (k, k, 0.0))
    t2 = -(R[:2] @ target)
    P = C.compose_affine(ax, ay, s, R, t2)
    P[:2, 3] += [W / 2 + rng.uniform(-60, 60), H / 2 + rng.uniform(-60, 60)]
    return P


def _scale(P: np.ndarray, model: str) -> float | None:
    return C.decompose(P).pixels_per_unit[0] if model == "orthographic" else None


def _focal(P: np.ndarray, model: str) -> float | None:
    """The calibrated model's known focal length (px) of the true camera P, else None."""
    return float(C.decompose(P).K[0, 0]) if model == "calibrated" else None


# ------------------------------------------------------------------------------ estimators

def test_normalizing_similarity():
    rng = np.random.default_rng(0)
    for d in (2, 3):
        pts = rng.normal(size=(20, d)) * 7 + 3
        T = cr.normalizing_similarity(pts)
        q = pts @ T[:d, :d].T + T[:d, d]
        np.testing.assert_allclose(q.mean(axis=0), 0, atol=1e-12)
        assert np.mean(np.linalg.norm(q, axis=1)) == pytest.approx(np.sqrt(d))


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("n", ["min", 4, 20])
def test_noise_free_round_trip(model, n):
    m = cr.get_model(model)
    k = m.min_points if n == "min" else n
    if k < m.min_points:
        pytest.skip("fewer points than the model needs")
    rng = np.random.default_rng(100 * MODELS.index(model) + k)
    X_all, _ = _skeleton_points()
    X = np.vstack([X_all, X_all[:3] + np.array([0.05, 0.02, 0.1])])
    P = _camera(rng, model, X)
    idx = rng.choice(len(X), k, replace=False)
    x = C.project(P, X[idx])
    est = cr.recover_camera(X[idx], x, model, image_size=(W, H), scale=_scale(P, model),
                            focal_px=_focal(P, model))
    assert est.rms_px < 1e-6
    assert est.model.token == C.model_token(model)
    if k == 3:
        # Three points always lie in a plane: two mirror cameras fit exactly (a Necker pair);
        # the estimator warns and P is one of the refined flips.
        assert any("coplanar" in w for w in est.warnings)
        cands = [cr.refine(c, X[idx], x, m, _scale(P, model))
                 for c in cr.linear_candidates(X[idx], x, m, _scale(P, model))]
        assert min(C.relative_difference(P, c) for c in cands) < 1e-8
    else:
        assert C.relative_difference(P, est.P) < 1e-8


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(6, 30))
def test_noise_free_projective_property(seed, n):
    rng = np.random.default_rng(seed)
    X = np.array([0.0, 1.0, 0.0]) + rng.normal(size=(n, 3)) * [0.3, 0.5, 0.2]
    P = _camera(rng, "projective", X)
    est = cr.recover_camera(X, C.project(P, X), "projective", image_size=(W, H))
    assert C.relative_difference(P, est.P) < 1e-8
    d, d0 = est.decomposition, C.decompose(P)
    np.testing.assert_allclose(d.center, d0.center, atol=1e-7)
    np.testing.assert_allclose(est.view_direction, d0.view_direction, atol=1e-9)


@pytest.mark.parametrize("model", ["weak-perspective", "scaled-orthographic", "orthographic"])
def test_constraints_are_enforced_with_noise(model):
    rng = np.random.default_rng(7)
    X, _ = _skeleton_points()
    P = _camera(rng, model, X)
    # Pixels from a perspective camera plus noise: no camera of the model fits exactly.
    Pp = _camera(np.random.default_rng(8), "projective", X)
    x = 0.5 * C.project(P, X) + 0.5 * C.project(Pp, X) + rng.normal(size=(len(X), 2))
    scale = _scale(P, model)
    est = cr.recover_camera(X, x, model, image_size=(W, H), scale=scale)
    M = est.P[:2, :3] / est.P[2, 3]
    assert abs(M[0] @ M[1]) < 1e-9 * (M[0] @ M[0])  # orthogonal rows
    n1, n2 = np.linalg.norm(M, axis=1)
    if model != "weak-perspective":
        assert n1 == pytest.approx(n2, rel=1e-12)
    if model == "orthographic":
        assert n1 == pytest.approx(scale, rel=1e-12)
    np.testing.assert_allclose(est.P[2], [0, 0, 0, 1], atol=1e-15)
    # Refinement never loses against the linear solution.
    lin = cr.rms_px(cr.reprojection_residuals(est.P_linear, X, x))
    assert est.rms_px <= lin + 1e-12


def test_refinement_reaches_the_ml_floor_on_average():
    rng = np.random.default_rng(3)
    ratios, ratios10 = [], []
    for _ in range(30):
        X = np.array([0.0, 1.0, 0.0]) + rng.normal(size=(20, 3)) * [0.3, 0.5, 0.2]
        P = _camera(rng, "projective", X)
        x = C.project(P, X) + rng.normal(size=(20, 2))
        est = cr.recover_camera(X, x, "projective", image_size=(W, H))
        ratios.append(est.rms_px_11dof / cr.ml_floor(1.0, "projective", 20))
        ratios10.append(est.rms_px / cr.ml_floor(1.0, cr.ZERO_SKEW_PROJECTIVE, 20))
        lin = cr.rms_px(cr.reprojection_residuals(est.P_linear, X, x))
        assert est.rms_px_11dof <= lin + 1e-12
        assert est.rms_px_11dof <= est.rms_px + 1e-12  # the 11-DOF fit has one more freedom
    # rms^2 * 2n / (2n - k) estimates sigma^2: the ratio is ~1 (sampling spread ~3% here), for
    # the 11-DOF fit and for the written zero-skew camera (the true cameras have zero skew).
    assert 0.9 < np.sqrt(np.mean(np.square(ratios))) < 1.1
    assert 0.9 < np.sqrt(np.mean(np.square(ratios10))) < 1.1
    assert cr.rms_px(np.array([3.0, 4.0])) == pytest.approx(np.sqrt(25 / 4))


@pytest.mark.parametrize("model", ["projective", "affine", "weak-perspective",
                                   "scaled-orthographic"])
def test_mannequin_sketches(model):
    """3D points off by 4% of their bone length (a mannequin, not the character) still give a
    camera in front of the points looking the right way."""
    X, bone = _skeleton_points()
    rng = np.random.default_rng(11)
    axis_err, aim_err = [], []
    for _ in range(8):
        P = _camera(rng, "projective", X)
        x = C.project(P, X)
        assert np.all((x > 0) & (x < [W, H]))
        dirs = rng.normal(size=X.shape)
        dirs /= np.linalg.norm(dirs, axis=1)[:, None]
        Xm = X + dirs * (0.04 * np.maximum(bone, 0.15))[:, None]
        est = cr.recover_camera(Xm, x, model, image_size=(W, H))
        truth = C.decompose(P)
        axis_err.append(np.degrees(np.arccos(np.clip(est.view_direction @ truth.view_direction,
                                                     -1, 1))))
        if model == "projective":
            assert np.all(C.depths(est.P, X) > 0)  # in front
            u = X.mean(axis=0) - est.center
            u0 = X.mean(axis=0) - truth.center
            aim_err.append(np.degrees(np.arccos(np.clip(
                u @ u0 / np.linalg.norm(u) / np.linalg.norm(u0), -1, 1))))
        assert est.rms_px < 20.0
    if model == "projective":
        # The direction from the centre to the character is accurate; the principal axis
        # (eq. 3.12) trades off against the free principal point, so it is looser.
        assert max(aim_err) < 5.0
        assert np.median(axis_err) < 15.0
    else:
        assert max(axis_err) < 15.0


def test_too_few_points_names_the_minimum():
    X, _ = _skeleton_points()
    P = _camera(np.random.default_rng(0), "projective", X)
    x = C.project(P, X)
    for model, minimum in [("projective", 6), ("affine", 4), ("weak-perspective", 4),
                           ("scaled-orthographic", 3), ("orthographic", 3)]:
        with pytest.raises(vdusd.VdError, match=f"at least {minimum} points, got {minimum - 1}"):
            cr.recover_camera(X[:minimum - 1], x[:minimum - 1], model, scale=100.0)


def test_bad_inputs_of_the_estimator():
    X, _ = _skeleton_points()
    P = _camera(np.random.default_rng(0), "projective", X)
    x = C.project(P, X)
    with pytest.raises(vdusd.VdError, match="needs its scale"):
        cr.recover_camera(X, x, "orthographic")
    with pytest.raises(vdusd.VdError, match="collinear"):
        line = np.outer(np.linspace(0, 1, 8), [1.0, 2.0, 3.0])
        cr.recover_camera(line, C.project(P, line), "scaled-orthographic")
    plane = np.column_stack([np.random.default_rng(1).normal(size=(10, 2)), np.zeros(10)])
    with pytest.raises(vdusd.VdError, match="coplanar"):
        cr.recover_camera(plane, C.project(P, plane), "projective")
    with pytest.raises(vdusd.VdError, match="unknown camera model"):
        cr.recover_camera(X, x, "fisheye")
    with pytest.raises(vdusd.VdError, match="finite"):
        Xn = X.copy()
        Xn[0, 0] = np.nan
        cr.recover_camera(Xn, x, "affine")


def test_coplanar_points_warn_and_both_flips_are_tried():
    rng = np.random.default_rng(5)
    plane = np.column_stack([rng.normal(size=(12, 2)) * 0.4, rng.normal(size=12) * 0.004])
    P = _camera(rng, "scaled-orthographic", plane)
    x = C.project(P, plane)
    est = cr.recover_camera(plane, x, "scaled-orthographic", image_size=(W, H))
    assert any("coplanar" in w for w in est.warnings)
    assert est.rms_px < 1e-6
    cands = cr.linear_candidates(plane, x, cr.get_model("scaled-orthographic"))
    assert len(cands) >= 2
    # The flips see the plane from mirrored directions.
    vs = [C.decompose(c).view_direction for c in cands]
    assert min(vs[0] @ v for v in vs[1:]) < 0.999


def test_reflection_fixes_a_camera_behind_planar_points():
    """§3.4: for (nearly) planar points the reflection P·S of a camera through their plane
    projects them the same way, with the points on the other side of the camera."""
    rng = np.random.default_rng(9)
    plane = np.column_stack([rng.normal(size=(10, 2)) * 0.4, np.zeros(10)]) + np.array([0, 1, 0])
    P = _camera(rng, "projective", plane)
    S = cr.reflection_through_plane(plane)
    Q = P @ S
    np.testing.assert_allclose(C.project(Q, plane), C.project(P, plane), atol=1e-9)
    assert np.all(C.depths(P, plane) > 0) and np.all(C.depths(Q, plane) < 0)


def test_camera_behind_the_points_is_flipped(monkeypatch):
    """A linear solution with the points behind the camera is replaced by its reflection
    through the points' plane and refined: the result is in front and fits."""
    rng = np.random.default_rng(4)
    X = np.column_stack([rng.normal(size=(14, 2)) * 0.4, rng.normal(size=14) * 0.03])
    X = X + np.array([0.0, 1.0, 0.0])
    P = _camera(rng, "projective", X)
    x = C.project(P, X)
    mirrored = C.normalize_matrix(P @ cr.reflection_through_plane(X))
    assert np.all(C.depths(mirrored, X) < 0)
    monkeypatch.setattr(cr, "linear_candidates", lambda *a, **k: [mirrored])
    est = cr.recover_camera(X, x, "projective", image_size=(W, H))
    assert np.all(C.depths(est.P, X) > 0)
    assert est.flipped
    assert est.rms_px < 1e-6
    assert C.relative_difference(P, est.P) < 1e-6
    assert any("behind" in w for w in est.warnings)


def test_ransac_rejects_misclicks():
    X, _ = _skeleton_points()
    rng = np.random.default_rng(2)
    for model in ("projective", "scaled-orthographic"):
        P = _camera(rng, model, X)
        x = C.project(P, X) + rng.normal(size=(len(X), 2)) * 0.5
        bad = [2, 9, 13]
        x[bad] += [[80.0, -40.0], [-60.0, 90.0], [120.0, 10.0]]
        est = cr.recover_camera(X, x, model, image_size=(W, H), ransac=True)
        assert est.rejected == bad
        assert est.rms_px < 1.0
        plain = cr.recover_camera(X, x, model, image_size=(W, H))
        assert plain.rms_px > 10.0
    with pytest.raises(vdusd.VdError, match="RANSAC"):
        cr.recover_camera(X[:7], x[:7], "projective", ransac=True)


def test_ml_floor():
    assert cr.ml_floor(1.0, "projective", 11) == pytest.approx(np.sqrt(0.5))
    assert cr.ml_floor(2.0, "affine", 8) == pytest.approx(2 * np.sqrt(0.5))


# -------------------------------------------------------------------- correspondence files

def _character(tmp_path, with_mesh: bool = True) -> tuple[str, np.ndarray, np.ndarray]:
    """A character stage: /Character (transformed Xform) / Skel (transformed Skeleton) with
    the mannequin joints as rest transforms, and /Character/Body with the joints as points.
    Returns (path, joint positions in the /Character frame, world transform of /Character)."""
    X, _ = _skeleton_points()
    path = str(tmp_path / "character.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    char = UsdGeom.Xform.Define(stage, "/Character")
    char.AddTranslateOp().Set(Gf.Vec3d(2.0, 0.0, -3.0))
    char.AddRotateYOp().Set(35.0)
    skel = UsdSkel.Skeleton.Define(stage, "/Character/Skel")
    skel.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.1, 0.0))
    paths = _joint_paths()
    skel.CreateJointsAttr(paths)
    local = []
    pos = {}
    for name, (parent, off) in JOINTS.items():
        pos[name] = np.asarray(off) + (pos[parent] if parent else 0.0)
        local.append(Gf.Matrix4d().SetTranslate(Gf.Vec3d(*off)))
    skel.CreateRestTransformsAttr(local)
    skel.CreateBindTransformsAttr(local)
    if with_mesh:
        mesh = UsdGeom.Mesh.Define(stage, "/Character/Body")
        mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in (X + np.array([0.0, 0.1, 0.0]))])
    stage.GetRootLayer().Save()
    frame = np.array(char.ComputeLocalToWorldTransform(0), dtype=float)
    return path, X + np.array([0.0, 0.1, 0.0]), frame


def _write_json(path, doc) -> str:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(doc, f)
    return str(path)


def test_joints_and_vertices_resolve_in_the_view_space_frame(tmp_path):
    char_path, Xc, _ = _character(tmp_path)
    stage = Usd.Stage.Open(char_path)
    pts = [{"joint": "Hips/Spine/Chest/Neck/Head", "pixel": [1, 1]},
           {"joint": "LKnee", "pixel": [2, 2]},
           {"vertex": 5, "pixel": [3, 3]},
           {"world": [1, 2, 3], "pixel": [4, 4], "name": "prop"}]
    f = _write_json(tmp_path / "c.json", {"image": {"width": W, "height": H}, "points": pts})
    corr = load_correspondences(f, stage=stage)
    names = list(JOINTS)
    np.testing.assert_allclose(corr.points3d[0], Xc[names.index("Head")], atol=1e-12)
    np.testing.assert_allclose(corr.points3d[1], Xc[names.index("LKnee")], atol=1e-12)
    np.testing.assert_allclose(corr.points3d[2], Xc[5], atol=1e-6)  # float32 mesh points
    np.testing.assert_allclose(corr.points3d[3], [1, 2, 3])
    assert corr.names == ["Hips/Spine/Chest/Neck/Head", "LKnee", "vertex 5", "prop"]
    assert corr.kinds == ["joint", "joint", "vertex", "world"]
    assert corr.skeleton_path == "/Character/Skel" and corr.mesh_path == "/Character/Body"


def _bad_docs(png: str):
    good_pt = {"world": [0, 1, 0], "pixel": [10, 10]}
    img = {"width": W, "height": H}
    return [
        ({"points": [good_pt]}, r"/image: got null"),
        ({"image": {"width": 0, "height": H}, "points": [good_pt]}, r"/image/width: got 0"),
        ({"image": {"width": W, "height": "x"}, "points": [good_pt]}, r"/image/height"),
        ({"image": img, "points": []}, r"/points: got \[\]"),
        ({"image": img, "points": [{"pixel": [1, 1]}]}, r"/points/0: has none"),
        ({"image": img, "points": [{"world": [0, 0, 0], "joint": "Hips", "pixel": [1, 1]}]},
         r"/points/0: has world, joint"),
        ({"image": img, "points": [{"world": [0, 0], "pixel": [1, 1]}]},
         r"/points/0/world: got \[0, 0\], expected a list of 3"),
        ({"image": img, "points": [good_pt, {"world": [0, 0, 0], "pixel": [1, 5000]}]},
         r"/points/1/pixel: \[1.0, 5000.0\] lies outside the 1920x1080 image"),
        ({"image": img, "points": [{"world": [0, 0, "a"], "pixel": [1, 1]}]},
         r"/points/0/world/2: got \"a\""),
        ({"image": img, "points": [{"joint": "Hips", "pixel": [1, 1]}]},
         r"/points/0/joint: a 'joint' point needs the character stage"),
        ({"image": img, "points": [{"vertex": 3, "pixel": [1, 1]}]}, r"needs the character"),
        ({"image": img, "points": [{"world": [0, 0, 0], "pixel": [1, 1], "color": 1}]},
         r"/points/0/color: unknown key"),
        ({"image": {**img, "path": png}, "points": [good_pt]},
         r"/image: the image .* is 64x32 pixels but the file says 1920x1080"),
        ({"image": {**img, "path": "missing.png"}, "points": [good_pt]},
         r"/image/path: image .*missing.png does not exist"),
        ({"image": {**img, "pixels_per_unit": -1}, "points": [good_pt]},
         r"/image/pixels_per_unit: got -1.0"),
    ]


def _png(tmp_path, w=64, h=32) -> str:
    path = str(tmp_path / "sketch.png")
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, 3, oiio.UINT8))
    assert buf.write(path)
    return path


def test_bad_correspondence_files(tmp_path):
    png = _png(tmp_path)
    for i, (doc, pattern) in enumerate(_bad_docs(os.path.basename(png))):
        f = _write_json(tmp_path / f"bad{i}.json", doc)
        with pytest.raises(vdusd.VdError, match=pattern) as info:
            load_correspondences(f)
        assert f in str(info.value)
    (tmp_path / "broken.json").write_text('{"image": ')
    with pytest.raises(vdusd.VdError, match="not valid JSON"):
        load_correspondences(tmp_path / "broken.json")
    with pytest.raises(vdusd.VdError, match="does not exist"):
        load_correspondences(tmp_path / "nothing.json")


def test_bad_stage_references(tmp_path):
    char_path, _, _ = _character(tmp_path)
    stage = Usd.Stage.Open(char_path)
    img = {"width": W, "height": H}
    cases = [
        ([{"joint": "Tail", "pixel": [1, 1]}], r"/points/0/joint: no joint 'Tail'"),
        ([{"vertex": 999, "pixel": [1, 1]}], r"/points/0/vertex: got 999, expected a vertex "
                                             r"index in \[0, 17\)"),
        ([{"vertex": -1, "pixel": [1, 1]}], r"got -1"),
    ]
    for i, (pts, pattern) in enumerate(cases):
        f = _write_json(tmp_path / f"s{i}.json", {"image": img, "points": pts})
        with pytest.raises(vdusd.VdError, match=pattern):
            load_correspondences(f, stage=stage)
    f = _write_json(tmp_path / "sk.json", {"image": img, "skeleton": "/Character/Body",
                                           "points": [{"joint": "Hips", "pixel": [1, 1]}]})
    with pytest.raises(vdusd.VdError, match="not a Skeleton"):
        load_correspondences(f, stage=stage)


# ------------------------------------------------------------------------------------- CLI

def _sketch_case(tmp_path, noise: float = 0.0, skew: float = 0.0):
    """A character stage, a camera in /Character's frame and a correspondence file mixing
    joint, vertex and world points. Returns (json path, character path, P, frame)."""
    char_path, Xc, frame = _character(tmp_path)
    rng = np.random.default_rng(21)
    P = _camera(rng, "projective", Xc, skew=skew)
    x = C.project(P, Xc) + rng.normal(size=(len(Xc), 2)) * noise
    png = _png(tmp_path, W, H)
    paths = _joint_paths()
    pts = []
    for i in range(len(Xc)):
        if i % 3 == 0:
            pts.append({"joint": paths[i], "pixel": x[i].tolist()})
        elif i % 3 == 1:
            pts.append({"vertex": i, "pixel": x[i].tolist(), "name": list(JOINTS)[i]})
        else:
            pts.append({"world": Xc[i].tolist(), "pixel": x[i].tolist()})
    doc = {"image": {"path": os.path.basename(png), "width": W, "height": H}, "points": pts}
    return _write_json(tmp_path / "front.json", doc), char_path, P, frame, Xc


def test_cli_end_to_end(tmp_path, capsys):
    # The ground-truth camera has a skew of 1.5 px, which a USD camera cannot hold.
    f, char_path, P, frame, Xc = _sketch_case(tmp_path, skew=1.5)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "viewspace.usda"
    rc = cli_main(["recover-camera", f, "--model", "projective", "--stage", char_path,
                   "--name", "Front", "-o", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("model", "rms_px", "center", "view_direction", "focal_px", "camera_matrix",
                "camera_prim"):
        assert key in summary
    assert summary["model"] == "projective"
    # The 11-DOF fit recovers the skewed truth; the written camera is its zero-skew refinement.
    assert summary["rms_px_11dof"] < 1e-4  # float32 mesh points
    assert C.relative_difference(np.array(summary["camera_matrix_11dof"]), P) < 1e-5
    written = np.array(summary["camera_matrix"])
    assert abs(C.decompose(written).skew) < 1e-9 * C.decompose(written).focal_px[0]
    assert summary["rms_px_11dof"] < summary["rms_px"] < 1.0
    assert summary["skew_error_px"] < 1e-9
    assert summary["camera_prim"] == "/Character/ViewSpace/KeyCameras/Front"
    truth = C.decompose(P)
    np.testing.assert_allclose(summary["center"], C.decompose(written).center, atol=1e-9)
    # dropping a 1.5 px skew moves the camera a little (here ~0.5 % of the distance)
    dist = np.linalg.norm(truth.center - Xc.mean(axis=0))
    assert np.linalg.norm(np.array(summary["center"]) - truth.center) < 0.02 * dist
    assert np.degrees(np.arccos(np.dot(summary["view_direction"], truth.view_direction))) < 1.0

    # Reopen the layer alone, then composed over the character.
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == []
    alone = Usd.Stage.Open(str(out))
    kv = alone.GetPrimAtPath("/Character/ViewSpace/Front")
    assert kv.GetTypeName() == "VdKeyView"
    assert alone.GetPrimAtPath("/Character/ViewSpace").GetTypeName() == "VdViewSpace"
    assert alone.GetPrimAtPath("/Character/ViewSpace/KeyCameras").GetTypeName() == "Scope"
    np.testing.assert_allclose(np.array(kv.GetAttribute("vd:cameraMatrix").Get()).reshape(3, 4),
                               np.array(summary["camera_matrix"]))
    assert tuple(kv.GetAttribute("vd:imageSize").Get()) == (W, H)
    assert kv.GetAttribute("vd:projection").Get() == "perspective"
    assert kv.GetAttribute("vd:sketch").Get().path == "../sketch.png"
    np.testing.assert_allclose(kv.GetAttribute("vd:direction").Get(),
                               summary["view_direction"], atol=1e-12)
    look = np.array(kv.GetAttribute("vd:lookAt").Get())
    est = C.decompose(written)
    assert np.linalg.norm(np.cross(look - est.center, est.view_direction)) < 1e-9
    assert info_rms(kv) == pytest.approx((summary["rms_px"], summary["rms_px_11dof"]))
    assert kv.GetRelationship("vd:camera").GetTargets() == [
        Sdf.Path("/Character/ViewSpace/KeyCameras/Front")]
    info = kv.GetCustomDataByKey("vdusd:cameraRecovery")
    assert info["model"] == "projective"
    assert info["distance"] == pytest.approx(np.linalg.norm(look - est.center), rel=1e-6)

    shot = Usd.Stage.CreateInMemory()
    shot.GetRootLayer().subLayerPaths = [str(out), char_path]
    cam = UsdGeom.Camera(shot.GetPrimAtPath("/Character/ViewSpace/KeyCameras/Front"))
    assert shot.GetPrimAtPath("/Character").GetTypeName() == "Xform"
    X_world = Xc @ frame[:3, :3] + frame[3, :3]
    pix = C.project_with_usd_camera(cam, X_world, (W, H))
    # The USD camera IS the written P (vd:cameraMatrix): same pixels, same RMS as reported.
    assert np.abs(pix - C.project(written, Xc)).max() < 1e-5
    clicked = np.array([p["pixel"] for p in json.loads(Path(f).read_text())["points"]])
    rms_usd = np.sqrt(np.sum((pix - clicked) ** 2) / (2 * len(clicked)))
    assert rms_usd == pytest.approx(summary["rms_px"], abs=1e-5)


def info_rms(kv):
    info = kv.GetCustomDataByKey("vdusd:cameraRecovery")
    return info["rmsPx"], info["rmsPx11Dof"]


def test_cli_human_output_and_warnings(tmp_path, capsys):
    f, char_path, _, _, _ = _sketch_case(tmp_path, noise=0.7)
    out = tmp_path / "affine.usda"
    rc = cli_main(["recover-camera", f, "--model", "scaled-orthographic", "--stage", char_path,
                   "-o", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "reprojection RMS" in text and "view direction" in text and "px per unit" in text
    fresh = Usd.Stage.Open(str(out))
    cam = UsdGeom.Camera(fresh.GetPrimAtPath("/Character/ViewSpace/KeyCameras/front"))
    assert cam.GetProjectionAttr().Get() == "orthographic"


def test_cli_ransac_reports_rejected_points(tmp_path, capsys):
    f, char_path, _, _, _ = _sketch_case(tmp_path, noise=0.3)
    doc = json.loads(Path(f).read_text())
    doc["points"][4]["pixel"][0] += 90.0
    f2 = _write_json(tmp_path / "misclick.json", doc)
    out = tmp_path / "r.usda"
    rc = cli_main(["recover-camera", f2, "--stage", char_path, "--ransac", "-o", str(out),
                   "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert [r["index"] for r in summary["rejected"]] == [4]
    assert summary["rejected"][0]["name"] == list(JOINTS)[4]


def _listing(folder):
    return sorted(os.listdir(folder))


@pytest.mark.parametrize("case", ["too_few", "bad_json", "no_stage", "missing_stage",
                                  "bad_name", "ortho_no_scale", "bad_viewspace"])
def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, case):
    f, char_path, _, _, _ = _sketch_case(tmp_path)
    out = tmp_path / "out.usda"
    out.write_text("#usda 1.0\n")  # an old output must stay intact
    before = _listing(tmp_path)
    args = ["recover-camera", f, "--stage", char_path, "-o", str(out)]
    if case == "too_few":
        doc = json.loads(Path(f).read_text())
        doc["points"] = doc["points"][:5]
        args[1] = _write_json(tmp_path / "few.json", doc)
        before = _listing(tmp_path)
        expect = "at least 6 points, got 5"
    elif case == "bad_json":
        (tmp_path / "b.json").write_text("[1, 2")
        args[1] = str(tmp_path / "b.json")
        before = _listing(tmp_path)
        expect = "not valid JSON"
    elif case == "no_stage":
        args = ["recover-camera", f, "-o", str(out)]
        expect = "needs the character stage"
    elif case == "missing_stage":
        args[3] = str(tmp_path / "nope.usda")
        expect = "no such file"
    elif case == "bad_name":
        args += ["--name", "1 bad"]
        expect = "not a valid prim name"
    elif case == "ortho_no_scale":
        args += ["--model", "orthographic"]
        expect = "needs its scale"
    else:
        args += ["--viewspace", "relative/path"]
        expect = "not an absolute prim path"
    rc = cli_main(args)
    assert rc == 2
    err = capsys.readouterr().err
    assert expect in err
    assert len(err.strip().splitlines()) == 1
    assert _listing(tmp_path) == before
    assert out.read_text() == "#usda 1.0\n"


def test_perspective_from_affine_start_is_in_front():
    X, _ = _skeleton_points()
    rng = np.random.default_rng(13)
    P = _camera(rng, "projective", X)
    x = C.project(P, X)
    Q = cr.perspective_from_affine(X, x)
    assert np.all(C.depths(Q, X) > 0)
    np.testing.assert_allclose(C.project(Q, X.mean(axis=0)[None]),
                               C.project(cr.linear_candidates(X, x, cr.MODELS[
                                   "scaled-orthographic"])[0], X.mean(axis=0)[None]), atol=1e-6)
    refined = cr.refine(Q, X, x, "projective")
    assert C.relative_difference(P, refined) < 1e-6


# ------------------------------------------------------- review fixes (issue 7 follow-up)

def test_projective_writes_the_zero_skew_refinement():
    """A skewed truth: the 11-DOF fit recovers it exactly, the written camera is the zero-skew
    camera minimising the reprojection error (better than simply dropping the skew), and the
    USD camera built from it reproduces it."""
    X, _ = _skeleton_points()
    rng = np.random.default_rng(31)
    P = _camera(rng, "projective", X, skew=4.0)
    x = C.project(P, X)
    est = cr.recover_camera(X, x, "projective", image_size=(W, H))
    assert C.relative_difference(P, est.P_11dof) < 1e-8
    assert est.rms_px_11dof < 1e-6
    d = est.decomposition
    assert abs(d.skew) < 1e-9 * d.focal_px[0]
    assert est.rms_px == pytest.approx(cr.rms_px(cr.reprojection_residuals(est.P, X, x)))
    dropped = C.decompose(P)
    K0 = dropped.K.copy()
    K0[0, 1] = 0.0
    naive = cr.rms_px(cr.reprojection_residuals(C.compose(K0, dropped.R, dropped.t), X, x))
    assert 0 < est.rms_px < naive
    # a local minimum of the 10-DOF problem: refining again does not improve it
    again = cr.refine(est.P, X, x, cr.ZERO_SKEW_PROJECTIVE)
    assert cr.rms_px(cr.reprojection_residuals(again, X, x)) >= est.rms_px - 1e-9
    stage = Usd.Stage.CreateInMemory()
    cam = C.define_usd_camera_from_matrix(stage, "/cam", est.P, (W, H), points=X)
    assert np.abs(C.project_with_usd_camera(cam, X, (W, H)) - C.project(est.P, X)).max() < 1e-5
    # the affine family has no 11-DOF camera
    A = cr.recover_camera(X, x, "affine", image_size=(W, H))
    assert A.P_11dof is None and A.rms_px_11dof is None


@pytest.mark.parametrize("value", [0.0, -3.0, float("nan"), float("inf")])
def test_ransac_threshold_must_be_finite_and_positive(value):
    X, _ = _skeleton_points()
    P = _camera(np.random.default_rng(0), "projective", X)
    with pytest.raises(vdusd.VdError, match=r"RANSAC threshold .* must be a finite number > 0"):
        cr.recover_camera(X, C.project(P, X), "projective", ransac=True,
                          ransac_threshold_px=value)


def test_poor_fit_warns_and_names_the_worst_points():
    X, _ = _skeleton_points()
    rng = np.random.default_rng(2)
    P = _camera(rng, "projective", X)
    x = C.project(P, X) + rng.normal(size=(len(X), 2)) * 0.5
    names = list(JOINTS)
    clean = cr.recover_camera(X, x, "projective", image_size=(W, H), names=names)
    assert not any("poor fit" in w for w in clean.warnings)
    x[9] += [-150.0, 120.0]  # one mis-click
    est = cr.recover_camera(X, x, "projective", image_size=(W, H), names=names)
    warn = [w for w in est.warnings if "poor fit" in w]
    assert len(warn) == 1
    worst = int(np.argmax(est.residuals_px))
    assert f"{worst} ({names[worst]})" in warn[0] and "--ransac" in warn[0]
    assert "0.5% of the image diagonal" in warn[0]
    fixed = cr.recover_camera(X, x, "projective", image_size=(W, H), names=names, ransac=True)
    assert fixed.rejected == [9]
    assert not any("poor fit" in w for w in fixed.warnings)


def test_coplanar_error_message_grammar():
    P = _camera(np.random.default_rng(0), "projective", _skeleton_points()[0])
    plane = np.column_stack([np.random.default_rng(1).normal(size=(10, 2)), np.zeros(10)])
    with pytest.raises(vdusd.VdError, match="an affine camera is not determined"):
        cr.recover_camera(plane, C.project(P, plane), "affine")
    with pytest.raises(vdusd.VdError, match="a projective camera is not determined"):
        cr.recover_camera(plane, C.project(P, plane), "projective")


def test_image_folder_and_missing_skeleton_messages(tmp_path):
    img = {"width": W, "height": H}
    (tmp_path / "sketches").mkdir()
    f = _write_json(tmp_path / "d.json", {"image": {**img, "path": "sketches"},
                                          "points": [{"world": [0, 1, 0], "pixel": [1, 1]}]})
    with pytest.raises(vdusd.VdError, match=r"/image/path: image .*sketches is a folder"):
        load_correspondences(f)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Mesh.Define(stage, "/Body").CreatePointsAttr([(0, 0, 0)])
    f = _write_json(tmp_path / "j.json", {"image": img,
                                          "points": [{"joint": "Hips", "pixel": [1, 1]}]})
    with pytest.raises(vdusd.VdError, match="no Skeleton prim to resolve 'joint' points"):
        load_correspondences(f, stage=stage)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _expect_exit_2(capsys, args, expect: str) -> str:
    rc = cli_main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert expect in err, err
    assert len(err.strip().splitlines()) == 1, err
    return err


def _shot_over_character(tmp_path, char_path, extra=()) -> Path:
    """shot.usda: a root layer that sublayers `extra` layers and the character, authoring no
    metadata of its own."""
    shot = tmp_path / "shot.usda"
    layer = Sdf.Layer.CreateNew(str(shot))
    layer.subLayerPaths = [*map(str, extra), str(char_path)]
    layer.Save()
    return shot


@pytest.mark.parametrize("case", ["out_is_stage", "out_is_sublayer", "viewspace_property",
                                  "viewspace_variant", "viewspace_is_mesh", "name_exists",
                                  "key_camera_exists", "ransac_zero", "ransac_nan",
                                  "ransac_negative", "ppu_inf"])
def test_cli_refuses_and_writes_nothing(tmp_path, capsys, case):
    f, char_path, _, _, _ = _sketch_case(tmp_path)
    out = tmp_path / "out.usda"
    stage_arg = char_path
    args = None
    if case in ("name_exists", "key_camera_exists"):
        first = tmp_path / "front_view.usda"
        assert cli_main(["recover-camera", f, "--stage", char_path, "--name", "Front",
                         "-o", str(first), "--quiet"]) == 0
        if case == "key_camera_exists":  # the key view prim is gone, its camera remains
            layer = Sdf.Layer.FindOrOpen(str(first))
            del layer.GetPrimAtPath("/Character/ViewSpace").nameChildren["Front"]
            layer.Save()
        stage_arg = str(_shot_over_character(tmp_path, char_path, [first]))
    elif case == "out_is_sublayer":
        stage_arg = str(_shot_over_character(tmp_path, char_path))
    before = _snapshot(tmp_path)
    args = ["recover-camera", f, "--stage", stage_arg, "-o", str(out)]
    if case == "out_is_stage":
        args[-1] = char_path
        expect = "refusing to overwrite an input"
    elif case == "out_is_sublayer":
        args[-1] = char_path
        expect = "used by the --stage stage; refusing to overwrite an input"
    elif case == "viewspace_property":
        args += ["--viewspace", "/A.b"]
        expect = "not an absolute prim path"
    elif case == "viewspace_variant":
        args += ["--viewspace", "/A{v=x}B"]
        expect = "not an absolute prim path"
    elif case == "viewspace_is_mesh":
        args += ["--viewspace", "/Character/Body"]
        expect = "names an existing Mesh in --stage, expected a VdViewSpace"
    elif case == "name_exists":
        args += ["--name", "Front"]
        expect = "/Character/ViewSpace/Front: a key view named 'Front' already exists"
    elif case == "key_camera_exists":
        args += ["--name", "Front"]
        expect = "a key camera named 'Front' already exists"
    elif case == "ransac_zero":
        args += ["--ransac", "--ransac-threshold", "0"]
        expect = "--ransac-threshold 0.0 must be a finite number of pixels > 0"
    elif case == "ransac_nan":
        args += ["--ransac", "--ransac-threshold", "nan"]
        expect = "--ransac-threshold nan must be"
    elif case == "ransac_negative":
        args += ["--ransac-threshold", "-2"]
        expect = "--ransac-threshold -2.0 must be"
    else:
        args += ["--model", "orthographic", "--pixels-per-unit", "inf"]
        expect = "--pixels-per-unit inf must be"
    _expect_exit_2(capsys, args, expect)
    assert _snapshot(tmp_path) == before


def test_cli_extends_an_existing_view_space_with_a_new_key_view(tmp_path, capsys):
    f, char_path, _, _, _ = _sketch_case(tmp_path)
    first = tmp_path / "front_view.usda"
    assert cli_main(["recover-camera", f, "--stage", char_path, "--name", "Front",
                     "-o", str(first), "--quiet"]) == 0
    shot = _shot_over_character(tmp_path, char_path, [first])
    second = tmp_path / "side_view.usda"
    assert cli_main(["recover-camera", f, "--stage", str(shot), "--name", "Side",
                     "-o", str(second), "--quiet"]) == 0
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(second), str(first), char_path]
    stage = Usd.Stage.Open(root)
    vs = stage.GetPrimAtPath("/Character/ViewSpace")
    assert vs.GetTypeName() == "VdViewSpace"
    assert {c.GetName() for c in vs.GetChildren() if c.IsA("VdKeyView")} == {"Front", "Side"}
    assert stage.GetPrimAtPath("/Character").GetTypeName() == "Xform"
    assert stage.GetPrimAtPath("/Character/Body").GetTypeName() == "Mesh"


@pytest.mark.parametrize("where, value, up, expected", [
    ("sublayer", 1.0, "Z", 1.0),     # only the character (a sublayer) authors it
    ("root", 0.01, "Y", 0.01),       # the --stage root layer authors it
    ("nowhere", None, None, 1.0),    # nobody: the vdusd convention, not USD's 0.01 fallback
])
def test_cli_units_come_from_the_character_layer_stack(tmp_path, capsys, where, value, up,
                                                        expected):
    f, char_path, _, _, _ = _sketch_case(tmp_path)
    char = Sdf.Layer.FindOrOpen(char_path)
    char.pseudoRoot.ClearInfo("metersPerUnit")
    char.pseudoRoot.ClearInfo("upAxis")
    if where == "sublayer":
        char.pseudoRoot.SetInfo("metersPerUnit", value)
        char.pseudoRoot.SetInfo("upAxis", up)
    char.Save()
    shot = _shot_over_character(tmp_path, char_path)
    if where == "root":
        layer = Sdf.Layer.FindOrOpen(str(shot))
        layer.pseudoRoot.SetInfo("metersPerUnit", value)
        layer.Save()
    out = tmp_path / "units.usda"
    assert cli_main(["recover-camera", f, "--stage", str(shot), "-o", str(out), "--quiet"]) == 0
    fresh = Usd.Stage.Open(str(out))
    assert UsdGeom.StageHasAuthoredMetersPerUnit(fresh)
    assert UsdGeom.GetStageMetersPerUnit(fresh) == pytest.approx(expected)
    assert UsdGeom.GetStageUpAxis(fresh) == (up or "Y")


def test_cli_warns_about_a_poor_fit(tmp_path, capsys):
    f, char_path, _, _, _ = _sketch_case(tmp_path, noise=0.3)
    doc = json.loads(Path(f).read_text())
    doc["points"][4]["pixel"][0] += 150.0
    doc["points"][4]["pixel"][1] += 100.0
    f2 = _write_json(tmp_path / "misclick.json", doc)
    out = tmp_path / "poor.usda"
    assert cli_main(["recover-camera", f2, "--stage", char_path, "-o", str(out),
                     "--json"]) == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    poor = [w for w in summary["warnings"] if "poor fit" in w]
    assert len(poor) == 1 and f"4 ({list(JOINTS)[4]})" in poor[0] and "--ransac" in poor[0]
    assert "vdusd: warning: poor fit" in cap.err
    assert cli_main(["recover-camera", f2, "--stage", char_path, "-o", str(out), "--ransac",
                     "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [r["index"] for r in summary["rejected"]] == [4]
    assert not any("poor fit" in w for w in summary["warnings"])


# ------------------------------------------------------------------ Python API (key_view.py)

def test_recover_key_view_returns_what_it_wrote(tmp_path, capsys):
    """recover_key_view on a character stage: the result carries the written camera's
    focalLength / aperture and skew error — equal to the USD camera reopened from disk and to
    usd_camera_params of the estimate (computed independently here) — the prim paths, the
    rejected points and the warnings; it prints nothing, and its layer equals the CLI's."""
    from vdusd.authoring.camera_recovery.key_view import KeyViewLayer, recover_key_view

    f, char_path, _, _, _ = _sketch_case(tmp_path, noise=0.3, skew=1.5)
    doc = json.loads(Path(f).read_text())
    doc["points"][4]["pixel"][0] += 90.0  # a mis-click for RANSAC to reject
    f2 = _write_json(tmp_path / "misclick.json", doc)
    char = Usd.Stage.Open(char_path)
    corr = load_correspondences(f2, stage=char)
    out = tmp_path / "front_view.usda"
    res = recover_key_view(corr, out, name="Front", character=char, ransac=True)
    assert isinstance(res, KeyViewLayer)
    assert capsys.readouterr() == ("", "")
    assert (res.output, res.key_view, res.camera) == (
        out, "/Character/ViewSpace/Front", "/Character/ViewSpace/KeyCameras/Front")
    assert res.target == "/Character/Body" and res.image_size == (W, H)
    assert [(i, n) for i, n, _ in res.rejected] == [(4, list(JOINTS)[4])]
    assert res.rejected[0][2] > 50.0  # the 90 px mis-click, seen through the recovered camera
    assert res.warnings == res.estimate.warnings
    params = C.usd_camera_params(res.estimate.P, (W, H), "perspective",
                                 points=corr.points3d[res.estimate.inliers])
    fresh = Usd.Stage.Open(str(out))
    cam = UsdGeom.Camera(fresh.GetPrimAtPath(res.camera))
    assert res.focal_length_mm == cam.GetFocalLengthAttr().Get() == pytest.approx(
        params.focal_length, rel=1e-7)
    assert res.horizontal_aperture_mm == cam.GetHorizontalApertureAttr().Get()
    assert res.skew_error_px == pytest.approx(params.skew_error_px, abs=1e-9)
    assert fresh.GetPrimAtPath("/Character/ViewSpace").GetTypeName() == "VdViewSpace"
    assert fresh.GetPrimAtPath("/Character/ViewSpace").GetRelationship(
        "vd:target").GetTargets() == [Sdf.Path("/Character/Body")]
    data = Sdf.Layer.FindOrOpen(str(out)).customLayerData["vdusd"]
    assert data["correspondences"] == "misclick.json" and data["model"] == "projective"
    # the CLI writes the same key view (its summary is this result)
    out_cli = tmp_path / "cli.usda"
    assert cli_main(["recover-camera", f2, "--stage", char_path, "--name", "Front",
                     "--ransac", "-o", str(out_cli), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["focal_length_mm"] == res.focal_length_mm
    assert summary["skew_error_px"] == res.skew_error_px
    cli_stage = Usd.Stage.Open(str(out_cli))
    kv_cli = cli_stage.GetPrimAtPath(res.key_view)
    np.testing.assert_array_equal(np.array(kv_cli.GetAttribute("vd:cameraMatrix").Get()),
                                  np.array(fresh.GetPrimAtPath(res.key_view).GetAttribute(
                                      "vd:cameraMatrix").Get()))


def test_write_key_view_defines_the_view_space_with_the_schema_class():
    from vdusd.authoring.camera_recovery.key_view import write_key_view
    from vdusd.schema import ViewSpace

    X, _ = _skeleton_points()
    P = _camera(np.random.default_rng(5), "projective", X)
    est = cr.recover_camera(X, C.project(P, X), "projective", image_size=(W, H))
    stage = Usd.Stage.CreateInMemory()
    kv, cam = write_key_view(stage, "/VS", "Side", est, (W, H), target="/Body")
    vs = ViewSpace.Get(stage, "/VS")
    assert vs and vs.GetTargetRel().GetTargets() == [Sdf.Path("/Body")]
    assert [k.GetPath() for k in vs.GetKeyViews()] == [kv.GetPath()]
    assert C.relative_difference(C.camera_matrix_from_usd(cam, image_size=(W, H)), P) < 1e-5
    stage.DefinePrim("/Mesh", "Mesh")
    with pytest.raises(vdusd.VdError, match="expected a VdViewSpace"):
        write_key_view(stage, "/Mesh", "Side", est, (W, H))


# ------------------------------------------------------------------ pinhole and calibrated

def _pinhole_camera(rng, X: np.ndarray, pp=(W / 2, H / 2), dist=None) -> np.ndarray:
    """A zero-skew, square-pixel camera with principal point `pp` framing the points X."""
    d = rng.normal(size=3)
    d[1] *= 0.4
    d /= np.linalg.norm(d)
    target = X.mean(axis=0)
    dist = rng.uniform(2.5, 6.0) if dist is None else dist
    center = target - d * dist
    R = C.look_at_matrix(center, target, up=np.array([0.0, 1.0, 0.0]) + rng.normal(size=3) * .1)
    f = dist * rng.uniform(350, 450)
    K = np.array([[f, 0.0, pp[0]], [0.0, f, pp[1]], [0.0, 0.0, 1.0]])
    return C.compose(K, R, -R @ center)


@pytest.mark.parametrize("model", ["pinhole", "calibrated"])
@pytest.mark.parametrize("pp", [None, (1010.0, 500.0)])
@pytest.mark.parametrize("n", [6, 12, 27])
def test_fixed_intrinsics_noise_free_recovery_is_exact(model, pp, n):
    rng = np.random.default_rng(n + (7 if pp else 0) + (100 if model == "calibrated" else 0))
    X = rng.uniform(-0.5, 0.5, size=(n, 3)) * [0.6, 1.8, 0.4] + [0.0, 0.9, 0.0]
    P = _pinhole_camera(rng, X, pp or (W / 2, H / 2))
    f = float(C.decompose(P).K[0, 0])
    est = cr.recover_camera(X, C.project(P, X), model, image_size=(W, H), principal_point=pp,
                            focal_px=f if model == "calibrated" else None)
    assert C.relative_difference(P, est.P) < 1e-8
    assert est.rms_px < 1e-6
    assert est.model.dof == (7 if model == "pinhole" else 6)
    K = est.decomposition.K
    assert K[0, 1] == pytest.approx(0.0, abs=1e-9 * K[0, 0])
    assert K[0, 0] == pytest.approx(K[1, 1], rel=1e-12)
    np.testing.assert_allclose(K[:2, 2], pp or (W / 2, H / 2), atol=1e-6)


@pytest.mark.parametrize("model", ["pinhole", "calibrated"])
def test_fixed_intrinsics_keep_their_constraints_under_noise(model):
    rng = np.random.default_rng(31)
    X = rng.uniform(-0.5, 0.5, size=(27, 3)) * [0.6, 1.8, 0.4] + [0.0, 0.9, 0.0]
    P = _camera(rng, "projective", X, skew=3.0)  # pixels no camera of the model fits
    x = C.project(P, X) + rng.normal(size=(27, 2)) * 2.0
    f = 1234.5
    est = cr.recover_camera(X, x, model, image_size=(W, H), principal_point=(900.0, 600.0),
                            focal_px=f if model == "calibrated" else None)
    K = est.decomposition.K
    assert abs(K[0, 1]) < 1e-9 * K[0, 0]
    assert K[0, 0] == pytest.approx(K[1, 1], rel=1e-12)
    np.testing.assert_allclose(K[:2, 2], (900.0, 600.0), atol=1e-7)
    if model == "calibrated":
        assert K[0, 0] == pytest.approx(f, rel=1e-12)
    assert np.all(C.depths(est.P, X) > 0)
    # every start of the model is refined: none of them does better than the estimate
    intr = cr.fixed_intrinsics(est.model, (W, H), (900.0, 600.0),
                               f if model == "calibrated" else None)
    for start in cr.linear_candidates(X, x, est.model, intrinsics=intr):
        Q = cr.refine(start, X, x, est.model, intrinsics=intr)
        if np.all(C.depths(Q, X) > 0):
            assert est.rms_px <= cr.rms_px(cr.reprojection_residuals(Q, X, x)) + 1e-9


@pytest.mark.parametrize("model", ["pinhole", "calibrated"])
def test_fixed_intrinsics_noisy_direction_within_bound(model):
    # sigma = 1 px, 27 points: the target is a median view-direction error <= 1 deg
    # for pinhole; the calibrated model knows more and must do at least as well.
    rng = np.random.default_rng(5)
    errs = []
    for _ in range(15):
        X = rng.uniform(-0.5, 0.5, size=(27, 3)) * [0.6, 1.8, 0.4] + [0.0, 0.9, 0.0]
        P = _pinhole_camera(rng, X)
        x = C.project(P, X) + rng.normal(size=(27, 2))
        est = cr.recover_camera(X, x, model, image_size=(W, H),
                                focal_px=C.decompose(P).K[0, 0] if model == "calibrated"
                                else None)
        v = C.decompose(P).view_direction
        errs.append(np.degrees(np.arccos(np.clip(est.view_direction @ v, -1, 1))))
    assert np.median(errs) < 1.0
    assert max(errs) < 3.0


def test_pinhole_recovers_from_coplanar_points():
    # the DLT is degenerate on a plane; the PnP starts still determine the 7-DOF camera
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-0.4, 0.4, 12), rng.uniform(0, 1.8, 12), np.zeros(12)])
    P = _pinhole_camera(rng, X)
    P = _pinhole_camera(np.random.default_rng(4), X) if abs(C.decompose(P).view_direction[2]) \
        < 0.3 else P
    est = cr.recover_camera(X, C.project(P, X), "pinhole", image_size=(W, H))
    assert C.relative_difference(P, est.P) < 1e-7


@pytest.mark.parametrize("kwargs, expect", [
    ({"model": "pinhole", "principal_point": (2000.0, 500.0)}, "outside the 1920x1080 image"),
    ({"model": "pinhole", "principal_point": (900.0, -1.0)}, "outside the 1920x1080 image"),
    ({"model": "pinhole", "principal_point": (float("nan"), 500.0)}, "two finite"),
    ({"model": "calibrated", "focal_px": 0.0}, "finite number of pixels > 0"),
    ({"model": "calibrated", "focal_px": -5.0}, "finite number of pixels > 0"),
    ({"model": "calibrated", "focal_px": float("nan")}, "finite number of pixels > 0"),
    ({"model": "calibrated"}, "needs its focal length"),
    ({"model": "pinhole", "focal_px": 1500.0}, "needs --model calibrated"),
    ({"model": "projective", "focal_px": 1500.0}, "needs --model calibrated"),
    ({"model": "affine", "principal_point": (900.0, 500.0)}, "pinhole or calibrated"),
])
def test_fixed_intrinsics_bad_input(kwargs, expect):
    X, _ = _skeleton_points()
    P = _pinhole_camera(np.random.default_rng(0), X)
    kwargs = dict(kwargs)
    model = kwargs.pop("model")
    with pytest.raises(vdusd.VdError, match=expect) as info:
        cr.recover_camera(X, C.project(P, X), model, image_size=(W, H), source="a.json",
                          **kwargs)
    assert "\n" not in str(info.value) and "a.json" in str(info.value)


@pytest.mark.parametrize("extra, expect", [
    (["--model", "pinhole", "--principal-point", "2000", "10"], "outside the 1920x1080"),
    (["--model", "calibrated", "--focal-px", "0"], "finite number of pixels > 0"),
    (["--model", "calibrated", "--focal-px", "nan"], "finite number of pixels > 0"),
    (["--model", "pinhole", "--focal-px", "1500"], "needs --model calibrated"),
    (["--focal-px", "1500"], "needs --model calibrated"),
    (["--model", "affine", "--principal-point", "900", "500"], "pinhole or calibrated"),
])
def test_cli_fixed_intrinsics_bad_input_exits_2(tmp_path, capsys, extra, expect):
    f, char_path, _, _, _ = _sketch_case(tmp_path)
    out = tmp_path / "out.usda"
    rc = cli_main(["recover-camera", f, "--stage", char_path, "-o", str(out), *extra])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("model", ["pinhole", "calibrated"])
def test_cli_fixed_intrinsics_writes_a_camera_reproducing_p(tmp_path, capsys, model):
    char_path, Xc, frame = _character(tmp_path)
    rng = np.random.default_rng(12)
    P = _pinhole_camera(rng, Xc, pp=(1000.0, 520.0))
    x = C.project(P, Xc)
    pts = [{"world": Xc[i].tolist(), "pixel": x[i].tolist()} for i in range(len(Xc))]
    f = _write_json(tmp_path / "front.json",
                    {"image": {"width": W, "height": H}, "points": pts})
    out = tmp_path / "kv.usda"
    extra = ["--focal-px", repr(float(C.decompose(P).K[0, 0]))] if model == "calibrated" else []
    rc = cli_main(["recover-camera", f, "--model", model, "--principal-point", "1000", "520",
                   "--stage", char_path, "--name", "Front", "-o", str(out), "--json", *extra])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["model"] == model and summary["projection"] == "perspective"
    assert summary["rms_px"] < 1e-6
    assert C.relative_difference(np.array(summary["camera_matrix"]), P) < 1e-8
    np.testing.assert_allclose(summary["principal_point"], (1000.0, 520.0), atol=1e-6)
    shot = tmp_path / "shot.usda"
    layer = Sdf.Layer.CreateNew(str(shot))
    layer.subLayerPaths = [str(out), char_path]
    layer.Save()
    stage = Usd.Stage.Open(str(shot))
    kv = stage.GetPrimAtPath("/Character/ViewSpace/Front")
    stored = np.array(kv.GetAttribute("vd:cameraMatrix").Get(), dtype=float).reshape(3, 4)
    assert C.relative_difference(stored, P) < 1e-8
    assert kv.GetAttribute("vd:projection").Get() == "perspective"
    cam = stage.GetPrimAtPath("/Character/ViewSpace/KeyCameras/Front")
    from vdusd.camera import CameraMatrix
    back = CameraMatrix.from_usd(cam, image_size=(W, H), frame_xform=frame)
    assert back.relative_difference(P) < 1e-6  # float32 attributes
    assert kv.GetCustomDataByKey("vdusd:cameraRecovery")["model"] == model


# ------------------------------------------------------- key cameras of a centimetre asset

CM_FIXTURE = Path(__file__).parent / "fixtures" / "real" / "bcn_epileptic_cm.usdc"


def test_key_camera_of_a_centimetre_asset_is_rigid_and_clips_the_character(tmp_path, capsys):
    from vdusd.camera import CameraMatrix

    char = Usd.Stage.Open(str(CM_FIXTURE))
    assert UsdGeom.GetStageMetersPerUnit(char) == pytest.approx(0.01)
    vs_path = "/root/_dummy_root/ViewSpace"
    frame = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(
        char.GetPrimAtPath("/root/_dummy_root")), dtype=float)
    assert np.linalg.norm(frame[0, :3]) == pytest.approx(100.0)  # the asset's scale
    skel = UsdSkel.Skeleton(char.GetPrimAtPath("/root/_dummy_root/skin"))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    joints = [str(j) for j in query.GetJointOrder()]
    skel_world = np.array(skel.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    rest = np.array([np.array(m)[3, :3] for m in
                     query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True)])
    world = rest @ skel_world[:3, :3] + skel_world[3, :3]
    inv = np.linalg.inv(frame)
    Xf = world @ inv[:3, :3] + inv[3, :3]  # the joints in the view space frame (metres)
    # A known pinhole camera 3.19 frame units (319 world units, cm) from the character.
    rng = np.random.default_rng(8)
    P = _pinhole_camera(rng, Xf, dist=3.19)
    P = C.normalize_matrix(P)
    x = C.project(P, Xf)
    assert np.all((x > 0) & (x < (W, H)))
    f = _write_json(tmp_path / "front.json", {
        "image": {"width": W, "height": H},
        "points": [{"joint": j, "pixel": p.tolist()} for j, p in zip(joints, x, strict=True)]})
    out = tmp_path / "kv.usda"
    rc = cli_main(["recover-camera", f, "--model", "pinhole", "--stage", str(CM_FIXTURE),
                   "--viewspace", vs_path, "--name", "Front", "-o", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["rms_px"] < 1e-3  # float32 rest transforms
    shot = tmp_path / "shot.usda"
    layer = Sdf.Layer.CreateNew(str(shot))
    layer.subLayerPaths = [str(out), str(CM_FIXTURE)]
    layer.Save()
    stage = Usd.Stage.Open(str(shot))
    cam = stage.GetPrimAtPath(vs_path + "/KeyCameras/Front")
    assert cam.IsA(UsdGeom.Camera)
    M = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(cam), dtype=float)
    # rigid: orthonormal rotation rows, no scale or shear, det +1
    np.testing.assert_allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-9)
    assert np.linalg.det(M[:3, :3]) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(M[:3, 3], 0.0, atol=1e-12)
    # its world position is the true camera centre carried to the world (cm)
    c_true = C.decompose(P).center @ frame[:3, :3] + frame[3, :3]
    np.testing.assert_allclose(M[3, :3], c_true, atol=1e-3)
    # the camera read back in the view space frame is P
    vs_frame = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(
        stage.GetPrimAtPath(vs_path)), dtype=float)
    np.testing.assert_allclose(vs_frame, frame, atol=1e-12)
    back = CameraMatrix.from_usd(cam, image_size=(W, H), frame_xform=vs_frame)
    assert back.relative_difference(P) < 1e-5
    stored = np.array(stage.GetPrimAtPath(vs_path + "/Front").GetAttribute(
        "vd:cameraMatrix").Get(), dtype=float).reshape(3, 4)
    assert C.relative_difference(stored, P) < 1e-6
    # every mesh point of the character lies inside the clipping range (world units)
    near, far = UsdGeom.Camera(cam).GetClippingRangeAttr().Get()
    view = np.linalg.inv(M)
    depths = []
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=float)
            L = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(prim), dtype=float)
            pw = pts @ L[:3, :3] + L[3, :3]
            depths.append(-(pw @ view[:3, :3] + view[3, :3])[:, 2])  # USD cameras: -Z forward
    depths = np.concatenate(depths)
    assert depths.min() > 200.0 and depths.max() < 450.0  # the character is ~319 cm away
    assert near < depths.min() and depths.max() < far
    # from the extent in world units (half the nearest depth of the bounding box, twice the
    # farthest, at least ten times near), not in the scaled frame's units (~1.5-15)
    assert 0.3 * depths.min() <= near <= 0.5 * depths.min()
    assert far == pytest.approx(max(2.0 * depths.max(), 10.0 * near), rel=0.3)


@pytest.mark.parametrize("model", ["projective", "scaled-orthographic"])
def test_camera_under_a_scaled_rotated_parent_is_rigid_and_reproduces_p(tmp_path, model):
    # The camera's parent carries a similarity (scale 40, a rotation, a translation): the
    # camera's world transform must be rigid and reading it back in the frame must give P.
    from scipy.spatial.transform import Rotation

    from vdusd.camera import CameraMatrix

    rng = np.random.default_rng(17)
    X, _ = _skeleton_points()
    P = C.normalize_matrix(_camera(rng, model, X)) if model == "projective" else \
        _camera(rng, model, X)
    F = np.eye(4)
    F[:3, :3] = 40.0 * Rotation.from_rotvec([0.3, -0.7, 0.2]).as_matrix()
    F[3, :3] = (5.0, -2.0, 11.0)
    path = tmp_path / "cam.usda"
    stage = Usd.Stage.CreateNew(str(path))
    parent = UsdGeom.Xform.Define(stage, "/Char")
    parent.AddTransformOp().Set(Gf.Matrix4d(F.tolist()))
    C.define_usd_camera_from_matrix(stage, "/Char/Cam", P, (W, H), C.model_token(model),
                                    points=X, frame_xform=F)
    stage.GetRootLayer().Save()
    fresh = Usd.Stage.Open(str(path))
    cam = fresh.GetPrimAtPath("/Char/Cam")
    M = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(cam), dtype=float)
    np.testing.assert_allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-9)
    back = CameraMatrix.from_usd(cam, image_size=(W, H), frame_xform=F)
    assert back.relative_difference(P) < 1e-5
    # the clipping range is in world units: the points' world depths lie inside it
    near, far = UsdGeom.Camera(cam).GetClippingRangeAttr().Get()
    Xw = X @ F[:3, :3] + F[3, :3]
    inv = np.linalg.inv(M)
    depth = -(Xw @ inv[:3, :3] + inv[3, :3])[:, 2]
    assert near < depth.min() <= depth.max() < far
    assert near >= 0.45 * depth.min()


@pytest.mark.parametrize("model", ["pinhole", "calibrated"])
def test_fixed_intrinsics_ransac_rejects_misclicks(model):
    X, _ = _skeleton_points()
    rng = np.random.default_rng(9)
    P = _pinhole_camera(rng, X)
    x = C.project(P, X) + rng.normal(size=(len(X), 2)) * 0.5
    bad = [2, 9, 13]
    x[bad] += [[80.0, -40.0], [-60.0, 90.0], [120.0, 10.0]]
    f = float(C.decompose(P).K[0, 0]) if model == "calibrated" else None
    est = cr.recover_camera(X, x, model, image_size=(W, H), ransac=True, focal_px=f)
    assert est.rejected == bad
    assert est.rms_px < 1.0
    v = C.decompose(P).view_direction
    assert np.degrees(np.arccos(min(1.0, est.view_direction @ v))) < 1.0


def test_recover_camera_on_100k_points_is_the_full_minimum_in_little_memory() -> None:
    """Issue 12: 100 000 points take well under a second (about 0.4 s of CPU on one core) and
    little memory: the refinement converges on a subsample, then Gauss-Newton steps on all
    points reach the minimum over all of them (a further full refinement changes nothing)."""
    import time
    import tracemalloc

    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, size=(100_000, 3))
    centre = np.array([0.5, 0.3, 6.0])
    P = look_at_pinhole(centre, [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 900.0, 1280, 720)
    x = C.project(P, X) + rng.normal(size=(100_000, 2))
    t0 = time.perf_counter()
    tracemalloc.start()
    try:
        est = cr.recover_camera(X, x, "projective", image_size=(1280, 720))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 20.0  # generous: a loaded CI machine
    assert peak < 128 * (1 << 20), peak  # X, x and a few (n, 11) arrays
    assert C.relative_difference(est.P, P) < 1e-3  # the ML estimate under 1 px noise
    assert est.rms_px == pytest.approx(1.0, abs=0.01)
    full10 = cr.refine(est.P, X, x, cr.ZERO_SKEW_PROJECTIVE, max_nfev=200)
    full11 = cr.refine(est.P_11dof, X, x, "projective", max_nfev=200)
    assert C.relative_difference(full10, est.P) < 1e-7
    assert C.relative_difference(full11, est.P_11dof) < 1e-7
