"""Benchmark: camera recovery from synthetic sketches (issue 7, item 7).

Known cameras of each model look at a character-sized point cloud (a 0.6 × 1.8 × 0.4 box) from
random directions at 2.5–6 units; n = 6…40 points are projected onto a 1920×1080 image and
Gaussian pixel noise σ = 0.5, 1, 2 px is added. For every setting (model, n, σ) and trial:

* ours:  vdusd.authoring.camera_recovery.recover_camera (linear estimate + refinement);
* ML:    the maximum-likelihood reference — the reprojection error minimised (same model, same
         refinement code) starting from the TRUE camera: the limit set by the data;
* OpenCV (projective model only): cv2.calibrateCamera on the single non-planar view with an
         intrinsic guess (fx = fy = W, centred principal point; zero skew and no distortion, so
         10 DOF vs our 11) and cv2.solvePnP given the TRUE K (6 DOF, an upper bound).

Printed per setting: median view-direction error (degrees), median camera-centre error (% of
the viewing distance; affine family: centre at infinity, n/a), reprojection RMS ÷ the ML floor
σ·sqrt(1 − k/2n) (RMS over the trials of the per-coordinate RMS, k the model's DOF), and the
ratios ours ÷ ML and ours ÷ OpenCV of the median errors on the same trials. Targets (issue 7):
RMS ÷ floor within 5%, direction and centre errors within 10% of the ML reference.

Pinhole (zero skew, square pixels, principal point at the image centre: 7 DOF) and calibrated
(focal length known as well: a PnP, 6 DOF) cameras are drawn with square pixels and the centred
principal point; the calibrated model is given the true focal length.

--sketch prints the table of issue 11 instead: the view-direction error against click noise as
a sketch has it (σ = 0.3, 1, 2 px; n = 12 and 27 points) for each model against that model's ML
reference, with the 90th percentile, the RMS ÷ floor, and, for pinhole and calibrated, the
projective model's (zero-skew, written) error on the same clicks. Target: ≤ 1° median at σ = 1 px
with 27 points for pinhole.

Usage: python benchmarks/camera_recovery.py [--trials 200] [--models projective,affine,...]
       [--seed 0] [--sketch]; --quick is --trials 30.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from vdusd.authoring.camera_recovery import estimate as cr
from vdusd.camera import matrix as C  # noqa: N812
from vdusd.errors import VdError

W, H = 1920, 1080
NS = (6, 12, 20, 40)
SIGMAS = (0.5, 1.0, 2.0)
SKETCH_NS = (12, 27)
SKETCH_SIGMAS = (0.3, 1.0, 2.0)
BOX = np.array([0.6, 1.8, 0.4])


def make_trial(rng: np.random.Generator, model: str, n: int):
    """(X, P) — n points in the character box and a true camera of `model` framing them."""
    X = (rng.uniform(-0.5, 0.5, size=(n, 3)) * BOX) + [0.0, 0.9, 0.0]
    d = rng.normal(size=3)
    d[1] *= 0.5
    d /= np.linalg.norm(d)
    target = np.array([0.0, 0.9, 0.0]) + rng.normal(size=3) * 0.05
    dist = rng.uniform(2.5, 6.0)
    center = target - d * dist
    R = C.look_at_matrix(center, target, np.array([0.0, 1.0, 0.0]) + rng.normal(size=3) * 0.1)
    k = rng.uniform(380.0, 520.0)  # pixels per unit at the target: 1.8 units = 680-940 px
    if model in cr.FIXED_INTRINSICS_MODELS:
        f = k * dist
        K = np.array([[f, 0.0, W / 2], [0.0, f, H / 2], [0.0, 0.0, 1.0]])
        return X, C.compose(K, R, -R @ center)
    if model == "projective":
        f = k * dist
        K = np.array([[f, 0.0, W / 2 + rng.uniform(-40, 40)],
                      [0.0, f * rng.uniform(0.98, 1.02), H / 2 + rng.uniform(-40, 40)],
                      [0.0, 0.0, 1.0]])
        return X, C.compose(K, R, -R @ center)
    ax, ay, s = {"affine": (k, k * rng.uniform(0.95, 1.05), rng.uniform(-3, 3)),
                 "weak-perspective": (k, k * rng.uniform(0.95, 1.05), 0.0)}.get(model,
                                                                              (k, k, 0.0))
    P = C.compose_affine(ax, ay, s, R, -(R[:2] @ target))
    P[:2, 3] += [W / 2, H / 2]
    return X, P


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b),
                                              -1.0, 1.0))))


def errors(P: np.ndarray, P_true: np.ndarray, X: np.ndarray, x: np.ndarray):
    """(direction error deg, centre error % of distance or nan, per-coordinate RMS px); all
    nan when P is not a camera (OpenCV occasionally returns a degenerate K)."""
    try:
        d, t = C.decompose(P), C.decompose(P_true)
    except ValueError:
        return (math.nan,) * 3
    ang = angle_deg(d.view_direction, t.view_direction)
    if t.center is not None and d.center is not None:
        dist = np.linalg.norm(t.center - X.mean(axis=0))
        cen = 100.0 * float(np.linalg.norm(d.center - t.center) / dist)
    else:
        cen = math.nan
    return ang, cen, cr.rms_px(cr.reprojection_residuals(P, X, x))


def opencv_calibrate(X: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    """cv2.calibrateCamera on one non-planar view with an intrinsic guess -> P (or None)."""
    K0 = np.array([[float(W), 0.0, W / 2], [0.0, float(W), H / 2], [0.0, 0.0, 1.0]])
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)
    try:
        _, K, _, rvecs, tvecs = cv2.calibrateCamera(
            [X.astype(np.float32)], [x.astype(np.float32)], (W, H), K0, np.zeros(5),
            flags=flags)
    except cv2.error:
        return None
    R, _ = cv2.Rodrigues(rvecs[0])
    return C.compose(K, R, tvecs[0].ravel())


def opencv_pnp(X: np.ndarray, x: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """cv2.solvePnP with the true K (iterative LM from its own initialisation) -> P."""
    ok, rvec, tvec = cv2.solvePnP(X.astype(np.float64), x.astype(np.float64), K, None,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    R, _ = cv2.Rodrigues(rvec)
    return C.compose(K, R, tvec.ravel())


def model_kwargs(model: str, P_true: np.ndarray) -> dict:
    """What the model is told besides the clicks: the calibrated model's true focal length."""
    return {"focal_px": float(C.decompose(P_true).K[0, 0])} if model == "calibrated" else {}


