"""Every `vd:` property the project writes is declared by a registered schema, with docs.

Runs every command on the small demo (demo, recover-camera, pose, add-sample, deform,
bake --weights, guides) plus the library writer that has no command (a VdCameraPath turned
back into a camera, which carries vd:samplingTime), then opens every layer they wrote and checks
each `vd:` property spec (``vd:...`` or a ``primvars:vd:...`` primvar) against the schema
registry: the prim's definition composed from that layer and its own sublayers (its type and its
applied API schemas) must declare the property, as an attribute of the same type or as a
relationship, with a non-empty doc; and, with the layer composed into the shot, every applied
vdusd API schema must be allowed on its prim (apiSchemaCanOnlyApplyTo).
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

import vdusd
from vdusd.authoring.camera_path import camera_from_camera_path, camera_path_from_camera
from vdusd.camera.matrix import compose, look_at_matrix, project
from vdusd.cli import main as cli_main
from vdusd.demo.figure import build_figure
from vdusd.schema import SCHEMA_CLASSES, KeyView, ReachConeAPI, ViewSpace

VS = "/Character/ViewSpace"
W, H = 1280, 960


def _cli(*args: str) -> dict:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli_main([*args, "--json"])
    assert rc == 0, args
    return json.loads(out.getvalue())


def _is_vd(name: str) -> bool:
    return name.removeprefix("primvars:").startswith("vd:")


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Run the pipeline; return {step: layer written by it}."""
    tmp = tmp_path_factory.mktemp("coverage")
    shot = tmp / "shot"
    _cli("demo", "--out", str(shot), "--points", "small", "--frames", "12")
    fig = build_figure("small")
    joints = fig.skeleton.rest_world()[:, 3, :3]
    look = np.array([0.0, 0.95, 0.0])
    centre = look + 3.5 * np.array([np.sin(np.pi / 4), 0.15, np.cos(np.pi / 4)])
    R = look_at_matrix(centre, look)
    K = np.array([[1400.0, 0.0, W / 2], [0.0, 1400.0, H / 2], [0.0, 0.0, 1.0]])
    P = compose(K, R, -R @ centre)
    px = project(P, joints)
    corr = {"image": {"width": W, "height": H},
            "points": [{"name": n, "world": joints[i].tolist(), "pixel": px[i].tolist()}
                       for i, n in enumerate(fig.skeleton.joints)]}
    (tmp / "corr.json").write_text(json.dumps(corr))
    out = {"view": tmp / "view.usda", "pose": tmp / "pose.usda", "sample": tmp / "sample.usda",
           "deform": tmp / "deform.usda", "bake": tmp / "bake.usdc",
           "guides": tmp / "guides.usda", "camera_path": tmp / "camera_path.usda"}
    rec = _cli("recover-camera", str(tmp / "corr.json"), "--stage", str(shot / "shot.usda"),
               "--name", "Diagonal", "-o", str(out["view"]))
    comp = Sdf.Layer.CreateNew(str(tmp / "comp.usda"))  # the key view over the demo shot
    comp.subLayerPaths = ["./view.usda", "./shot/keyposes.usda"]  # the shot, no bake
    comp.Save()
    targets = {"image": {"width": W, "height": H},
               "targets": {j: px[i].tolist() for i, j in enumerate(fig.skeleton.joints)}}
    (tmp / "targets.json").write_text(json.dumps(targets))
    _cli("pose", "--stage", str(tmp / "comp.usda"), "--camera", rec["camera_prim"], "--targets",
         str(tmp / "targets.json"), "--variant", "diagonal", "-o", str(out["pose"]))
    _cli("add-sample", str(out["pose"]), "--key-view", rec["key_view_prim"], "--pose",
         "diagonal", "-o", str(out["sample"]))
    final = Sdf.Layer.CreateNew(str(tmp / "final.usda"))
    final.subLayerPaths = ["./sample.usda", "./pose.usda"]
    final.Save()
    # sketch points a few pixels beside the posed head: deform builds and stores the lattice
    stage = Usd.Stage.Open(str(tmp / "final.usda"))
    body = stage.GetPrimAtPath("/Character/Body")
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        body.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("diagonal")
    pts = np.asarray(UsdGeom.Mesh(body).GetPointsAttr().Get(), dtype=np.float64)
    head = np.argsort(-pts[:, 1])[:8]
    pairs = [{"point": int(i), "pixel": (project(P, pts[i][None])[0] + [4.0, 0.0]).tolist()}
             for i in head]
    (tmp / "points.json").write_text(json.dumps({"image_size": [W, H], "pairs": pairs}))
    del stage
    _cli("deform", "--stage", str(tmp / "final.usda"), "--camera", rec["key_view_prim"],
         "--variant", "diagonal", "--points", str(tmp / "points.json"), "--radius", "0.3",
         "--iterations", "1", "--cells", "800", "-o", str(out["deform"]))
    _cli("bake", str(out["deform"]), "--camera", "/ShotCamera", "--frames", "1:4", "--weights",
         "-o", str(out["bake"]))
    _cli("guides", str(out["deform"]), "--camera", "/ShotCamera", "--frames", "1:4",
         "-o", str(out["guides"]))
    # the library writer with no command: VdCameraPath -> camera with vd:samplingTime
    layer = Sdf.Layer.CreateNew(str(out["camera_path"]))
    layer.subLayerPaths.append("./deform.usda")
    layer.Save()
    stage = Usd.Stage.Open(str(out["camera_path"]))
    camera_path_from_camera(stage, "/ShotCamera", VS, "/Paths/Shot", [1.0, 2.0, 3.0])
    camera_from_camera_path(stage, "/Paths/Shot", "/Rebuilt")
    stage.GetRootLayer().Save()
    for name in ("character.usdc", "viewspace.usda", "camera.usdc", "bake.usdc",
                 "keyposes.usda", "guides.usdc", "shot.usda"):
        out[f"demo/{name}"] = shot / name
    return out


