"""A reproduction's files: REPORT.md (ours beside the paper's, cell by cell), summary.json, trials.json/.csv.

In every table cell our figure (mean ± stdev over the trials) comes first and the
paper's second, ``ours / paper``. Ours is in bold where it is better: a smaller
mean translation error, a smaller root-mean-square rotation error
``sqrt(mean² + stdev²)`` (the signed mean alone rewards errors that cancel), a
higher task success.
"""

from __future__ import annotations

import csv
import datetime
import io
import subprocess
from pathlib import Path

import numpy as np

from multiscope import files


def git_commit() -> str:
    """The checkout's commit the package runs from (``-dirty`` with uncommitted changes to the package's
    own source), or why not known.

    Only the package's files count: a reproduction writes into ``docs/results/`` of the same
    checkout, and those changes are its output, not the code that made it.
    """
    here = Path(__file__).resolve().parent
    package = here.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return "unknown (not run from a git checkout)"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", str(package)],
                               cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def _pm(stats: dict | None, signed: bool = False) -> str:
    if not stats or stats.get("mean") is None:
        return "—"
    return f"{stats['mean']:+.2f} ± {stats['std']:.2f}" if signed else f"{stats['mean']:.2f} ± {stats['std']:.2f}"


def _paper_pm(value, signed: bool = False) -> str:
    if value is None:
        return "—"
    m, sd = value
    return f"{m:+.2f} ± {sd:.2f}" if signed else f"{m:.2f} ± {sd:.2f}"


def _better(ours: dict | None, paper, kind: str) -> bool | None:
    """Whether ours beats the paper's cell (None when either is missing)."""
    if paper is None or ours is None:
        return None
    if kind == "task":
        return ours["percent"] > paper
    if ours.get("mean") is None:
        return None
    if kind == "trans":
        return ours["mean"] < paper[0]
    return np.hypot(ours["mean"], ours["std"]) < np.hypot(*paper)


def _cell(ours_text: str, paper_text: str, better: bool | None) -> str:
    return f"{'**' + ours_text + '**' if better else ours_text} / {paper_text}"


def table_rows(summary: dict) -> tuple[list[str], int, int]:
    """The markdown table of a table experiment, and how many cells ours is better in, of how many compared."""
    header = ("| row | tool trans (cm) | tool rot (deg) | probe trans (cm) | probe rot (deg) | task success | "
              "trials (failed) / paper |")
    lines = [header, "|" + "---|" * 7]
    wins = cells = 0
    for row in summary["rows"]:
        ours, paper = row["ours"], row["paper"] or {}
        parts = [f"`{row['row']}`" + (" (pooled)" if row.get("pooled") else "")]
        for arm in ("tool", "probe"):
            for kind in ("trans", "rot"):
                key = f"{arm}_{kind}"
                better = _better(ours[key], paper.get(key), kind)
                wins, cells = wins + bool(better), cells + (better is not None)
                parts.append(_cell(_pm(ours[key], kind == "rot"), _paper_pm(paper.get(key), kind == "rot"), better))
        task, paper_task = ours["task_success"], paper.get("task_success")
        task_text = f"{task['percent']:.0f} % ({task['successes']}/{task['n']})" if task else "n/a (no task)"
        better = _better(task, paper_task, "task")
        wins, cells = wins + bool(better), cells + (better is not None)
        parts.append(_cell(task_text, "—" if paper_task is None else f"{paper_task:.0f} %", better))
        parts.append(f"{ours['trials']} ({ours['failed']}) / {row['paper_trials'] if row['paper_trials'] else '—'}")
        lines.append("| " + " | ".join(parts) + " |")
    return lines, wins, cells


def _q(stats: dict) -> str:
    return "—" if stats["median"] is None else f"{stats['median']:.2f} / {stats['p95']:.2f} / {stats['max']:.2f}"


def tail_lines(summary: dict) -> list[str]:
    """The tail of each row: median / p95 / max of both objects' final errors, the trials off, the confidently wrong."""
    from multiscope.experiments.evaluate import OFF_CM, OFF_DEG, TASK_TOLERANCE_DEG, TASK_TOLERANCE_M

    lines = [f"The tail (ours): median / p95 / max of the final error over the trials; *off*: trials ending beyond "
             f"{OFF_CM:g} cm or {OFF_DEG:g}° for either object; *confidently wrong*: off while the truth lies outside "
             "the 90 % region reported at the last poke (their seeds in `summary.json`); *warned*: of the trials "
             "whose task failed (and of those where it succeeded), how many ended with `more_pokes_needed` yes for "
             f"the task's tolerance ({1000 * TASK_TOLERANCE_M:g} mm, {TASK_TOLERANCE_DEG:g}° on the tool: the tool's "
             "90 % region beyond it, or the pokes failing the fit test).", "",
             "| row | tool cm | tool deg (abs) | probe cm | probe deg (abs) | off | confidently wrong | warned: failed, succeeded |",
             "|---|---|---|---|---|---|---|---|"]
    for row in summary["rows"]:
        tail = row["ours"].get("tail")
        if not tail:
            continue
        warned = tail.get("warned")
        told = (f"{warned['failed_warned']}/{warned['failed']}, {warned['succeeded_warned']}/{warned['succeeded']}"
                if warned else "—")
        lines.append(f"| `{row['row']}` | {_q(tail['tool']['trans_cm'])} | {_q(tail['tool']['rot_deg'])} | "
                     f"{_q(tail['probe']['trans_cm'])} | {_q(tail['probe']['rot_deg'])} | "
                     f"{tail['off']}/{tail['trials']} | {tail['confidently_wrong']['count']} | {told} |")
    return lines


