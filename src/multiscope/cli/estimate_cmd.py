"""``multiscope trial``, ``multiscope estimate`` and ``multiscope evaluate``."""

from __future__ import annotations

import logging

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.arms import ARMS
from multiscope.cli.args import (action_count, add_aim_option, add_world_option, noise_fraction, particle_count, pose_triple,
                                 positive_float, seed)
from multiscope.cli.objects import add_mesh_options, load_objects
from multiscope.episode import check_opposed_forces
from multiscope.errors import ConfigError, EpisodeError, MultiscopeError
from multiscope.estimator.config import METHODS, EstimatorConfig, Losses, chosen_config, load_config


log = logging.getLogger("multiscope")

def _index_list(text: str) -> list[int]:
    try:
        values = [int(v) - 1 for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected action numbers like 1,2,3") from None
    if any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: action numbers start at 1")
    repeated = sorted({v + 1 for v in values if values.count(v) > 1})
    if repeated:
        raise argparse.ArgumentTypeError(f"{text!r}: action {repeated[0]} given more than once (one poke is one "
                                         "piece of evidence; give each action once)")
    return values


def _tolerance(text: str):
    from multiscope.estimator.credible import Tolerance

    try:
        return Tolerance.parse(text, where=None)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _belief_line(est) -> str:
    """The belief after an action: each object's mean and its 90 % marginal half-widths (cm, deg)."""
    from multiscope.estimator.credible import belief_covariance, region_90

    parts = []
    for arm in ARMS:
        pose, half = est.poses[arm], region_90(belief_covariance(est, arm))["half_widths"]
        parts.append(f"{arm} [{100 * pose[0]:.2f} ±{100 * half[0]:.2f} cm, {100 * pose[1]:.2f} ±{100 * half[1]:.2f} cm, "
                     f"{np.rad2deg(pose[2]):.2f} ±{np.rad2deg(half[2]):.2f}°]")
    fit = getattr(est, "fit", None)
    if fit is not None and not fit.consistent:
        # The fit test failed (estimator/consistency.py): say so, and by how much the belief was widened.
        parts.append(f"(the pokes fit no pose at the stated noise: chi2 {fit.chi2:.3g} on {fit.dof:.1f} dof, "
                     f"p {fit.p_value:.1g}; belief widened x{np.sqrt(fit.inflation):.1f})")
    return "  ".join(parts)


def _config(args) -> EstimatorConfig:
    """The configuration file's (or the defaults), with the command line's overrides; validated.

    ``--seed`` overrides the file's ``seed`` only when given. Each override is checked
    on its own, so an error names the flag.
    """
    config = chosen_config(getattr(args, "config", None), getattr(args, "method", None))
    overrides = (("seed", "--seed", getattr(args, "seed", None)),
                 ("n_opp", "--particles", getattr(args, "particles", None)),
                 ("clp_init", "--clp-init", getattr(args, "clp_init", None)))
    for name, flag, value in overrides:
        if value is not None:
            config = dataclasses.replace(config, **{name: value})
            config.validate(where=flag)
    losses = getattr(args, "losses", None)
    if losses is not None:
        config = dataclasses.replace(config, losses=Losses.from_letters(losses, where="--losses"))
        config.validate(where="--losses")
    return config.validate(where=str(args.config) if getattr(args, "config", None) else "config")


def _add_estimator_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="estimator configuration (YAML or JSON); every key: docs/configuration.md")
    p.add_argument("--method", choices=METHODS,
                   help="a shipped configuration instead of --config: ours (the default) or paper (MultiSCOPE as "
                        "published, nothing added)")
    p.add_argument("--losses", help="losses to use, e.g. P+C+F (letters P, C, F, W, M) or 'full' (default)")
    p.add_argument("--particles", type=particle_count,
                   help="object-pose particles per object, 2 to 4000 (default from the config: 60)")
    p.add_argument("--clp-init", choices=("faces", "random"), help="CLP initialisation (default: faces)")