def _vd_property_specs(layer: Sdf.Layer) -> list[Sdf.PropertySpec]:
    specs: list[Sdf.PropertySpec] = []

    def visit(path: Sdf.Path) -> None:
        if path.IsPropertyPath() and not path.IsTargetPath() and _is_vd(path.name):
            spec = layer.GetPropertyAtPath(path)
            if spec is not None:
                specs.append(spec)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return specs


def _declaring_schema(prim: Usd.Prim, name: str) -> str:
    reg = Usd.SchemaRegistry()
    for api in prim.GetAppliedSchemas():
        d = reg.FindAppliedAPIPrimDefinition(api)
        if d is not None and name in d.GetPropertyNames():
            return str(api)
    return prim.GetTypeName()


def test_every_vd_property_written_is_declared_with_docs(written: dict[str, Path]) -> None:
    problems: list[str] = []
    seen: dict[str, set[str]] = {}
    for step, path in written.items():
        assert path.is_file(), (step, path)
        layer = Sdf.Layer.FindOrOpen(str(path))
        specs = _vd_property_specs(layer)
        stage = Usd.Stage.Open(str(path))  # the layer and its own sublayers, nothing else
        for spec in specs:
            prim_path = spec.path.GetPrimPath().StripAllVariantSelections()
            prim = stage.GetPrimAtPath(prim_path)
            where = f"{path.name} {prim_path}.{spec.name}"
            if not prim:
                problems.append(f"{where}: no composed prim")
                continue
            definition = prim.GetPrimDefinition()
            if spec.name not in definition.GetPropertyNames():
                problems.append(f"{where}: not declared by {prim.GetTypeName() or 'untyped'} "
                                f"{list(prim.GetAppliedSchemas())}")
                continue
            if not (definition.GetPropertyDocumentation(spec.name) or "").strip():
                problems.append(f"{where}: declared without a doc")
            if isinstance(spec, Sdf.AttributeSpec):
                schema_spec = definition.GetSchemaAttributeSpec(spec.name)
                if schema_spec is None:
                    problems.append(f"{where}: written as an attribute, declared a relationship")
                elif schema_spec.typeName != spec.typeName:
                    problems.append(f"{where}: written as {spec.typeName}, declared "
                                    f"{schema_spec.typeName}")
            elif definition.GetSchemaRelationshipSpec(spec.name) is None:
                problems.append(f"{where}: written as a relationship, declared an attribute")
            seen.setdefault(_declaring_schema(prim, spec.name), set()).add(spec.name)
        # where the layer is composed into the shot (a bake layer alone holds untyped overs)
        root = Sdf.Layer.CreateAnonymous(".usda")
        root.subLayerPaths = list(dict.fromkeys([str(path), str(written["deform"])]))
        shot = Usd.Stage.Open(root)
        for prim in shot.TraverseAll():
            for api in prim.GetAppliedSchemas():
                if str(api).startswith("Vd"):
                    ok = prim.CanApplyAPI(str(api))
                    if not (ok[0] if isinstance(ok, tuple) else ok):
                        problems.append(f"{path.name} {prim.GetPath()}: {api} applied to a "
                                        f"{prim.GetTypeName()}")
    assert problems == []
    # every family the project writes turned up (the check is not vacuous)
    assert set(seen) >= {"VdViewSpace", "VdKeyView", "VdPoseSample", "VdCameraPath",
                         "VdViewDependentAPI", "VdReachConeAPI", "VdLatticeBindingAPI",
                         "VdLatticeAPI", "VdSamplingTimeAPI", "VdBakeWeightsAPI",
                         "VdKeyViewWeightAPI"}, seen
    assert {"vd:keyWeights", "vd:poseWeights", "vd:keyViewNames",
            "vd:poseNames"} <= seen["VdBakeWeightsAPI"]
    assert "vd:reachCone:points" in seen["VdReachConeAPI"]
    assert "primvars:vd:lattice:bary" in seen["VdLatticeBindingAPI"]
    assert "vd:samplingTime" in seen["VdSamplingTimeAPI"]