def _fig10_lines(summary: dict) -> list[str]:
    lines = ["Mean error after each action, over the trials (ours; the paper shows these only as the figure):", "",
             "| after | tool trans (cm) | tool rot (deg) | probe trans (cm) | probe rot (deg) |", "|---|---|---|---|---|"]
    for row in summary.get("per_action", []):
        lines.append(f"| {row['action']} `{row['name']}` | {_pm(row['tool_trans'])} | {_pm(row['tool_rot'], True)} | "
                     f"{_pm(row['probe_trans'])} | {_pm(row['probe_rot'], True)} |")
    return lines


def _fig11_lines(summary: dict) -> list[str]:
    from multiscope.experiments.clp_init import CONVERGED_MM, STEPS

    lines = [f"CPFGrasp at the true pose for {STEPS} steps, over {summary['seeds']} seeds (mean ± stdev); converged: "
             f"the contact estimate stays within {CONVERGED_MM:g} mm of the truth from that step on (a run that never "
             f"does counts {STEPS} steps). The paper gives this figure without numbers: with segmentation, fewer CLPs "
             "converge to the true contact precisely.", "",
             "| initialisation | CLPs | position error (mm) | wrench error (whitened) | steps to converge | converged |",
             "|---|---|---|---|---|---|"]
    for row in summary["settings"]:
        what = f"segmentation, {row['param']} per face" if row["init"] == "faces" else "random"
        lines.append(f"| {what} | {row['n_clp']} | {_pm(row['position_error_mm'])} | {_pm(row['wrench_error'])} | "
                     f"{_pm(row['steps_to_converge'])} | {100 * row['converged']:.0f} % |")
    for skip in summary.get("skipped", []):
        lines.append(f"\nSeed {skip['seed']} skipped: {skip['why']}.")
    return lines


def report_text(result, figures: list[str], examples: list[str]) -> str:
    """REPORT.md for a :class:`~multiscope.experiments.reproduce.Reproduction`."""
    from multiscope import __version__

    exp, proto, summary = result.experiment, result.protocol, result.summary
    seeds = result.seeds
    seed_text = f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    lines = [f"# {exp.title} — protocol `{proto.name}`", "",
             f"- **Protocol** `{proto.name}`: {proto.text}.",
             *([f"- **World** `{result.world}`: the simulated robot differs from the estimator's model as that "
                "world file says (each trial's draws are in its record's `world`)."]
               if getattr(result, "world", "ideal") != "ideal" else []),
             (f"- **Trials**: {len(seeds)} per row, seeds {seed_text} (the same seeds in every row); "
              if exp.kind != "fig11" else f"- **Seeds**: {len(seeds)}, {seed_text} (every setting on each); ")
             + f"the paper's count: {exp.default_trials} ({exp.trials_source}).",
             f"- **Command**: `{result.command or '(from Python)'}`",
             f"- **multiscope** {__version__}, commit `{git_commit()}`, run on {result.executor}, "
             f"{datetime.date.today().isoformat()}.",
             f"- **Estimator configuration**: {result.config_source} (the full configuration is in every trial's "
             "record and in `summary.json`)."]
    if exp.kind in ("table", "fig10"):
        table, wins, cells = table_rows(summary)
        lines += ["", "Each cell: **ours** / the paper's, mean ± stdev over the trials (translation in cm, signed "
                  "rotation in degrees, the final estimate against the truth). Ours is in bold where it is better "
                  "(smaller mean translation, smaller root-mean-square rotation, higher task success). Task: the "
                  "wrench's jaw planned onto a square bolt head (1.9 mm clearance a side) from the final estimate, "
                  "executed with the true pose (`multiscope task`); tools without a task have none.", "", *table, "",
                  f"Ours is better in {wins} of the {cells} cells that both have.", "", *tail_lines(summary)]
        if exp.kind == "fig10":
            lines += ["", *_fig10_lines(summary)]
        failed = [(row, r) for row, records in result.records.items() for r in records if r.get("failed")]
    else:
        lines += ["", *_fig11_lines(summary)]
        failed = [("seed", r) for r in result.records["seeds"] if r.get("failed")]
    for name in figures:
        lines += ["", f"![{name}]({name})"]
    if examples:
        lines += ["", "The task with the final estimate, some trials (like the paper's Fig. 9): the estimated wrench "
                  "green where the task succeeded, red where it failed, the true one grey.", ""]
        lines += [f"![{name}]({name})" for name in examples]
    if failed:
        lines += ["", "## Failed trials", ""] + [f"- `{row}` seed {r.get('seed')}: {r['error']}" for row, r in failed]
    lines += ["", "Files: `summary.json` (the numbers above), `trials.json` and `trials.csv` (every trial), "
              "`trials/` (one record per trial: rerunning the same command resumes from them).", ""]
    return "\n".join(lines)


