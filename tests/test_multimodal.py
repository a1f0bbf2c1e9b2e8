"""The multimodal view space (book §4.4, issue 14 part 5): key views made by motion capture
(`vdusd from-mocap`), from a sketch (`vdusd recover-camera`) and from video (authored here with
the view space writers, as `from-video` does) compose as separate layers into one view space
over one character; `inspect` and the guides say which key view came from where, and a bake
at each key camera brings back that key view's own pose."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from pxr import Sdf, Usd, UsdGeom

from vdusd.authoring.viewspace import add_pose_sample, define_key_view, define_look_at_camera
from vdusd.camera.matrix import compose, look_at_matrix, project
from vdusd.cli import main
from vdusd.demo.figure import build_figure
from vdusd.preview.guides import METHOD_COLORS, write_guides
from vdusd.schema.provenance import record_provenance

FIXTURE = REPO / "tests/fixtures/mocap/cmu_01_04_trim.bvh"
VS = "/Character/ViewSpace"


def _run(capsys, *argv: str) -> dict:
    status = main([*argv, "--json"])
    out = capsys.readouterr()
    assert status == 0, out.err
    return json.loads(out.out)


def _pose_points(stage: Usd.Stage, variant: str) -> np.ndarray:
    body = stage.GetPrimAtPath("/Character/Body")
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        body.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection(variant)
    pts = np.asarray(body.GetAttribute("points").Get(), dtype=np.float64)
    stage.GetSessionLayer().Clear()
    return pts


def test_sketch_video_and_mocap_key_views_in_one_view_space(tmp_path: Path, capsys) -> None:
    from vdusd.demo.shot import build_demo

    build_demo(tmp_path / "demo", resolution="small", frames=(1, 4), preview=False)
    # 1. motion capture: two synchronised ring cameras at capture frame 8
    mo = _run(capsys, "from-mocap", str(FIXTURE), "--units", "0.056444", "--stage",
              str(tmp_path / "demo/shot.usda"), "--ring", "2", "--height", "1.3",
              "--distance", "3.5", "--ring-start", "30", "--key-frames", "8", "-o",
              str(tmp_path / "mocap"))
    # 2. a sketch: the rest pose seen by a known camera, clicked joints -> recover-camera
    fig = build_figure("small")
    joints = fig.skeleton.rest_world()[:, 3, :3]
    W, H = 1280, 960
    look = np.array([0.0, 0.95, 0.0])
    centre = look + 3.5 * np.array([np.sin(-2.2), 0.2, np.cos(-2.2)])
    R = look_at_matrix(centre, look, [0.0, 1.0, 0.0])
    P = compose(np.array([[1400.0, 0, W / 2], [0, 1400.0, H / 2], [0, 0, 1]]), R, -R @ centre)
    px = project(P, joints)
    (tmp_path / "diag.json").write_text(json.dumps(
        {"image": {"width": W, "height": H},
         "points": [{"name": n, "world": joints[i].tolist(), "pixel": px[i].tolist()}
                    for i, n in enumerate(fig.skeleton.joints)]}))
    rec = _run(capsys, "recover-camera", str(tmp_path / "diag.json"), "--stage",
               str(tmp_path / "mocap/shot.usda"), "--name", "Diagonal", "-o",
               str(tmp_path / "sketch.usda"))
    sketch = Usd.Stage.Open(str(tmp_path / "sketch.usda"))
    add_pose_sample(sketch, rec["key_view_prim"], distance=rec["distance"],
                    focal_length=rec["focal_length_mm"], pose="left")
    sketch.GetRootLayer().Save()
    # 3. video: a tracked camera at frame 12 of take1.mp4 as a key view (from-video's writers)
    video = Usd.Stage.CreateNew(str(tmp_path / "video.usda"))
    v = np.array([-0.6, -0.2, -0.75])
    v /= np.linalg.norm(v)
    cam_path = f"{VS}/KeyCameras/Video12"
    define_look_at_camera(video, cam_path, center=look - 3.0 * v, direction=v,
                          focal_length=35.0)
    kv = define_key_view(video, VS, "Video12", direction=v, look_at=look, camera_path=cam_path)
    add_pose_sample(video, kv.GetPath(), distance=3.0, focal_length=35.0, pose="right")
    record_provenance(kv, "video", "take1.mp4", detail="from-video key frame",
                      frame_range=(12.0, 12.0))
    video.GetRootLayer().Save()
    # one shot: each modality its own layer, over the mocap shot (which holds the character)
    shot = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    shot.subLayerPaths = ["./video.usda", "./sketch.usda", "./mocap/shot.usda"]
    shot.defaultPrim = "Character"
    shot.Save()

    info = _run(capsys, "inspect", str(tmp_path / "shot.usda"))
    (space,) = info["viewSpaces"]
    prov = {k["name"]: k["provenance"] for k in space["keyViews"]}
    assert {n: (p or {}).get("method") for n, p in prov.items()} == {
        "Front": None, "Back": None, "Left": None, "Right": None, "Top": None, "Bottom": None,
        "Mocap_Ring1": "mocap", "Mocap_Ring2": "mocap", "Diagonal": "sketch",
        "Video12": "video"}
    assert prov["Video12"]["source"] == "take1.mp4" and prov["Video12"]["frameRange"] == [12, 12]
    assert prov["Diagonal"]["source"] == "diag.json"
    assert Path(prov["Mocap_Ring1"]["source"]).name == FIXTURE.name
    assert prov["Mocap_Ring2"]["frameRange"] == [8, 8]
    status = main(["inspect", str(tmp_path / "shot.usda")])
    text = capsys.readouterr().out
    assert status == 0 and "made by video from take1.mp4 (frame 12)" in text
    assert "Diagonal" in text and "made by sketch from diag.json" in text

    stage = Usd.Stage.Open(str(tmp_path / "shot.usda"))
    path, summaries = write_guides(stage, tmp_path / "guides.usda")
    assert summaries[0]["provenanceHalos"] == 4
    guides = Usd.Stage.Open(str(path))
    for name, method in (("Mocap_Ring1", "mocap"), ("Mocap_Ring2", "mocap"),
                         ("Diagonal", "sketch"), ("Video12", "video")):
        halo = UsdGeom.Sphere(guides.GetPrimAtPath(f"{VS}/vdGuides/Provenance/{name}"))
        np.testing.assert_allclose(halo.GetDisplayColorAttr().Get()[0], METHOD_COLORS[method],
                                   atol=1e-6)
        assert halo.GetPrim().GetCustomDataByKey("vdusd:provenance")["method"] == method
        assert halo.GetPurposeAttr().Get() == UsdGeom.Tokens.guide
    # each key view's camera bakes back its own key pose, whatever made it
    for camera, frame, pose in (("/MocapCamera", "2", "mocap_f0008"),
                                (rec["camera_prim"], "1", "left"),
                                (cam_path, "1", "right")):
        out = tmp_path / f"bake_{pose}.usdc"
        _run(capsys, "bake", str(tmp_path / "shot.usda"), "--camera", camera, "--frames",
             frame, "-o", str(out))
        baked = np.asarray(Sdf.Layer.FindOrOpen(str(out)).QueryTimeSample(
            Sdf.Path("/Character/Body.points"), float(frame)), dtype=np.float64)
        np.testing.assert_allclose(baked, _pose_points(stage, pose), atol=1e-5)
    assert not np.allclose(_pose_points(stage, "left"), _pose_points(stage, "mocap_f0008"))
    assert mo["key_views"][1]["time_code"] == pytest.approx(2.0)
