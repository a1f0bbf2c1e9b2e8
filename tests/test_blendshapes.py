"""`vdusd bake --as blendshapes` (issue 13 a): a UsdSkel blend-shape rig and per-frame weights
whose UsdSkel.BakeSkinning equals the points-mode bake within 1e-5 of the character's size at
every frame, on the demo and on the real skinned multi-mesh characters (rest != bind, Z up, cm,
faceVarying normals with and without hard edges). Every check reopens the written files in a
fresh stage; the ground truth (key poses, which points a pose moves) is constructed here."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

import vdusd  # noqa: F401  (registers the schema)
from vdusd.authoring.viewspace import add_pose_sample, define_key_view, define_view_space
from vdusd.cli import main
from vdusd.errors import VdError
from vdusd.eval.bake import bake
from vdusd.eval.query import find_view_spaces
from vdusd.schema.pose_variants import write_pose_variant
from vdusd.schema.skinning import has_joint_influences

REAL = Path(__file__).parent / "fixtures" / "real"
EXACT = 1e-5


# ------------------------------------------------------------------------------------------
# helpers


def _wrapper(*layers: Path) -> Usd.Stage:
    """A stage on an anonymous root layer with `layers` as sublayers, strongest first: no file
    is edited."""
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(p) for p in layers]
    return Usd.Stage.Open(root)


def _points(stage: Usd.Stage, path: str, t: float) -> np.ndarray:
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().Get(t),
                      dtype=np.float64)


def _normals(stage: Usd.Stage, path: str, t: float) -> tuple[np.ndarray, str]:
    """The normals a UsdGeom consumer reads at `t`: ``primvars:normals`` when it has a value
    (flattened through its indices), else ``normals``; and their interpolation."""
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
    if pv and pv.Get(t) is not None:
        return np.asarray(pv.ComputeFlattened(t), dtype=np.float64), pv.GetInterpolation()
    value = mesh.GetNormalsAttr().Get(t)
    return (np.asarray(value if value is not None else [], dtype=np.float64),
            mesh.GetNormalsInterpolation())


def _skinned(bake_file: Path, shot: Path, frames: list[float]) -> Usd.Stage:
    """UsdSkel.BakeSkinning of the shot with `bake_file` as its strongest sublayer."""
    stage = _wrapper(bake_file, shot)
    assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(min(frames), max(frames)))
    return stage


def _size(stage: Usd.Stage, meshes, t: float) -> float:
    pts = np.concatenate([_points(stage, m, t) for m in meshes])
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def _fvi(stage: Usd.Stage, path: str) -> np.ndarray:
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetFaceVertexIndicesAttr().Get())


def _point_mean(normals: np.ndarray, fvi: np.ndarray, n: int) -> np.ndarray:
    """Per-corner normals averaged per point and renormalised (float64)."""
    acc = np.zeros((n, 3))
    np.add.at(acc, fvi, normals)
    return acc / np.linalg.norm(acc, axis=1)[:, None]


def _assert_matches_points_bake(shot: Path, points_bake: Path, bs_bake: Path, meshes,
                                frames: list[float], normal_frames: list[float] | None = None
                                ) -> dict:
    """BakeSkinning of the blend-shape shot == the points-mode shot's composed points, within
    EXACT of the size at every frame; normals at `normal_frames` (default all) within 1e-4 per
    corner, where faceVarying normals the blend-shape bake made per point are compared with the
    points bake's averaged per point. Returns the worst point and normal differences."""
    ref = _wrapper(points_bake, shot)
    got = _skinned(bs_bake, shot, frames)
    size = _size(ref, meshes, frames[0])
    worst = {"points": 0.0, "normals": 0.0}
    for m in meshes:
        fvi = _fvi(ref, m)
        for t in frames:
            gp = _points(got, m, t)
            err = np.abs(gp - _points(ref, m, t)).max() / size
            assert err <= EXACT, (m, t, err)
            worst["points"] = max(worst["points"], float(err))
            rn, ri = _normals(ref, m, t)
            if not len(rn) or t not in (frames if normal_frames is None else normal_frames):
                continue
            gn, gi = _normals(got, m, t)
            if gi == "vertex" and ri == "faceVarying":
                rn = _point_mean(rn, fvi, len(gp))
            elif gi != ri:
                raise AssertionError((m, gi, ri))
            diff = np.abs(gn - rn).max()
            assert diff <= 1e-4, (m, t, diff)
            worst["normals"] = max(worst["normals"], float(diff))
    return worst