CSV_FIELDS = ("row", "seed", "tool", "probe", "noise", "aim", "offsets", "losses", "use_actions", "failed", "error",
              "tool_trans_cm", "tool_rot_deg", "probe_trans_cm", "probe_rot_deg", "task_success", "contact_rate",
              "runtime_s")


def trials_csv(result) -> str:
    """One line per trial (table experiments) or per seed and setting (fig11)."""
    buffer = io.StringIO()
    if result.experiment.kind == "fig11":
        fields = ("seed", "init", "param", "n_clp", "final_position_error_mm", "final_wrench_error",
                  "steps_to_converge", "failed", "error")
        writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
        writer.writeheader()
        for record in result.records["seeds"]:
            if record.get("failed") or not record.get("runs"):
                writer.writerow({"seed": record.get("seed"), "failed": bool(record.get("failed")),
                                 "error": record.get("error", record.get("skipped", ""))})
            for run in record.get("runs", []):
                writer.writerow({"seed": record["seed"], "init": run["init"], "param": run["param"],
                                 "n_clp": run["n_clp"], "final_position_error_mm": run["position_error_mm"][-1],
                                 "final_wrench_error": run["wrench_error"][-1],
                                 "steps_to_converge": run["steps_to_converge"], "failed": False, "error": ""})
        return buffer.getvalue()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    rows = {row.name: row for row in result.rows}
    for name, records in result.records.items():
        for r in records:
            row = rows[name]
            line = {"row": name, "seed": r.get("seed"), "tool": r.get("tool", row.tool), "probe": r.get("probe", ""),
                    "noise": row.noise, "aim": r.get("aim", result.protocol.aim),
                    "offsets": "random" if result.protocol.random_offset else "zero", "losses": row.losses,
                    "use_actions": "" if row.use_actions is None else "+".join(str(a + 1) for a in row.use_actions),
                    "failed": bool(r.get("failed")), "error": r.get("error", "")}
            if not r.get("failed"):
                f = r["final"]
                line.update(tool_trans_cm=f["tool"]["trans_err_cm"], tool_rot_deg=f["tool"]["rot_err_deg"],
                            probe_trans_cm=f["probe"]["trans_err_cm"], probe_rot_deg=f["probe"]["rot_err_deg"],
                            task_success="" if r.get("task_success") is None else r["task_success"],
                            contact_rate=r["contact_rate"], runtime_s=r["runtime_s"])
            writer.writerow(line)
    return buffer.getvalue()


def write_outputs(result) -> list[Path]:
    """Write everything of a reproduction into ``result.out``; returns the paths written."""
    from multiscope.experiments import figures as fig
    from multiscope.experiments.reproduce import REPRODUCE_FORMAT, REPRODUCE_VERSION

    out = result.out
    written = []
    exp = result.experiment
    figures: list[str] = []
    if exp.kind == "table":
        written.append(fig.plot_table(result.summary, exp.title, out / f"{exp.name}.png"))
    elif exp.kind == "fig10":
        written.append(fig.plot_fig10(result.records[result.rows[0].name], exp.title, out / "fig10.png"))
    else:
        written.append(fig.plot_fig11(result.summary, exp.title, out / "fig11.png"))
    figures = [p.name for p in written]
    examples = [p.relative_to(out).as_posix() for p in fig.task_examples(result, out / "task-examples")]
    written += [out / e for e in examples]
    summary = {"format": REPRODUCE_FORMAT, "version": REPRODUCE_VERSION, "experiment": exp.name,
               "protocol": result.protocol.name, "seeds": result.seeds, "rows": [r.name for r in result.rows],
               "command": result.command, "commit": git_commit(), "config": result.config.to_dict(),
               "config_source": result.config_source, "world": getattr(result, "world", "ideal"), **result.summary}
    written.append(files.write_json(out / "summary.json", summary))
    everything = result.records["seeds"] if exp.kind == "fig11" else \
        [{"row": name, **r} for name, records in result.records.items() for r in records]
    written.append(files.write_json(out / "trials.json", everything))
    written.append(files.write_text(out / "trials.csv", trials_csv(result)))
    written.append(files.write_text(out / "REPORT.md", report_text(result, figures, examples)))
    return written
