"""VdProvenanceAPI: the source and method of key views, samples and paths survive a reopen."""

from __future__ import annotations

from pathlib import Path

import pytest
from pxr import Usd, UsdGeom

from vdusd.errors import VdError
from vdusd.schema import CameraPath, KeyView, PoseSample
from vdusd.schema.provenance import METHODS, read_provenance, record_provenance
from vdusd.schema.rules import allowed_tokens


def test_methods_are_the_schema_tokens() -> None:
    assert tuple(allowed_tokens("VdProvenanceAPI", "vd:provenance:method")) == METHODS


def test_round_trip_through_a_file(tmp_path: Path) -> None:
    path = tmp_path / "prov.usda"
    stage = Usd.Stage.CreateNew(str(path))
    kv = KeyView.Define(stage, "/VS/FromVideo").GetPrim()
    record_provenance(kv, "video", "plates/shot.mp4", detail="frame 12 of /cam",
                      frame_range=(12, 12))
    ps = PoseSample.Define(stage, "/VS/FromVideo/S").GetPrim()
    record_provenance(ps, "mocap", "capture.bvh")
    path_prim = CameraPath.Define(stage, "/VS/Path").GetPrim()
    record_provenance(path_prim, "transplant", "film.usda", frame_range=(1001, 1100))
    cam = UsdGeom.Camera.Define(stage, "/Cam").GetPrim()
    record_provenance(cam, "extend")
    stage.GetRootLayer().Save()

    fresh = Usd.Stage.Open(str(path))
    got = read_provenance(fresh.GetPrimAtPath("/VS/FromVideo"))
    assert got is not None and got.method == "video" and got.source == "plates/shot.mp4"
    assert got.detail == "frame 12 of /cam" and got.frame_range == (12.0, 12.0)
    assert read_provenance(fresh.GetPrimAtPath("/VS/FromVideo/S")).method == "mocap"
    assert read_provenance(fresh.GetPrimAtPath("/VS/Path")).frame_range == (1001.0, 1100.0)
    bare = read_provenance(fresh.GetPrimAtPath("/Cam"))
    assert bare.method == "extend" and bare.source is None and bare.frame_range is None
    assert read_provenance(fresh.GetPseudoRoot()) is None


def test_refuses_a_bad_method_and_a_bad_prim() -> None:
    stage = Usd.Stage.CreateInMemory()
    kv = KeyView.Define(stage, "/VS/K").GetPrim()
    with pytest.raises(VdError, match="not one of"):
        record_provenance(kv, "guess")
    xf = UsdGeom.Xform.Define(stage, "/X").GetPrim()
    with pytest.raises(VdError, match="cannot be applied to a Xform"):
        record_provenance(xf, "video")
    assert not xf.HasAPI("VdProvenanceAPI")