def _layer_mesh_shapes(layer: Sdf.Layer, mesh: str) -> list[str]:
    rel = layer.GetRelationshipAtPath(f"{mesh}.skel:blendShapeTargets")
    return [str(p) for p in rel.targetPathList.explicitItems] if rel else []


# ------------------------------------------------------------------------------------------
# the demo


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from vdusd.demo.shot import build_demo

    return build_demo(tmp_path_factory.mktemp("bs") / "demo", resolution="small",
                      frames=(1, 12), preview=False)


def test_demo_blendshape_bake_equals_points_bake(demo, tmp_path):
    shot = demo.files.shot
    stage = Usd.Stage.Open(str(shot))
    vs = find_view_spaces(stage)[0]
    cam = stage.GetPrimAtPath("/ShotCamera")
    pts = bake(vs, cam, tmp_path / "points.usdc")
    bs = bake(vs, cam, tmp_path / "bs.usdc", mode="blendshapes")
    frames = [float(f) for f in pts.frames]
    worst = _assert_matches_points_bake(shot, tmp_path / "points.usdc", tmp_path / "bs.usdc",
                                        ["/Character/Body"], frames)
    assert worst["points"] < EXACT
    layer = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "bs.usdc"))
    assert layer.customLayerData["vdusd"]["mode"] == "blendshapes"
    # one shape per used pose that moves the mesh (the base needs none), named by the pose
    used = np.flatnonzero(np.any(bs.pose_weights != 0, axis=0))
    assert 0 < len(used) < bs.pose_weights.shape[1]  # the demo camera leaves poses unused
    shapes = _layer_mesh_shapes(layer, "/Character/Body")
    assert len(used) - 1 <= len(shapes) <= len(used)
    anim = layer.GetPrimAtPath("/Character/VdBlendSkeleton/VdBlendWeights")
    assert anim.typeName == "SkelAnimation"
    assert layer.ListTimeSamplesForPath(anim.path.AppendProperty("blendShapeWeights")) == \
        frames
    # nothing per frame but the weights: points, normals and extent hold one value
    for attr in ("points", "normals", "extent"):
        assert layer.ListTimeSamplesForPath(f"/Character/Body.{attr}") == [frames[0]]
    # vertex normals go into normalOffsets
    for s in shapes:
        assert layer.GetAttributeAtPath(f"{s}.normalOffsets") is not None
    # the mesh is bound to the bake's skeleton, whose animation source carries the weights
    composed = _wrapper(tmp_path / "bs.usdc", shot)
    binding = UsdSkel.BindingAPI(composed.GetPrimAtPath("/Character/Body"))
    skel = binding.GetInheritedSkeleton()
    assert skel.GetPath() == Sdf.Path("/Character/VdBlendSkeleton")
    src = UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSource()
    assert src.GetPath() == anim.path


def test_mesh_under_no_skelroot_gets_one_in_the_bake_layer(shot_dir, tmp_path):
    """The box shot's mesh sits under a plain Xform: the bake layer retypes it SkelRoot (UsdSkel
    applies blend shapes only below one), and removing the layer gives the Xform back."""
    shot = shot_dir / "shot.usda"
    stage = Usd.Stage.Open(str(shot))
    assert stage.GetPrimAtPath("/Character").GetTypeName() == "Xform"
    vs, cam = find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera")
    frames = [1.0, 5.0, 9.5, 17.0, 24.0]
    bake(vs, cam, tmp_path / "pts.usda", frames=frames)
    bake(vs, cam, tmp_path / "bs.usda", frames=frames, mode="blendshapes")
    _assert_matches_points_bake(shot, tmp_path / "pts.usda", tmp_path / "bs.usda",
                                ["/Character/Body"], frames)
    assert _wrapper(tmp_path / "bs.usda", shot).GetPrimAtPath("/Character").IsA(UsdSkel.Root)
    assert Usd.Stage.Open(str(shot)).GetPrimAtPath("/Character").GetTypeName() == "Xform"


# ------------------------------------------------------------------------------------------
# the real characters