def _print_step(step: dict, n_total: int) -> None:
    t, p = step["tool"], step["probe"]
    notes = []
    if step.get("contact", "tool") != "tool":
        notes.append(f"{step['contact'].upper()}: {step.get('detail', 'no contact with the tool')}")
    if step.get("slipped"):
        notes.append("slipped")
    if step.get("memory_dropout"):
        notes.append("memory dropout")
    if not step.get("used", True) and step.get("contact", "tool") == "tool":
        notes.append(f"not used: {step.get('skipped', '')}")
    fit = step.get("fit")
    if fit and not fit["consistent"]:
        notes.append(f"fit test failed, chi2 {fit['chi2']:.3g} on {fit['dof']:.1f}: belief widened "
                     f"x{fit['inflation'] ** 0.5:.1f}")
    flag = f"  ({'; '.join(notes)})" if notes else ""
    if t["trans_err_cm"] is None:
        errors = f"{'-':>7} {'-':>8} {'-':>9} {'-':>8}"
    else:
        errors = f"{t['trans_err_cm']:7.2f} {t['rot_err_deg']:+8.2f} {p['trans_err_cm']:9.2f} {p['rot_err_deg']:+8.2f}"
    print(f"{step['action'] + 1:>3}/{n_total:<3} {step['name'][:22]:<22} {errors} {step['runtime_s']:7.2f}{flag}",
          flush=True)


def cmd_trial(args) -> int:
    from multiscope.experiments.trial import TrialSpec, run_trial

    _check_simulator()
    if args.offset is not None and args.random_offset:
        raise ConfigError("--offset and --random-offset: give one or the other")
    if args.json:
        files.check_output_file(args.json, "--json")
        files.check_distinct(args.json, {"the configuration": args.config, "the tool mesh": args.tool,
                                        "the probe mesh": args.probe}, "--json")
    if args.picture:
        files.check_picture_path(args.picture, "--picture")
        files.check_distinct(args.picture, {"the --json record": args.json, "the configuration": args.config,
                                            "the tool mesh": args.tool, "the probe mesh": args.probe}, "--picture")
    config = _config(args)
    spec = TrialSpec(tool=args.tool, probe=args.probe, seed=config.seed, offset=args.offset,
                     random_offset=args.random_offset, actions=args.actions, use_actions=args.use_actions,
                     noise=args.noise, aim=args.aim, choice="information" if args.active else "robust",
                     until=args.until, world=args.world)
    offsets = "random offsets" if args.random_offset else ("given offset" if args.offset is not None else "zero offsets")
    print(f"MultiSCOPE trial: tool {args.tool}, probe {args.probe}, seed {spec.seed}, {offsets}, aim {args.aim}, "
          f"noise {100 * args.noise:g}%, losses {config.losses.letters()}"
          + ("" if args.world == "ideal" else f", world {args.world}"), flush=True)
    print(f"{'poke':<8} {'':<22} {'tool cm':>7} {'tool deg':>8} {'probe cm':>9} {'probe deg':>8} {'time s':>7}")
    n_total = len(spec.use_actions) if spec.use_actions else (spec.actions if isinstance(spec.actions, int) else 5)

    def on_action(i: int, step: dict) -> None:
        _print_step(step, n_total)

    models = load_objects({"tool": args.tool, "probe": args.probe}, args)
    record = run_trial(spec, config, models=models, on_action=on_action)
    truth = record["truth"]
    print("truth  tool  [x, z, θ] = "
          f"[{100 * truth['tool'][0]:.2f} cm, {100 * truth['tool'][1]:.2f} cm, {np.rad2deg(truth['tool'][2]):.2f}°]   "
          f"probe = [{100 * truth['probe'][0]:.2f} cm, {100 * truth['probe'][1]:.2f} cm, {np.rad2deg(truth['probe'][2]):.2f}°]")
    f = record["final"]
    touched = sum(s["contact"] == "tool" for s in record["steps"])
    print(f"contact: {touched} of {len(record['steps'])} pokes touched the tool ({100 * record['contact_rate']:.0f}%)")
    print(f"final  tool {f['tool']['trans_err_cm']:.2f} cm {f['tool']['rot_err_deg']:+.2f}°   "
          f"probe {f['probe']['trans_err_cm']:.2f} cm {f['probe']['rot_err_deg']:+.2f}°   "
          f"({record['runtime_s']:.1f} s: simulate {record['timing_s']['simulate']:.1f} s, "
          f"estimate {record['timing_s']['estimate']:.1f} s)")
    task = record.get("task")
    print(f"task   {task['target']}: {'SUCCESS' if task['success'] else 'FAILURE'}: {task['reason']}" if task
          else f"task   none for {record['tool']} (only the wrench has one: task_success is null)")
    if args.json:
        files.write_json(args.json, record)
        print(f"wrote {args.json}")
    if args.picture:
        from multiscope.experiments.plots import plot_trial

        plot_trial(record, args.picture, models=models)
        print(f"wrote {args.picture}")
    return 0


