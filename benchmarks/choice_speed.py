"""Seconds to choose one poke: the belief's expected spread reduction (``--active``) against the robust-and-new rule.

    python benchmarks/choice_speed.py [--tool wrench] [--seeds 0-2] [--actions 3]

Runs closed-loop trials (honest protocol: random true offsets over the whole prior,
pokes planned from the estimate, noiseless) with ``--choice information`` and then
``--choice robust`` on the same seeds, and times every call that ranks the next
poke's candidates (the planner's work after it, IK and the forecast, is not
counted: both choices share it). Prints the mean and the slowest choice for each,
and the ratio. The issue's budget is 2 s a choice on 2 cores.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.trial import TrialSpec, run_trial
from multiscope.planning import active, choose


def _timed(cls, times: list[float]):
    original = cls.candidates

    def candidates(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = original(self, *args, **kwargs)
        times.append(time.perf_counter() - t0)
        return out

    cls.candidates = candidates
    return original


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tool", default="wrench", help="a built-in tool or a mesh file (default wrench)")
    p.add_argument("--seeds", default="0-2", help="first-last (default 0-2)")
    p.add_argument("--actions", type=int, default=3)
    args = p.parse_args()
    first, last = (int(s) for s in args.seeds.split("-"))
    results = {}
    for choice, cls in (("information", active.InformationChooser), ("robust", choose.TargetChooser)):
        times: list[float] = []
        original = _timed(cls, times)
        try:
            for seed in range(first, last + 1):
                spec = TrialSpec(tool=args.tool, seed=seed, random_offset=True, actions=args.actions, choice=choice)
                run_trial(spec, EstimatorConfig(seed=seed))
        finally:
            cls.candidates = original
        results[choice] = np.array(times)
    info, rule = results["information"], results["robust"]
    print(f"{args.tool}, seeds {first}-{last}, {args.actions} chosen pokes a trial, noiseless, honest protocol")
    for name, t in (("expected spread reduction (--active)", info), ("robust and new (the rule)", rule)):
        print(f"  {name:38s} {len(t):3d} choices: mean {t.mean():.3f} s, slowest {t.max():.3f} s")
    print(f"  ratio (mean): {info.mean() / rule.mean():.1f}x the rule's time; budget 2 s a choice")


if __name__ == "__main__":
    main()
