"""``multiscope reproduce``: every table and figure of the paper as one command each.

Examples::

    multiscope reproduce table1                              # Table I, the paper's protocol, 5 trials a row
    multiscope reproduce noise --protocol honest --trials 10 --workers 2
    multiscope reproduce all --protocol honest --out docs/results
    multiscope reproduce table3 --executor ray --address auto

See :mod:`multiscope.experiments.reproduce` and docs/results/README.md.
"""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path

from multiscope import files
from multiscope.errors import ConfigError


def _command(args, name: str, seeds: list[int], out: Path) -> str:
    """The one command that makes (or resumes) this report, every choice spelled out."""
    parts = ["multiscope", "reproduce", name, "--protocol", args.protocol,
             "--seeds", f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])]
    if args.executor == "ray":
        parts += ["--executor", "ray"] + (["--address", args.address] if args.address else [])
    else:
        parts += ["--workers", str(args.workers)]
    if args.config:
        parts += ["--config", str(args.config)]
    if args.method:
        parts += ["--method", args.method]
    if args.particles:
        parts += ["--particles", str(args.particles)]
    if args.rows:
        parts += ["--rows", ",".join(args.rows)]
    if args.world != "ideal":
        parts += ["--world", args.world]
    parts += ["--out", str(out)]
    return shlex.join(parts)


def cmd_reproduce(args) -> int:
    import importlib.util

    from multiscope import files
    from multiscope.estimator.config import chosen_config
    from multiscope.experiments.executors import make_executor
    from multiscope.experiments.reproduce import EXPERIMENTS, choose_seeds, run_reproduction, select_rows

    if importlib.util.find_spec("pybullet") is None:  # pragma: no cover - depends on the install
        raise ConfigError("reproduce simulates its trials, and the simulator needs PyBullet: pip install 'multiscope[sim]'")
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    if args.rows and args.name == "all":
        raise ConfigError("--rows picks rows of one experiment, not of all")
    config = chosen_config(args.config, args.method)
    if args.particles:
        config = dataclasses.replace(config, n_opp=args.particles)
    config = config.validate(where=str(args.config) if args.config else "--particles")
    source = (f"`{args.config}`" if args.config else f"the method `{args.method}`" if args.method else "the defaults") + \
        (f", with --particles {args.particles}" if args.particles else "")
    plans = []
    for name in names:
        experiment = EXPERIMENTS[name]
        seeds = choose_seeds(experiment, args.trials, args.seeds)
        select_rows(experiment, args.rows)
        folder = f"{name}-{args.protocol}" + ("" if args.world == "ideal" else f"-{Path(args.world).stem}") \
            + (f"-{args.method}" if args.method and args.method != "ours" else "")
        if args.out is None:
            out = Path("results") / folder
        else:
            out = Path(args.out) / folder if args.name == "all" else Path(args.out)
        files.check_output_dir(out, "--out")
        files.check_output_dir(out / "trials", "--out")
        if args.config:
            written = {"the report": out / "REPORT.md", "the summary": out / "summary.json",
                       "the trial table": out / "trials.json", "the trial CSV": out / "trials.csv",
                       "the trial records": out / "trials", "the figures": out / "task-examples"}
            for what, path in written.items():
                if files.same_file(args.config, path) or files.is_within(args.config, path):
                    raise ConfigError(f"--config {args.config}: lies where --out {out} writes {what}; an output "
                                      "never overwrites an input: move the configuration out of it")
        plans.append((name, seeds, out))
    executor = make_executor(args.executor, args.workers, args.address)
    for name, seeds, out in plans:
        command = _command(args, name, seeds, out)
        print(f"{EXPERIMENTS[name].title}, protocol {args.protocol}: {len(seeds)} trials a row on "
              f"{executor.describe()}, into {out}", flush=True)
        result = run_reproduction(name, args.protocol, seeds=seeds, out=out, config=config, config_source=source,
                                  executor=executor, progress=not args.quiet, command=command, rows=args.rows,
                                  retry_failed=args.retry_failed, world=args.world)
        _print_summary(result)
        print(f"wrote {out / 'REPORT.md'}", flush=True)
    return 0