def _check_simulator() -> None:
    """The simulator is optional: say how to get it before any work."""
    import importlib.util

    if importlib.util.find_spec("pybullet") is None:  # pragma: no cover - depends on the install
        raise ConfigError("trial simulates its episode, and the simulator needs PyBullet: pip install 'multiscope[sim]'")


def cmd_estimate(args) -> int:
    if args.follow is not None:
        return cmd_follow(args)
    from multiscope.episode import load_episode
    from multiscope.estimator.api import estimate_episode
    from multiscope.estimator.result import ABSENT, EstimateResult

    if args.episode is None:
        raise ConfigError("estimate: give an episode file, or --follow DIR")
    if args.out is None:
        raise ConfigError("estimate: --out: the result JSON to write is required")
    files.check_output_file(args.out, "--out")
    files.check_distinct(args.out, {"the episode it reads": args.episode, "the configuration": args.config,
                                   "the tool mesh": args.tool, "the probe mesh": args.probe}, "--out")
    episode = load_episode(args.episode)
    files.check_distinct(args.out, {f"the {arm} mesh {args.episode} names": episode.objects[arm].mesh
                                    for arm in ARMS}, "--out")
    check_opposed_forces(episode, str(args.episode))
    config = _config(args)
    models = _episode_models(args, episode, str(args.episode))
    print(f"{args.episode}: {episode.n_actions} actions, tool {models['tool'].name}, probe {models['probe'].name}")

    def on_action(i, est):
        print(f"action {est.action + 1}: {_belief_line(est)}  ({est.runtime_s:.1f} s)", flush=True)

    estimates, estimator = estimate_episode(episode, models, config, actions=args.use_actions, on_action=on_action,
                                            source=str(args.episode))
    for a, why in estimator.skipped:
        log.warning(f"{args.episode}: action {a + 1} skipped: {why}")
    result = EstimateResult.from_estimates(estimates, config, args.use_actions, tolerance=args.tolerance,
                                           robot=episode.robot_config(), skipped=estimator.skipped,
                                           episode=str(args.episode))
    files.write_json(args.out, result.to_dict())
    for warning in result.warnings:
        log.warning(warning)
    if result.more_pokes_needed is not ABSENT:
        print(f"more pokes needed for {100 * args.tolerance.translation:g} cm, {np.rad2deg(args.tolerance.rotation):g}°: {'yes' if result.more_pokes_needed else 'no'}")
    print(f"wrote {args.out}")
    return 0


def _episode_models(args, episode, source: str):
    from multiscope.estimator.inputs import episode_models

    overrides = {arm: getattr(args, arm) for arm in ARMS if getattr(args, arm)}
    if (args.units is not None or args.scale is not None) and not overrides:
        raise ConfigError("--units/--scale apply to a mesh file given with --tool/--probe; "
                          f"{source} records its own meshes' scale")
    return episode_models(episode, source, load_objects(overrides, args) if overrides else None)


