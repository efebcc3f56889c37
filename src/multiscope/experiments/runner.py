"""Batches of trials that never lose finished work.

Each finished trial is written at once to ``OUT/trials/<key>.json`` (atomically:
a temporary file, then a rename), so an interrupted run keeps everything it
finished, and a rerun with the same arguments skips the trials already on disk.
``summarize_trials`` reads them back into mean ± stdev per object, beside the
paper's figures from ``data/paper_results.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Iterable

from multiscope import files
from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.evaluate import summarize
from multiscope.experiments.trial import TrialSpec, run_trial

PAPER_RESULTS = Path(__file__).with_name("data") / "paper_results.json"


def trial_key(spec: TrialSpec, config: EstimatorConfig) -> str:
    """A file-name-safe key naming what a trial depends on."""
    offset = "random" if spec.random_offset else ("zero" if spec.offset is None else "_".join(f"{v:g}" for v in spec.offset))
    actions = "all" if spec.use_actions is None else "-".join(str(a + 1) for a in spec.use_actions)
    return (f"{spec.tool}_{spec.probe}_seed{spec.seed}_off-{offset}_act-{spec.actions}-{actions}"
            f"_noise{spec.noise:g}_loss-{config.losses.letters().replace('+', '')}_init-{config.clp_init}")


def run_trials(specs: Iterable[TrialSpec], out_dir: str | Path, config_for: Callable[[TrialSpec], EstimatorConfig],
               *, progress: bool = True, keep_particles: bool = False) -> list[dict]:
    """Run (or resume) trials, writing each record as it finishes; returns all records in order."""
    from tqdm import tqdm

    out = Path(out_dir) / "trials"
    out.mkdir(parents=True, exist_ok=True)
    specs = list(specs)
    records = []
    bar = tqdm(specs, desc="trials", unit="trial", disable=not progress)
    for spec in bar:
        config = config_for(spec)
        path = out / f"{trial_key(spec, config)}.json"
        if path.is_file():
            try:
                records.append(json.loads(path.read_text()))
                continue
            except json.JSONDecodeError:
                pass  # a damaged record is rerun, not trusted
        record = run_trial(spec, config)
        if not keep_particles:
            for step in record["steps"]:
                for arm in ("tool", "probe"):
                    step[arm].pop("particles", None)
                step.pop("weights", None)
            record.pop("initial", None)
        files.write_json(path, record)
        records.append(record)
        f = record["final"]
        bar.set_postfix_str(f"tool {f['tool']['trans_err_cm']:.2f} cm, probe {f['probe']['trans_err_cm']:.2f} cm")
    return records


def summarize_trials(records: list[dict]) -> dict:
    """Per object and per action: translation (cm) and signed rotation (deg) statistics over trials."""
    if not records:
        return {}
    n_steps = min(len(r["steps"]) for r in records)
    out = {"trials": len(records), "seeds": [r["seed"] for r in records], "per_action": []}
    for i in range(n_steps):
        row = {}
        for arm in ("tool", "probe"):
            row[arm] = {"trans_cm": summarize([r["steps"][i][arm]["trans_err_cm"] for r in records]),
                        "rot_deg": summarize([r["steps"][i][arm]["rot_err_deg"] for r in records])}
        out["per_action"].append(row)
    out["final"] = out["per_action"][-1]
    out["runtime_s"] = summarize([r["runtime_s"] for r in records])
    return out


def paper_row(table: str, row: str) -> dict | None:
    """A row of the paper's tables (``table1_loss_ablation``, ``table2_action_ablation``, ``table3_tools``, ``noise``)."""
    data = json.loads(PAPER_RESULTS.read_text())
    return data.get(table, {}).get("rows", {}).get(row)


def format_comparison(summary: dict, paper: dict | None, title: str) -> str:
    """A small text table: ours (mean ± stdev over trials) beside the paper's."""
    f = summary["final"]

    def ours(arm, key):
        s = f[arm][key]
        return f"{s['mean']:+.2f} ± {s['std']:.2f}" if key == "rot_deg" else f"{s['mean']:.2f} ± {s['std']:.2f}"

    def theirs(key):
        if not paper or paper.get(key) is None:
            return "n/a"
        m, sd = paper[key]
        return f"{m:+.2f} ± {sd:.2f}" if "rot" in key else f"{m:.2f} ± {sd:.2f}"

    lines = [f"{title}  ({summary['trials']} trials, seeds {summary['seeds'][0]}..{summary['seeds'][-1]})",
             f"{'':<22}{'multiscope (this)':>20}{'paper':>18}"]
    for arm, label in (("tool", "tool"), ("probe", "probe")):
        lines.append(f"{label + ' trans (cm)':<22}{ours(arm, 'trans_cm'):>20}{theirs(arm + '_trans'):>18}")
        lines.append(f"{label + ' rot (deg)':<22}{ours(arm, 'rot_deg'):>20}{theirs(arm + '_rot'):>18}")
        lines.append(f"{label + ' |rot| (deg)':<22}{f[arm]['rot_deg']['mean_abs']:>20.2f}{'':>18}")
    return "\n".join(lines)
