"""What three pokes can give: every 3-poke subset of a tool's named set, and the best of them per seed.

    python benchmarks/three_pokes.py --tool wrench --trials 10 --out out/three_pokes [--noise N]

Each trial runs the named set with random true offsets over the whole prior and
pokes aimed from the estimate (the honest protocol); the estimator is given only
the three pokes of one subset (``--use-actions``), each aimed from the estimate
of the subset's pokes before it. Prints, per subset, the mean final translation
error (tool / probe, cm), then two references beside the full set's five pokes:

- the best subset on average: the best a fixed choice of three could do;
- per seed, the subset that ended closest to the truth (tool + probe error).
  That choice reads the truth and is for scoring only: no planner can make it,
  so it bounds what any chooser picking three of these pokes could reach.

Every finished trial is written to OUT/trials/ as it completes; rerunning the
same command resumes where it stopped.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.runner import run_trials
from multiscope.experiments.trial import TrialSpec
from multiscope.planning.targets import named_specs


def final_errors(record: dict) -> tuple[float, float]:
    """``(tool, probe)`` translation error (cm) of a trial record's last estimate."""
    last = [step for step in record["steps"] if step and step.get("tool")][-1]
    return last["tool"]["trans_err_cm"], last["probe"]["trans_err_cm"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tool", default="wrench", help="a built-in tool with a named set (default wrench)")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.0)
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    p.add_argument("--out", type=Path, default=Path("out/three_pokes"))
    args = p.parse_args()

    n_named = len(named_specs(args.tool))
    subsets = [None] + [list(s) for s in itertools.combinations(range(n_named), 3)]
    seeds = range(args.first_seed, args.first_seed + args.trials)
    specs = [TrialSpec(tool=args.tool, seed=s, random_offset=True, noise=args.noise, use_actions=sub)
             for sub in subsets for s in seeds]
    records = run_trials(specs, args.out, lambda spec: EstimatorConfig(seed=spec.seed), workers=args.workers)

    errors = {}  # subset name -> (trials, 2)
    for spec, record in zip(specs, records):
        name = "all" if spec.use_actions is None else "+".join(str(a + 1) for a in spec.use_actions)
        if record.get("failed"):
            raise SystemExit(f"three_pokes: trial {name} seed {spec.seed} failed: {record.get('error')}")
        errors.setdefault(name, []).append(final_errors(record))
    errors = {name: np.array(v) for name, v in errors.items()}
    print(f"{args.tool}, random offsets over the whole prior, aim estimate, noise {args.noise:.0%}, "
          f"seeds {seeds.start}..{seeds.stop - 1}: final translation error, tool / probe (cm)")
    threes = [name for name in errors if name != "all"]
    best = min(threes, key=lambda name: errors[name].sum(axis=1).mean())
    per_seed = np.array([min((errors[name][i] for name in threes), key=np.sum) for i in range(len(seeds))])
    rows = [(f"pokes {name}", errors[name].mean(axis=0)) for name in threes]
    rows += [(f"best fixed three ({best})", errors[best].mean(axis=0)),
             ("best three per seed (reads the truth)", per_seed.mean(axis=0)),
             (f"all {n_named} named pokes", errors["all"].mean(axis=0))]
    for label, (tool, probe) in rows:
        print(f"  {label:40s} {tool:5.2f} / {probe:5.2f}")


if __name__ == "__main__":
    main()