def cmd_follow(args) -> int:
    """``estimate --follow DIR``: update on each action as it lands in DIR/episode.json, print the belief."""
    import time

    from multiscope.episode import load_episode
    from multiscope.estimator.online import OnlineEstimate
    from multiscope.estimator.result import ABSENT, EstimateResult

    folder = Path(args.follow)
    if args.episode is not None:
        raise ConfigError("estimate: give an episode file or --follow DIR, not both")
    if not folder.is_dir():
        raise MultiscopeError(f"{folder}: --follow: no such folder")
    path = folder / "episode.json"
    if args.use_actions is not None:
        raise ConfigError("--use-actions with --follow: a followed episode is estimated on every action as it "
                          "arrives; estimate the finished episode file to choose actions")
    out = Path(args.out) if args.out else folder / "estimate.json"
    files.check_output_file(out, "--out")
    files.check_distinct(out, {"the episode it follows": path, "the done marker": folder / "done",
                               "the configuration": args.config, "the tool mesh": args.tool,
                               "the probe mesh": args.probe}, "--out")
    config = _config(args)
    print(f"following {path} (stops after {args.idle_timeout:g} s without a new action, or when {folder / 'done'} "
          "appears; Ctrl-C to stop)", flush=True)
    online, stamp, last_change = None, None, time.monotonic()
    broken = None  # the error of the last read, while the file stays half-written
    while True:
        finished = (folder / "done").exists()  # read once more after it appears: the last action may be new
        now = _stamp(path)
        if now is not None and now != stamp:
            stamp = now
            try:
                episode = load_episode(path)
            except EpisodeError as exc:
                # A rewrite caught half-way (a recorder that writes in place): wait for the next one.
                if broken is None:
                    log.warning(f"{exc}; waiting for the next rewrite")
                broken = exc
                episode = None
            else:
                broken = None
        else:
            episode = None
        if episode is not None:
            check_opposed_forces(episode, str(path))
            if online is None:
                # The result must not overwrite a mesh the followed episode names (the objects cannot change
                # between rewrites: OnlineEstimate refuses that).
                files.check_distinct(out, {f"the {arm} mesh {path} names": episode.objects[arm].mesh
                                           for arm in ARMS}, "--out")
                online = OnlineEstimate(episode, _episode_models(args, episode, str(path)), config, source=str(path))
            n_skipped = len(online.skipped)
            for est in online.add(episode):
                print(f"action {est.action + 1}: {_belief_line(est)}  ({est.runtime_s:.2f} s)", flush=True)
                last_change = time.monotonic()
            for a, why in online.skipped[n_skipped:]:
                log.warning(f"{path}: action {a + 1} skipped: {why}")
            if online.estimates:
                result = EstimateResult.from_estimates(online.estimates, config, tolerance=args.tolerance,
                                                       robot=episode.robot_config(), skipped=online.skipped,
                                                       episode=str(path))
                files.write_json(out, result.to_dict())
                if result.more_pokes_needed is not ABSENT:
                    print(f"more pokes needed for {100 * args.tolerance.translation:g} cm, {np.rad2deg(args.tolerance.rotation):g}°: "
                          f"{'yes' if result.more_pokes_needed else 'no'}", flush=True)
        if finished or time.monotonic() - last_change > args.idle_timeout:
            break
        time.sleep(args.poll)
    if broken is not None:
        raise broken
    if stamp is None:
        raise MultiscopeError(f"{path}: never appeared (followed for {args.idle_timeout:g} s)")
    if online is None or not online.estimates:
        raise MultiscopeError(f"{path}: no action with a contact arrived")
    print(f"wrote {out}")
    return 0


