"""A picture of a view space as PNG (matplotlib, Agg), in the style of the book's Fig. 2.8, 2.9,
3.13 and 4.10.

Left panel, 3-D (the view space frame, the stage's up axis drawn up): the envelope (translucent
view spheres), the key viewpoints (small spheres at the key camera centres, red) with their view
directions (lines to the look-at points), the shot camera's trail at its distances (green, the
q_v trail of Fig. 4.10) and its projection on the envelope (orange, dashed), and at the chosen
frame the current viewpoint (large green marker, green line along the view direction) with the
r-closest selected key viewpoints in blue, their size growing with their weight (Fig. 3.13).

Right panel, a map of viewpoint directions (azimuth/elevation of u = −v, the unit vector from
the look-at point toward the camera, in degrees, about the stage's up axis; azimuth 0 is the
character's front: +Z for a Y-up stage, −Y for a Z-up one, as the DCCs have it): key views by
name, the path, the current viewpoint, lines to the selected key views labelled with their
weights, and for radial selection with the geodesic metric the threshold circle d(v, v_k) =
d_thresh around the current viewpoint.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vdusd.atomic import atomic_output, check_output_path
from vdusd.errors import VdError

KEY_RED = "#d62728"
SELECTED_BLUE = "#1f5bd6"
CURRENT_GREEN = "#14b314"
ENVELOPE_ORANGE = "#f0a000"


#: up axis → (front, up): the unit directions azimuth 0 and elevation 90° point along.
FRAMES = {"Y": (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])),
          "Z": (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))}


def _axes(up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    key = str(up_axis).upper()
    if key not in FRAMES:
        raise VdError(f"up axis {up_axis!r} must be Y or Z")
    return FRAMES[key]


def _plot_xyz(p: np.ndarray, up_axis: str = "Y") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """USD points → matplotlib 3-D (x, −front, up): a proper rotation putting the stage's up
    axis up — (x, −z, y) for Y up, (x, y, z) for Z up."""
    front, up = _axes(up_axis)
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    return p[:, 0], -(p @ front), p @ up


def az_el(directions: np.ndarray, up_axis: str = "Y") -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation in degrees of the viewpoint vectors u = −v of unit view directions
    v (F, 3) about the up axis: azimuth = atan2(u_x, u·front) (0 = the front: +Z for Y up, −Y
    for Z up; 90 = +X, the character's left), elevation = asin(u·up)."""
    front, up = _axes(up_axis)
    u = -np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    return (np.degrees(np.arctan2(u[:, 0], u @ front)),
            np.degrees(np.arcsin(np.clip(u @ up, -1, 1))))


_az_el = az_el


