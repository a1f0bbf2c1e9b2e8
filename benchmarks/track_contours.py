"""Benchmark: Kalman active contours (`vdusd track-contours`, book §4.3.2) against OpenCV's
pyramidal Lucas-Kanade (KLT) tracker on the same ground-truth sequences (issue 14, part 2).

Sequences (the generators of tests/test_track_contours.py, 200x160 px, 25 frames): a bright
blob moving by a known similarity and a dark bent "arm" by a known affine map over a cluttered
background with Gaussian noise σ = 6 and 12 gray levels, five seeds each. Trackers:

* ``kalman``: vdusd.authoring.video.track_contours.track (similarity / affine shape spaces,
  defaults);
* ``klt-ctrl``: cv2.calcOpticalFlowPyrLK on the control points themselves (21x21 window,
  3 pyramid levels), frame to frame;
* ``klt-curve``: KLT on the curve's samples (8 a span), control points refitted to them by least
  squares each frame (a stronger baseline: the points KLT follows lie on the part's edge).

Joints of every tracker are the same fixed affine combinations of the control points
(vdusd.authoring.video.skeleton2d). Printed per tracker and noise: the mean and worst per-frame
mean contour error (px; tracked curve samples to the true curve), mean and worst joint error
(px) and frames/s (tracking only, frames in memory).

Usage: python benchmarks/track_contours.py [--seeds 5] [--frames 25]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_track_contours import contour_error, rigid_sequence

from vdusd.authoring.video.contours import SplineContour
from vdusd.authoring.video.skeleton2d import joint_positions, tie_joint
from vdusd.authoring.video.track_contours import track
from vdusd.authoring.video.video_io import cv_pixels, vd_pixels

LK = {"winSize": (21, 21), "maxLevel": 3,
      "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}


def klt(frames, spec, *, on_curve: bool) -> tuple[list[dict], float]:
    """Control points per frame {name: (N, 2)} by KLT on the control points or on the curve
    samples (refitted), and the seconds it took."""
    start = time.perf_counter()
    imgs = [np.clip(np.round(f), 0, 255).astype(np.uint8) for f in frames]
    curves = {c.name: SplineContour.build(len(c.control_points), c.degree, c.closed, 8)
              for c in spec.contours}
    pinv = {k: np.linalg.pinv(v.B) for k, v in curves.items()}
    pts = {c.name: (curves[c.name].points(c.control_points) if on_curve else
                    c.control_points.copy()) for c in spec.contours}
    out = []
    for k, img in enumerate(imgs):
        if k:
            for name, p in pts.items():
                nxt, status, _ = cv2.calcOpticalFlowPyrLK(  # in OpenCV's pixels
                    imgs[k - 1], img, cv_pixels(p).astype(np.float32).reshape(-1, 1, 2), None,
                    **LK)
                nxt = vd_pixels(nxt.reshape(-1, 2).astype(np.float64))
                ok = status.ravel() == 1
                p = np.where(ok[:, None], nxt, p)
                pts[name] = p
        out.append({n: (pinv[n] @ p if on_curve else p.copy()) for n, p in pts.items()})
    return out, time.perf_counter() - start


def scores(ctrl_est: list[dict], ctrl_true, joints_true, spec) -> tuple[np.ndarray, np.ndarray]:
    """(frames,) mean contour error and (frames,) mean joint error, px."""
    ties = {j.name: (j.contour, tie_joint(next(c.control_points for c in spec.contours
                                               if c.name == j.contour), j.pixel))
            for j in spec.joints}
    ce = np.array([np.mean([contour_error(est[n], ctrl_true[k][n]) for n in est])
                   for k, est in enumerate(ctrl_est)])
    je = np.array([np.mean([np.linalg.norm(joint_positions(w, est[c]) - joints_true[k][j])
                            for j, (c, w) in ties.items()])
                   for k, est in enumerate(ctrl_est)])
    return ce, je


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=25)
    args = ap.parse_args()
    print(f"{'tracker':10s} {'noise':>5s} {'contour mean':>12s} {'worst':>7s} "
          f"{'joint mean':>10s} {'worst':>7s} {'frames/s':>9s}")
    for noise in (6.0, 12.0):
        rows: dict[str, list] = {"kalman": [], "klt-ctrl": [], "klt-curve": []}
        for seed in range(args.seeds):
            frames, ctrl, joints, spec = rigid_sequence(seed, n=args.frames, noise=noise)
            start = time.perf_counter()
            result = track(frames, spec)
            dt = time.perf_counter() - start
            est = [ft.contours for ft in result.frames]
            rows["kalman"].append((*scores(est, ctrl, joints, spec), len(frames) / dt))
            for name, on_curve in (("klt-ctrl", False), ("klt-curve", True)):
                est, dt = klt(frames, spec, on_curve=on_curve)
                rows[name].append((*scores(est, ctrl, joints, spec), len(frames) / dt))
        for name, runs in rows.items():
            ce = np.concatenate([r[0] for r in runs])
            je = np.concatenate([r[1] for r in runs])
            fps = np.median([r[2] for r in runs])
            print(f"{name:10s} {noise:5.0f} {ce.mean():12.3f} {ce.max():7.2f} {je.mean():10.3f} "
                  f"{je.max():7.2f} {fps:9.0f}")


if __name__ == "__main__":
    main()
