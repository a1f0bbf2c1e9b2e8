"""The codeless schema plugin: registration, import order, generated files, wheel layout."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import REPO, run_fresh

TYPES = ["VdViewSpace", "VdKeyView", "VdPoseSample", "VdCameraPath"]


def test_generated_schema_matches_source() -> None:
    """plugInfo/generatedSchema.usda and plugInfo.json are exactly what usdGenSchema makes of
    schema.usda (so they cannot drift)."""
    proc = subprocess.run([sys.executable, "-m", "vdusd.schema.generate", "--check"],
                          capture_output=True, text=True, cwd=REPO, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_plugin_path_only_knows_every_type() -> None:
    """With only PXR_PLUGINPATH_NAME (vdusd never imported), the registry knows every type."""
    code = f"""
import sys
from pxr import Usd
reg = Usd.SchemaRegistry()
for t in {TYPES!r}:
    assert reg.FindConcretePrimDefinition(t) is not None, t
api = reg.FindAppliedAPIPrimDefinition("VdViewDependentAPI")
assert api is not None
assert api.GetAttributeFallbackValue("vd:poseVariantSet") == "vdPose"
assert "vdusd" not in sys.modules
print("ok")
"""
    proc = run_fresh(code, env_extra={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo")},
                     with_repo=False)
    assert proc.stdout.strip() == "ok", proc.stderr


def test_import_vdusd_first_works() -> None:
    proc = run_fresh("import vdusd\nfrom pxr import Usd\n"
                     "s = Usd.Stage.CreateInMemory()\n"
                     "print(s.DefinePrim('/v', 'VdViewSpace').IsA('VdViewSpace'))")
    assert proc.stdout.strip() == "True", proc.stderr


def test_import_after_usd_work_fails_with_remedy() -> None:
    """usd-core builds the schema registry once: importing vdusd after using it must fail at
    import with a message naming both remedies."""
    proc = run_fresh("from pxr import Usd\nUsd.Stage.CreateInMemory().DefinePrim('/x', 'Xform')\n"
                     "import vdusd\n")
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "PluginNotRegisteredError" in last
    assert "Import vdusd before any other USD work" in last
    assert f"PXR_PLUGINPATH_NAME={REPO / 'plugInfo'}" in last


def test_import_after_usd_work_with_plugin_path_works() -> None:
    proc = run_fresh("from pxr import Usd\nUsd.Stage.CreateInMemory().DefinePrim('/x', 'Xform')\n"
                     "import vdusd\nprint('ok')",
                     env_extra={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo")})
    assert proc.stdout.strip() == "ok", proc.stderr


def test_schema_docs_defaults_and_tokens() -> None:
    from pxr import Usd

    reg = Usd.SchemaRegistry()
    vs = reg.FindConcretePrimDefinition("VdViewSpace")
    assert vs.GetAttributeFallbackValue("vd:alpha") == 2.0
    assert vs.GetAttributeFallbackValue("vd:epsilon") == pytest.approx(1e-6)
    assert vs.GetAttributeFallbackValue("vd:selection") == "radial"
    assert vs.GetAttributeFallbackValue("vd:useSamplingOrder") is False
    tokens = vs.GetSchemaAttributeSpec("vd:metric").GetInfo("allowedTokens")
    assert list(tokens) == ["geodesic", "chordal", "envelope"]
    kv = reg.FindConcretePrimDefinition("VdKeyView")
    proj = kv.GetSchemaAttributeSpec("vd:projection").GetInfo("allowedTokens")
    assert list(proj) == ["perspective", "affine", "weakPerspective", "scaledOrthographic",
                          "orthographic"]
    # the whole doc reaches the registry (usdGenSchema alone keeps only the first sentence)
    assert "'kNearest': the vd:maxKeyViews nearest key views" in \
        vs.GetPropertyDocumentation("vd:selection")
    for t in TYPES:
        d = reg.FindConcretePrimDefinition(t)
        assert d.GetDocumentation(), t
        for name in d.GetPropertyNames():
            if name.startswith("vd:"):
                assert d.GetPropertyDocumentation(name), (t, name)


def test_schema_classes_cover_every_property() -> None:
    from vdusd.schema import CameraPath, KeyView, PoseSample, ViewDependentAPI, ViewSpace

    for cls in (ViewSpace, KeyView, PoseSample, CameraPath, ViewDependentAPI):
        for name in cls.GetSchemaAttributeNames(includeInherited=False):
            acc = name.split(":", 1)[1]
            acc = acc[0].upper() + acc[1:]
            assert hasattr(cls, f"Get{acc}Attr") or hasattr(cls, f"Get{acc}Rel"), name
            assert hasattr(cls, f"Create{acc}Attr") or hasattr(cls, f"Create{acc}Rel"), name


def test_wheel_carries_plugin_and_registers_from_site_packages(tmp_path: Path) -> None:
    """Build the wheel, unpack it as a site-packages folder and import from there."""
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "--no-build-isolation", "-w", str(tmp_path / "dist"), str(REPO)],
                          capture_output=True, text=True, check=False, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("vdusd-*.whl"))
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        assert "vdusd/plugInfo/plugInfo.json" in names
        assert "vdusd/plugInfo/generatedSchema.usda" in names
        z.extractall(site)
    info = json.loads((site / "vdusd/plugInfo/plugInfo.json").read_text().split("\n", 3)[-1])
    assert info["Plugins"][0]["Type"] == "resource"
    code = ("import vdusd, sys\nprint(vdusd.plugin_path())\n"
            "from pxr import Usd\n"
            "assert Usd.SchemaRegistry().FindConcretePrimDefinition('VdKeyView')\n")
    proc = run_fresh(code, env_extra={"PYTHONPATH": str(site)}, with_repo=False)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == site / "vdusd" / "plugInfo"
