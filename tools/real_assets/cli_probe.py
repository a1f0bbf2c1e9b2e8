"""Run the vdusd sketch pipeline on a real-asset fixture from the CLI alone, as a TD would.

Usage (project venv, from the repository root)::

    PYTHONPATH=$PWD python tools/real_assets/cli_probe.py bcn_epileptic OUTDIR [--viewspace P]

The ground truth is built here with usd-core only: the Skeleton's rest-pose joints (world
space, ``UsdSkel.SkeletonQuery``) are projected through a known pinhole camera (Z or Y up as the
stage says, 1280x960 px, f = 1500 px, principal point at the centre, on a diagonal 30 degrees
off the character's front, 20 degrees above it, at 2.2 x the height of its joints' and points'
box). The clicks are those projections; the pose targets are the same pixels with both hands
(and the joints under them) moved 25 px up.

Steps, each a ``python -m vdusd.cli`` call whose exit status, JSON and last stderr line are
recorded in OUTDIR/report.json and printed: recover-camera, pose, add-sample, bake, render,
render --key-views, validate, inspect. Where a step's output exists, it is checked against the
ground truth: the recovered view direction (degrees off), the posed joints' reprojection with
the SkelAnimation posed by UsdSkel itself (px), the bake at the key camera against
``UsdSkel.BakeSkinning`` of the composed shot with the pose's variant and animation selected.

The shot folder is laid out as the README says: ``shot.usda`` sublayers the character file
(copied, never edited), and carries the character's upAxis, metersPerUnit and a time range.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel

REPO = Path(__file__).resolve().parents[2]
REAL = REPO / "tests" / "fixtures" / "real"
W, H, F = 1280, 960, 1500.0


def cli(report: list, name: str, *args: str) -> dict | None:
    """Run one vdusd command with --json; record and print its outcome; return its JSON."""
    cmd = [sys.executable, "-m", "vdusd.cli", *args, "--json"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env, timeout=900,
                          check=False)
    out = None
    try:
        out = json.loads(proc.stdout) if proc.stdout.strip() else None
    except json.JSONDecodeError:
        out = None
    err = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    entry = {"step": name, "cmd": "vdusd " + " ".join(args), "exit": proc.returncode,
             "stderr": err[-6:], "json": out}
    report.append(entry)
    print(f"--- {name}: exit {proc.returncode}: vdusd {' '.join(args)}")
    for ln in err[-6:]:
        print("    " + ln)
    return out if proc.returncode == 0 else None


def look_camera(centre: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """3x4 pinhole P (pixels, y down) at ``centre`` looking at ``target`` with world ``up``."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    return K @ np.c_[R, -R @ centre]


def project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Pixels of world points X (n, 3) through P."""
    h = np.c_[X, np.ones(len(X))] @ P.T
    return h[:, :2] / h[:, 2:]


def rest_joints(stage: Usd.Stage) -> tuple[list[str], np.ndarray, UsdSkel.Skeleton]:
    """Joint paths and world rest positions of the stage's only Skeleton (usd-core)."""
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    q = UsdSkel.Cache().GetSkelQuery(skel)
    world = q.ComputeJointWorldTransforms(UsdGeom.XformCache(), True)
    return [str(j) for j in skel.GetJointsAttr().Get()], np.array(world)[:, 3, :3], skel


