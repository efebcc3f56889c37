"""Batches of trials that never lose finished work.

Each finished trial is written at once to ``OUT/trials/<key>.json`` (atomically:
a temporary file, then a rename), so an interrupted run keeps everything it
finished, and a rerun with the same arguments skips the trials already on disk.
``summarize_trials`` reads them back into mean ± stdev per object, beside the
paper's figures from ``data/paper_results.json``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from multiscope import files
from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.evaluate import summarize
from multiscope.experiments.trial import TrialSpec, run_trial

PAPER_RESULTS = Path(__file__).with_name("data") / "paper_results.json"


def trial_key(spec: TrialSpec, config: EstimatorConfig) -> str:
    """A file-name-safe key naming what a trial depends on.

    Readable parts (tool, seed, offsets, actions, aim, noise, losses) and a digest of
    the whole estimator configuration, the trial's spec and the package version, so a
    rerun with any other setting never picks up these records.
    """
    from multiscope import __version__

    offset = "random" if spec.random_offset else ("zero" if spec.offset is None else "_".join(f"{v:g}" for v in spec.offset))
    actions = "all" if spec.use_actions is None else "-".join(str(a + 1) for a in spec.use_actions)
    payload = json.dumps({"config": config.to_dict(), "spec": dataclasses.asdict(spec), "version": __version__},
                         sort_keys=True, default=str)
    digest = hashlib.sha256(payload.encode()).hexdigest()[:10]
    return (f"{Path(spec.tool).stem}_{Path(spec.probe).stem}_seed{spec.seed}_off-{offset}_act-{spec.actions}-{actions}"
            f"_aim-{spec.aim}_noise{spec.noise:g}_loss-{config.losses.letters().replace('+', '')}_{digest}")


def _run_one(spec: TrialSpec, config: EstimatorConfig, keep_particles: bool) -> dict:
    """One trial's record; a trial that raises is recorded as failed, with its error, so a sweep goes on."""
    try:
        record = run_trial(spec, config)
    except Exception as exc:  # noqa: BLE001 - any failure of one trial is that trial's record
        return {"format": "multiscope.trial", "failed": True, "error": f"{type(exc).__name__}: {exc}",
                "tool": spec.tool, "seed": spec.seed, "aim": spec.aim, "config": config.to_dict()}
    if not keep_particles:
        for step in record["steps"]:
            for arm in ("tool", "probe"):
                step[arm].pop("particles", None)
            step.pop("weights", None)
        record.pop("initial", None)
    return record


def run_trials(specs: Iterable[TrialSpec], out_dir: str | Path, config_for: Callable[[TrialSpec], EstimatorConfig],
               *, progress: bool = True, keep_particles: bool = False, workers: int = 1) -> list[dict]:
    """Run (or resume) trials, writing each record as it finishes; returns all records in the specs' order.

    ``workers`` > 1 runs them in that many local processes (each trial is seeded by its
    spec, so the records are the same as in one process).
    """
    from tqdm import tqdm

    out = Path(out_dir) / "trials"
    out.mkdir(parents=True, exist_ok=True)
    specs = list(specs)
    configs = [config_for(spec) for spec in specs]
    paths = [out / f"{trial_key(spec, config)}.json" for spec, config in zip(specs, configs)]
    records: list[dict | None] = [None] * len(specs)
    todo = []
    for i, path in enumerate(paths):
        if path.is_file():
            try:
                records[i] = json.loads(path.read_text())
                continue
            except json.JSONDecodeError:
                pass  # a damaged record is rerun, not trusted
        todo.append(i)
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="trials", unit="trial", disable=not progress)

    def finish(i: int, record: dict) -> None:
        files.write_json(paths[i], record)
        records[i] = record
        bar.update(1)
        if record.get("failed"):
            bar.write(f"trial seed {record['seed']} failed: {record['error']}")
            return
        f = record["final"]
        bar.set_postfix_str(f"tool {f['tool']['trans_err_cm']:.2f} cm, probe {f['probe']['trans_err_cm']:.2f} cm")

    if workers <= 1:
        for i in todo:
            finish(i, _run_one(specs[i], configs[i], keep_particles))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_run_one, specs[i], configs[i], keep_particles): i for i in todo}
            for future in as_completed(futures):
                finish(futures[future], future.result())
    bar.close()
    return records


def summarize_trials(records: list[dict]) -> dict:
    """Per object and per action: translation (cm) and signed rotation (deg) statistics over trials."""
    failed = [r for r in records if r.get("failed")]
    records = [r for r in records if not r.get("failed")]
    if not records:
        return {"trials": 0, "failed": len(failed)}
    n_steps = min(len(r["steps"]) for r in records)
    out = {"trials": len(records), "seeds": [r["seed"] for r in records], "per_action": []}
    for i in range(n_steps):
        row = {}
        for arm in ("tool", "probe"):
            # A trial whose first pokes touched nothing has no estimate yet there.
            row[arm] = {"trans_cm": summarize([r["steps"][i][arm]["trans_err_cm"] for r in records
                                               if r["steps"][i][arm]["trans_err_cm"] is not None]),
                        "rot_deg": summarize([r["steps"][i][arm]["rot_err_deg"] for r in records
                                              if r["steps"][i][arm]["rot_err_deg"] is not None])}
        row["contact_rate"] = sum(r["steps"][i].get("contact", "tool") == "tool" for r in records) / len(records)
        out["per_action"].append(row)
    out["final"] = {arm: {"trans_cm": summarize([r["final"][arm]["trans_err_cm"] for r in records]),
                          "rot_deg": summarize([r["final"][arm]["rot_err_deg"] for r in records])} for arm in ("tool", "probe")}
    contacts = [s.get("contact", "tool") for r in records for s in r["steps"]]
    out["contact_rate"] = contacts.count("tool") / len(contacts)
    out["contacts"] = {kind: contacts.count(kind) for kind in ("tool", "other", "none")}
    out["runtime_s"] = summarize([r["runtime_s"] for r in records])
    # Calibration: how often the truth lies inside the reported 90 % region, over every step.
    out["coverage_90"] = {}
    for arm in ("tool", "probe"):
        flags = [s[arm]["in_90"] for r in records for s in r["steps"] if s[arm].get("in_90") is not None]
        nees = [s[arm]["nees"] for r in records for s in r["steps"] if s[arm].get("nees") is not None]
        out["coverage_90"][arm] = {"fraction": float(np.mean(flags)) if flags else None, "steps": len(flags),
                                   "median_nees": float(np.median(nees)) if nees else None}
    # Error / Cramer-Rao bound: the final translation error over the bound on its RMS, per trial.
    out["error_over_bound"] = {arm: summarize([r["final"][arm]["trans_err_cm"] / r["bound"][arm]["trans_cm"]
                                               for r in records if r.get("bound")]) for arm in ("tool", "probe")}
    out["aims"] = sorted({r.get("aim", "truth") for r in records})
    out["failed"] = [{"seed": r["seed"], "error": r["error"]} for r in failed]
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