def _real_shot(folder: Path, fixture: str) -> tuple[Path, list[str], dict, list[float]]:
    """shot.usda over a copy of real `fixture` (referenced at its defaultPrim, as `vdusd init`
    does) with three key poses on every skinned mesh, built in the mesh's local space from its
    world-space points: "lean" (every point sheared along x by 0.2 of its height above the
    centre), "raise" (the points above 85 % of the height moved up by 5 % of the size, the rest
    bit for bit unmoved) and "nod" (the points above 95 % moved sideways by 3 % of the size).
    Key views Front (lean at distance d, raise at 2d) and Side (nod at d) with key cameras;
    /BakeCam at the Front key camera (frame 1), the Side one (2), between them (3) and on the
    Front axis at 1.5 d (4). Returns (shot, meshes, {mesh: {pose or "rest": local points}},
    frames)."""
    folder.mkdir(parents=True, exist_ok=True)
    src = REAL / fixture
    shutil.copy(src, folder / "character.usdc")
    char = Usd.Stage.Open(str(folder / "character.usdc"))
    root = char.GetDefaultPrim().GetPath()
    shot = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    shot.subLayerPaths = ["./camera.usda", "./viewspace.usda", "./poses.usda"]
    for key in ("upAxis", "metersPerUnit", "framesPerSecond", "timeCodesPerSecond"):
        if char.GetRootLayer().pseudoRoot.HasInfo(key):
            shot.pseudoRoot.SetInfo(key, char.GetRootLayer().pseudoRoot.GetInfo(key))
    shot.startTimeCode, shot.endTimeCode = 1, 4
    spec = Sdf.CreatePrimInLayer(shot, root)
    spec.specifier, spec.typeName = Sdf.SpecifierDef, char.GetDefaultPrim().GetTypeName()
    spec.referenceList.prependedItems.append(Sdf.Reference("./character.usdc", root))
    shot.defaultPrim = root.name
    for name in ("camera.usda", "viewspace.usda", "poses.usda"):
        Sdf.Layer.CreateNew(str(folder / name)).Save()
    shot.Save()
    stage = Usd.Stage.Open(str(folder / "shot.usda"))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and has_joint_influences(p)]
    up = np.array([0.0, 0, 1]) if UsdGeom.GetStageUpAxis(stage) == "Z" else np.array([0.0, 1, 0])
    right = np.array([1.0, 0, 0])
    front = np.cross(up, right)
    cache = UsdGeom.XformCache()
    local, world, xf = {}, {}, {}
    for m in meshes:
        local[m] = np.asarray(UsdGeom.Mesh(m).GetPointsAttr().Get(), dtype=np.float32)
        xf[m] = np.asarray(cache.GetLocalToWorldTransform(m))
        world[m] = local[m] @ xf[m][:3, :3] + xf[m][3, :3]
    allw = np.concatenate(list(world.values()))
    centre = 0.5 * (allw.min(0) + allw.max(0))
    size = float(np.linalg.norm(allw.max(0) - allw.min(0)))
    heights = allw @ up
    h85, h95 = np.quantile(heights, 0.85), np.quantile(heights, 0.95)
    poses: dict[str, dict[str, np.ndarray]] = {}
    stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "poses.usda"))))
    for m in meshes:
        inv = np.linalg.inv(xf[m])
        h = world[m] @ up
        lean_w = world[m] + 0.2 * ((h - centre @ up)[:, None] * right)
        got = {"lean": (lean_w @ inv[:3, :3] + inv[3, :3]).astype(np.float32)}
        for name, above, shift in (("raise", h85, 0.05 * size * up),
                                   ("nod", h95, 0.03 * size * right)):
            p = local[m].copy()
            p[h > above] += (shift @ inv[:3, :3]).astype(np.float32)
            got[name] = p
        poses[str(m.GetPath())] = got
        for name, pts in got.items():
            write_pose_variant(stage, m.GetPath(), name, pts)
        got["rest"] = local[m]
    vs_path = root.AppendChild("ViewSpace")
    stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "viewspace.usda"))))
    define_view_space(stage, vs_path, meshes[0].GetPath())
    stage.GetPrimAtPath(vs_path).GetRelationship("vd:target").SetTargets([root])
    vs_inv = np.linalg.inv(np.asarray(cache.GetLocalToWorldTransform(stage.GetPrimAtPath(
        vs_path))))
    centre_vs = centre @ vs_inv[:3, :3] + vs_inv[3, :3]
    dist = 2.0 * size
    eyes = {}
    for kname, d_w, samples in (("Front", -front, (("lean", 1.0), ("raise", 2.0))),
                                ("Side", -right, (("nod", 1.0),))):
        d_vs = d_w @ vs_inv[:3, :3]
        define_key_view(stage, vs_path, kname, direction=tuple(d_vs / np.linalg.norm(d_vs)),
                        look_at=tuple(centre_vs))
        for pose, k in samples:
            eye = centre - k * dist * d_w
            eyes[pose] = eye
            add_pose_sample(stage, vs_path.AppendChild(kname),
                            distance=float(np.linalg.norm((eye - centre) @ vs_inv[:3, :3])),
                            focal_length=50.0, pose=pose)
    stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "camera.usda"))))
    cam = UsdGeom.Camera.Define(stage, "/BakeCam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateClippingRangeAttr((0.01 * size, 10 * size))
    op = cam.AddTransformOp()
    mid = centre + dist * (front + right) / np.sqrt(2.0)
    for t, eye in ((1, eyes["lean"]), (2, eyes["nod"]), (3, mid),
                   (4, centre + 1.5 * dist * front)):
        view = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), Gf.Vec3d(*centre), Gf.Vec3d(*up))
        op.Set(view.GetInverse(), t)
    for name in ("camera.usda", "viewspace.usda", "poses.usda"):
        Sdf.Layer.Find(str(folder / name)).Save()
    return folder / "shot.usda", [str(m.GetPath()) for m in meshes], poses, [1.0, 2.0, 3.0, 4.0]


