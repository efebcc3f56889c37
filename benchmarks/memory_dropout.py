"""Memory dropout's test in the paper's method: the carried pairs' S_C at the end of their action (S_C-1) against
their S_C under the next poke (S_C0), over the later pokes of a sweep of trials.

    python benchmarks/memory_dropout.py --tool wrench --seeds 0-9 [--config FILE]

The paper's protocol (true offsets zero, pokes aimed with the truth), noiseless, the tool's named pokes, the
paper's method (``--method paper``) unless ``--config`` is given. Prints how often dropout fired and the
distributions of S_C0, S_C-1 and the tested ratio ``S_C0 / max(S_C-1, 1)`` (docs/results/paper-method-open-choices).
"""

from __future__ import annotations

import argparse
import contextlib
import io

import numpy as np

from multiscope.estimator import multiscope as estimator_module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tool", default="wrench")
    parser.add_argument("--seeds", default="0-9", help="A-B inclusive")
    parser.add_argument("--config", default=None, help="an estimator configuration instead of --method paper")
    args = parser.parse_args()
    first, last = (int(s) for s in args.seeds.split("-"))

    tested = []
    check = estimator_module.consistency_check

    def logged(score_c, pair_t, pair_p, n_carried, carried_contacts, score_c_last, delta_c):
        out = check(score_c, pair_t, pair_p, n_carried, carried_contacts, score_c_last, delta_c)
        tested.append((out.score_c0, score_c_last, out.score_c0 / max(score_c_last, 1.0), out.dropout))
        return out

    estimator_module.consistency_check = logged  # the estimator calls it through this module's name
    from multiscope.cli import main as cli

    method = ["--config", args.config] if args.config else ["--method", "paper"]
    for seed in range(first, last + 1):
        with contextlib.redirect_stdout(io.StringIO()):
            code = cli(["trial", "--tool", args.tool, *method, "--seed", str(seed), "--aim", "truth"])
        if code != 0:
            raise SystemExit(f"the trial of seed {seed} failed (exit {code})")
    a = np.array(tested, dtype=float)
    print(f"{args.tool}, seeds {first}-{last}: {len(a)} later pokes, memory dropout at {int(a[:, 3].sum())}")
    print(f"S_C0 (the carried pairs under the next poke): median {np.median(a[:, 0]):.1f}, "
          f"p10 {np.quantile(a[:, 0], 0.1):.1f}, p90 {np.quantile(a[:, 0], 0.9):.1f}")
    print(f"S_C-1 (the same pairs at the end of their action): median {np.median(a[:, 1]):.2f}, max {a[:, 1].max():.2f}")
    print(f"S_C0 / max(S_C-1, 1): median {np.median(a[:, 2]):.1f}, min {a[:, 2].min():.2f}")


if __name__ == "__main__":
    main()
