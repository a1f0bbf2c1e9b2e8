"""Benchmark: camera tracking of synthetic videos (issue 14, part 1).

Videos rendered by vdusd.authoring.video.synthetic (textured room and box, a moving figure
masked by its keyed mask, f = 280 px on 320×240 unless --size, known cameras along an arc):
clean, JPEG quality 60, motion blur (5 sub-frame renders over a half-frame shutter, 1 grey
level of noise). For each:

* ours:     vdusd.authoring.video.track_camera.track_camera (KLT, keyframe-based incremental
            reconstruction, bundle adjustment), focal length given;
* baseline: the same KLT tracks, the camera chained frame to frame from essential matrices
            (cv2.findEssentialMat + cv2.recoverPose on consecutive frames, the step length
            from the depths of the points the pairs share), no bundle adjustment;
* self-cal: ours without the focal length (self-calibrated; the focal error is printed).

Printed side by side: frames/s of the whole run (tracking included; wall clock, and per CPU
second of this process, which a busy shared machine distorts less), median and max rotation
error (degrees) and max / RMS camera-centre error (% of the path's extent) after the
similarity alignment of the poses (vdusd.authoring.video.synthetic.pose_errors), and the
reprojection RMS (px). Targets: median rotation error ≤ 0.3°, centre error ≤ 1 %.

Usage: python benchmarks/track_camera.py [--frames 30] [--size 320x240] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from vdusd.authoring.video.klt import track_features
from vdusd.authoring.video.synthetic import make_video, pose_errors
from vdusd.authoring.video.track_camera import TrackOptions, track_camera
from vdusd.authoring.video.video_io import MaskKeys, mask_for_frame, mask_from_document


def _mask(doc: dict) -> MaskKeys:
    return mask_from_document(doc, "<synthetic mask>")


def _triangulate(P1, P2, a, b):
    X = cv2.triangulatePoints(P1, P2, a.T, b.T)
    return (X[:3] / X[3]).T


def baseline(frames: np.ndarray, mask: MaskKeys, K: np.ndarray):
    """Frame-to-frame essential-matrix chaining (module docstring): (R (N,3,3), C (N,3))."""
    n, h, w = frames.shape
    masks = np.stack([mask_for_frame(mask, i + 1, (w, h)) for i in range(n)])
    xy = track_features(frames, masks).xy - 0.5  # OpenCV pixels
    R = np.zeros((n, 3, 3))
    t = np.zeros((n, 3))
    R[0] = np.eye(3)
    prev_pts: dict[int, float] = {}  # track -> depth in frame i-1 from the previous pair
    for i in range(1, n):
        common = np.nonzero(~np.isnan(xy[i - 1, :, 0]) & ~np.isnan(xy[i, :, 0]))[0]
        a, b = xy[i - 1, common], xy[i, common]
        E, inl = cv2.findEssentialMat(a, b, K, cv2.RANSAC, 0.999, 1.0)
        _, Rr, tr, inl = cv2.recoverPose(E[:3], a, b, K, mask=inl)
        ok = inl.ravel() > 0
        tr = tr.ravel()
        X = _triangulate(K @ np.c_[np.eye(3), np.zeros(3)], K @ np.c_[Rr, tr], a[ok], b[ok])
        depth_prev = dict(zip(common[ok].tolist(), X[:, 2].tolist(), strict=True))
        # scale: depths in frame i-1 from this pair vs from the previous pair
        shared = [k for k in depth_prev if k in prev_pts and depth_prev[k] > 0]
        scale = float(np.median([prev_pts[k] / depth_prev[k] for k in shared])) \
            if len(shared) >= 5 and i > 1 else 1.0
        tr = tr * scale
        Xi = (X * scale) @ Rr.T + tr  # points in frame i
        prev_pts = dict(zip(common[ok].tolist(), Xi[:, 2].tolist(), strict=True))
        R[i] = Rr @ R[i - 1]
        t[i] = Rr @ t[i - 1] + tr
    C = -np.einsum("nji,nj->ni", R, t)
    return R, C


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--videos", default="clean,jpeg q60,motion blur",
                    help="comma-separated subset of: clean, jpeg q60, motion blur")
    ap.add_argument("--methods", default="ours,baseline,self-cal",
                    help="comma-separated subset of: ours, baseline, self-cal")
    args = ap.parse_args()
    methods = set(args.methods.split(","))
    w, h = (int(v) for v in args.size.split("x"))
    focal = 280.0 * w / 320
    variants = {"clean": {}, "jpeg q60": {"jpeg_quality": 60},
                "motion blur": {"motion_blur": 5, "noise_sigma": 1.0}}
    print(f"{args.frames} frames of {w}x{h}, f = {focal:g} px, moving figure masked")
    print(f"{'video':<12} {'method':<9} {'frames/s':>9} {'/cpu-s':>7} {'rot med':>8} "
          f"{'rot max':>8} "
          f"{'C max %':>8} {'C rms %':>8} {'RMS px':>7} {'focal':>14}")
    for name, kw in variants.items():
        if name not in args.videos.split(","):
            continue
        video = make_video(args.frames, (w, h), focal_px=focal, seed=args.seed, **kw)
        mask = _mask(video.mask_doc)
        rows = []
        if "ours" in methods:
            t0, c0 = time.perf_counter(), time.process_time()
            tr = track_camera(video.frames, 24.0, TrackOptions(focal_px=focal, mask=mask))
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            rows.append(("ours", dt, dc, pose_errors(video, tr.R, tr.centers), tr.rms_all_px,
                         ""))
        if "baseline" in methods:
            t0, c0 = time.perf_counter(), time.process_time()
            Rb, Cb = baseline(video.frames, mask, video.K)
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            rows.append(("baseline", dt, dc, pose_errors(video, Rb, Cb), float("nan"), ""))
        if "self-cal" in methods:
            t0, c0 = time.perf_counter(), time.process_time()
            sc = track_camera(video.frames, 24.0, TrackOptions(mask=mask))
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            rows.append(("self-cal", dt, dc, pose_errors(video, sc.R, sc.centers),
                         sc.rms_all_px, f"{sc.focal_px:.1f}±{sc.focal_std_px:.1f}"))
        for method, dt, dc, e, rms, extra in rows:
            print(f"{name:<12} {method:<9} {args.frames / dt:9.1f} {args.frames / dc:7.1f} "
                  f"{e['rot_median_deg']:8.3f} "
                  f"{e['rot_max_deg']:8.3f} {e['centre_max_pct']:8.3f} "
                  f"{e['centre_rms_pct']:8.3f} {rms:7.3f} {extra:>14}")


if __name__ == "__main__":
    main()