@pytest.mark.parametrize("fixture", ["bcn_epileptic_anim.usdc", "bcn_epileptic_cm.usdc",
                                     "minetest_character.usdc"])
def test_real_character_blendshape_bake_equals_points_bake(tmp_path, fixture):
    shot, meshes, poses, frames = _real_shot(tmp_path / "shot", fixture)
    stage = Usd.Stage.Open(str(shot))
    vs = find_view_spaces(stage)[0]
    cam = stage.GetPrimAtPath("/BakeCam")
    bake(vs, cam, tmp_path / "pts.usdc", frames=frames)
    res = bake(vs, cam, tmp_path / "bs.usdc", frames=frames, mode="blendshapes")
    assert res.meshes == meshes and res.inert_skinning == meshes
    worst = _assert_matches_points_bake(shot, tmp_path / "pts.usdc", tmp_path / "bs.usdc",
                                        meshes, frames, normal_frames=[1.0, 2.0])
    # at the key cameras: the constructed key poses (the character's skeleton, rest != bind,
    # and its animation do not move them)
    got = _skinned(tmp_path / "bs.usdc", shot, frames)
    size = _size(got, meshes, 1.0)
    for t, pose in ((1.0, "lean"), (2.0, "nod")):
        for m in meshes:
            err = np.abs(_points(got, m, t) - poses[m][pose]).max()
            assert err <= EXACT * size, (m, t, err)
    # every shape holds exactly the points its pose moves from the layer's base
    out = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "bs.usdc"))
    sparse = 0
    for m in meshes:
        assert out.ListTimeSamplesForPath(f"{m}.points") == [frames[0]]  # held, no default
        assert not out.GetAttributeAtPath(f"{m}.points").HasDefaultValue()
        base = np.asarray(out.QueryTimeSample(f"{m}.points", frames[0]))
        truth = poses[m]
        assert any(np.array_equal(base, v) for v in truth.values()), m
        for s in _layer_mesh_shapes(out, m):
            pose = Sdf.Path(s).name
            moved = np.flatnonzero(np.any(truth[pose] != base, axis=1))
            idx = out.GetAttributeAtPath(f"{s}.pointIndices")
            if idx is not None:  # the points it moves, and those whose normals it changes
                sparse += 1
                held = np.asarray(idx.default)
                assert set(moved) <= set(held) and len(held) < 0.75 * len(base)
                off = np.asarray(out.GetAttributeAtPath(f"{s}.offsets").default)
                np.testing.assert_allclose(off, (truth[pose] - base)[held], rtol=0,
                                           atol=1e-6 * size)
    assert sparse >= 1
    # the authored faceVarying normals are smooth (every corner of a point agrees): they are
    # written per point with normalOffsets, nothing per frame
    for m in meshes:
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(m))
        assert mesh.GetNormalsInterpolation() == "faceVarying"
        authored = np.asarray(mesh.GetNormalsAttr().Get(), dtype=np.float64)
        fvi = _fvi(stage, m)
        smooth = np.abs(_point_mean(authored, fvi, len(poses[m]["rest"]))[fvi] - authored).max()
        assert smooth < 1e-5
        assert out.GetNumTimeSamplesForPath(f"{m}.normals") == 1  # one held value
        assert out.GetAttributeAtPath(f"{m}.normals").GetInfo("interpolation") == "vertex"
    assert not [w for w in res.warnings if "written per frame" in w]
    # a shot holding the blend-shape bake bakes again as before (the base normals keep their
    # own faceVarying interpolation under the bake's per-point ones)
    over = Sdf.Layer.CreateNew(str(tmp_path / "shot_bs.usda"))
    over.subLayerPaths = [str(tmp_path / "bs.usdc"), str(shot)]
    over.Save()
    again = Usd.Stage.Open(str(tmp_path / "shot_bs.usda"))
    bake(find_view_spaces(again)[0], again.GetPrimAtPath("/BakeCam"), tmp_path / "pts2.usdc",
         frames=frames)
    first, second = _wrapper(tmp_path / "pts.usdc", shot), _wrapper(tmp_path / "pts2.usdc",
                                                                     tmp_path / "shot_bs.usda")
    for m in meshes:
        for t in frames:
            np.testing.assert_array_equal(_points(second, m, t), _points(first, m, t))
            np.testing.assert_array_equal(_normals(second, m, t)[0], _normals(first, m, t)[0])
    assert worst["points"] <= EXACT