def _stamp(path: Path) -> int | None:
    """``path``'s modification time (ns), None while it does not exist.

    Raises:
        MultiscopeError: it cannot be looked at (a symlink loop, no permission), or is not a regular file.
    """
    import errno
    import os
    import stat as stat_module

    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        reason = "a symlink loop" if exc.errno == errno.ELOOP else (exc.strerror or str(exc))
        raise MultiscopeError(f"{path}: --follow: cannot read the episode ({reason})") from None
    if not stat_module.S_ISREG(st.st_mode):
        raise MultiscopeError(f"{path}: --follow: not a regular file (expected the recorder's episode.json)")
    return st.st_mtime_ns


def cmd_evaluate(args) -> int:
    from multiscope.episode import load_truth
    from multiscope.estimator.result import load_result
    from multiscope.experiments.evaluate import pose_errors

    if args.json:
        files.check_output_file(args.json, "--json")
        files.check_distinct(args.json, {"the result it reads": args.result, "the truth": args.truth}, "--json")
    result = load_result(args.result)
    truth = load_truth(args.truth)
    from multiscope.estimator.credible import CHI2_3_90, normalised_error

    rows = []
    for step in result.steps:
        row = {"action": step.action}
        for arm in ARMS:
            estimate = step.arm(arm).pose
            trans, rot = pose_errors(estimate, np.asarray(truth.poses[arm]))
            row[arm] = {"trans_err_cm": trans, "rot_err_deg": rot}
            cov = step.arm(arm).covariance_matrix
            if cov is not None:
                nees = normalised_error(estimate, np.asarray(truth.poses[arm]), cov)
                row[arm].update({"nees": nees, "in_90": bool(nees <= CHI2_3_90)})
        rows.append(row)
    calibrated = all("nees" in row[arm] for row in rows for arm in ARMS)
    print(f"{'action':<7} {'tool cm':>8} {'tool deg':>9} {'probe cm':>9} {'probe deg':>9}"
          + (f" {'tool NEES':>10} {'probe NEES':>10}" if calibrated else ""))
    for row in rows:
        line = (f"{row['action'] + 1:<7} {row['tool']['trans_err_cm']:8.2f} {row['tool']['rot_err_deg']:+9.2f} "
                f"{row['probe']['trans_err_cm']:9.2f} {row['probe']['rot_err_deg']:+9.2f}")
        if calibrated:
            line += "".join(f" {row[arm]['nees']:9.1f}{'' if row[arm]['in_90'] else '!'}" for arm in ARMS)
        print(line)
    summary = {}
    if calibrated:
        summary = {arm: {"fraction": float(np.mean([row[arm]["in_90"] for row in rows])),
                         "median_nees": float(np.median([row[arm]["nees"] for row in rows]))} for arm in ARMS}
        print(f"truth inside the reported 90 % region: tool {sum(r['tool']['in_90'] for r in rows)} of {len(rows)}, "
              f"probe {sum(r['probe']['in_90'] for r in rows)} of {len(rows)} steps ('!' marks a miss; NEES is "
              f"chi-square with 3 degrees of freedom when the belief is calibrated: median 2.4, 90 % below {CHI2_3_90:.2f})")
    if args.json:
        files.write_json(args.json, {"steps": rows, "final": rows[-1], "coverage_90": summary or None})
        print(f"wrote {args.json}")
    return 0


