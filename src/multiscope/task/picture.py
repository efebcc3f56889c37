"""The task's picture, like the paper's Figs. 9 and 12: the estimated and the true wrench against the head.

Seen down the bolt's axis (the target frame B's x-y plane, mm): the head (and, dashed,
its post), the wrench as the robot believed it at the goal (green when the task
succeeded, red when it failed, transparent), and the true wrench where the motion
ended (grey: at the goal, or where it first touched, marked with a cross). The
left panel shows the whole tool, the right one the jaw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.task.approach import TaskOutcome
from multiscope.transforms import invert, pose2d_to_matrix, transform_points


def _outline_B(model, W_T_B: np.ndarray, W_T_E: np.ndarray, pose: np.ndarray) -> list[np.ndarray]:
    """The tool's cross-section at its mid-plane (O's y = 0) as loops ``(K, 2)`` in B's x-y plane (mm)."""
    section = model.mesh.section(plane_origin=[0.0, 0.0, 0.0], plane_normal=[0.0, 1.0, 0.0])
    loops = section.discrete if section is not None else []
    B_T_O = invert(W_T_B) @ W_T_E @ pose2d_to_matrix(pose)
    return [transform_points(B_T_O, loop)[:, :2] * 1000 for loop in loops]


def plot_task(outcome: TaskOutcome, model, path: str | Path, title: str | None = None) -> Path:
    """Write the task picture (PNG) for ``outcome`` of ``model`` to ``path``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    plan, target = outcome.plan, outcome.plan.target
    colour = "tab:green" if outcome.success else "tab:red"
    believed = _outline_B(model, target.W_T_B, plan.W_T_E_goal, plan.estimated_pose)
    W_T_E_end = outcome.W_T_E_end()
    true = _outline_B(model, target.W_T_B, W_T_E_end, outcome.true_pose)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.0), gridspec_kw={"width_ratios": [1.6, 1]})
    for ax, zoom in zip(axes, (False, True)):
        for loop in true:
            ax.add_patch(Polygon(loop, closed=True, fc="0.55", ec="k", lw=1.0, alpha=0.9, zorder=1))
        for loop in believed:
            ax.add_patch(Polygon(loop, closed=True, fc=colour, ec=colour, lw=1.2, alpha=0.35, zorder=2))
        h = 1000 * target.half_size
        if target.shape == "square":
            ax.add_patch(Polygon([[h, h], [-h, h], [-h, -h], [h, -h]], closed=True, fc="0.15", ec="k", zorder=3))
        else:
            ax.add_patch(Circle((0, 0), h, fc="0.15", ec="k", zorder=3))
        ax.add_patch(Circle((0, 0), 500 * target.post_diameter, fill=False, ec="w", ls="--", lw=0.8, zorder=4))
        if outcome.contact is not None:
            p = transform_points(invert(target.W_T_B), np.asarray(outcome.contact["point_W"])[None])[0] * 1000
            ax.plot(p[0], p[1], "x", color="tab:red", ms=12, mew=2.5, zorder=5)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm): the wrench moves in along +x")
        ax.set_ylabel("y (mm)")
        pts = np.concatenate(true + believed) if (true or believed) else np.zeros((1, 2))
        if zoom:
            ax.set_xlim(-20, 20)
            ax.set_ylim(-20, 20)
            ax.set_title("the jaw", fontsize=10)
        else:
            lo, hi = pts.min(axis=0) - 10, pts.max(axis=0) + 10
            ax.set_xlim(min(lo[0], -20), max(hi[0], 20))
            ax.set_ylim(min(lo[1], -20), max(hi[1], 20))
            ax.set_title("down the bolt's axis: grey the true wrench, "
                         f"{'green' if outcome.success else 'red'} the estimate", fontsize=10)
    verdict = "SUCCESS" if outcome.success else "FAILURE"
    fig.suptitle(f"{title + ': ' if title else ''}{target.name} task {verdict}: {outcome.reason}", fontsize=10)
    fig.tight_layout(rect=(0, 0.02, 1, 0.94))
    path = Path(path)
    files.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