# ------------------------------------------------------------------------------------------
# the command and bad input


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_cli_bake_as_blendshapes(demo, tmp_path, capsys):
    out = tmp_path / "cli_bs.usda"
    code = main(["bake", str(demo.files.shot), "--camera", "/ShotCamera", "--as", "blendshapes",
                 "--frames", "1:6", "--weights", "-o", str(out), "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    summary = json.loads(cap.out)
    assert summary["mode"] == "blendshapes" and summary["frames"] == 6
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert layer.customLayerData["vdusd"]["mode"] == "blendshapes"
    assert layer.GetPrimAtPath("/Character/VdBlendSkeleton/VdBlendWeights") is not None
    # --weights: the per-frame pose weights beside the animation's, the same numbers
    anim = "/Character/VdBlendSkeleton/VdBlendWeights"
    channels = list(layer.GetAttributeAtPath(f"{anim}.blendShapes").default)
    names = list(layer.GetAttributeAtPath("/Character/Body.vd:poseNames").default)
    assert layer.GetNumTimeSamplesForPath("/Character/Body.vd:poseWeights") == 6
    for t in range(1, 7):
        full = np.asarray(layer.QueryTimeSample("/Character/Body.vd:poseWeights", t))
        used = np.asarray(layer.QueryTimeSample(f"{anim}.blendShapeWeights", t))
        np.testing.assert_array_equal(used, full[[names.index(c) for c in channels]])
        assert abs(full.sum() - 1) < 1e-6


def test_topology_differing_between_poses_is_refused(demo, tmp_path, capsys):
    folder = tmp_path / "topo"
    shutil.copytree(demo.files.folder, folder)
    stage = Usd.Stage.Open(str(folder / "shot.usda"))
    body = stage.GetPrimAtPath("/Character/Body")
    pose = sorted(body.GetVariantSet("vdPose").GetVariantNames())[1]
    extra = Sdf.Layer.CreateNew(str(folder / "topo.usda"))
    over = Sdf.CreatePrimInLayer(extra, "/Character/Body")
    over.specifier = Sdf.SpecifierOver
    vset = Sdf.VariantSetSpec(over, "vdPose")
    variant = Sdf.VariantSpec(vset, pose)
    fvi = np.asarray(UsdGeom.Mesh(body).GetFaceVertexIndicesAttr().Get())
    attr = Sdf.AttributeSpec(variant.primSpec, "faceVertexIndices", Sdf.ValueTypeNames.IntArray)
    attr.default = list(np.roll(fvi, 1).tolist())
    extra.Save()
    shot = Sdf.Layer.FindOrOpen(str(folder / "shot.usda"))
    shot.subLayerPaths.insert(0, "./topo.usda")
    shot.Save()
    before = _snapshot(folder)
    stage = Usd.Stage.Open(str(folder / "shot.usda"))
    with pytest.raises(VdError, match=rf"topo\.usda: /Character/Body: pose '{pose}' authors "
                       "faceVertexIndices"):
        bake(find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera"),
             folder / "bs.usdc", mode="blendshapes")
    code = main(["bake", str(folder / "shot.usda"), "--camera", "/ShotCamera", "--as",
                 "blendshapes", "-o", str(folder / "bs2.usdc")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1 and "faceVertexIndices" in err[0], err
    assert _snapshot(folder) == before  # inputs unchanged, no output or temporary left
    # the points bake of the same shot still works (it writes points only)
    bake(find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera"), folder / "pts.usdc",
         frames=[1.0])


def test_hard_edged_normals_are_written_per_frame(tmp_path):
    """A cube whose faces share their edge points, with faceVarying normals one per face (hard
    edges): UsdSkel's normalOffsets cannot carry them (per point), so the blend-shape bake
    writes them per frame, as the points bake does, and says so."""
    from conftest import axis_samples, box_mesh

    from vdusd.authoring.layers import MeshData, orbit_camera, write_view_space

    box = box_mesh(2)
    uniq, inverse = np.unique(np.round(box.points, 6), axis=0, return_inverse=True)
    fvi = inverse.reshape(-1)[np.asarray(box.face_vertex_indices)]
    cube = MeshData(uniq.astype(np.float32), box.face_vertex_counts, fvi, write_normals=False)
    folder = tmp_path / "cube"
    folder.mkdir()
    files = write_view_space(folder, axis_samples(cube), mesh=cube,
                             write_camera=lambda st: orbit_camera(st, frames=(1, 8),
                                                                  look_at=(0, 0, 0)))
    corners = cube.points[fvi].reshape(-1, 4, 3)
    face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    face_n /= np.linalg.norm(face_n, axis=1)[:, None]
    layer = Sdf.Layer.FindOrOpen(str(files.character))
    spec = layer.GetPrimAtPath("/Character/Body")
    attr = Sdf.AttributeSpec(spec, "normals", Sdf.ValueTypeNames.Normal3fArray)
    attr.default = np.repeat(face_n, 4, axis=0).astype(np.float32).tolist()
    attr.SetInfo("interpolation", "faceVarying")
    layer.Save()
    stage = Usd.Stage.Open(str(files.shot))
    vs, cam = find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera")
    frames = [1.0, 3.0, 4.5, 8.0]
    bake(vs, cam, tmp_path / "pts.usda", frames=frames)
    res = bake(vs, cam, tmp_path / "bs.usda", frames=frames, mode="blendshapes")
    assert [w for w in res.warnings if "faceVarying normals have hard edges" in w]
    out = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "bs.usda"))
    assert out.GetNumTimeSamplesForPath("/Character/Body.normals") == len(frames)
    for s in _layer_mesh_shapes(out, "/Character/Body"):
        assert out.GetAttributeAtPath(f"{s}.normalOffsets") is None
    worst = _assert_matches_points_bake(files.shot, tmp_path / "pts.usda", tmp_path / "bs.usda",
                                        ["/Character/Body"], frames)
    assert worst["normals"] <= 1e-6


def _bpy_python() -> str | None:
    """The Python with Blender's bpy module (``VDUSD_BPY``, default /work/bpyvenv), or None."""
    exe = os.environ.get("VDUSD_BPY", "/work/bpyvenv/bin/python")
    if not Path(exe).exists():
        return None
    proc = subprocess.run([exe, "-c", "import bpy"], capture_output=True, check=False,
                          timeout=120)
    return exe if proc.returncode == 0 else None


def test_blender_shows_animated_shape_keys_equal_to_the_points_bake(tmp_path):
    """Optional (skipped without bpy): Blender 5's USD import of the minetest character's
    blend-shape bake has animated shape keys whose evaluated vertices equal the points bake
    within 1e-5 of the size at the baked frames."""
    exe = _bpy_python()
    if exe is None:
        pytest.skip("bpy is not importable (set VDUSD_BPY to a Python with Blender's bpy)")
    script = Path(__file__).parents[1] / "tools" / "real_assets" / \
        "blender_blendshapes_check.py"
    proc = subprocess.run([sys.executable, str(script), str(REAL / "minetest_character.usdc"),
                           str(tmp_path / "mt"), "--frames", "1", "2", "3", "--bpy", exe,
                           "--tolerance", "1e-5", "--json"], capture_output=True, text=True,
                          check=False, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["worst_relative"] <= 1e-5
    for row in summary["meshes"].values():
        assert row["blender_object"] is not None
        assert len(row["shape_keys"]) >= 2  # Basis and at least one pose
        assert row["animated"] and all(n == 3 for n in row["animated"].values())


def test_weights_of_a_run_of_frames_go_into_another_layer(demo, tmp_path):
    """The writer API a chunked bake uses: the rig in one layer, frames [lo, hi) of the
    weights in another (declared there as overs), equal to the whole bake's samples."""
    from vdusd.eval.bake import plan_bake
    from vdusd.eval.blendshapes import author_rig, write_weights

    stage = Usd.Stage.Open(str(demo.files.shot))
    vs, cam = find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera")
    bake(vs, cam, tmp_path / "whole.usda", mode="blendshapes")
    plan = plan_bake(vs, cam, tmp_path / "part.usda", mode="blendshapes", budget=False)
    assert plan.mode == "blendshapes"
    rig = author_rig(Sdf.Layer.CreateAnonymous(".usda"), plan)
    part = Sdf.Layer.CreateNew(str(tmp_path / "part.usda"))
    write_weights(part, plan, rig, 3, 7)
    part.Save()
    whole = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "whole.usda"))
    part = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "part.usda"))
    path = "/Character/VdBlendSkeleton/VdBlendWeights.blendShapeWeights"
    assert part.ListTimeSamplesForPath(path) == [4.0, 5.0, 6.0, 7.0]
    for t in (4.0, 5.0, 6.0, 7.0):
        assert list(part.QueryTimeSample(path, t)) == list(whole.QueryTimeSample(path, t))
    assert part.GetPrimAtPath("/Character/VdBlendSkeleton").specifier == Sdf.SpecifierOver