def test_applied_schemas_survive_a_process_without_vdusd(written: dict[str, Path]) -> None:
    """usdview and validators see the declared properties with only PXR_PLUGINPATH_NAME."""
    from conftest import REPO, run_fresh

    code = f"""
import sys
from pxr import Usd
s = Usd.Stage.Open({str(written['camera_path'])!r})
skel = [p for p in s.Traverse() if p.GetTypeName() == "Skeleton"][0]
assert skel.HasAPI("VdReachConeAPI"), skel.GetAppliedSchemas()
a = skel.GetAttribute("vd:reachCone:joints")
assert not a.IsCustom() and a.HasAuthoredValue()
body = s.GetPrimAtPath("/Character/Body")
assert body.HasAPI("VdLatticeBindingAPI") and body.HasAPI("VdViewDependentAPI")
assert s.GetPrimAtPath("/Rebuilt").HasAPI("VdSamplingTimeAPI")
assert "vdusd" not in sys.modules
baked = Usd.Stage.Open({str(written['bake'])!r})
b = baked.GetPrimAtPath("/Character/Body")
assert b.HasAPI("VdBakeWeightsAPI")
print(b.GetPrimDefinition().GetPropertyDocumentation("vd:poseWeights")[:9])
"""
    proc = run_fresh(code, env_extra={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo")},
                     with_repo=False)
    assert proc.stdout.strip() == "Per frame", proc.stderr


# ----------------------------------------------------------------------------------------------
# schema details of issue 10


def test_key_view_look_at_has_no_fallback_and_means_the_view_space_s() -> None:
    reg = Usd.SchemaRegistry()
    kv_def = reg.FindConcretePrimDefinition("VdKeyView")
    assert kv_def.GetAttributeFallbackValue("vd:lookAt") is None
    stage = Usd.Stage.CreateInMemory()
    vs = ViewSpace.Define(stage, "/VS")
    kv = KeyView.Define(stage, "/VS/K")
    assert kv.ComputeLookAt() == Gf.Vec3d(0, 0, 0)  # neither authored: the frame's origin
    vs.CreateLookAtAttr(Gf.Vec3d(1, 2, 3))
    assert kv.ComputeLookAt() == Gf.Vec3d(1, 2, 3)  # unset: the view space's
    kv.CreateLookAtAttr(Gf.Vec3d(-1, 0, 0.5))
    assert kv.ComputeLookAt() == Gf.Vec3d(-1, 0, 0.5)  # its own wins


def test_one_direction_between_view_space_and_mesh() -> None:
    api = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("VdViewDependentAPI")
    assert "vd:viewSpaces" not in api.GetPropertyNames()
    vs = Usd.SchemaRegistry().FindConcretePrimDefinition("VdViewSpace")
    assert "vd:target" in vs.GetPropertyNames()
    assert "VdViewSpace.vd:target names the mesh" in api.GetDocumentation()


def test_camera_matrix_precedence_is_documented() -> None:
    kv = Usd.SchemaRegistry().FindConcretePrimDefinition("VdKeyView")
    doc = kv.GetPropertyDocumentation("vd:cameraMatrix")
    assert "precedence over vd:camera" in doc and "vd:imageSize" in doc
    assert "use vd:cameraMatrix with vd:imageSize" in kv.GetPropertyDocumentation("vd:camera")


@pytest.mark.parametrize("api, allowed", [
    ("VdViewDependentAPI", "Mesh"), ("VdReachConeAPI", "Skeleton"),
    ("VdLatticeBindingAPI", "PointBased"), ("VdLatticeAPI", "TetMesh"),
    ("VdSamplingTimeAPI", "Camera"), ("VdBakeWeightsAPI", "Mesh"),
    ("VdKeyViewWeightAPI", "Gprim"),
])
def test_api_schemas_say_what_they_apply_to(api: str, allowed: str) -> None:
    assert list(Usd.SchemaRegistry.GetAPISchemaCanOnlyApplyToTypeNames(api)) == [allowed]


def test_apply_refuses_a_prim_of_the_wrong_type() -> None:
    stage = Usd.Stage.CreateInMemory()
    xf = UsdGeom.Xform.Define(stage, "/NotASkeleton").GetPrim()
    assert not ReachConeAPI.CanApply(xf)
    with pytest.raises(vdusd.VdError, match=r"/NotASkeleton.*cannot apply VdReachConeAPI"):
        ReachConeAPI.Apply(xf)
    assert not xf.HasAPI("VdReachConeAPI")  # nothing written


def test_schema_classes_have_accessors_for_every_property() -> None:
    """The Python classes cover every vd: property of every schema, with the registry's docs."""
    reg = Usd.SchemaRegistry()
    for cls in SCHEMA_CLASSES:
        d = (reg.FindAppliedAPIPrimDefinition(cls.schemaType) if cls.isAPI
             else reg.FindConcretePrimDefinition(cls.schemaType))
        names = [n for n in d.GetPropertyNames() if _is_vd(n)]
        assert names and names == cls.GetSchemaAttributeNames(includeInherited=False)
        for name in names:
            parts = name.removeprefix("primvars:").split(":")[1:]
            acc = "".join(p[0].upper() + p[1:] for p in parts)
            kind = "Rel" if d.GetSchemaRelationshipSpec(name) else "Attr"
            getter = getattr(cls, f"Get{acc}{kind}")
            assert getattr(cls, f"Create{acc}{kind}")
            assert d.GetPropertyDocumentation(name) in getter.__doc__, (cls, name)


def test_every_schema_type_has_a_class() -> None:
    """plugInfo.json's types, vdusd._plugin.SCHEMA_TYPES and the Python classes are one list."""
    from conftest import REPO

    from vdusd._plugin import SCHEMA_TYPES

    text = (REPO / "plugInfo" / "plugInfo.json").read_text()
    types = json.loads(text[text.index("{"):])["Plugins"][0]["Info"]["Types"]
    assert set(types) == set(SCHEMA_TYPES) == {cls.schemaType for cls in SCHEMA_CLASSES}
