"""Pictures of object models: the built-ins in their frames, and Alg. 1 segmentations (Fig. 4)."""

from __future__ import annotations

import numpy as np

from multiscope import files
from multiscope.robot import hand as fingers
from multiscope.models.tools import PALM_CLEARANCE_Z


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _face_colours(n: int, seed: int = 3) -> np.ndarray:
    """``(n, 4)`` distinct RGBA colours (a shuffled hue wheel, so neighbours differ)."""
    import matplotlib.colors as mcolors

    hues = (np.arange(n) * 0.61803398875) % 1.0
    sat = 0.55 + 0.4 * ((np.arange(n) * 7) % 3) / 2
    val = 0.95 - 0.25 * ((np.arange(n) * 5) % 2)
    rgb = mcolors.hsv_to_rgb(np.stack([hues, sat, val], axis=1))
    return np.concatenate([rgb, np.ones((n, 1))], axis=1)


def draw_tools(models, path: str) -> None:
    """Each model in its object frame O, x-z view (y into the page), with the O axes,
    the Panda finger pads and fingers at the nominal grasp, the palm, and the lowest
    z any object may reach (see :mod:`multiscope.models.tools`)."""
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Rectangle

    plt = _pyplot()
    fig, axes = plt.subplots(1, len(models), figsize=(3.0 * len(models), 5.4), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, model in zip(axes, models):
        mm = 1e3
        tri = model.mesh.vertices[model.mesh.faces][:, :, [0, 2]] * mm
        ax.add_collection(PolyCollection(tri, facecolors="0.78", edgecolors="0.78", linewidths=0.3, zorder=1))
        fx, px = 0.5 * fingers.FINGER_WIDTH * mm, 0.5 * fingers.PALM_DEPTH * mm
        z0, z1 = fingers.PALM_Z * mm, fingers.FINGER_TIP_Z * mm
        ax.add_patch(Rectangle((-fx, z0), 2 * fx, z1 - z0, fill=False, ls="--", lw=1.0, ec="tab:orange", zorder=3,
                               label="finger (nominal grasp)"))
        ax.add_patch(Rectangle((-0.5 * fingers.PAD_WIDTH * mm, -0.5 * fingers.PAD_HEIGHT * mm), fingers.PAD_WIDTH * mm,
                               fingers.PAD_HEIGHT * mm, fc="tab:orange", alpha=0.55, ec="tab:orange", zorder=3, label="finger pad"))
        ax.add_patch(Rectangle((-px, z0 - 8), 2 * px, 8, fc="0.35", ec="0.2", zorder=3, label="palm"))
        z_low = PALM_CLEARANCE_Z * mm
        ax.axhline(z_low, color="tab:purple", lw=0.8, ls=":", zorder=2, label=f"z = {z_low:.0f} mm (lowest allowed)")
        L = 18.0
        ax.annotate("", xy=(L, 0), xytext=(0, 0), arrowprops=dict(arrowstyle="-|>", color="tab:red", lw=1.8), zorder=5)
        ax.annotate("", xy=(0, L), xytext=(0, 0), arrowprops=dict(arrowstyle="-|>", color="tab:blue", lw=1.8), zorder=5)
        ax.text(L + 1, -1, "x", color="tab:red", va="top", fontsize=10, zorder=5)
        ax.text(1.5, L, "z", color="tab:blue", fontsize=10, zorder=5)
        ax.plot([0], [0], marker="o", ms=8, mfc="white", mec="tab:green", zorder=6)
        ax.plot([0], [0], marker="x", ms=5, color="tab:green", zorder=7)
        ax.text(-2, -3.5, "y (in)", color="tab:green", ha="right", va="top", fontsize=8, zorder=5)
        if model.tip is not None:
            ax.plot(model.tip[0] * mm, model.tip[2] * mm, marker="v", color="k", ms=6, zorder=6)
            ax.text(model.tip[0] * mm + 3, model.tip[2] * mm, "tip", fontsize=8, va="center")
        b = model.mesh.bounds * mm
        ax.set_xlim(min(b[0, 0], -px) - 6, max(b[1, 0], px) + 6)
        ax.set_ylim(z0 - 12, 160)
        ax.set_aspect("equal")
        ax.set_title(f"{model.name}\ngrip {model.grasp_width * mm:.0f} mm, {len(model.faces)} faces", fontsize=9)
        ax.set_xlabel("x in O (mm)")
        ax.grid(alpha=0.25)
    axes[0].set_ylabel("z in O (mm)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("Built-in objects in their object frame O = nominal grasp frame E (x-z view, y into the page)", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    files.save_figure(fig, path, dpi=130)
    plt.close(fig)


def draw_segmentation(model, seg, path: str) -> None:
    """A picture like the paper's Fig. 4: the unique normals as 3D points coloured by
    K-Means cluster (left), the surface samples coloured by face (right, noise grey)."""
    plt = _pyplot()
    fig = plt.figure(figsize=(11, 5))
    ax_n = fig.add_subplot(1, 2, 1, projection="3d")
    cluster_colours = _face_colours(max(1, seg.params["n_clusters"]), seed=1)
    u = seg.unique_normals
    ax_n.scatter(u[:, 0], u[:, 1], u[:, 2], c=cluster_colours[seg.normal_labels], marker="1", s=70, depthshade=False)
    ax_n.set_title(f"{model.name} surface normals: {seg.params['n_clusters']} clusters", fontsize=10)
    ax_n.set_xlabel("n_x")
    ax_n.set_ylabel("n_y")
    ax_n.set_zlabel("n_z")
    for setter in (ax_n.set_xlim, ax_n.set_ylim, ax_n.set_zlim):
        setter(-1.05, 1.05)
    ax_n.set_box_aspect((1, 1, 1))

    ax_f = fig.add_subplot(1, 2, 2, projection="3d")
    pts = model.surface_points * 1e3
    colours = np.tile([0.8, 0.8, 0.8, 0.4], (len(pts), 1))
    face_colours = _face_colours(max(1, len(seg.faces)))
    for i, face in enumerate(seg.faces):
        colours[face] = face_colours[i]
    elev, azim = 20.0, -60.0
    e, a = np.deg2rad(elev), np.deg2rad(azim)
    towards_camera = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    # draw only the samples facing the camera, far ones first: no speckle from the back faces
    facing = model.surface_normals @ towards_camera > -0.05
    order = np.flatnonzero(facing)[np.argsort(pts[facing] @ towards_camera)]
    ax_f.scatter(pts[order, 0], pts[order, 1], pts[order, 2], c=colours[order], s=4, depthshade=False)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
    ax_f.set_xlim(centre[0] - half, centre[0] + half)
    ax_f.set_ylim(centre[1] - half, centre[1] + half)
    ax_f.set_zlim(centre[2] - half, centre[2] + half)
    ax_f.set_box_aspect((1, 1, 1))
    ax_f.set_xlabel("x (mm)")
    ax_f.set_ylabel("y (mm)")
    ax_f.set_zlabel("z (mm)")
    ax_f.view_init(elev=elev, azim=azim)
    ax_f.set_title(f"{model.name} segmentation: {len(seg.faces)} faces", fontsize=10)
    fig.tight_layout()
    files.save_figure(fig, path, dpi=120)
    plt.close(fig)
