"""Pictures of a trial, in the style of the paper's Figs. 10 and 12.

``plot_trial`` draws, for each object, the pose error of the particles (grey at
initialisation, then after each action) in three planes: X-Z, X-theta, Z-theta
(cm and degrees), with the estimate as a cross, its reported 90 % region as a
dashed ellipse (the covariance's marginal in that plane), and the truth at the origin.
Given the object models, a row per object above shows the object in its E frame
at the true pose (black) and at the estimate (green), as in Fig. 12.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.arms import ARMS
from multiscope.estimator.credible import CHI2_90

PLANES = (("x", "z", 0, 1), ("x", "θ", 0, 2), ("z", "θ", 1, 2))
PLANE_COLOURS = ("tab:red", "tab:green", "tab:blue")


def _errors(particles: np.ndarray, truth: np.ndarray) -> np.ndarray:
    err = np.asarray(particles, dtype=float) - truth
    return np.column_stack([err[:, 0] * 100, err[:, 1] * 100, np.rad2deg(err[:, 2])])


#: Metres and radians to the picture's cm and degrees, per axis of [x, z, theta].
_UNITS = np.array([100.0, 100.0, np.rad2deg(1.0)])


def _region(ax, covariance: np.ndarray, centre: np.ndarray, i: int, j: int) -> None:
    """The reported belief's 90 % region in the (i, j) plane: the marginal's ellipse about the estimate."""
    from matplotlib.patches import Ellipse

    block = covariance[np.ix_([i, j], [i, j])] * np.outer(_UNITS[[i, j]], _UNITS[[i, j]])
    values, vectors = np.linalg.eigh(block)
    width, height = 2.0 * np.sqrt(CHI2_90[2] * np.maximum(values, 0.0))  # a 2-D marginal's 90 % ellipse
    angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
    ax.add_patch(Ellipse((centre[i], centre[j]), height, width, angle=angle, fill=False, ec="k", lw=0.8, ls="--"))


def _silhouette(ax, model, truth: np.ndarray, estimate: np.ndarray | None) -> None:
    """The object's samples in E's x-z plane (cm): at the truth in black, at the estimate in green."""
    from multiscope.transforms import pose2d_to_matrix, transform_points

    pts = model.surface_points[:: max(1, len(model.surface_points) // 1500)]
    for pose, colour, size in ((truth, "k", 1.5), (estimate, "tab:green", 1.0)):
        if pose is None:
            continue
        p = transform_points(pose2d_to_matrix(np.asarray(pose)), pts) * 100
        ax.scatter(p[:, 0], p[:, 2], s=size, c=colour, alpha=0.35 if colour == "k" else 0.6, linewidths=0)
    ax.plot(0, 0, "+", color="tab:red", ms=8)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def plot_trial(record: dict, path: str | Path, models: dict | None = None) -> Path:
    """Write the trial picture to ``path`` (PNG) and return the path.

    Args:
        record: a trial record (:func:`multiscope.experiments.trial.run_trial`), with particles.
        models: optional arm -> ObjectModel, for the silhouette rows.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = record["steps"]
    cols = 1 + len(steps)
    extra = 1 if models else 0
    rows = 3 + extra
    fig, axes = plt.subplots(2 * rows, cols, figsize=(2.3 * cols + 0.6, 2.2 * 2 * rows + 0.6), squeeze=False)
    for block, arm in enumerate(ARMS):
        # Axis limits: the prior box (what the errors start from), widened to show every estimate.
        prior = np.abs(np.asarray(record["initial"][arm]) - np.asarray(record["truth"][arm]))
        worst = np.abs(np.array([np.asarray(s[arm]["estimate"]) - np.asarray(record["truth"][arm])
                                 for s in steps if s[arm]["estimate"] is not None]))
        span = np.maximum(prior.max(axis=0), worst.max(axis=0) if len(worst) else 0) * 1.1
        lim_cm, lim_deg = max(span[0], span[1]) * 100, np.rad2deg(span[2])
        if models:
            for c in range(cols):
                est = None if c == 0 or steps[c - 1][arm]["estimate"] is None else steps[c - 1][arm]["estimate"]
                _silhouette(axes[rows * block, c], models[arm], np.asarray(record["truth"][arm]), est)
            axes[rows * block, 0].set_ylabel(f"{arm} in E\nz (cm)", fontsize=7)
        truth = np.asarray(record["truth"][arm])
        columns = [("init", np.asarray(record["initial"][arm]), None, None)]
        for s in steps:
            touched = s.get("contact", "tool")
            name = s["name"] if touched == "tool" else f"{s['name']} ({'MISS' if touched == 'none' else 'OTHER'})"
            columns.append((name, np.asarray(s[arm]["particles"]).reshape(-1, 3), np.asarray(s["weights"]),
                            s[arm] if s[arm]["estimate"] is not None else None))
        for c, (title, particles, weights, summary) in enumerate(columns):
            err = _errors(particles, truth)
            size = 6 if weights is None or weights.size != len(particles) or weights.size == 0 else (
                4 + 60 * weights / max(weights.max(), 1e-12))
            for r, (a_name, b_name, i, j) in enumerate(PLANES):
                ax = axes[rows * block + extra + r, c]
                colour = "0.55" if c == 0 else PLANE_COLOURS[r]
                ax.scatter(err[:, i], err[:, j], s=size, c=colour, alpha=0.5, linewidths=0)
                ax.axhline(0, color="k", lw=0.5)
                ax.axvline(0, color="k", lw=0.5)
                if summary is not None:
                    est = _errors(np.asarray(summary["estimate"])[None], truth)[0]
                    ax.plot(est[i], est[j], "kx", ms=7, mew=1.5)
                    if summary.get("covariance") is not None:
                        _region(ax, np.asarray(summary["covariance"]), est, i, j)
                ax.set_xlim(-lim_cm, lim_cm)
                ax.set_ylim(*((-lim_cm, lim_cm) if j < 2 else (-lim_deg, lim_deg)))
                ax.tick_params(labelsize=6)
                if c == 0:
                    unit_b = "deg" if j == 2 else "cm"
                    ax.set_ylabel(f"{arm}\n{b_name} err ({unit_b})", fontsize=7)
                if r == 2 or (r == 0 and block == 0):
                    ax.set_xlabel(f"{a_name} err (cm)", fontsize=7)
            head = axes[rows * block, c]
            if c > 0 and summary is None:
                head.set_title(f"{title}\nno estimate yet", fontsize=8)
            elif summary is None:
                head.set_title(f"{arm}: prior", fontsize=8)
            else:
                head.set_title(f"{title}\n{summary['trans_err_cm']:.2f} cm, {summary['rot_err_deg']:+.2f}°", fontsize=8)
    touched = sum(s.get("contact", "tool") == "tool" for s in steps)
    fig.suptitle(f"MultiSCOPE trial: {record['tool']} + {record['probe']}, seed {record['seed']}, "
                 f"{record.get('offsets', 'random')} offsets, aim {record.get('aim', 'truth')}, "
                 f"noise {100 * record['noise']:.0f}%, losses {record['losses']}; "
                 f"{touched} of {len(steps)} pokes touched the tool\n"
                 f"black: truth, green: estimate; dots: the final particles, x: the estimate, dashed: its 90 % "
                 f"region (the truth is at the origin)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    path = Path(path)
    files.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
