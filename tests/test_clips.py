"""Chunked bakes as value clips, farm parts and stitch (issue 13 b, c, f): every composed value
is checked against a single bake layer of the same frames, reopened in a fresh stage."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom
from test_hostile import assert_one_error_line, run_cli, snapshot

from vdusd import output_guard
from vdusd.authoring.layers import orbit_camera
from vdusd.errors import VdError
from vdusd.eval import clips
from vdusd.eval.bake import bake

VS = "/Character/ViewSpace"
MESH = "/Character/Body"
ATTRS = ("points", "normals", "extent", "vd:poseWeights", "vd:keyWeights")


def _shot_over(folder: Path, bake_file: Path, name: str = "check.usda") -> Path:
    """A shot layer that sublayers `bake_file` over the shot's own layers."""
    shot = Sdf.Layer.FindOrOpen(str(folder / "shot.usda"))
    layer = Sdf.Layer.CreateNew(str(folder / name))
    layer.subLayerPaths = [os.path.relpath(bake_file, folder), *shot.subLayerPaths]
    layer.Save()
    return folder / name


def _composed(shot: Path, times, attrs=ATTRS) -> dict[str, list[np.ndarray]]:
    """Values of the mesh's attributes at `times` on a fresh stage of `shot`."""
    for layer in list(Sdf.Layer.GetLoadedLayers()):
        if not layer.anonymous and layer.realPath.startswith(str(shot.parent)):
            layer.Reload(force=True)
    stage = Usd.Stage.Open(str(shot))
    prim = stage.GetPrimAtPath(MESH)
    return {a: [np.asarray(prim.GetAttribute(a).Get(t)) for t in times] for a in attrs
            if prim.GetAttribute(a).HasValue()}


