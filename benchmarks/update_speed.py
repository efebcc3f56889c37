"""Seconds per estimator update, this tree against a baseline commit, measured in the same run.

    python benchmarks/update_speed.py [--trials N] [--noise 0.0] [--baseline-rev REV] [--config FILE]

Runs N honest 5-poke wrench trials (``TrialSpec(tool="wrench", seed=s, random_offset=True,
noise=...)`` with ``EstimatorConfig(seed=s)``, or FILE's configuration with seed s, s = 0..N-1) twice: with this tree's ``src`` and
with ``REV``'s (exported by ``git archive`` into a temporary folder; default: the merge-base
of HEAD and ``main``). Each variant lives in its own worker process (numba caches warmed by
one short trial first); the two alternate trial by trial, one at a time, so load on the
machine falls on both alike. Prints, per variant, the median and the largest seconds per
update (``MultiScope.update``, the record's per-step ``runtime_s``) over every update of
the N trials, the mean trial estimation time and its stages, the ratio baseline / new, the peak resident
memory of each worker, and whether the two variants' records are identical (runtime keys
dropped); when they are not, how many numbers differ and by how much at most (relative), and any
difference that is not a number's value.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNTIME_KEYS = {"runtime_s", "timing_s", "stage_s"}


def _strip(value):
    """A record without its runtime keys (what two exact variants must agree on)."""
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in RUNTIME_KEYS}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _differences(a, b, path: str = ""):
    """Yield ``(path, relative difference)`` for each number that differs, and ``(path, None)`` where the two
    records differ in anything but a number's value (a key, a length, a string)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            yield path, None
        for key in a.keys() & b.keys():
            yield from _differences(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            yield path, None
        for i, (x, y) in enumerate(zip(a, b)):
            yield from _differences(x, y, f"{path}[{i}]")
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if a != b and not (a != a and b != b):  # NaN equals NaN here
            yield path, abs(a - b) / max(abs(a), abs(b))
    elif a != b:
        yield path, None


def worker(config_path: str | None = None) -> None:
    """Read ``{"seed": s, "noise": n}`` lines, run each trial, answer one JSON line each (the estimator's
    defaults, or the configuration file ``config_path`` with the trial's seed)."""
    import dataclasses
    import resource

    from multiscope.estimator.config import EstimatorConfig, load_config
    from multiscope.experiments.trial import TrialSpec, run_trial

    base = load_config(config_path) if config_path else EstimatorConfig()

    # Two pokes, so that every compiled kernel (the joint search's too) is built or loaded before the timing.
    run_trial(TrialSpec(tool="wrench", seed=0, actions=2), EstimatorConfig(scope_steps=2))
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        job = json.loads(line)
        record = run_trial(TrialSpec(tool="wrench", seed=job["seed"], random_offset=True, noise=job["noise"]),
                           dataclasses.replace(base, seed=job["seed"]))
        record = json.loads(json.dumps(record, default=str))
        stages: dict[str, float] = {}
        for step in record["steps"]:
            for name, seconds in step.get("stage_s", {}).items():
                stages[name] = stages.get(name, 0.0) + seconds
        print(json.dumps({"updates_s": [step["runtime_s"] for step in record["steps"]], "stage_s": stages,
                          "estimate_s": record["timing_s"]["estimate"],
                          "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                          "record": _strip(record)}), flush=True)


def _baseline_src(rev: str, into: Path) -> Path:
    """``rev``'s ``src`` exported into ``into`` (no worktree, nothing in the repository changes)."""
    archive = into / "src.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", "-o", str(archive), rev, "src"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into, filter="data")
    return into / "src"


def _start(src: Path, config: str | None) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(src)}
    argv = [sys.executable, __file__, "--worker"] + (["--config", str(Path(config).resolve())] if config else [])
    proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=str(ROOT))
    assert json.loads(proc.stdout.readline())["ready"]
    return proc


def _ask(proc: subprocess.Popen, job: dict) -> dict:
    proc.stdin.write(json.dumps(job) + "\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())


def _final_cm(result: dict, arm: str) -> str:
    """The trial's final translation error of ``arm`` (cm), as printed."""
    return f"{result['record']['final'][arm]['trans_err_cm']:.3f}"


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=3, help="wrench trials (seeds 0..N-1) per variant")
    p.add_argument("--noise", type=float, default=0.0, help="sensor noise of the trials (fraction)")
    p.add_argument("--baseline-rev", default=None, help="the baseline commit (default: merge-base of HEAD and main)")
    p.add_argument("--config", default=None, help="an estimator configuration file for both variants (default: the defaults)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(args.config)
        return
    rev = args.baseline_rev or subprocess.run(["git", "-C", str(ROOT), "merge-base", "HEAD", "main"], check=True,
                                              capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="update-speed-") as tmp:
        variants = {"new": _start(ROOT / "src", args.config),
                    "baseline": _start(_baseline_src(rev, Path(tmp)), args.config)}
        results = {name: [] for name in variants}
        for seed in range(args.trials):
            order = list(variants) if seed % 2 == 0 else list(variants)[::-1]
            for name in order:
                results[name].append(_ask(variants[name], {"seed": seed, "noise": args.noise}))
            print(f"  seed {seed}: " + ", ".join(
                f"{name} {results[name][-1]['estimate_s']:.2f} s (tool {_final_cm(results[name][-1], 'tool')}, "
                f"probe {_final_cm(results[name][-1], 'probe')} cm)" for name in variants), flush=True)
        for proc in variants.values():
            proc.stdin.close()
            proc.wait()
    print(f"{args.trials} wrench trials at noise {args.noise}, baseline {rev[:10]}, "
          f"configuration {args.config or 'the defaults'}:")
    summary = {}
    for name, runs in results.items():
        updates = [s for run in runs for s in run["updates_s"]]
        summary[name] = (_median(updates), max(updates), sum(r["estimate_s"] for r in runs) / len(runs))
        print(f"  {name:8s}: {len(updates)} updates, median {summary[name][0]:.3f} s, max {summary[name][1]:.3f} s, "
              f"estimation {summary[name][2]:.2f} s a trial, peak RSS {max(r['peak_rss_mb'] for r in runs):.0f} MB")
        stages = sorted({k for r in runs for k in r["stage_s"]})
        print("            stages, s a trial: " + ", ".join(
            f"{k} {sum(r['stage_s'].get(k, 0.0) for r in runs) / len(runs):.2f}" for k in stages))
    new, base = summary["new"], summary["baseline"]
    print(f"  ratio baseline / new: median {base[0] / new[0]:.2f}x, max {base[1] / new[1]:.2f}x, "
          f"trial {base[2] / new[2]:.2f}x")
    same = all(a["record"] == b["record"] for a, b in zip(results["new"], results["baseline"]))
    print(f"  records identical to the bit (runtime keys dropped): {'yes' if same else 'NO'}")
    if not same:
        found = [d for a, b in zip(results["new"], results["baseline"]) for d in _differences(a["record"], b["record"])]
        other = [path for path, rel in found if rel is None]
        numbers = [rel for _, rel in found if rel is not None]
        print(f"  {len(numbers)} numbers differ, by at most {max(numbers, default=0.0):.1e} relative; "
              f"{len(other)} other differences" + (f" (first: {other[0]})" if other else ""))


if __name__ == "__main__":
    main()
