"""Accuracy over many seeds with random true offsets, beside the paper's figures.

    python benchmarks/accuracy.py --tool wrench --trials 10 --out out/accuracy

Every finished trial is written to OUT/trials/ as it completes; rerunning the
same command resumes where it stopped. Prints mean ± stdev of the final errors
(translation cm, signed rotation deg, and mean |rotation|), the mean error after
each action, and the paper's row for the same tool (Table III).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from multiscope import files
from multiscope.estimator.config import EstimatorConfig, Losses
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
    p.add_argument("--out", type=Path, default=Path("out/accuracy"))
    args = p.parse_args()

    specs = [TrialSpec(tool=args.tool, seed=s, random_offset=not args.zero_offset, noise=args.noise)
             for s in range(args.first_seed, args.first_seed + args.trials)]
    losses = Losses.from_letters(args.losses)
    records = run_trials(specs, args.out, lambda spec: EstimatorConfig(seed=spec.seed, losses=losses))
    summary = summarize_trials(records)
    files.write_json(args.out / "summary.json", summary)
    paper = None
    if args.losses == "full" and args.noise == 0:
        paper = paper_row("table3_tools", TOOL_ROWS.get(args.tool, ""))
    elif args.losses == "full" and args.tool == "wrench":
        paper = paper_row("noise", f"{100 * args.noise:g}%")  # the paper's 5% and 8% rows
    offsets = "zero offsets (the paper's set-up)" if args.zero_offset else "random offsets over the whole prior"
    print()
    print(format_comparison(summary, paper, f"{args.tool}, {offsets}, noise {100 * args.noise:g}%, losses {args.losses}"))
    print("\nmean error after each action (tool cm / deg | probe cm / deg):")
    for i, row in enumerate(summary["per_action"]):
        t, q = row["tool"], row["probe"]
        print(f"  action {i + 1}: {t['trans_cm']['mean']:.2f} / {t['rot_deg']['mean_abs']:.2f} | "
              f"{q['trans_cm']['mean']:.2f} / {q['rot_deg']['mean_abs']:.2f}")
    print(f"runtime per trial: {summary['runtime_s']['mean']:.1f} ± {summary['runtime_s']['std']:.1f} s")
    print(f"records: {args.out / 'trials'}")


if __name__ == "__main__":
    main()
