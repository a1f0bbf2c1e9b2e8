"""Preview render cost: a 20k-point mesh at 640×480.

Prints, per frame (median of several runs), for a medium shot and a close-up:
  * vdusd.preview.raster.rasterize (exact z-buffer + flat Lambert shading),
  * a baseline measured in the same run: OpenCV painter's algorithm (triangles sorted far to
    near, cv2.fillConvexPoly with 4 bits of sub-pixel shift, no z-buffer, same shading
    colours), and cv2.projectPoints of the vertices alone,
  * `render_frames` end to end on a USD stage (composed time-sampled points + camera matrix
    per frame + rasterise + PNG write + contact sheet), per frame,
and the ratios. Run: /tmp/vdenv/bin/python benchmarks/render.py [--points 20000] [--frames 12]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import vdusd  # noqa: F401
from vdusd.preview.raster import normalize_camera_matrix, rasterize, shade_triangles


def sphere_mesh(n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """A UV ellipsoid 'character' (1.8 tall) with about n_points vertices, as triangles."""
    rings = int(np.sqrt(n_points / 2))
    seg = max(8, n_points // rings)
    th = np.linspace(0, np.pi, rings)
    ph = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    T, PH = np.meshgrid(th, ph, indexing="ij")
    pts = np.stack([0.4 * np.sin(T) * np.cos(PH), 0.9 + 0.9 * np.cos(T),
                    0.3 * np.sin(T) * np.sin(PH)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(seg), indexing="ij")
    a = i * seg + j
    b = i * seg + (j + 1) % seg
    c = (i + 1) * seg + j
    d = (i + 1) * seg + (j + 1) % seg
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                           np.stack([a, d, c], -1).reshape(-1, 3)])
    # ripple so that the mesh self-occludes a little
    pts = pts + 0.03 * np.sin(9 * pts[:, 1:2]) * np.array([1.0, 0.0, 1.0])
    return pts, tris


def look_P(centre, target, f=700.0, size=(640, 480)) -> np.ndarray:
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1.0]])
    return K @ np.hstack([R, (-R @ centre)[:, None]]), K, R


def painter(pts, tris, P, colors, W, H, shift=4):
    """Baseline: OpenCV painter's algorithm (far to near), no per-pixel depth test."""
    img = np.zeros((H, W, 3), np.uint8)
    h = pts @ P[:3, :3].T + P[:, 3]
    xy = h[:, :2] / h[:, 2:]
    depth = h[tris, 2].mean(axis=1)
    order = np.argsort(-depth)
    fix = np.rint(xy * (1 << shift)).astype(np.int32)
    col = (colors * 255).astype(np.uint8)
    for t in order:
        cv2.fillConvexPoly(img, fix[tris[t]], col[t].tolist(), lineType=cv2.LINE_8, shift=shift)
    return img


def timeit(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def stage_render(pts, tris, frames: int) -> tuple[float, int]:
    """End to end `render_frames` on an in-memory stage with time-sampled points."""
    from pxr import Gf, Usd, UsdGeom, Vt

    from vdusd.preview.render_stage import render_frames

    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Body")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(tris)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(tris.reshape(-1).astype(np.int32)))
    attr = mesh.CreatePointsAttr()
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(27.0)
    op = cam.MakeMatrixXform()
    for f in range(1, frames + 1):
        a = 2 * np.pi * f / frames
        attr.Set(Vt.Vec3fArray.FromNumpy((pts * (1 + 0.05 * np.sin(a))).astype(np.float32)), f)
        c = Gf.Vec3d(4 * np.sin(a), 1.2, 4 * np.cos(a))
        op.Set(Gf.Matrix4d().SetLookAt(c, Gf.Vec3d(0, 0.9, 0), Gf.Vec3d(0, 1, 0)).GetInverse(),
               f)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        render_frames(stage, "/Cam", Path(tmp) / "out", size=(640, 480))
        return (time.perf_counter() - t) / frames, frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    W, H = 640, 480
    pts, tris = sphere_mesh(args.points)
    P, K, R = look_P(np.array([1.5, 1.6, 3.2]), (0.0, 0.9, 0.0))
    P = normalize_camera_matrix(P)
    colors = shade_triangles(pts, tris, P)
    res = rasterize(pts, tris, P, W, H)
    print(f"mesh: {len(pts)} points, {len(tris)} triangles; image {W}x{H}; "
          f"{int(res.mask.sum())} pixels covered")

    t_vd = timeit(lambda: rasterize(pts, tris, P, W, H), args.repeat)
    t_paint = timeit(lambda: painter(pts, tris, P, colors, W, H), args.repeat)
    rvec, _ = cv2.Rodrigues(R)
    tvec = -R @ np.array([1.5, 1.6, 3.2])
    t_proj = timeit(lambda: cv2.projectPoints(pts, rvec, tvec, K, None), args.repeat)
    ref = painter(pts, tris, P, colors, W, H)
    ours = (np.clip(res.rgb, 0, 1) * 255).astype(np.uint8)
    cover_ref = ref.any(axis=2)
    agree = float(np.mean(cover_ref == res.mask))
    t_stage, n = stage_render(pts, tris, args.frames)

    print(f"{'vdusd rasterize (z-buffer)':44s} {t_vd * 1e3:8.1f} ms/frame")
    print(f"{'baseline: cv2.fillConvexPoly painter':44s} {t_paint * 1e3:8.1f} ms/frame  "
          f"ratio vdusd/painter = {t_vd / t_paint:5.2f}")
    print(f"{'baseline: cv2.projectPoints (vertices only)':44s} {t_proj * 1e3:8.1f} ms/frame  "
          f"ratio vdusd/projectPoints = {t_vd / t_proj:7.1f}")
    print(f"{'vdusd render_frames end to end (USD+PNG)':44s} {t_stage * 1e3:8.1f} ms/frame  "
          f"({n} frames; ratio to rasterize = {t_stage / t_vd:4.2f})")
    Pc, _, _ = look_P(np.array([0.5, 1.2, 1.2]), (0.0, 0.9, 0.0), f=500.0)
    Pc = normalize_camera_matrix(Pc)
    cols_c = shade_triangles(pts, tris, Pc)
    cover = int(rasterize(pts, tris, Pc, W, H).mask.sum())
    t_vd_c = timeit(lambda: rasterize(pts, tris, Pc, W, H), args.repeat)
    t_paint_c = timeit(lambda: painter(pts, tris, Pc, cols_c, W, H), args.repeat)
    print(f"{'close-up: vdusd rasterize':44s} {t_vd_c * 1e3:8.1f} ms/frame  "
          f"({cover / (W * H) * 100:.0f} % of the image covered)")
    print(f"{'close-up: cv2.fillConvexPoly painter':44s} {t_paint_c * 1e3:8.1f} ms/frame  "
          f"ratio vdusd/painter = {t_vd_c / t_paint_c:5.2f}")
    print(f"coverage agreement with the painter's image: {agree * 100:.2f} % of pixels; "
          f"mean colour difference where both cover: "
          f"{np.abs(ours.astype(int) - ref.astype(int))[cover_ref & res.mask].mean():.2f}/255")


if __name__ == "__main__":
    main()
