"""Accuracy over many seeds with random true offsets, beside the paper's figures.

    python benchmarks/accuracy.py --tool wrench --trials 10 --out out/accuracy [--aim estimate|nominal|truth]
    python benchmarks/accuracy.py --actions 10 --until 0.19cm,1deg --noise 0.05 --first-seed 3000 --trials 50

Every finished trial is written to OUT/trials/ as it completes; rerunning the
same command resumes where it stopped. Prints mean ± stdev of the final errors
(translation cm, signed rotation deg, and mean |rotation|), the mean error after
each action, and the paper's row for the same tool (Table III).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from multiscope import files
from multiscope.estimator.config import EstimatorConfig, Losses, load_config
from multiscope.estimator.credible import Tolerance
from multiscope.experiments.runner import format_comparison, paper_row, run_trials, summarize_trials
from multiscope.experiments.trial import TrialSpec

TOOL_ROWS = {"wrench": "wrench", "hex_key": "hex_key", "pawl": "pawl", "gear": "gear"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tool", default="wrench")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.0)
    p.add_argument("--losses", default="full")
    p.add_argument("--zero-offset", action="store_true", help="the paper's set-up (true offset 0) instead of random")
    p.add_argument("--aim", choices=("estimate", "nominal", "truth"), default="estimate",
                   help="how pokes are aimed (default estimate, what a robot does; truth is the oracle)")
    p.add_argument("--actions", default="named", help="'named' or a number of pokes chosen for the mesh")
    p.add_argument("--choice", choices=("robust", "information", "random"), default="robust",
                   help="with --actions N: pick each poke robust-and-new (default), by expected information gain "
                        "(--active), or at random among those the belief predicts to touch")
    p.add_argument("--until", help="stop each trial's poking once both 90 %% regions fit this tolerance and the pokes "
                                   "pass the fit test, e.g. 0.19cm,1deg (with --actions N: at most N pokes)")
    p.add_argument("--world", default="ideal", help="the simulated world: ideal (default), realistic or a world file")
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    p.add_argument("--config", type=Path, help="estimator configuration overriding the defaults (YAML or JSON)")
    p.add_argument("--out", type=Path, default=Path("out/accuracy"))
    args = p.parse_args()

    actions = args.actions if args.actions == "named" else int(args.actions)
    until = Tolerance.parse(args.until, "--until") if args.until else None
    specs = [TrialSpec(tool=args.tool, seed=s, random_offset=not args.zero_offset, noise=args.noise, aim=args.aim,
                       actions=actions, choice=args.choice, until=until, world=args.world)
             for s in range(args.first_seed, args.first_seed + args.trials)]
    losses = Losses.from_letters(args.losses)
    base = load_config(args.config) if args.config else EstimatorConfig()

    def config_for(spec: TrialSpec) -> EstimatorConfig:
        return dataclasses.replace(base, seed=spec.seed, losses=losses)

    records = run_trials(specs, args.out, config_for, workers=args.workers)
    summary = summarize_trials(records)
    files.write_json(args.out / "summary.json", summary)
    paper = None
    if args.losses == "full" and args.noise == 0:
        paper = paper_row("table3_tools", TOOL_ROWS.get(args.tool, ""))
    elif args.losses == "full" and args.tool == "wrench":
        paper = paper_row("noise", f"{100 * args.noise:g}%")  # the paper's 5% and 8% rows
    offsets = "zero offsets (the paper's set-up)" if args.zero_offset else "random offsets over the whole prior"
    print()
    print(format_comparison(summary, paper, f"{args.tool}, {offsets}, aim {args.aim}, noise {100 * args.noise:g}%, "
                                            f"losses {args.losses}"))
    print(f"contact rate: {100 * summary['contact_rate']:.0f}% of pokes touched the tool {summary['contacts']}")
    ratio = summary["error_over_bound"]
    if ratio["tool"]["n"]:
        print(f"final translation error / its Cramer-Rao bound, mean over trials: tool {ratio['tool']['mean']:.2f}, "
              f"probe {ratio['probe']['mean']:.2f}")
    search = summary.get("search")
    if search:
        print(f"global search (scoring only): {search['misses']} of {search['n']} trials miss the tool by more than "
              f"{search['miss_cm']:g} cm; in {search['misses_truth_preferred']} of them the pokes fit the true poses "
              f"better than the estimate (both refined, whitened cost lower by more than 1): the search missed a "
              f"better answer, the likelihood did not choose a wrong one")
    cover = summary["coverage_90"]
    print(f"truth inside the reported 90 % region: tool {100 * cover['tool']['fraction']:.0f}%, probe "
          f"{100 * cover['probe']['fraction']:.0f}% of {cover['tool']['steps']} steps "
          f"(median NEES {cover['tool']['median_nees']:.1f} / {cover['probe']['median_nees']:.1f}; 2.4 when calibrated)")
    if summary["task_success"]:
        print(f"bolt task (1.9 mm a side) with the final estimate: {100 * summary['task_success']['fraction']:.0f}% of "
              f"{summary['task_success']['n']} trials")
    for failure in summary["failed"]:
        print(f"FAILED trial seed {failure['seed']}: {failure['error']}")
    print("\nmean error after each poke (tool cm / mean |deg| | probe cm / mean |deg|, contact rate):")
    for i, row in enumerate(summary["per_action"]):
        t, q = row["tool"], row["probe"]
        print(f"  poke {i + 1}: {t['trans_cm']['mean']:.2f} / {t['rot_deg']['mean_abs']:.2f} | "
              f"{q['trans_cm']['mean']:.2f} / {q['rot_deg']['mean_abs']:.2f}   ({100 * row['contact_rate']:.0f}%)")
    tail = summary["tail"]
    print("\ntail (median / p95 / max): " + "; ".join(
        f"{arm} {tail[arm]['trans_cm']['median']:.2f} / {tail[arm]['trans_cm']['p95']:.2f} / "
        f"{tail[arm]['trans_cm']['max']:.2f} cm, {tail[arm]['rot_deg']['median']:.2f} / {tail[arm]['rot_deg']['p95']:.2f}"
        f" / {tail[arm]['rot_deg']['max']:.2f} deg" for arm in ("tool", "probe")))
    print(f"off (beyond 0.5 cm or 3 deg): {tail['off']} of {tail['trials']}; confidently wrong: "
          f"{tail['confidently_wrong']['count']} {tail['confidently_wrong']['seeds']}")
    warned = tail.get("warned")
    if warned:
        print(f"more_pokes_needed for the task's tolerance at the last poke: {warned['failed_warned']} of "
              f"{warned['failed']} failed tasks, {warned['succeeded_warned']} of {warned['succeeded']} succeeded ones")
    pokes = [len(r["steps"]) for r in records if not r.get("failed")]
    if pokes:
        print(f"pokes per trial: mean {sum(pokes) / len(pokes):.2f}, max {max(pokes)}")
    print(f"runtime per trial: {summary['runtime_s']['mean']:.1f} ± {summary['runtime_s']['std']:.1f} s")
    print(f"records: {args.out / 'trials'}")


if __name__ == "__main__":
    main()