def _layer_values(path: Path, times, attr: str = "points") -> list[np.ndarray]:
    layer = Sdf.Layer.FindOrOpen(str(path))
    return [np.asarray(layer.QueryTimeSample(Sdf.Path(f"{MESH}.{attr}"), t)) for t in times]


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def single(shot_dir: Path, tmp_path: Path) -> Path:
    """The reference: one bake layer of every frame (1..24) with weights."""
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    out = tmp_path / "single.usdc"
    bake(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera"), out, weights=True)
    return out


def test_chunked_bake_composes_as_the_single_bake(shot_dir: Path, single: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    out = shot_dir / "bake.usda"
    res = clips.bake_chunked(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera"), out,
                             7, weights=True)
    # the layout a TD finds: root, topology, manifest and one clip per 7 frames
    names = ["bake.0001-0007.usdc", "bake.0008-0014.usdc", "bake.0015-0021.usdc",
             "bake.0022-0024.usdc"]
    assert sorted(p.name for p in (shot_dir / "bake.clips").iterdir()) == names
    assert [p.name for p in res.clips] == names and res.chunk == 7
    assert {p.name for p in res.files} >= {"bake.usda", "bake.topology.usda",
                                           "bake.manifest.usda"}
    assert not [p for p in shot_dir.iterdir() if p.name.startswith(".")]  # no temporary left
    root = Sdf.Layer.FindOrOpen(str(out))
    assert list(root.subLayerPaths) == ["./bake.topology.usda"]
    assert (root.startTimeCode, root.endTimeCode, root.timeCodesPerSecond) == (1, 24, 24)
    info = root.GetPrimAtPath(MESH).GetInfo("clips")["default"]
    assert [a.path for a in info["assetPaths"]] == [f"./bake.clips/{n}" for n in names]
    assert [tuple(a) for a in info["active"]] == [(1, 0), (8, 1), (15, 2), (22, 3)]
    rec = root.customLayerData["vdusd"]
    assert (rec["layout"], rec["mode"], rec["chunks"], rec["chunkSize"], rec["workers"],
            rec["frameCount"], list(rec["frames"])) == ("clipSet", "points", 4, 7, 1, 24,
                                                        [1, 24])
    # each clip is a complete bake layer of its own frames
    clip = Sdf.Layer.FindOrOpen(str(shot_dir / "bake.clips" / names[1]))
    assert clip.ListTimeSamplesForPath(f"{MESH}.points") == list(range(8, 15))
    assert list(clip.customLayerData["vdusd"]["chunkOf"]) == [2, 4]
    # composed on a fresh stage: equal to the single bake at every frame and between frames
    frames = [float(f) for f in range(1, 25)]
    got = _composed(_shot_over(shot_dir, out), frames + [7.5, 14.25, 21.5])
    ref = _composed(_shot_over(shot_dir, single, "ref.usda"), frames + [7.5, 14.25, 21.5])
    assert set(got) == set(ATTRS) == set(ref)
    for a in ATTRS:
        for x, y in zip(got[a], ref[a], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=a)
    # and the single bake's own samples (not a composition of it)
    for x, y in zip(got["points"][:24], _layer_values(single, frames), strict=True):
        np.testing.assert_array_equal(x, y)


def test_tasks_in_other_processes_write_the_same_bytes(shot_dir: Path, tmp_path: Path) -> None:
    """The picklable chunk tasks (what Dask runs) write the very files the serial bake writes."""
    import pickle

    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    serial = clips.bake_chunked(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera"),
                                tmp_path / "a" / "bake.usda", 10)
    job = clips.prepare_chunks(shot_dir / "shot.usda", VS, "/ShotCamera", tmp_path / "b" /
                               "bake.usda", 10)
    assert len(job.tasks) == 3 and job.tasks[2].frames == (21.0, 22.0, 23.0, 24.0)
    for task in job.tasks:
        clips.run_chunk(pickle.loads(pickle.dumps(task)))
    done = job.finish()
    assert [p.name for p in done.clips] == [p.name for p in serial.clips]
    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    assert a == b


def test_a_new_set_replaces_the_old_and_a_failure_leaves_it(shot_dir: Path, tmp_path: Path,
                                                           monkeypatch) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    vs, cam = stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera")
    out = tmp_path / "bake.usda"
    clips.bake_chunked(vs, cam, out, 5)
    clips.bake_chunked(vs, cam, out, 12)  # the 5-frame clips of the first set are gone
    assert sorted(p.name for p in (tmp_path / "bake.clips").iterdir()) == [
        "bake.0001-0012.usdc", "bake.0013-0024.usdc"]
    before = _digests(tmp_path)
    calls = []
    real = clips.write_bake_layer

    def failing(plan, lo, hi, **kw):
        calls.append(lo)
        if len(calls) == 2:
            raise VdError("disk full (simulated)")
        return real(plan, lo, hi, **kw)

    monkeypatch.setattr(clips, "write_bake_layer", failing)
    with pytest.raises(VdError, match="simulated"):
        clips.bake_chunked(vs, cam, out, 6)
    assert _digests(tmp_path) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    # a rename failing half-way through the commit puts the old files back
    monkeypatch.setattr(clips, "write_bake_layer", real)
    real_replace = os.replace
    seen = []

    def flaky(src, dst):
        if str(dst).endswith("bake.manifest.usda") and not str(src).startswith(str(dst)):
            seen.append(dst)
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(output_guard.os, "replace", flaky)
    with pytest.raises(OSError):
        clips.bake_chunked(vs, cam, out, 8)
    monkeypatch.setattr(output_guard.os, "replace", real_replace)
    assert seen and _digests(tmp_path) == before
    assert not [p for p in tmp_path.rglob(".*")]


def _parts(shot_dir: Path, folder: Path, spans, **kw) -> list[Path]:
    folder.mkdir(exist_ok=True)
    return [clips.bake_part(shot_dir / "shot.usda", VS, "/ShotCamera", f"{a}:{b}",
                            folder / f"part_{a}_{b}.usdc", **kw) for a, b in spans]


def test_farm_parts_stitch_into_the_single_bake(shot_dir: Path, single: Path) -> None:
    farm = shot_dir / "farm"
    parts = _parts(shot_dir, farm, [(1, 6), (7, 12), (13, 18), (19, 24)], weights=True)
    # a part is a complete bake layer with the provenance stitch checks
    rec = Sdf.Layer.FindOrOpen(str(parts[1])).customLayerData["vdusd"]
    assert (rec["viewSpace"], rec["camera"], list(rec["frames"]), rec["frameCount"],
            rec["frameStep"], rec["mode"], rec["layout"]) == (VS, "/ShotCamera", [7, 12], 6,
                                                              1.0, "points", "layer")
    clips.stitch(parts[::-1], farm / "bake.usda")
    first = _digests(farm)
    proc = run_cli(["stitch", *map(str, parts), "-o", str(farm / "bake.usda"), "--json"],
                   cwd=farm)
    assert proc.returncode == 0, proc.stderr
    assert _digests(farm) == first  # idempotent, whatever the order of the parts
    summary = json.loads(proc.stdout)
    assert summary["frames"] == 24 and [Path(p).name for p in summary["parts"]] == [
        p.name for p in parts]
    frames = [float(f) for f in range(1, 25)] + [6.5, 12.5]
    got = _composed(_shot_over(shot_dir, farm / "bake.usda"), frames)
    ref = _composed(_shot_over(shot_dir, single, "ref.usda"), frames)
    for a in ATTRS:
        for x, y in zip(got[a], ref[a], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=a)
    # inspect says how it was made
    proc = run_cli(["inspect", str(farm / "bake.usda"), "--json"], cwd=farm)
    (b,) = json.loads(proc.stdout)["bakes"]
    assert (b["layout"], b["mode"], b["chunks"], b["chunkSize"], b["workers"],
            b["frameCount"], b["parts"]) == ("clipSet", "points", 4, 6, 1, 24,
                                             [f"./{p.name}" for p in parts])


def test_overlaps_and_gaps_only_when_told(shot_dir: Path, tmp_path: Path) -> None:
    parts = _parts(shot_dir, tmp_path / "f", [(1, 10), (11, 24), (15, 24), (1, 8)])
    a, b, late, early = parts
    with pytest.raises(VdError, match=r"part_1_10.usdc \(1..10\) and part_11_24.usdc.*"
                                      r"overlap|overlap"):
        clips.stitch([a, b, late], tmp_path / "o.usda")
    # a later-starting part wins where parts overlap: give it different values to see it
    marked = tmp_path / "f" / "marked_15_24.usdc"
    layer = Sdf.Layer.FindOrOpen(str(late))
    copy = Sdf.Layer.CreateNew(str(marked))
    copy.TransferContent(layer)
    for t in range(15, 25):
        p = Sdf.Path(f"{MESH}.points")
        copy.SetTimeSample(p, t, np.asarray(layer.QueryTimeSample(p, t)) + 10.0)
    copy.Save()
    res = clips.stitch([a, marked, b], tmp_path / "o.usda", allow_overlaps=True)
    assert res.overlaps == [("part_11_24.usdc", "marked_15_24.usdc", 15.0, 24.0)]
    got = _composed(_shot_over(shot_dir, tmp_path / "o.usda"), range(1, 25), ["points"])
    ref = _layer_values(b, range(11, 25))
    for t in range(11, 25):
        np.testing.assert_array_equal(got["points"][t - 1], ref[t - 11] + (10.0 if t >= 15
                                                                          else 0.0))
    # same start: the part given later wins; the other resumes after it
    clips.stitch([a, early, b], tmp_path / "c.usda", allow_overlaps=True)
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "c.usda"))
    info = layer.GetPrimAtPath(MESH).GetInfo("clips")
    assert [a.path for a in info["default"]["assetPaths"]] == [
        "./f/part_1_10.usdc", "./f/part_1_8.usdc", "./f/part_11_24.usdc"]
    assert [tuple(x) for x in info["default"]["active"]] == [(1, 1), (9, 0), (11, 2)]
    # a gap: refused, or interpolated by USD between the frames around it when allowed
    g = _parts(shot_dir, tmp_path / "g", [(1, 6), (10, 24)])
    with pytest.raises(VdError, match=r"between 6 \(part_1_6.usdc\) and 10 \(part_10_24.usdc"):
        clips.stitch(g, tmp_path / "gap.usda")
    assert not (tmp_path / "gap.usda").exists()
    clips.stitch(g, tmp_path / "gap.usda", allow_gaps=True)
    got = _composed(_shot_over(shot_dir, tmp_path / "gap.usda"), [6, 8, 10], ["points"])
    p6, p10 = _layer_values(g[0], [6])[0], _layer_values(g[1], [10])[0]
    np.testing.assert_allclose(got["points"][1], 0.5 * (p6 + p10), atol=1e-6)