def ml_reference(P_true: np.ndarray, X: np.ndarray, x: np.ndarray, m: cr.CameraModel,
                 scale: float | None) -> np.ndarray:
    """The ML camera of model m: the reprojection error minimised from the TRUE camera."""
    intr = cr.fixed_intrinsics(m, (W, H), None, model_kwargs(m.name, P_true).get("focal_px"))
    return cr.refine(P_true, X, x, m, scale, intrinsics=intr)


def _med(values) -> float:
    v = np.asarray([a for a in values if np.isfinite(a)])
    return float(np.median(v)) if len(v) else math.nan


def _rms_ratio(values, floor) -> float:
    v = np.asarray(values)
    return float(np.sqrt(np.mean(v ** 2)) / floor)


def _fmt(x: float, spec: str = ".3f") -> str:
    return "  n/a" if not np.isfinite(x) else format(x, spec)


def run(trials: int, models: list[str], seed: int) -> None:
    t_start = time.perf_counter()
    times = {"ours": 0.0, "calib": 0.0, "runs": 0}
    print(f"camera recovery benchmark: {trials} trials per setting, image {W}x{H}, "
          f"n in {NS}, sigma in {SIGMAS} px")
    for model in models:
        m = cr.get_model(model)
        print(f"\n== {model} (k = {m.dof} DOF) ==")
        head = (f"{'n':>3} {'sigma':>5} | {'dir° ours':>9} {'ML':>6} {'÷ML':>5} | "
                f"{'ctr% ours':>9} {'ML':>6} {'÷ML':>5} | {'rms÷floor':>9} {'ML':>5}")
        if model == "projective":
            head += (f" | {'cv dir°':>7} {'ours÷cv':>7} {'cv ctr%':>7} {'cv rms÷fl':>9}"
                     f" | {'pnp dir°':>8} {'pnp ctr%':>8} | {'0-skew rms÷fl':>13}")
        print(head)
        for n in NS:
            if n < m.min_points:
                continue
            for sigma in SIGMAS:
                rng = np.random.default_rng([seed, list(cr.MODELS).index(model), n,
                                             int(sigma * 10)])
                rows = {k: [] for k in ("ours", "ml", "cv", "pnp", "written")}
                failed = 0
                for _ in range(trials):
                    X, P_true = make_trial(rng, model, n)
                    x = C.project(P_true, X) + rng.normal(size=(n, 2)) * sigma
                    scale = (C.decompose(P_true).pixels_per_unit[0]
                             if model == "orthographic" else None)
                    t0 = time.perf_counter()
                    try:
                        est = cr.recover_camera(X, x, m, image_size=(W, H), scale=scale,
                                                **model_kwargs(model, P_true))
                    except VdError:
                        failed += 1
                        continue
                    if model == "projective":
                        times["ours"] += time.perf_counter() - t0
                        times["runs"] += 1
                    # the 11-DOF fit is compared with the 11-DOF references; the zero-skew camera
                    # that is written to USD (projective) gets its own 10-DOF floor
                    P_fit = est.P_11dof if getattr(est, "P_11dof", None) is not None else est.P
                    rows["ours"].append(errors(P_fit, P_true, X, x))
                    rows["written"].append(errors(est.P, P_true, X, x))
                    P_ml = ml_reference(P_true, X, x, m, scale)
                    rows["ml"].append(errors(P_ml, P_true, X, x))
                    if model == "projective":
                        t0 = time.perf_counter()
                        P_cv = opencv_calibrate(X, x)
                        times["calib"] += time.perf_counter() - t0
                        rows["cv"].append(errors(P_cv, P_true, X, x) if P_cv is not None
                                          else (math.nan,) * 3)
                        P_pnp = opencv_pnp(X, x, C.decompose(P_true).K)
                        rows["pnp"].append(errors(P_pnp, P_true, X, x) if P_pnp is not None
                                           else (math.nan,) * 3)
                floor = cr.ml_floor(sigma, m, n)
                o = np.array(rows["ours"])
                ml = np.array(rows["ml"])
                od, oc = _med(o[:, 0]), _med(o[:, 1])
                md, mc = _med(ml[:, 0]), _med(ml[:, 1])
                line = (f"{n:>3} {sigma:>5.1f} | {od:>9.3f} {md:>6.3f} {od / md:>5.2f} | "
                        f"{_fmt(oc):>9} {_fmt(mc, '.3f'):>6} {_fmt(oc / mc, '.2f'):>5} | "
                        f"{_rms_ratio(o[:, 2], floor):>9.3f} "
                        f"{_rms_ratio(ml[:, 2], floor):>5.3f}")
                if model == "projective":
                    cv = np.array(rows["cv"])
                    pnp = np.array(rows["pnp"])
                    cvd, cvc = _med(cv[:, 0]), _med(cv[:, 1])
                    ok = np.isfinite(cv[:, 2])
                    cv_floor = sigma * math.sqrt(max(0.0, 1 - 10 / (2 * n)))
                    line += (f" | {cvd:>7.3f} {od / cvd:>7.2f} {cvc:>7.3f} "
                             f"{_rms_ratio(cv[ok, 2], cv_floor):>9.3f}"
                             f" | {_med(pnp[:, 0]):>8.3f} {_med(pnp[:, 1]):>8.3f}")
                    wr = np.array(rows["written"])
                    wfloor = cr.ml_floor(sigma, cr.ZERO_SKEW_PROJECTIVE, n)
                    line += f" | {_rms_ratio(wr[:, 2], wfloor):>13.3f}"
                if failed:
                    line += f"  ({failed} trials raised)"
                print(line, flush=True)
    if times["runs"]:
        ours, calib = times["ours"] / times["runs"], times["calib"] / times["runs"]
        print(f"\nprojective timing per trial: ours {1e3 * ours:.2f} ms (DLT + refinement), "
              f"cv2.calibrateCamera {1e3 * calib:.2f} ms, ratio ours/OpenCV {ours / calib:.2f}")
    print(f"total {time.perf_counter() - t_start:.1f} s")
    print("cv rms÷fl uses OpenCV's own floor (k = 10: zero skew, no distortion); 'pnp' is "
          "solvePnP given the true K (6 DOF), an upper bound no uncalibrated method can reach.")