def test_budget_is_the_rigs_own_estimate(demo, tmp_path, capsys):
    """--as blendshapes checks poses x points (a few hundred kB for the demo), not the points
    bake's frames x points: a budget the points bake exceeds (it chunks itself into value
    clips) lets the blend-shape bake run as one layer."""
    from vdusd import budget

    frames = "1:2000"  # 2 000 frames x 1 998 points x 16 B = 64 MB for a points bake
    argv = ["bake", str(demo.files.shot), "--camera", "/ShotCamera", "--frames", frames,
            "--max-memory", "8M"]
    try:
        assert main([*argv, "-o", str(tmp_path / "p.usdc")]) == 0
        assert "more than the memory budget 8 MiB: written as value clips" in \
            capsys.readouterr().err
        assert (tmp_path / "p.clips").is_dir()
        assert main([*argv, "--as", "blendshapes", "-o", str(tmp_path / "b.usdc")]) == 0
        assert "value clips" not in capsys.readouterr().err
        assert not (tmp_path / "b.clips").exists()
        assert main(["bake", str(demo.files.shot), "--camera", "/ShotCamera", "--as",
                     "blendshapes", "--max-memory", "1k", "-o", str(tmp_path / "c.usdc")]) == 2
        err = capsys.readouterr().err
        assert "a blend-shape rig of" in err and len(err.strip().splitlines()) == 1
    finally:
        budget.reset()
    assert not (tmp_path / "c.usdc").exists()