def cmd_config(args) -> int:
    from multiscope.estimator.config_reference import commented_yaml

    if args.out:
        files.check_output_file(args.out, "--out")
        files.check_distinct(args.out, {"the configuration it reads": args.config}, "--out")
    config = chosen_config(args.config, args.method)
    text = commented_yaml(config)  # grouped by section, each key commented; docs/configuration.md lists them
    if args.out:
        files.write_text(args.out, text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("trial", help="simulate a poking episode, estimate both poses, print the errors",
                              description="Simulate, estimate and evaluate one MultiSCOPE trial. --tool and --probe "
                              "take a built-in name or a mesh file (STL/OBJ/PLY, origin at the grasp point, y the "
                              "closing direction); give a mesh's length unit with --units, e.g. "
                              "`multiscope trial --tool my_tool.stl --units mm --actions 5 --seed 1`.")
    p.add_argument("--tool", default="wrench", help="built-in tool name or mesh file (default: wrench)")
    p.add_argument("--probe", default="probe", help="built-in probe name or mesh file (default: probe)")
    p.add_argument("--seed", type=seed,
                   help="seed for the simulation and the estimator (default: the config's seed, 0)")
    p.add_argument("--offset", type=pose_triple, help="the tool's true in-hand offset x,z,theta (m, m, rad)")
    p.add_argument("--random-offset", action="store_true", help="draw both true offsets from the whole prior")
    p.add_argument("--actions", type=action_count, default="named",
                   help="'named' (the tool's 5) or N pokes chosen for the mesh from the belief")
    p.add_argument("--use-actions", type=_index_list, help="give the estimator only these actions, e.g. 1 or 1,3,5")
    p.add_argument("--noise", type=noise_fraction, default=0.0,
                   help="wrench noise as a fraction of |F| and |T|, in [0, 1) (e.g. 0.05)")
    add_aim_option(p)
    add_world_option(p)
    p.add_argument("--active", action="store_true",
                   help="choose each next poke by expected information gain under the belief (with --actions N, "
                        "default 5)")
    p.add_argument("--until", type=_tolerance, metavar="TOL",
                   help="stop poking once both 90%% regions lie within TOL, e.g. 0.3cm,2deg")
    p.add_argument("--json", help="write the trial record here")
    p.add_argument("--picture", help="write the error picture (PNG) here")
    add_mesh_options(p)
    _add_estimator_options(p)
    p.set_defaults(func=cmd_trial)

    p = subparsers.add_parser("estimate", help="estimate both in-hand poses from an episode file",
                              description="Run MultiSCOPE on an episode (simulated or recorded).")
    p.add_argument("episode", type=Path, nargs="?", help="episode.json")
    p.add_argument("--out", help="result JSON to write (with --follow, default DIR/estimate.json)")
    p.add_argument("--follow", type=Path, metavar="DIR",
                   help="update as actions arrive in DIR/episode.json (rewritten by the recorder), printing the "
                        "belief after each; stops when DIR/done appears or after --idle-timeout")
    p.add_argument("--idle-timeout", type=positive_float, default=60.0,
                   help="with --follow: stop after this many seconds without a new action (default 60)")
    p.add_argument("--poll", type=positive_float, default=0.2, help=argparse.SUPPRESS)
    p.add_argument("--tolerance", type=_tolerance,
                   help="say whether more pokes are needed: the 90%% regions must lie within this, e.g. 0.2cm,1deg")
    p.add_argument("--tool", help="override the episode's tool model (name or mesh)")
    p.add_argument("--probe", help="override the episode's probe model (name or mesh)")
    p.add_argument("--seed", type=seed, help="estimator seed (default: the config's seed, 0)")
    p.add_argument("--use-actions", type=_index_list, help="use only these actions, e.g. 1,3,5")
    add_mesh_options(p)
    _add_estimator_options(p)
    p.set_defaults(func=cmd_estimate)

    p = subparsers.add_parser("config", help="print the estimator configuration (defaults, or a file's, validated)",
                              description="Print the full estimator configuration as YAML, grouped by section, "
                                          "each key under a comment of its meaning, unit and range (the "
                                          "reference: docs/configuration.md), to edit and pass back with --config.")
    p.add_argument("--config", type=Path, help="validate and print this file's configuration instead of the defaults")
    p.add_argument("--method", choices=METHODS, help="print a shipped method's configuration (ours, paper)")
    p.add_argument("--out", help="write it here instead of printing it")
    p.set_defaults(func=cmd_config)

    p = subparsers.add_parser("evaluate", help="compare an estimate with a truth file",
                              description="Errors of a result (from `multiscope estimate`) against truth.json.")
    p.add_argument("result", type=Path)
    p.add_argument("truth", type=Path)
    p.add_argument("--json", help="write the errors as JSON")
    p.set_defaults(func=cmd_evaluate)