def run_sketch(trials: int, models: list[str], seed: int) -> None:
    """The issue-11 table: view-direction error (degrees) against click noise, per model."""
    t_start = time.perf_counter()
    print(f"camera recovery against click noise: {trials} trials per setting, image {W}x{H}, "
          f"n in {SKETCH_NS}, sigma in {SKETCH_SIGMAS} px; view-direction error in degrees")
    head = (f"{'model':<20} {'k':>2} {'n':>3} {'sigma':>5} | {'med ours':>8} {'med ML':>7} "
            f"{'÷ML':>5} {'p90 ours':>8} {'p90 ML':>7} | {'rms÷floor':>9} | "
            f"{'projective med':>14}")
    print(head)
    print("-" * len(head))
    for model in models:
        m = cr.get_model(model)
        for n in SKETCH_NS:
            for sigma in SKETCH_SIGMAS:
                rng = np.random.default_rng([seed, 1000 + list(cr.MODELS).index(model), n,
                                             int(sigma * 10)])
                ours, ml, rms, proj = [], [], [], []
                failed = 0
                for _ in range(trials):
                    X, P_true = make_trial(rng, model, n)
                    x = C.project(P_true, X) + rng.normal(size=(n, 2)) * sigma
                    scale = (C.decompose(P_true).pixels_per_unit[0]
                             if model == "orthographic" else None)
                    v = C.decompose(P_true).view_direction
                    try:
                        est = cr.recover_camera(X, x, m, image_size=(W, H), scale=scale,
                                                **model_kwargs(model, P_true))
                    except VdError:
                        failed += 1
                        continue
                    ours.append(angle_deg(est.view_direction, v))
                    rms.append(est.rms_px)
                    ml.append(angle_deg(C.decompose(ml_reference(P_true, X, x, m, scale))
                                        .view_direction, v))
                    if model in cr.FIXED_INTRINSICS_MODELS:
                        try:
                            pe = cr.recover_camera(X, x, "projective", image_size=(W, H))
                            proj.append(angle_deg(pe.view_direction, v))
                        except VdError:
                            proj.append(math.nan)
                o, r = np.asarray(ours), np.asarray(ml)
                om, rm = _med(o), _med(r)
                line = (f"{model:<20} {m.dof:>2} {n:>3} {sigma:>5.1f} | {om:>8.3f} {rm:>7.3f} "
                        f"{om / rm:>5.2f} {np.percentile(o, 90):>8.3f} "
                        f"{np.percentile(r, 90):>7.3f} | "
                        f"{_rms_ratio(rms, cr.ml_floor(sigma, m, n)):>9.3f} | "
                        f"{_fmt(_med(proj)) if proj else '':>14}")
                if failed:
                    line += f"  ({failed} trials raised)"
                print(line, flush=True)
    print(f"total {time.perf_counter() - t_start:.1f} s")
    print("ML: the same model's reprojection error minimised from the true camera (the floor the "
          "data set); rms÷floor: RMS over trials of the per-coordinate RMS ÷ σ·sqrt(1 − k/2n); "
          "'projective med': the 11-DOF-then-zero-skew projective model on the same clicks.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=200, help="trials per setting (default 200)")
    ap.add_argument("--quick", action="store_true", help="30 trials per setting")
    ap.add_argument("--models", default=",".join(cr.MODELS),
                    help="comma-separated models (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sketch", action="store_true",
                    help="the issue-11 table: direction error against click noise per model")
    a = ap.parse_args()
    if a.sketch:
        run_sketch(30 if a.quick else a.trials,
                   [s.strip() for s in a.models.split(",") if s.strip()], a.seed)
        return
    run(30 if a.quick else a.trials, [s.strip() for s in a.models.split(",") if s.strip()],
        a.seed)


if __name__ == "__main__":
    main()