def test_a_shot_holding_a_blendshape_bake_bakes_again_the_same(demo, tmp_path):
    """The blend-shape layer's base points are a held time sample, not a default: a later
    reader's base points (the strongest default outside the pose variants) stay the asset's,
    so baking again from a shot that holds it gives the same points and normals."""
    from vdusd.schema.pose_variants import base_points

    shot = demo.files.shot
    stage = Usd.Stage.Open(str(shot))
    vs, cam = find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera")
    rest = base_points(stage.GetPrimAtPath("/Character/Body"), "vdPose")
    bake(vs, cam, tmp_path / "first.usdc")
    bake(vs, cam, tmp_path / "bs.usdc", mode="blendshapes")
    over = Sdf.Layer.CreateNew(str(tmp_path / "shot_bs.usda"))
    over.subLayerPaths = [str(tmp_path / "bs.usdc"), str(shot)]
    over.Save()
    again = Usd.Stage.Open(str(tmp_path / "shot_bs.usda"))
    np.testing.assert_array_equal(
        base_points(again.GetPrimAtPath("/Character/Body"), "vdPose"), rest)
    vs2, cam2 = find_view_spaces(again)[0], again.GetPrimAtPath("/ShotCamera")
    res = bake(vs2, cam2, tmp_path / "second.usdc")
    bake(vs2, cam2, tmp_path / "bs2.usdc", mode="blendshapes")
    first = _wrapper(tmp_path / "first.usdc", shot)
    second = _wrapper(tmp_path / "second.usdc", tmp_path / "shot_bs.usda")
    for t in [float(f) for f in res.frames]:
        np.testing.assert_array_equal(_points(second, "/Character/Body", t),
                                      _points(first, "/Character/Body", t))
        np.testing.assert_array_equal(_normals(second, "/Character/Body", t)[0],
                                      _normals(first, "/Character/Body", t)[0])
    _assert_matches_points_bake(tmp_path / "shot_bs.usda", tmp_path / "second.usdc",
                                tmp_path / "bs2.usdc", ["/Character/Body"],
                                [float(f) for f in res.frames])