def main(argv: list[str]) -> int:
    """Lay out the shot, write the clicks and targets, run the pipeline, print findings."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("fixture", help="fixture name in tests/fixtures/real (without .usdc)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--viewspace", help="pass this --viewspace to recover-camera")
    ap.add_argument("--limits", action="store_true", help="leave joint limits on in pose")
    ap.add_argument("--vertices", type=int, default=0,
                    help="also click this many vertices of --click-mesh (sets vd:target)")
    ap.add_argument("--click-mesh", help="mesh for --vertices (default: the first Mesh)")
    ap.add_argument("--round-rest", action="store_true",
                    help="workaround by hand: a layer in the shot over the character that sets "
                         "restTransforms[:, 3, 3] to exactly 1 (what no CLI command can do)")
    ap.add_argument("--readme-shot", action="store_true",
                    help="write shot.usda as the README's example does (upAxis Y, no "
                         "metersPerUnit) instead of with the character's metadata")
    args = ap.parse_args(argv)
    out = args.out.resolve()
    shutil.rmtree(out, ignore_errors=True)
    (out / "shot").mkdir(parents=True)
    char = out / "shot" / f"{args.fixture}.usdc"
    shutil.copy(REAL / f"{args.fixture}.usdc", char)
    cstage = Usd.Stage.Open(str(char))
    up_token = UsdGeom.GetStageUpAxis(cstage)
    mpu = UsdGeom.GetStageMetersPerUnit(cstage)
    shot = Sdf.Layer.CreateNew(str(out / "shot" / "shot.usda"))
    base = [f"./{char.name}"]
    if args.round_rest:
        base = ["./round_rest.usda", *base]
        write_round_rest(cstage, out / "shot" / "round_rest.usda")
    shot.subLayerPaths = base
    shot.defaultPrim = cstage.GetDefaultPrim().GetName()
    if args.readme_shot:
        shot.pseudoRoot.SetInfo("upAxis", "Y")
    else:
        shot.pseudoRoot.SetInfo("upAxis", up_token)
        shot.pseudoRoot.SetInfo("metersPerUnit", mpu)
    shot.startTimeCode, shot.endTimeCode = 1, 24
    shot.Save()

    joints, X, _ = rest_joints(cstage)
    up = np.array([0, 0, 1.0]) if up_token == "Z" else np.array([0, 1.0, 0])
    allp = [X]
    for prim in cstage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=float)
            xf = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(0))
            allp.append((np.c_[pts, np.ones(len(pts))] @ xf)[:, :3])
    lo, hi = np.concatenate(allp).min(0), np.concatenate(allp).max(0)
    height = float(np.dot(hi - lo, up))
    look = (lo + hi) / 2
    front = np.array([0, -1.0, 0]) if up_token == "Z" else np.array([0, 0, 1.0])
    side = np.cross(up, front)
    a, e = np.radians(30), np.radians(20)
    direction = np.cos(e) * (np.cos(a) * front + np.sin(a) * side) + np.sin(e) * up
    centre = look + 2.2 * height * direction
    P = look_camera(centre, look, up)
    px = project(P, X)
    true_dir = (look - centre) / np.linalg.norm(look - centre)
    corr = {"image": {"width": W, "height": H},
            "points": [{"joint": j, "pixel": px[i].tolist()} for i, j in enumerate(joints)]}
    if args.vertices:
        meshes = [p for p in cstage.Traverse() if p.IsA(UsdGeom.Mesh)]
        mesh = cstage.GetPrimAtPath(args.click_mesh) if args.click_mesh else meshes[0]
        pts = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get(), dtype=float)
        xf = np.array(UsdGeom.Xformable(mesh).ComputeLocalToWorldTransform(0))
        pick = np.linspace(0, len(pts) - 1, args.vertices).astype(int)
        wpts = (np.c_[pts[pick], np.ones(len(pick))] @ xf)[:, :3]
        corr["mesh"] = str(mesh.GetPath())
        corr["points"] += [{"vertex": int(v), "pixel": q.tolist()}
                           for v, q in zip(pick, project(P, wpts), strict=True)]
    (out / "diag.json").write_text(json.dumps(corr, indent=1))
    moved = px.copy()
    hands = [i for i, j in enumerate(joints)
             if j.rsplit("/", 1)[-1].lower() in ("b_hand_left", "b_hand_right", "arm_left",
                                                  "arm_right")]
    under = [i for i, j in enumerate(joints)
             if any(j.startswith(joints[h] + "/") or j == joints[h] for h in hands)]
    moved[under] += np.array([0.0, -25.0])  # each hand and its fingers, as a sketch moves them
    # target only the chain ends and a few body joints, as a sketch's marks would be
    marks = {j: moved[i].tolist() for i, j in enumerate(joints)}
    (out / "targets.json").write_text(json.dumps({"image": {"width": W, "height": H},
                                                  "targets": marks}, indent=1))
    report: list = []
    facts = {"fixture": args.fixture, "joints": len(joints), "height": height,
             "true_direction": true_dir.tolist(), "true_centre": centre.tolist(),
             "hand_joints": [joints[i] for i in hands]}
    print(json.dumps(facts))
    shotf = str(out / "shot" / "shot.usda")
    vs = ["--viewspace", args.viewspace] if args.viewspace else []
    rec = cli(report, "recover-camera", "recover-camera", str(out / "diag.json"), "--model",
              "projective", "--stage", shotf, "--name", "Diagonal", *vs,
              "-o", str(out / "shot" / "diag_view.usda"))
    if rec:
        err = np.degrees(np.arccos(np.clip(np.dot(rec["view_direction"], true_dir), -1, 1)))
        facts["recovered_direction_error_deg"] = float(err)
        facts["recover_rms_px"] = rec["rms_px"]
        print(f"    recovered direction {err:.2e} deg off the truth; rms {rec['rms_px']:.2e} px;"
              f" warnings {rec.get('warnings')}")
        shot.subLayerPaths = ["./diag_view.usda", *base]
        shot.Save()
        cam, kv = rec["camera_prim"], rec["key_view_prim"]
        lim = [] if args.limits else ["--no-limits"]
        posed = cli(report, "pose", "pose", "--stage", shotf, "--camera", cam, "--targets",
                    str(out / "targets.json"), "--variant", "diagonal", *lim,
                    "-o", str(out / "shot" / "diag_pose.usda"))
        if posed:
            facts["pose_rms_px"], facts["pose_max_px"] = posed["rms_px"], posed["max_px"]
            check_pose(out / "shot" / "diag_pose.usda", P, moved, joints, facts)
        pose_layer = str(out / "shot" / "diag_pose.usda")
        added = cli(report, "add-sample", "add-sample",
                    pose_layer if posed else shotf, "--key-view", kv, "--pose", "diagonal",
                    "-o", str(out / "shot" / "diag_sample.usda"))
        final = Sdf.Layer.CreateNew(str(out / "shot" / "final.usda"))
        final.subLayerPaths = (["./diag_sample.usda"] if added else []) + (
            ["./diag_pose.usda"] if posed else ["./shot.usda"])
        final.defaultPrim = shot.defaultPrim
        if not args.readme_shot:
            final.pseudoRoot.SetInfo("upAxis", up_token)
            final.pseudoRoot.SetInfo("metersPerUnit", mpu)
        final.startTimeCode, final.endTimeCode = 1, 24
        final.Save()
        finalf = str(out / "shot" / "final.usda")
        baked = cli(report, "bake", "bake", finalf, "--camera", cam, "--frames", "1",
                    "-o", str(out / "shot" / "bake.usdc"))
        if baked:
            final.subLayerPaths = ["./bake.usdc", *final.subLayerPaths]
            final.Save()
            check_bake(out / "shot", facts)
        cli(report, "render", "render", finalf, "--camera", cam, "--frames", "1",
            "-o", str(out / "preview"))
        cli(report, "render --key-views", "render", finalf, "--key-views",
            "-o", str(out / "keyviews"))
        cli(report, "validate", "validate", finalf)
        cli(report, "inspect", "inspect", finalf)
    (out / "report.json").write_text(json.dumps({"facts": facts, "steps": report}, indent=1))
    print(json.dumps(facts, indent=1))
    return 0


def write_round_rest(stage: Usd.Stage, path: Path) -> None:
    """An over of the Skeleton whose restTransforms have m[3][3] set to exactly 1."""
    from pxr import Gf, Vt
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    rest = np.array(skel.GetRestTransformsAttr().Get())
    rest[:, 3, 3] = 1.0
    layer = Sdf.Layer.CreateNew(str(path))
    spec = Sdf.CreatePrimInLayer(layer, skel.GetPath())
    spec.specifier = Sdf.SpecifierOver
    attr = Sdf.AttributeSpec(spec, "restTransforms", Sdf.ValueTypeNames.Matrix4dArray,
                             Sdf.VariabilityUniform)
    attr.default = Vt.Matrix4dArray([Gf.Matrix4d(m.tolist()) for m in rest])
    layer.Save()


def check_pose(layer: Path, P: np.ndarray, targets: np.ndarray, joints: list[str],
               facts: dict) -> None:
    """Reproject the joints of the pose's SkelAnimation, posed by UsdSkel, against the marks."""
    stage = Usd.Stage.Open(str(layer))
    anims = [p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    facts["pose_animations"] = [str(p.GetPath()) for p in anims]
    if not anims:
        return
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
        binding.CreateAnimationSourceRel().SetTargets([anims[-1].GetPath()])
    q = UsdSkel.Cache().GetSkelQuery(skel)
    world = np.array(q.ComputeJointWorldTransforms(UsdGeom.XformCache(Usd.TimeCode.Default())))
    err = np.linalg.norm(project(P, world[:, 3, :3]) - targets, axis=1)
    facts["pose_reprojection_usdskel_px"] = {"median": float(np.median(err)),
                                             "max": float(err.max()),
                                             "worst": joints[int(err.argmax())]}
    print(f"    UsdSkel-posed joints vs marks: median {np.median(err):.3g} px, "
          f"max {err.max():.3g} px ({joints[int(err.argmax())]})")


def _wrapper(folder: Path, name: str, sublayers: list[str]) -> Usd.Stage:
    """An in-memory stage over a new layer in ``folder`` sublayering ``sublayers``."""
    path = folder / name
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths = [str(folder / s) for s in sublayers]  # absolute: opened anonymous
    layer.Save()
    return Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(path)))


