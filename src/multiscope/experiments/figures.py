"""The reproductions' figures (PNG): a table's rows beside the paper's, Fig. 10's overlay, Fig. 11's study,
and task pictures of a few trials.

Every function takes what :mod:`multiscope.experiments.reproduce` summarised and writes
one file through :func:`multiscope.files.save_figure` (atomically).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multiscope import files

OURS, PAPER = "tab:blue", "0.6"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    files.save_figure(fig, path, dpi=110)
    _pyplot().close(fig)
    return Path(path)


def plot_table(summary: dict, title: str, path: Path) -> Path:
    """Grouped bars per row, ours against the paper's: both objects' translation and signed rotation errors
    (mean, stdev as error bars) and the task success."""
    plt = _pyplot()
    rows = summary["rows"]
    names = [r["row"] for r in rows]
    x = np.arange(len(rows))
    panels = (("tool_trans", "tool translation (cm)"), ("tool_rot", "tool rotation (deg)"),
              ("probe_trans", "probe translation (cm)"), ("probe_rot", "probe rotation (deg)"),
              ("task_success", "task success (%)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.6))
    for ax, (key, label) in zip(axes, panels):
        if key == "task_success":
            ours = [r["ours"]["task_success"]["percent"] if r["ours"]["task_success"] else np.nan for r in rows]
            paper = [r["paper"].get(key) if r["paper"] and r["paper"].get(key) is not None else np.nan for r in rows]
            ours_err = paper_err = None
            ax.set_ylim(0, 105)
        else:
            ours = [r["ours"][key]["mean"] if r["ours"][key]["mean"] is not None else np.nan for r in rows]
            ours_err = [r["ours"][key]["std"] or 0.0 for r in rows]
            paper = [r["paper"][key][0] if r["paper"] and r["paper"].get(key) else np.nan for r in rows]
            paper_err = [r["paper"][key][1] if r["paper"] and r["paper"].get(key) else 0.0 for r in rows]
        ax.bar(x - 0.2, ours, 0.4, yerr=ours_err, color=OURS, capsize=2, label="multiscope")
        ax.bar(x + 0.2, paper, 0.4, yerr=paper_err, color=PAPER, capsize=2, label="paper")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xticks(x, names, rotation=60, fontsize=7)
        ax.set_title(label, fontsize=9)
        ax.tick_params(axis="y", labelsize=7)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return _save(fig, path)


PLANES = (("x", "z", 0, 1), ("x", "θ", 0, 2), ("z", "θ", 1, 2))
PLANE_COLOURS = ("tab:red", "tab:green", "tab:blue")


def _errors(poses, truth) -> np.ndarray:
    err = np.asarray(poses, dtype=float).reshape(-1, 3) - np.asarray(truth, dtype=float)
    err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.column_stack([100 * err[:, 0], 100 * err[:, 1], np.rad2deg(err[:, 2])])


def plot_fig10(records: list[dict], title: str, path: Path) -> Path:
    """Fig. 10: for each object, the error of every trial's particles (dots) and estimate (cross) in the X-Z,
    X-theta and Z-theta planes (cm, deg), at initialisation (grey) and after each action."""
    plt = _pyplot()
    done = [r for r in records if not r.get("failed")]
    n_steps = min((len(r["steps"]) for r in done), default=0)
    cols = 1 + n_steps
    fig, axes = plt.subplots(6, cols, figsize=(2.2 * cols + 0.6, 13), squeeze=False)
    for block, arm in enumerate(("tool", "probe")):
        lim = np.array([2.0, 2.0, 15.0]) if arm == "tool" else np.array([1.0, 1.0, 10.0])
        for c in range(cols):
            for r in range(3):
                ax = axes[3 * block + r, c]
                a_name, b_name, i, j = PLANES[r]
                for record in done:
                    truth = record["truth"][arm]
                    if c == 0:
                        particles, estimate = record.get("initial", {}).get(arm, []), None
                    else:
                        step = record["steps"][c - 1][arm]
                        particles, estimate = step.get("particles", []), step["estimate"]
                    if len(particles):
                        e = _errors(particles, truth)
                        ax.scatter(e[:, i], e[:, j], s=2, c="0.55" if c == 0 else PLANE_COLOURS[r], alpha=0.3,
                                   linewidths=0)
                    if estimate is not None:
                        e = _errors(estimate, truth)[0]
                        ax.plot(e[i], e[j], "kx", ms=4, mew=1)
                ax.axhline(0, color="k", lw=0.4)
                ax.axvline(0, color="k", lw=0.4)
                scale = 1.6 if c == 0 else 1.2
                ax.set_xlim(-scale * lim[i], scale * lim[i])
                ax.set_ylim(-scale * lim[j], scale * lim[j])
                ax.tick_params(labelsize=6)
                if c == 0:
                    ax.set_ylabel(f"{arm}\n{b_name} err ({'deg' if j == 2 else 'cm'})", fontsize=7)
                if r == 2:
                    ax.set_xlabel(f"{a_name} err (cm)", fontsize=7)
            head = "prior" if c == 0 else f"after {c}: {done[0]['steps'][c - 1]['name']}" if done else ""
            axes[3 * block, c].set_title(f"{arm} {head}", fontsize=8)
    fig.suptitle(f"{title}: {len(done)} trials overlaid; dots the final particles, x the estimates", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, path)


def plot_fig11(summary: dict, title: str, path: Path) -> Path:
    """Fig. 11: final position error, wrench error and steps to converge against the number of CLPs, for
    segmentation and random initialisation (mean over seeds, stdev as error bars)."""
    plt = _pyplot()
    settings = summary["settings"]
    panels = (("position_error_mm", "position error (mm)"), ("wrench_error", "wrench error (whitened)"),
              ("steps_to_converge", "steps to converge"))
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, (key, label) in zip(axes, panels):
        for init, colour, name in (("faces", "tab:red", "tool segmentation"), ("random", "tab:blue", "random")):
            rows = [s for s in settings if s["init"] == init]
            if not rows:
                continue
            mean = np.array([s[key]["mean"] for s in rows])
            std = np.array([s[key]["std"] for s in rows])
            # On a log axis a bar below zero cannot be drawn: its lower end stops at a tenth of the mean.
            lower = np.minimum(std, 0.9 * mean) if key != "steps_to_converge" else std
            ax.errorbar([s["n_clp"] for s in rows], mean, yerr=[lower, std], color=colour, marker="o", capsize=3,
                        label=name)
        counts = sorted({s["n_clp"] for s in settings})
        ax.set_xscale("log")
        ax.set_xticks(counts, [str(c) for c in counts], fontsize=7)
        ax.minorticks_off()
        if key != "steps_to_converge":
            ax.set_yscale("log")
        ax.set_xlabel("number of CLPs")
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{title}, {summary['seeds']} seeds", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    return _save(fig, path)


#: The rows whose trials get task pictures, per experiment (like the paper's Fig. 9, which shows Table II's action 1).
EXAMPLE_ROWS = {"table1": ("full",), "table2": ("action1", "full"), "table3": ("wrench",), "noise": ("0%", "8%"),
                "fig10": ("full",)}


def task_examples(result, folder: Path, per_row: int = 1) -> list[Path]:
    """Task pictures for the first success and the first failure of each example row's wrench trials."""
    from multiscope.models import load_model
    from multiscope.task import bolt_target, jaw_of, run_task
    from multiscope.task.picture import plot_task

    rows = EXAMPLE_ROWS.get(result.experiment.name, ())
    written = []
    model = None
    for name in rows:
        records = [r for r in result.records.get(name, []) if not r.get("failed") and r.get("task") is not None]
        for wanted in (True, False):
            for r in [r for r in records if r["task_success"] is wanted][:per_row]:
                model = model or load_model("wrench")
                outcome = run_task(model, np.asarray(r["final"]["tool"]["estimate"]), np.asarray(r["truth"]["tool"]),
                                   bolt_target(), jaw_of(model))
                path = folder / f"{name.replace('%', 'pct')}-seed{r['seed']}-{'success' if wanted else 'failure'}.png"
                written.append(plot_task(outcome, model, path, title=f"row {name}, seed {r['seed']}"))
    return written