def test_budget_chunks_a_long_bake_by_itself(shot_dir: Path, tmp_path: Path) -> None:
    """93 frames x 150 points with normals (4.7 KB a frame) over a 300 KiB budget: clips of
    32 frames (half the budget), with a warning; the composed values are the single bake's."""
    out = tmp_path / "auto.usdc"
    proc = run_cli(["bake", str(shot_dir / "shot.usda"), "--camera", "/ShotCamera", "--frames",
                    "1:24:0.25", "-o", str(out), "--max-memory", "300K"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "more than the memory budget 300 KiB: written as value clips of 32 frames" in \
        proc.stderr, proc.stderr
    assert sorted(p.name for p in (tmp_path / "auto.clips").iterdir()) == [
        "auto.0001-0008p75.usdc", "auto.0009-0016p75.usdc", "auto.0017-0024.usdc"]
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    frames = [1 + 0.25 * k for k in range(93)]
    bake(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera"), tmp_path / "one.usdc",
         frames=frames)
    got = _composed(_shot_over(shot_dir, out), frames, ["points", "normals"])
    for a in ("points", "normals"):
        for x, y in zip(got[a], _layer_values(tmp_path / "one.usdc", frames, a), strict=True):
            np.testing.assert_array_equal(x, y)


def test_chunk_checks(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    vs, cam = stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera")
    for bad, msg in [(0, "at least 1"), (-2, "at least 1"), (25, "more than the bake's 24"),
                     (2.5, "whole number")]:
        with pytest.raises(VdError, match=msg):
            clips.bake_chunked(vs, cam, tmp_path / "x.usda", bad)
    from vdusd import budget

    budget.set_limit(20_000)
    try:
        with pytest.raises(VdError, match=r"a chunk of 12 frame.*memory budget"):
            clips.bake_chunked(vs, cam, tmp_path / "x.usda", 12)
    finally:
        budget.reset()
    assert [p.name for p in tmp_path.iterdir()] == ["shot"]
    assert clips.frame_label(-5) == "m0005" and clips.frame_label(12.5) == "0012p5"


# ------------------------------------------------------------------------------------------
# bad input through the CLI: exit 2, one line, inputs byte-identical, nothing left


def _second_camera(shot_dir: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    orbit_camera(stage, "/OtherCamera", frames=(1, 24), look_at=(0, 0, 0))
    stage.GetRootLayer().Save()


def _missing_frames(part: Path) -> None:
    layer = Sdf.Layer.FindOrOpen(str(part))
    for prop in ("points", "normals", "extent"):
        for t in (3.0, 4.0):
            layer.EraseTimeSample(Sdf.Path(f"{MESH}.{prop}"), t)
    layer.Save()


@pytest.fixture
def farm(shot_dir: Path) -> Path:
    _second_camera(shot_dir)
    f = shot_dir / "farm"
    _parts(shot_dir, f, [(1, 12), (13, 24)])
    clips.bake_part(shot_dir / "shot.usda", VS, "/OtherCamera", "13:24", f / "other_13_24.usdc")
    shutil.copy(f / "part_1_12.usdc", f / "holes_1_12.usdc")
    _missing_frames(f / "holes_1_12.usdc")
    for layer in list(Sdf.Layer.GetLoadedLayers()):
        if layer.realPath.startswith(str(shot_dir)):
            layer.Reload(force=True)
    return shot_dir


BAD = [
    ("chunk-zero", ["bake", "{s}/shot.usda", "--camera", "/ShotCamera", "--chunk", "0", "-o",
                    "{s}/b.usda"], r"--chunk 0 must be at least 1 frame"),
    ("chunk-negative", ["bake", "{s}/shot.usda", "--camera", "/ShotCamera", "--chunk", "-4",
                        "-o", "{s}/b.usda"], r"--chunk -4 must be at least 1"),
    ("chunk-too-big", ["bake", "{s}/shot.usda", "--camera", "/ShotCamera", "--chunk", "25",
                       "-o", "{s}/b.usda"], r"--chunk 25 is more than the bake's 24 frame"),
    ("stitch-other-camera", ["stitch", "{s}/farm/part_1_12.usdc", "{s}/farm/other_13_24.usdc",
                             "-o", "{s}/farm/bake.usda"],
     r"parts part_1_12.usdc and other_13_24.usdc were baked from different cameras "
     r"\(/ShotCamera vs /OtherCamera\)"),
    ("stitch-missing-frames", ["stitch", "{s}/farm/holes_1_12.usdc",
                               "{s}/farm/part_13_24.usdc", "-o", "{s}/farm/bake.usda"],
     r"holes_1_12.usdc: misses frame\(s\) 3, 4 of the 12 frames 1..12"),
    ("stitch-not-a-part", ["stitch", "{s}/shot.usda", "-o", "{s}/farm/b.usda"],
     r"is not a vdusd bake layer"),
]


@pytest.mark.parametrize("argv,expect", [(a, e) for _, a, e in BAD], ids=[n for n, _, _ in BAD])
def test_bad_input_is_one_line_and_leaves_nothing(farm: Path, argv, expect) -> None:
    before = snapshot(farm)
    proc = run_cli([a.replace("{s}", str(farm)) for a in argv], cwd=farm)
    assert proc.returncode == 2, proc.stderr
    assert_one_error_line(proc, argv[0], expect)
    assert snapshot(farm) == before


def test_missing_part_between_parts_is_refused(farm: Path) -> None:
    f = farm / "farm"
    _parts(farm, f, [(1, 6), (13, 24)])
    before = snapshot(farm)
    proc = run_cli(["stitch", str(f / "part_1_6.usdc"), str(f / "part_13_24.usdc"), "-o",
                    str(f / "bake.usda")], cwd=farm)
    assert proc.returncode == 2
    assert_one_error_line(proc, "stitch", r"no part holds the frames between 6 \(part_1_6.usdc\)"
                                          r" and 13 \(part_13_24.usdc\)")
    assert snapshot(farm) == before


def test_topology_holds_the_static_opinions(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    clips.bake_chunked(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera"),
                       tmp_path / "b.usda", 12, weights=True)
    topo = Sdf.Layer.FindOrOpen(str(tmp_path / "b.topology.usda"))
    prim = topo.GetPrimAtPath(MESH)
    assert prim.specifier == Sdf.SpecifierOver
    assert list(prim.GetInfo("apiSchemas").prependedItems) == ["VdBakeWeightsAPI"]
    assert prim.attributes["normals"].GetInfo("interpolation") == "vertex"
    assert list(prim.attributes["vd:poseNames"].default) == [
        "poseFront", "poseBack", "poseLeft", "poseRight", "poseTop", "poseBottom"]
    assert all(topo.GetNumTimeSamplesForPath(a.path) == 0 for a in prim.attributes)
    manifest = Sdf.Layer.FindOrOpen(str(tmp_path / "b.manifest.usda"))
    assert sorted(manifest.GetPrimAtPath(MESH).attributes.keys()) == sorted(
        ["points", "normals", "extent", "vd:keyWeights", "vd:poseWeights"])
    alone = Usd.Stage.Open(str(tmp_path / "b.usda"))  # the set opens on its own
    mesh = UsdGeom.Mesh(alone.GetPrimAtPath(MESH))
    np.testing.assert_array_equal(mesh.GetPointsAttr().Get(13), _layer_values(
        tmp_path / "b.clips" / "b.0013-0024.usdc", [13])[0])


def test_blendshape_bake_in_chunks_composes_as_the_single_one(shot_dir: Path,
                                                              tmp_path: Path) -> None:
    """--as blendshapes --chunk: the rig once in the topology layer, each clip only its frames'
    weights; UsdSkel.BakeSkinning of the shot gives the single blend-shape bake's points (and
    the points bake's, to 1e-5 of the size) at every frame."""
    from pxr import Gf, UsdSkel

    proc = run_cli(["bake", str(shot_dir / "shot.usda"), "--camera", "/ShotCamera", "--as",
                    "blendshapes", "--chunk", "10", "-o", str(tmp_path / "bs.usda")],
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    vs, cam = stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera")
    bake(vs, cam, tmp_path / "one.usdc", mode="blendshapes")
    bake(vs, cam, tmp_path / "pts.usdc")
    clip = Sdf.Layer.FindOrOpen(str(tmp_path / "bs.clips" / "bs.0011-0020.usdc"))
    assert clip.customLayerData["vdusd"]["mode"] == "blendshapes"
    assert not [p for p in _walk(clip) if "BlendShape" in str(clip.GetPrimAtPath(p).typeName)]
    topo = Sdf.Layer.FindOrOpen(str(tmp_path / "bs.topology.usda"))
    assert [p for p in _walk(topo) if topo.GetPrimAtPath(p).typeName == "BlendShape"]
    root = Sdf.Layer.FindOrOpen(str(tmp_path / "bs.usda"))
    assert root.customLayerData["vdusd"]["mode"] == "blendshapes"
    frames = [float(f) for f in range(1, 25)]

    def skinned(bake_file: Path) -> list[np.ndarray]:
        shot = _shot_over(shot_dir, bake_file, f"skin_{bake_file.stem}.usda")
        st = Usd.Stage.Open(str(shot))
        assert UsdSkel.BakeSkinning(st.Traverse(), Gf.Interval(1, 24))
        return [np.asarray(UsdGeom.Mesh(st.GetPrimAtPath(MESH)).GetPointsAttr().Get(t))
                for t in frames]

    got, ref = skinned(tmp_path / "bs.usda"), skinned(tmp_path / "one.usdc")
    pts = _layer_values(tmp_path / "pts.usdc", frames)
    size = float(np.linalg.norm(pts[0].max(0) - pts[0].min(0)))
    for g, r, p in zip(got, ref, pts, strict=True):
        np.testing.assert_array_equal(g, r)
        assert np.abs(g - p).max() <= 1e-5 * size


def _walk(layer: Sdf.Layer) -> list[Sdf.Path]:
    out: list[Sdf.Path] = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: out.append(p) if p.IsPrimPath() else None)
    return out


@pytest.mark.parametrize("key,value,what", [
    ("viewSpace", "/Other/ViewSpace", "view spaces"), ("settings", {"alpha": 3.0},
                                                        "blend settings"),
    ("mode", "blendshapes", "output modes")])
def test_parts_of_other_bakes_are_refused_by_name(shot_dir: Path, tmp_path: Path, key, value,
                                                  what) -> None:
    """A part whose provenance says another view space / settings / mode (as a part of another
    bake would) is refused, naming both parts."""
    a, b = _parts(shot_dir, tmp_path / "f", [(1, 12), (13, 24)])
    layer = Sdf.Layer.FindOrOpen(str(b))
    data = dict(layer.customLayerData)
    rec = dict(data["vdusd"])
    rec[key] = value if not isinstance(value, dict) else {**dict(rec[key]), **value}
    data["vdusd"] = rec
    layer.customLayerData = data
    layer.Save()
    with pytest.raises(VdError, match=rf"parts part_1_12.usdc and part_13_24.usdc were baked "
                                      rf"from different {what}"):
        clips.stitch([b, a], tmp_path / "f" / "s.usda")
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == ["part_13_24.usdc",
                                                                 "part_1_12.usdc"]


def test_sigterm_during_a_chunked_bake_leaves_the_old_set(shot_dir: Path, tmp_path: Path) -> None:
    """A chunked re-bake killed by SIGTERM half-way: the previous set is byte-identical and no
    temporary file or folder is left."""
    import signal
    import time

    from test_hostile import _popen

    out = tmp_path / "bake.usda"
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    clips.bake_chunked(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/ShotCamera"), out, 12)
    before = snapshot(tmp_path)
    proc = _popen(["bake", str(shot_dir / "shot.usda"), "--camera", "/ShotCamera", "--frames",
                   "1:24:0.002", "--chunk", "50", "-o", str(out)], tmp_path)
    deadline = time.monotonic() + 120
    tmp_dirs: list[Path] = []
    while time.monotonic() < deadline and proc.poll() is None:
        tmp_dirs = [p for p in tmp_path.iterdir() if p.name.startswith(".") and p.is_dir()]
        if tmp_dirs and list(tmp_dirs[0].rglob("*.usdc")):
            break
        time.sleep(0.005)
    assert proc.poll() is None and tmp_dirs, "the bake ended before it could be interrupted"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1, err
    assert snapshot(tmp_path) == before