def _break_wraps(az: np.ndarray, el: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN where consecutive azimuths jump by more than 180° (the ±180° seam)."""
    if az.size < 2:
        return az, el
    jumps = np.nonzero(np.abs(np.diff(az)) > 180.0)[0]
    if jumps.size == 0:
        return az, el
    return np.insert(az, jumps + 1, np.nan), np.insert(el, jumps + 1, np.nan)


def _circle_on_sphere(u: np.ndarray, angle: float, n: int = 181) -> np.ndarray:
    """(n, 3) points at geodesic angle `angle` (radians) around unit vector u."""
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    t = np.linspace(0, 2 * np.pi, n)
    return (np.cos(angle) * u[None, :] + np.sin(angle) * (np.cos(t)[:, None] * e1
                                                          + np.sin(t)[:, None] * e2))


def frame_index(times: np.ndarray, frame: float | None) -> int | None:
    """Index of the sampled time nearest `frame` (default: the middle frame); None when the
    scene has no camera samples."""
    if len(times) == 0:
        return None
    if frame is None:
        return len(times) // 2
    t = np.where(np.isfinite(times), times, 0.0)
    return int(np.argmin(np.abs(t - float(frame))))


def check_frame(times: np.ndarray, frame: float | None, camera: str | None = None) -> None:
    """VdError unless `frame` is None or a finite time within the sampled camera times (the
    nearest sample is then shown; a frame outside them would silently show the first or last
    one)."""
    if frame is None:
        return
    if not np.isfinite(frame):
        raise VdError(f"--frame {frame} is not a finite frame number")
    t = np.asarray(times, dtype=np.float64)
    t = t[np.isfinite(t)]
    if len(times) == 0:
        raise VdError(f"--frame {frame:g}: there is no shot camera to show a frame of "
                      "(give --camera)")
    if len(t) == 0:
        raise VdError(f"--frame {frame:g}: the camera {camera} is not animated (only its "
                      "default time is sampled); leave --frame out")
    lo, hi = float(t.min()), float(t.max())
    tol = 1e-6 * max(1.0, abs(lo), abs(hi))
    if not lo - tol <= frame <= hi + tol:
        raise VdError(f"--frame {frame:g} is outside the frames {lo:g}..{hi:g} of camera "
                      f"{camera} (sampled at {len(t)} time(s)); pick a frame in that range or "
                      "widen --frames")


@dataclass(frozen=True)
class ViewSpacePlot:
    """What :func:`plot_view_space` drew: the PNG `path` (absolute), the view space and shot
    camera prim paths (camera None without one), the time code shown (None when there is no
    camera or it is the default time) and the key views selected there with their weights,
    heaviest first."""

    path: Path
    view_space: str
    camera: str | None
    frame: float | None
    selected: list[tuple[str, float]]

    def as_dict(self) -> dict:
        """The JSON summary ``vdusd plot --json`` prints."""
        return {"path": str(self.path), "viewSpace": self.view_space, "camera": self.camera,
                "frame": self.frame,
                "selected": [{"keyView": n, "weight": w} for n, w in self.selected]}


def plot_view_space(scene, out: str | os.PathLike[str], *, frame: float | None = None,
                    size: tuple[float, float] = (13.0, 6.0), dpi: int = 100,
                    elev: float = 22.0, azim: float = -60.0,
                    up_axis: str | None = None, stage=None) -> ViewSpacePlot:
    """Draw `scene` (a vdusd.preview.guides.ViewSpaceScene) to the PNG `out` (atomically).

    up_axis: ``"Y"`` or ``"Z"``, the axis drawn up and the map's pole (default: the scene's
    ``up_axis`` when it has one, else Y); give the stage's
    (:func:`vdusd.layer_metadata.stage_up_axis`).

    frame: the time code whose selection is shown (nearest sampled one; default the middle);
    VdError when it lies outside the sampled frames or there is no camera (see check_frame).
    `stage`: the stage the scene was built from; `out` must not be one of its files (the
    output guard, also outside a CLI run). Returns what was drawn: the frame shown, the
    selected key views and their weights."""
    import matplotlib  # lazily: matplotlib is slow to import and only this module draws

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out_path = Path(out)
    if out_path.suffix.lower() != ".png":
        raise VdError("the view space picture must be a .png file", file=str(out_path))
    check_output_path(out_path, stage=stage)
    up_axis = str(up_axis or getattr(scene, "up_axis", None) or "Y").upper()
    _axes(up_axis)
    check_frame(scene.times, frame, scene.camera)
    fi = frame_index(scene.times, frame)
    selected: list[tuple[str, float]] = []
    weights = scene.key_weights[fi] if fi is not None else np.zeros(len(scene.key_names))
    if fi is not None:
        order = np.argsort(-weights)
        selected = [(scene.key_names[k], float(weights[k])) for k in order if weights[k] > 0]

    fig = plt.figure(figsize=size, dpi=dpi)
    try:
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        _draw_3d(ax, scene, fi, weights, up_axis)
        ax.view_init(elev=elev, azim=azim)
        ax2 = fig.add_subplot(1, 2, 2)
        _draw_map(ax2, scene, fi, weights, up_axis)
        title = f"view space {scene.path}"
        if fi is not None:
            t = scene.times[fi]
            title += f" — camera {scene.camera}, frame {t:g}" if np.isfinite(t) else \
                f" — camera {scene.camera}"
        fig.suptitle(title, fontsize=11)
        fig.tight_layout()
        with atomic_output(out_path, stage=stage) as tmp:
            fig.savefig(str(tmp), format="png", dpi=dpi)
    finally:
        plt.close(fig)
    shown = float(scene.times[fi]) if fi is not None and np.isfinite(scene.times[fi]) else None
    return ViewSpacePlot(out_path.absolute(), scene.path, scene.camera, shown, selected)


def _sphere_mesh(c: np.ndarray, r: float, up_axis: str = "Y", n: int = 24):
    """A latitude-longitude sphere of radius r about c, its poles on the up axis, in plot
    coordinates."""
    front, up = _axes(up_axis)
    east = np.cross(up, front)
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2))
    p = ((np.cos(u) * np.sin(v))[..., None] * east + np.cos(v)[..., None] * up
         + (np.sin(u) * np.sin(v))[..., None] * front) * r + c
    x, y, z = _plot_xyz(p.reshape(-1, 3), up_axis)
    return x.reshape(u.shape), y.reshape(u.shape), z.reshape(u.shape)


def _draw_3d(ax, scene, fi: int | None, weights: np.ndarray, up_axis: str = "Y") -> None:
    def xyz(p):
        return _plot_xyz(p, up_axis)

    for c, r in zip(scene.sphere_centres, scene.sphere_radii, strict=True):
        X, Y, Z = _sphere_mesh(c, r, up_axis)
        ax.plot_surface(X, Y, Z, color="#8fb3f2", alpha=0.08, linewidth=0, shade=False)
        ax.plot_wireframe(X, Y, Z, color="#8fb3f2", alpha=0.25, linewidth=0.3)
    sel = weights > 0
    for s, (k, c) in enumerate(zip(scene.sample_key, scene.sample_centres, strict=True)):
        is_sel = bool(sel[k]) if fi is not None else False
        col = SELECTED_BLUE if is_sel else KEY_RED
        x, y, z = xyz(np.stack([c, scene.look_ats[k]]))
        ax.plot(x, y, z, color=col, linewidth=1.2)
        size = 30 + (220 * weights[k] if is_sel else 0)
        ax.scatter(x[:1], y[:1], z[:1], s=size, color=col, depthshade=False,
                   edgecolors="black", linewidths=0.4)
        if s == int(np.nonzero(scene.sample_key == k)[0][0]):
            ax.text(x[0], y[0], z[0], f"  {scene.key_names[k]}", fontsize=8, color=col)
    if len(scene.times) >= 2:
        x, y, z = xyz(scene.cam_centres)
        ax.plot(x, y, z, color=CURRENT_GREEN, linewidth=1.8, label="camera trail (q_v)")
        x, y, z = xyz(scene.envelope_points)
        ax.plot(x, y, z, color=ENVELOPE_ORANGE, linewidth=1.2, linestyle="--",
                label="projection on envelope")
    if fi is not None:
        c = scene.cam_centres[fi]
        tip = c + 0.5 * scene.scale * scene.cam_directions[fi]
        x, y, z = xyz(np.stack([c, tip]))
        ax.plot(x, y, z, color=CURRENT_GREEN, linewidth=2.5)
        ax.scatter(x[:1], y[:1], z[:1], s=160, color=CURRENT_GREEN, depthshade=False,
                   edgecolors="black", linewidths=0.6, label="current viewpoint")
    pts = [scene.sample_centres, scene.look_ats, scene.sphere_centres + scene.sphere_radii[:,
                                                                                           None],
           scene.sphere_centres - scene.sphere_radii[:, None]]
    if len(scene.times):
        pts.append(scene.cam_centres)
    allp = np.vstack(pts)
    x, y, z = xyz(allp)
    mid = np.array([(x.max() + x.min()) / 2, (y.max() + y.min()) / 2, (z.max() + z.min()) / 2])
    half = 0.5 * max(np.ptp(x), np.ptp(y), np.ptp(z), 1e-9) * 1.05
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x")
    ax.set_ylabel("−z" if up_axis == "Y" else "y")
    ax.set_zlabel(f"{up_axis.lower()} (up)")
    if len(scene.times):
        ax.legend(loc="upper left", fontsize=7)


def _draw_map(ax, scene, fi: int | None, weights: np.ndarray, up_axis: str = "Y") -> None:
    def az_el(d):
        return _az_el(d, up_axis)

    kaz, kel = az_el(scene.directions)
    sel = weights > 0
    if len(scene.times) >= 2:
        paz, pel = az_el(scene.cam_directions)
        a, e = _break_wraps(paz, pel)
        ax.plot(a, e, color=CURRENT_GREEN, linewidth=1.5, label="camera path")
    s = scene.settings
    if fi is not None:
        caz, cel = az_el(scene.cam_directions[fi:fi + 1])
        for k in np.nonzero(sel)[0]:
            ax.plot([caz[0], kaz[k]], [cel[0], kel[k]], color=SELECTED_BLUE, linewidth=0.8,
                    alpha=0.7)
            ax.annotate(f"w={weights[k]:.2f}", ((caz[0] + kaz[k]) / 2, (cel[0] + kel[k]) / 2),
                        fontsize=7, color=SELECTED_BLUE)
        if s is not None and s.selection == "radial" and s.metric == "geodesic" \
                and s.threshold < np.pi:
            ring = _circle_on_sphere(-scene.cam_directions[fi], float(s.threshold))
            raz, rel = az_el(-ring)
            a, e = _break_wraps(raz, rel)
            ax.plot(a, e, color=CURRENT_GREEN, linewidth=0.8, linestyle=":",
                    label=f"d_thresh = {np.degrees(s.threshold):.0f}°")
        ax.scatter(caz, cel, s=140, color=CURRENT_GREEN, edgecolors="black", zorder=5,
                   label="current viewpoint")
    colors = [SELECTED_BLUE if (fi is not None and sel[k]) else KEY_RED
              for k in range(len(kaz))]
    sizes = [40 + (200 * weights[k] if fi is not None and sel[k] else 0) for k in range(len(kaz))]
    ax.scatter(kaz, kel, s=sizes, c=colors, edgecolors="black", linewidths=0.5, zorder=4)
    for k, name in enumerate(scene.key_names):
        ax.annotate(name, (kaz[k], kel[k]), xytext=(4, 4), textcoords="offset points",
                    fontsize=8, color=colors[k])
    ax.set_xlim(-180, 180)
    ax.set_ylim(-90, 90)
    ax.set_xticks(np.arange(-180, 181, 45))
    ax.set_yticks(np.arange(-90, 91, 30))
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("azimuth of viewpoint (deg, 0 = front "
                  f"{'+Z' if up_axis == 'Y' else '-Y'})")
    ax.set_ylabel("elevation (deg)")
    if s is not None:
        ax.set_title(f"selection {s.selection}, metric {s.metric}, r = {s.max_key_views}, "
                     f"α = {s.alpha:g}", fontsize=9)
    if len(scene.times):
        ax.legend(loc="lower left", fontsize=7)
