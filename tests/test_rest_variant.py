"""Tests of the write side of vdusd.schema.pose_variants: make_rest_variant moves the base pose
into a selected variant whole (Sdf.CopySpec), and pose variants then show."""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

import vdusd  # noqa: F401  (registers the plugin)
from vdusd.schema.pose_variants import make_rest_variant, write_pose_variant

TIMES = (1.0, 2.0, 5.0)
QUADS = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                  [1, 5, 7, 3]])
BOX = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)


def _points(t: float) -> np.ndarray:
    return (BOX * (1.0 + 0.1 * t) + [0.0, t, 0.0]).astype(np.float32)


def _write_mesh(path: str) -> dict:
    """A box with default and time-sampled points and extent, faceVarying *indexed*
    primvars:normals (values and indices time-sampled), faceVarying `normals` on a second
    mesh, velocities, and custom data / documentation / elementSize on the attributes."""
    stage = Usd.Stage.CreateNew(path)
    truth: dict = {}
    mesh = UsdGeom.Mesh.Define(stage, "/Box")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * 6))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(QUADS.ravel().tolist()))
    pts = mesh.CreatePointsAttr()
    pts.Set(Vt.Vec3fArray.FromNumpy(_points(0.0)))
    for t in TIMES:
        pts.Set(Vt.Vec3fArray.FromNumpy(_points(t)), t)
        mesh.CreateExtentAttr().Set(Vt.Vec3fArray.FromNumpy(
            np.stack([_points(t).min(0), _points(t).max(0)])), t)
    pts.SetCustomDataByKey("dcc:source", "Blender")
    pts.SetDocumentation("rest points")
    vel = mesh.CreateVelocitiesAttr()
    vel.Set(Vt.Vec3fArray.FromNumpy(np.full((8, 3), 0.5, np.float32)))
    face_n = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]],
                      np.float32)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                                                 UsdGeom.Tokens.faceVarying, 1)
    pv.Set(Vt.Vec3fArray.FromNumpy(face_n))
    pv.SetIndices(Vt.IntArray(np.repeat(np.arange(6), 4).tolist()))
    for t in TIMES:
        pv.Set(Vt.Vec3fArray.FromNumpy(face_n * (1 + t)), t)
        pv.SetIndices(Vt.IntArray(np.repeat(np.arange(6)[::-1], 4).tolist()), t)
    pv.GetAttr().SetCustomDataByKey("dcc:hard", True)
    truth["face_n"] = face_n
    other = UsdGeom.Mesh.Define(stage, "/Other")
    other.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(BOX))
    other.CreateFaceVertexCountsAttr(Vt.IntArray([4] * 6))
    other.CreateFaceVertexIndicesAttr(Vt.IntArray(QUADS.ravel().tolist()))
    other.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.repeat(face_n, 4, axis=0)))
    other.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    stage.GetRootLayer().Save()
    return truth


_ATTRS = ("points", "extent", "velocities", "normals", "primvars:normals",
          "primvars:normals:indices")


def _snapshot(stage: Usd.Stage, prim_path: str) -> dict:
    """Every composed field and value (default and at every time sample) of the posed
    attributes of a prim, and its flattened normals primvar."""
    prim = stage.GetPrimAtPath(prim_path)
    out = {}
    for name in _ATTRS:
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            continue
        samples = list(attr.GetTimeSamples())
        values = {"default": attr.Get(Usd.TimeCode.Default())}
        values.update({t: attr.Get(t) for t in samples})
        meta = attr.GetAllMetadata()
        out[name] = (samples, values, meta)
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if pv:
        out["flat"] = {t: np.array(pv.ComputeFlattened(t)) for t in (Usd.TimeCode.Default(),
                                                                       *TIMES)}
    return out


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if key == "flat":
            for t in a[key]:
                np.testing.assert_array_equal(a[key][t], b[key][t])
            continue
        (sa, va, ma), (sb, vb, mb) = a[key], b[key]
        assert sa == sb, key
        assert ma == mb, key
        assert va.keys() == vb.keys()
        for t in va:
            assert va[t] == vb[t], (key, t)


def _fresh(path: str) -> Usd.Stage:
    layer = Sdf.Layer.Find(path)
    if layer is not None:
        layer.Reload(force=True)
    return Usd.Stage.Open(path)


def test_rest_variant_is_a_complete_copy(tmp_path) -> None:
    path = str(tmp_path / "asset.usda")
    truth = _write_mesh(path)
    before = {p: _snapshot(_fresh(path), p) for p in ("/Box", "/Other")}
    # the ground truth as written, not just as read back
    assert before["/Box"]["points"][0] == list(TIMES)
    np.testing.assert_array_equal(np.array(before["/Box"]["points"][1][2.0]), _points(2.0))
    np.testing.assert_array_equal(before["/Box"]["flat"][5.0],
                                  np.repeat(truth["face_n"][::-1] * 6.0, 4, axis=0))

    layer = Sdf.Layer.FindOrOpen(path)
    moved = make_rest_variant(layer, "/Box")
    assert moved == ["points", "primvars:normals", "primvars:normals:indices", "extent",
                     "velocities"]
    assert make_rest_variant(layer, "/Other") == ["points", "normals"]
    layer.Save()
    del layer

    stage = _fresh(path)
    for prim_path in ("/Box", "/Other"):
        prim = stage.GetPrimAtPath(prim_path)
        assert prim.GetVariantSets().GetVariantSet("vdPose").GetVariantSelection() == "rest"
        _assert_same(before[prim_path], _snapshot(stage, prim_path))
        # the prim's own spec keeps its fields but no values: every value is in the variant
        spec = stage.GetRootLayer().GetPrimAtPath(prim_path)
        for name in _ATTRS:
            own = spec.attributes.get(name)
            if own is not None:
                assert not own.HasDefaultValue()
                assert stage.GetRootLayer().GetNumTimeSamplesForPath(own.path) == 0

    # calling it again moves nothing and loses nothing
    layer = stage.GetRootLayer()
    assert make_rest_variant(layer, "/Box") == []
    _assert_same(before["/Box"], _snapshot(stage, "/Box"))


def test_pose_variants_show_over_the_rest_variant(tmp_path) -> None:
    path = str(tmp_path / "asset.usda")
    _write_mesh(path)
    layer = Sdf.Layer.FindOrOpen(path)
    make_rest_variant(layer, "/Other")
    layer.Save()
    stage = _fresh(path)
    bent = BOX * [1.0, 2.0, 1.0]
    bent_n = np.tile([0.0, 0.0, 1.0], (24, 1))
    write_pose_variant(stage, "/Other", "tall", bent, normals=bent_n)
    prim = stage.GetPrimAtPath("/Other")
    prim.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("tall")
    mesh = UsdGeom.Mesh(prim)
    np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get()), bent)
    np.testing.assert_array_equal(np.array(mesh.GetNormalsAttr().Get()), bent_n)
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.faceVarying  # kept on the prim
    prim.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("rest")
    np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get()), BOX)