def check_bake(folder: Path, facts: dict) -> None:
    """The bake (frame 1, at the key camera) against UsdSkel: (a) what a UsdSkel consumer shows
    of the baked shot (BakeSkinning of it) against usd-core's composed points, and (b) the key
    pose as UsdSkel poses it (the pose's SkelAnimation bound, BakeSkinning, no bake layer)
    against the baked points. Also the pose variant's normals against the mesh's."""
    sub = Sdf.Layer.FindOrOpen(str(folder / "bake.usdc"))
    written = []
    sub.Traverse("/", lambda p: written.append(str(p)) if p.IsPropertyPath()
                 and p.name == "points" else None)
    facts["bake_writes_points_on"] = [w.rsplit(".", 1)[0] for w in written]
    composed = Usd.Stage.Open(str(folder / "final.usda"))
    consumer = _wrapper(folder, "_check_consumer.usda", ["./final.usda"])
    UsdSkel.BakeSkinning(consumer.Traverse())
    keypose = _wrapper(folder, "_check_keypose.usda", ["./diag_sample.usda", "./diag_pose.usda"])
    anims = [p for p in keypose.Traverse() if p.IsA(UsdSkel.Animation)]
    skel = next(p for p in keypose.Traverse() if p.IsA(UsdSkel.Skeleton))
    UsdSkel.BindingAPI.Apply(skel).CreateAnimationSourceRel().SetTargets([anims[-1].GetPath()])
    UsdSkel.BakeSkinning(keypose.Traverse())
    a_res, b_res, n_res = {}, {}, {}
    for prim in composed.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        path = prim.GetPath()
        pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(1.0))
        seen = np.array(UsdGeom.Mesh(consumer.GetPrimAtPath(path)).GetPointsAttr().Get(1.0))
        a_res[str(path)] = float(np.linalg.norm(pts - seen, axis=1).max())
        usdskel = np.array(UsdGeom.Mesh(keypose.GetPrimAtPath(path)).GetPointsAttr().Get(1.0))
        b_res[str(path)] = float(np.linalg.norm(pts - usdskel, axis=1).max())
        vs = prim.GetVariantSets().GetVariantSet("vdPose")
        if "diagonal" in vs.GetVariantNames():
            with Usd.EditContext(composed, composed.GetSessionLayer()):
                vs.SetVariantSelection("diagonal")
            mesh = UsdGeom.Mesh(composed.GetPrimAtPath(path))
            nrm = mesh.GetNormalsAttr().Get(Usd.TimeCode.Default())
            corners = int(np.sum(mesh.GetFaceVertexCountsAttr().Get()))
            n_res[str(path)] = {"interpolation": mesh.GetNormalsInterpolation(),
                                "count": None if nrm is None else len(nrm),
                                "points": len(mesh.GetPointsAttr().Get(Usd.TimeCode.Default())),
                                "corners": corners}
    facts["bake_vs_usdskel_consumer_max"] = a_res
    facts["bake_vs_usdskel_keypose_max"] = b_res
    facts["variant_normals"] = n_res
    print(f"    composed points vs a UsdSkel consumer of the baked shot (frame 1): {a_res}")
    print(f"    baked points vs the key pose posed by UsdSkel (frame 1): {b_res}")
    print(f"    pose variant normals as composed: {n_res}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