def test_primvar_normals_are_carried_in_normals_with_offsets(shot_dir, tmp_path):
    """A mesh authoring vertex ``primvars:normals``: UsdSkel applies normalOffsets to the
    ``normals`` attribute only, so the bake writes the per-point normals there and blocks the
    primvar; BakeSkinning's normals then equal the points bake's blended primvar."""
    char = Sdf.Layer.FindOrOpen(str(next(shot_dir.glob("character.usd*"))))
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Body"))
    from vdusd.eval.normals import VertexNormals

    fvc = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    pts = np.asarray(mesh.GetPointsAttr().Get())
    spec = char.GetPrimAtPath("/Character/Body")
    attr = Sdf.AttributeSpec(spec, "primvars:normals", Sdf.ValueTypeNames.Normal3fArray)
    attr.default = VertexNormals(fvc, fvi, len(pts)).compute(pts).tolist()
    attr.SetInfo("interpolation", "vertex")
    char.Save()
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    vs, cam = find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera")
    frames = [1.0, 4.0, 7.5, 13.0]
    bake(vs, cam, tmp_path / "pts.usda", frames=frames)
    bake(vs, cam, tmp_path / "bs.usda", frames=frames, mode="blendshapes")
    out = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "bs.usda"))
    assert out.GetAttributeAtPath("/Character/Body.normals").GetInfo("interpolation") == "vertex"
    shapes = _layer_mesh_shapes(out, "/Character/Body")
    assert shapes and all(out.GetAttributeAtPath(f"{s}.normalOffsets") for s in shapes)
    ref = _wrapper(tmp_path / "pts.usda", shot_dir / "shot.usda")
    assert _normals(ref, "/Character/Body", 4.0)[1] == "vertex"  # the primvar, blended
    worst = _assert_matches_points_bake(shot_dir / "shot.usda", tmp_path / "pts.usda",
                                        tmp_path / "bs.usda", ["/Character/Body"], frames)
    assert worst["normals"] <= 1e-4
    composed = _wrapper(tmp_path / "bs.usda", shot_dir / "shot.usda")
    pv = UsdGeom.PrimvarsAPI(composed.GetPrimAtPath("/Character/Body")).GetPrimvar("normals")
    assert pv.Get(4.0) is None  # blocked: UsdGeom consumers read `normals`


def test_a_rig_of_given_poses_does_not_depend_on_the_frames(demo, tmp_path):
    """author_rig(poses=...) for two plans over different frames writes the same rig (channels,
    base, shapes), so separately planned parts can share it; each part's weights are the
    plan's pose weights of those poses."""
    from vdusd.eval.bake import plan_bake
    from vdusd.eval.blendshapes import author_rig, write_weights

    stage = Usd.Stage.Open(str(demo.files.shot))
    vs, cam = find_view_spaces(stage)[0], stage.GetPrimAtPath("/ShotCamera")
    layers = []
    for k, frames in enumerate(([1.0, 2.0, 3.0], [9.0, 10.0, 11.0, 12.0])):
        plan = plan_bake(vs, cam, tmp_path / f"part{k}.usda", frames=frames,
                         mode="blendshapes", budget=False)
        every = np.arange(plan.pose_weights.shape[1])
        layer = Sdf.Layer.CreateAnonymous(".usda")
        rig = author_rig(layer, plan, poses=every)
        write_weights(layer, plan, rig, 0, plan.frame_count)
        anim = "/Character/VdBlendSkeleton/VdBlendWeights.blendShapeWeights"
        for i, t in enumerate(frames):
            np.testing.assert_array_equal(np.asarray(layer.QueryTimeSample(anim, t)),
                                          plan.pose_weights[i].astype(np.float32))
        layers.append(layer)
    a, b = layers
    body = "/Character/Body"
    assert _layer_mesh_shapes(a, body) == _layer_mesh_shapes(b, body)
    assert len(_layer_mesh_shapes(a, body)) >= len(every) - 1
    np.testing.assert_array_equal(np.asarray(a.QueryTimeSample(f"{body}.points", 1.0)),
                                  np.asarray(b.QueryTimeSample(f"{body}.points", 9.0)))
    for s in _layer_mesh_shapes(a, body):
        np.testing.assert_array_equal(np.asarray(a.GetAttributeAtPath(f"{s}.offsets").default),
                                      np.asarray(b.GetAttributeAtPath(f"{s}.offsets").default))
