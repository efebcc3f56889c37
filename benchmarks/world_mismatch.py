"""Each mismatch alone, and all together: the wrench under the honest protocol in worlds apart from the model.

Protocol: the wrench and the probe, true offsets drawn at random (from the prior, or from the world's own
distribution where its ``offsets`` source is on), every poke aimed from the estimate so far (``aim
estimate``), the tool's five named pokes, no ``--noise`` (the world's own sensor noise only), the default
estimator, seeds 1000-1009. Worlds: ``ideal``, ``realistic``, and ``realistic`` with every source but one
switched off (each source alone at its stated magnitude). Per world: mean / median / max of the final tool
and probe errors (cm, |deg|) and how often the truth lies in the final 90 % region.

Every trial's record is written as it finishes (``OUT/<world>/trials/``); a rerun resumes. Run with one
process, niced, and ``--report`` writes the table (Markdown) of what has finished::

    PYTHONPATH=src nice python benchmarks/world_mismatch.py --out results/world-mismatch
    PYTHONPATH=src python benchmarks/world_mismatch.py --out results/world-mismatch --report docs/results/world-mismatch/table.md
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.runner import run_trials
from multiscope.experiments.trial import TrialSpec
from multiscope.sim.world_spec import MISMATCHES, load_world

SEEDS = list(range(1000, 1010))
#: The order the worlds run in (the first ones first, so an interrupted run has the baselines).
ORDER = ("ideal", "realistic", "base_residual", "ft_bias", "joint_offsets", "friction", "mesh", "offsets",
         "ft_noise", "ft_drift", "ft_lowpass", "ft_quantisation", "encoder_noise", "grasp_compliance")


def world_files(out: Path) -> dict[str, str]:
    """world label -> a world name or a file under ``out/worlds`` (each source alone)."""
    folder = out / "worlds"
    folder.mkdir(parents=True, exist_ok=True)
    realistic = load_world("realistic")
    worlds = {"ideal": "ideal", "realistic": "realistic"}
    for source in MISMATCHES:
        spec = realistic.only(source)
        path = folder / f"only-{source}.yaml"
        data = spec.to_dict()
        data["name"] = f"only-{source}"
        text = yaml.safe_dump(data, sort_keys=False)
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
        worlds[source] = str(path)
    return worlds


def run(out: Path, seeds: list[int], only: list[str] | None) -> None:
    worlds = world_files(out)
    for label in ORDER:
        if only and label not in only:
            continue
        specs = [TrialSpec(tool="wrench", seed=s, random_offset=True, aim="estimate", world=worlds[label]) for s in seeds]
        configs = [EstimatorConfig(seed=s) for s in seeds]
        print(f"world {label}: {len(seeds)} trials", flush=True)
        run_trials(specs, out / label, configs, progress=False, context={"benchmark": "world_mismatch"},
                   on_record=lambda i, r, label=label: print(f"  {label} seed {r.get('seed')}: "
                                                             + (f"failed: {r['error']}" if r.get("failed") else
                                                                f"tool {r['final']['tool']['trans_err_cm']:.3f} cm"),
                                                             flush=True))


def _stats(values: list[float]) -> str:
    if not values:
        return "–"
    v = np.asarray(values, dtype=float)
    return f"{v.mean():.2f} / {np.median(v):.2f} / {v.max():.2f}"


def summary(out: Path) -> list[dict]:
    from multiscope.experiments.record import TrialRecord, load_trial_records

    rows = []
    for label in ORDER:
        folder = out / label / "trials"
        records = load_trial_records(folder) if folder.is_dir() else []  # each through the record's reader
        done = [r.to_dict() for r in records if isinstance(r, TrialRecord)]
        row = {"world": label, "trials": len(done), "failed": len(records) - len(done),
               "seeds": sorted(r["seed"] for r in done)}
        for arm in ("tool", "probe"):
            row[f"{arm}_cm"] = [r["final"][arm]["trans_err_cm"] for r in done]
            row[f"{arm}_deg"] = [abs(r["final"][arm]["rot_err_deg"]) for r in done]
            row[f"{arm}_in90"] = [bool(r["steps"][-1][arm].get("in_90")) for r in done if r["steps"][-1][arm].get("in_90") is not None]
        row["task"] = [bool(r["task_success"]) for r in done if r.get("task_success") is not None]
        rows.append(row)
    return rows


def report(out: Path) -> str:
    lines = ["| world | trials | tool cm (mean / median / max) | tool \\|deg\\| | probe cm | probe \\|deg\\| "
             "| truth in 90 % (tool, probe) | bolt task |",
             "|---|---|---|---|---|---|---|---|"]
    for row in summary(out):
        if not row["trials"] and not row["failed"]:
            lines.append(f"| {row['world']} | not run | | | | | | |")
            continue
        in90 = " , ".join(f"{100 * np.mean(row[f'{a}_in90']):.0f} %" if row[f"{a}_in90"] else "–" for a in ("tool", "probe"))
        task = f"{100 * np.mean(row['task']):.0f} %" if row["task"] else "–"
        failed = f" ({row['failed']} failed)" if row["failed"] else ""
        lines.append(f"| {row['world']} | {row['trials']}{failed} | {_stats(row['tool_cm'])} | {_stats(row['tool_deg'])} "
                     f"| {_stats(row['probe_cm'])} | {_stats(row['probe_deg'])} | {in90} | {task} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results/world-mismatch"))
    parser.add_argument("--seeds", default="1000-1009")
    parser.add_argument("--only", help="comma-separated world labels to run (default all, in order)")
    parser.add_argument("--report", type=Path, help="write the table of what has finished here and stop")
    args = parser.parse_args()
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(report(args.out))
        print(report(args.out))
        return
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    run(args.out, seeds, args.only.split(",") if args.only else None)


if __name__ == "__main__":
    main()
