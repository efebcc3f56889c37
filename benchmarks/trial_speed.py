"""Estimator speed: seconds per SCOPE step and per 5-action trial, and peak memory.

    python benchmarks/trial_speed.py [--quick]

Measures, in one run:
- a full 5-action wrench trial at the default settings (simulation included);
- seconds per SCOPE step at the default particle counts and at SCOPE's own sizes
  (10 OPPs per object, 20 random CLPs, 30 CPFGrasp steps, 20 SCOPE steps);
- the baseline: the same SCOPE-sized step with the QP solved one problem at a
  time by ``scipy.optimize.nnls`` (as a per-problem solver loop does), and the ratio;
- peak resident memory of the process.
"""

from __future__ import annotations

import argparse
import resource

import numpy as np
from scipy.optimize import nnls

import multiscope.estimator.cpfgrasp as cpf_module
from multiscope.estimator.cone_qp import ContactSolution
from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.trial import TrialSpec, run_trial
from multiscope.transforms import skew

SCOPE_SIZES = dict(n_opp=10, clp_init="random", n_random_clp=20, cpf_steps_first=30, cpf_steps=30, scope_steps=20)


def nnls_loop_solver(points_E, generators, wrench_E, whitening=None):
    """Baseline: one ``scipy.optimize.nnls`` call per CLP (same problem, same answer)."""
    n = points_E.shape[0]
    W = np.eye(6) if whitening is None else np.asarray(whitening)
    alpha = np.zeros((n, generators.shape[1]))
    for i in range(n):
        D = generators[i].T  # (3, n_fc)
        B = np.vstack([D, skew(points_E[i]) @ D])
        alpha[i], _ = nnls(W @ B, W @ wrench_E)
    force = np.einsum("nkj,nk->nj", generators, alpha)
    wrench = np.concatenate([force, np.cross(points_E, force)], axis=1)
    resid = (wrench - wrench_E) @ W.T
    return ContactSolution(alpha, force, wrench, 0.5 * np.einsum("ni,ni->n", resid, resid))


def time_trial(config: EstimatorConfig, actions: int | str = "named") -> dict:
    record = run_trial(TrialSpec(tool="wrench", seed=0, random_offset=True, actions=actions), config)
    steps = sum(config.scope_steps for _ in record["steps"])
    stages: dict[str, float] = {}
    for step in record["steps"]:
        for name, seconds in step.get("stage_s", {}).items():
            stages[name] = stages.get(name, 0.0) + seconds
    refine_s = stages.get("refine", 0.0)
    search_s = stages.get("joint_search", 0.0)
    return {"total_s": record["runtime_s"], "simulate_s": record["timing_s"]["simulate"],
            "estimate_s": record["timing_s"]["estimate"], "refine_s": refine_s, "search_s": search_s,
            "stages": stages, "updates": len(record["steps"]),
            # A SCOPE step is the filter's: the refinement and the joint search run once an action, after them.
            "per_scope_step_s": (record["timing_s"]["estimate"] - refine_s - search_s) / steps,
            "tool_cm": record["final"]["tool"]["trans_err_cm"], "probe_cm": record["final"]["probe"]["trans_err_cm"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer steps for the baseline")
    args = p.parse_args()

    run_trial(TrialSpec(tool="wrench", seed=0, actions=2), EstimatorConfig(scope_steps=2))  # warm caches (every kernel)
    default = time_trial(EstimatorConfig(seed=0))
    print(f"default settings: 5-poke wrench trial, aim estimate, {default['total_s']:.2f} s "
          f"(planning and simulation {default['simulate_s']:.2f} s, estimation {default['estimate_s']:.2f} s "
          f"of which the joint search {default['search_s']:.2f} s and the joint refinement {default['refine_s']:.2f} s), "
          f"{1000 * default['per_scope_step_s']:.1f} ms per SCOPE step, "
          f"{default['estimate_s'] / default['updates']:.2f} s per update; final errors tool {default['tool_cm']:.2f} cm, "
          f"probe {default['probe_cm']:.2f} cm")
    print("  estimator stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in sorted(default["stages"].items())))
    scope = time_trial(EstimatorConfig(seed=0, **SCOPE_SIZES))
    print(f"SCOPE's sizes:    5-action trial {scope['total_s']:.2f} s, "
          f"{1000 * scope['per_scope_step_s']:.1f} ms per SCOPE step (batched QP)")

    steps = 2 if args.quick else 4
    baseline_config = EstimatorConfig(seed=0, **{**SCOPE_SIZES, "scope_steps": steps})
    batched = time_trial(baseline_config, actions=1)
    original = cpf_module.solve_contact_wrench
    cpf_module.solve_contact_wrench = nnls_loop_solver
    try:
        looped = time_trial(baseline_config, actions=1)
    finally:
        cpf_module.solve_contact_wrench = original
    ratio = looped["per_scope_step_s"] / batched["per_scope_step_s"]
    print(f"baseline (SCOPE's sizes, per-problem scipy nnls): {1000 * looped['per_scope_step_s']:.0f} ms per SCOPE step "
          f"vs {1000 * batched['per_scope_step_s']:.0f} ms batched: {ratio:.1f}x faster batched")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