def _print_summary(result) -> None:
    """One line per row: ours against the paper's, the final translation errors and the task."""
    if result.experiment.kind == "fig11":
        for row in result.summary["settings"]:
            print(f"  {row['init']:<7} {row['n_clp']:>4} CLPs: position {row['position_error_mm']['mean']:.2f} mm, "
                  f"steps {row['steps_to_converge']['mean']:.1f}, converged {100 * row['converged']:.0f} %")
        return
    for row in result.summary["rows"]:
        ours, paper = row["ours"], row["paper"] or {}
        if ours["tool_trans"]["mean"] is None:
            print(f"  {row['row']:<12} no finished trial ({ours['failed']} failed)")
            continue
        task = ours["task_success"]
        paper_task = paper.get("task_success")
        print(f"  {row['row']:<12} tool {ours['tool_trans']['mean']:.2f} cm (paper "
              f"{paper['tool_trans'][0] if paper.get('tool_trans') else float('nan'):.2f}), probe "
              f"{ours['probe_trans']['mean']:.2f} cm (paper "
              f"{paper['probe_trans'][0] if paper.get('probe_trans') else float('nan'):.2f}), task "
              + (f"{task['percent']:.0f} %" if task else "n/a")
              + (f" (paper {paper_task:.0f} %)" if paper_task is not None else "")
              + (f", {ours['failed']} failed" if ours["failed"] else ""))


def _rows(text: str) -> list[str]:
    return [r for r in (p.strip() for p in text.split(",")) if r]


def cmd_compare(args) -> int:
    from multiscope.experiments.compare import side_by_side

    text = side_by_side(args.ours, args.paper_method)
    if args.out:
        files.check_output_file(args.out, "--out")
        files.check_distinct(args.out, {"the first summary": args.ours, "the second": args.paper_method}, "--out")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        files.write_text(args.out, text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def register(subparsers) -> None:
    from multiscope.cli.args import add_world_option, particle_count, positive_int
    from multiscope.experiments.executors import EXECUTORS
    from multiscope.experiments.reproduce import NAMES, PROTOCOLS

    p = subparsers.add_parser(
        "reproduce", help="reproduce a table or figure of the paper (table1-3, noise, fig10, fig11, all)",
        description="Run a table or figure of the paper as a sweep of simulated trials and write "
                    "OUT/REPORT.md (the paper's number beside ours in every cell), summary.json, trials.json, "
                    "trials.csv, figures (PNG) and trials/ (one record per trial, written as each finishes: rerun the "
                    "same command to resume). Protocols: 'paper' (true offsets zero, pokes aimed with the truth, as "
                    "the paper did) and 'honest' (random true offsets, pokes aimed from the estimate).")
    p.add_argument("name", choices=NAMES, help="table1 (losses), table2 (actions), table3 (tools), noise, fig10, "
                                               "fig11 (CLP initialisation) or all")
    p.add_argument("--protocol", choices=tuple(PROTOCOLS), default="paper", help="paper (default) or honest")
    p.add_argument("--trials", type=positive_int, help="trials per row, seeds 0..N-1 (default: the paper's count)")
    p.add_argument("--seeds", help="the seeds, A-B inclusive (e.g. 0-9), instead of --trials")
    p.add_argument("--workers", type=positive_int, default=2, help="local processes (default 2)")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local processes (default) or ray (pip install 'multiscope[ray]')")
    p.add_argument("--address", help="with --executor ray: 'auto' (the cluster this machine is in) or "
                                     "ray://HOST:PORT (default: start Ray on this machine)")
    p.add_argument("--out", help="folder to write into (default results/NAME-PROTOCOL; with 'all', "
                                 "OUT/NAME-PROTOCOL for each)")
    p.add_argument("--config", type=Path, help="estimator configuration (YAML or JSON) for every trial")
    p.add_argument("--method", choices=("ours", "paper"),
                   help="a shipped configuration instead of --config: ours (the default) or paper (as published)")
    p.add_argument("--particles", type=particle_count, help="object-pose particles per object (overrides the config)")
    p.add_argument("--rows", type=_rows, help="only these rows of the experiment, e.g. P,full")
    p.add_argument("--retry-failed", action="store_true", help="rerun the trials recorded as failed")
    add_world_option(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)

    p = subparsers.add_parser(
        "compare", help="two reproductions side by side: the paper / the paper's method here / ours in every cell",
        description="Read two `multiscope reproduce` folders of one experiment, protocol, world and seeds (ours, and "
                    "the same under --method paper) and print (or write) one table whose every cell reads the "
                    "paper's number / the paper's method as reimplemented here / ours.")
    p.add_argument("ours", type=Path, help="the reproduction with our method (a folder or its summary.json)")
    p.add_argument("paper_method", type=Path, help="the same experiment under --method paper")
    p.add_argument("--out", type=Path, help="write the Markdown report here (e.g. DIR/REPORT.md)")
    p.set_defaults(func=cmd_compare)
