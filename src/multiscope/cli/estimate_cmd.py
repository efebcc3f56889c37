"""``multiscope trial``, ``multiscope estimate`` and ``multiscope evaluate``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from multiscope.cli.args import action_count, add_aim_option, pose_triple
from multiscope.errors import ConfigError, MultiscopeError
from multiscope.estimator.config import EstimatorConfig, Losses, load_config

ARMS = ("tool", "probe")


def _index_list(text: str) -> list[int]:
    try:
        values = [int(v) - 1 for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected action numbers like 1,2,3") from None
    if any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: action numbers start at 1")
    return values


def _add_mesh_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--units", choices=("m", "cm", "mm", "in"),
                   help="length unit of the mesh file(s) given to --tool/--probe (default m; built-ins are in metres)")
    p.add_argument("--scale", type=float,
                   help="multiply the coordinates of the mesh file(s) given to --tool/--probe by S (after --units)")


def _load_objects(specs: dict[str, str], args) -> dict:
    """arm -> ObjectModel for built-in names or mesh files; ``--units``/``--scale`` apply to the mesh files."""
    from multiscope.models import BUILTIN_TOOLS, load_model

    mesh_units = {"units": args.units, "scale": args.scale}
    if any(v is not None for v in mesh_units.values()) and all(s in BUILTIN_TOOLS for s in specs.values()):
        given = ", ".join(f"--{arm} {spec}" for arm, spec in specs.items())
        verb = "is a built-in" if len(specs) == 1 else "are built-ins"
        raise ConfigError(f"--units/--scale are for mesh files, but {given} {verb} (already in metres)")
    return {arm: load_model(spec) if spec in BUILTIN_TOOLS else load_model(spec, **mesh_units)
            for arm, spec in specs.items()}


def _write_json(path: Path, record: dict) -> None:
    try:
        Path(path).write_text(json.dumps(record, indent=1))
    except OSError as exc:
        raise MultiscopeError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _config(args) -> EstimatorConfig:
    config = load_config(args.config) if getattr(args, "config", None) else EstimatorConfig()
    if getattr(args, "seed", None) is not None:
        config.seed = args.seed
    if getattr(args, "losses", None):
        config.losses = Losses.from_letters(args.losses)
    if getattr(args, "particles", None):
        config.n_opp = args.particles
    if getattr(args, "clp_init", None):
        config.clp_init = args.clp_init
    return config.validate()


def _add_estimator_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="estimator configuration (YAML or JSON); see docs/estimator.md")
    p.add_argument("--losses", help="losses to use, e.g. P+C+F (letters P, C, F, W, M) or 'full' (default)")
    p.add_argument("--particles", type=int, help="object-pose particles per object (default from config)")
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
    flag = f"  ({'; '.join(notes)})" if notes else ""
    if t["trans_err_cm"] is None:
        errors = f"{'-':>7} {'-':>8} {'-':>9} {'-':>8}"
    else:
        errors = f"{t['trans_err_cm']:7.2f} {t['rot_err_deg']:+8.2f} {p['trans_err_cm']:9.2f} {p['rot_err_deg']:+8.2f}"
    print(f"{step['action'] + 1:>3}/{n_total:<3} {step['name'][:22]:<22} {errors} {step['runtime_s']:7.2f}{flag}",
          flush=True)


def cmd_trial(args) -> int:
    from multiscope.experiments.trial import TrialSpec, run_trial

    if args.offset is not None and args.random_offset:
        raise ConfigError("--offset and --random-offset: give one or the other")
    config = _config(args)
    spec = TrialSpec(tool=args.tool, probe=args.probe, seed=args.seed, offset=args.offset,
                     random_offset=args.random_offset, actions=args.actions, use_actions=args.use_actions,
                     noise=args.noise, aim=args.aim)
    offsets = "random offsets" if args.random_offset else ("given offset" if args.offset is not None else "zero offsets")
    print(f"MultiSCOPE trial: tool {args.tool}, probe {args.probe}, seed {args.seed}, {offsets}, aim {args.aim}, "
          f"noise {100 * args.noise:g}%, losses {config.losses.letters()}", flush=True)
    print(f"{'poke':<8} {'':<22} {'tool cm':>7} {'tool deg':>8} {'probe cm':>9} {'probe deg':>8} {'time s':>7}")
    n_total = len(spec.use_actions) if spec.use_actions else (spec.actions if isinstance(spec.actions, int) else 5)

    def on_action(i: int, step: dict) -> None:
        _print_step(step, n_total)

    models = _load_objects({"tool": args.tool, "probe": args.probe}, args)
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
    if args.json:
        _write_json(args.json, record)
        print(f"wrote {args.json}")
    if args.picture:
        from multiscope.experiments.plots import plot_trial

        plot_trial(record, args.picture, models=models)
        print(f"wrote {args.picture}")
    return 0


def cmd_estimate(args) -> int:
    from multiscope.episode import load_episode
    from multiscope.estimator.api import estimate_episode, estimate_to_dict
    from multiscope.models import load_model

    episode = load_episode(args.episode)
    config = _config(args)
    overrides = {arm: getattr(args, arm) for arm in ARMS if getattr(args, arm)}
    if (args.units is not None or args.scale is not None) and not overrides:
        raise ConfigError("--units/--scale apply to a mesh file given with --tool/--probe; "
                          f"{args.episode} records its own meshes' scale")
    models = _load_objects(overrides, args) if overrides else {}
    for arm in ARMS:
        ref = episode.objects[arm]
        if arm in models:
            continue
        if ref.mesh:
            mesh_path = Path(ref.mesh)
            if not mesh_path.is_absolute():
                mesh_path = Path(args.episode).parent / mesh_path
            models[arm] = load_model(str(mesh_path), scale=ref.scale)
        else:
            models[arm] = load_model(ref.name)
    print(f"{args.episode}: {episode.n_actions} actions, tool {models['tool'].name}, probe {models['probe'].name}")

    def on_action(i, est):
        t, p = est.poses["tool"], est.poses["probe"]
        print(f"action {i + 1}: tool [{100 * t[0]:.2f} cm, {100 * t[1]:.2f} cm, {np.rad2deg(t[2]):.2f}°]  "
              f"probe [{100 * p[0]:.2f} cm, {100 * p[1]:.2f} cm, {np.rad2deg(p[2]):.2f}°]  ({est.runtime_s:.1f} s)",
              flush=True)

    estimates, _ = estimate_episode(episode, models, config, actions=args.use_actions, on_action=on_action,
                                    source=str(args.episode))
    record = estimate_to_dict(estimates, config, args.use_actions)
    record["episode"] = str(args.episode)
    _write_json(args.out, record)
    print(f"wrote {args.out}")
    return 0


def cmd_evaluate(args) -> int:
    from multiscope.episode import load_truth
    from multiscope.experiments.evaluate import pose_errors

    try:
        result = json.loads(Path(args.result).read_text())
    except FileNotFoundError:
        raise MultiscopeError(f"{args.result}: no such result file") from None
    except json.JSONDecodeError as exc:
        raise MultiscopeError(f"{args.result}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(result, dict) or result.get("format") != "multiscope.estimate" \
            or not isinstance(result.get("steps"), list):
        raise MultiscopeError(f"{args.result}: format: expected a multiscope.estimate result "
                              "(from `multiscope estimate`)")
    truth = load_truth(args.truth)
    rows = []
    for i, step in enumerate(result["steps"]):
        row = {"action": _result_action(step, f"{args.result}: steps[{i}]")}
        for arm in ARMS:
            estimate = _result_pose(step, arm, f"{args.result}: steps[{i}].{arm}.estimate")
            trans, rot = pose_errors(estimate, np.asarray(truth.poses[arm]))
            row[arm] = {"trans_err_cm": trans, "rot_err_deg": rot}
        rows.append(row)
    print(f"{'action':<7} {'tool cm':>8} {'tool deg':>9} {'probe cm':>9} {'probe deg':>9}")
    for row in rows:
        print(f"{row['action'] + 1:<7} {row['tool']['trans_err_cm']:8.2f} {row['tool']['rot_err_deg']:+9.2f} "
              f"{row['probe']['trans_err_cm']:9.2f} {row['probe']['rot_err_deg']:+9.2f}")
    if args.json:
        _write_json(args.json, {"steps": rows, "final": rows[-1] if rows else None})
    return 0


def _result_action(step, where: str) -> int:
    action = step.get("action") if isinstance(step, dict) else None
    if isinstance(action, bool) or not isinstance(action, int) or action < 0:
        raise MultiscopeError(f"{where}.action: expected an action index >= 0, got {action!r}")
    return action


def _result_pose(step: dict, arm: str, where: str) -> np.ndarray:
    """A step's ``[x, z, theta]`` estimate (m, m, rad) for ``arm``, checked."""
    entry = step.get(arm)
    value = entry.get("estimate") if isinstance(entry, dict) else None
    try:
        pose = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        pose = None
    if pose is None or pose.shape != (3,) or not np.isfinite(pose).all():
        raise MultiscopeError(f"{where}: expected three finite numbers [x, z, theta], got {json.dumps(value)[:40]}")
    return pose


def cmd_config(args) -> int:
    import yaml

    config = load_config(args.config) if args.config else EstimatorConfig()
    text = ("# multiscope estimator configuration (SI units); every key is documented in docs/estimator.md\n"
            + yaml.safe_dump(config.to_dict(), sort_keys=False))
    if args.out:
        try:
            Path(args.out).write_text(text)
        except OSError as exc:
            raise MultiscopeError(f"{args.out}: cannot write ({exc.strerror})") from None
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
    p.add_argument("--seed", type=int, default=0, help="seed for the simulation and the estimator (default 0)")
    p.add_argument("--offset", type=pose_triple, help="the tool's true in-hand offset x,z,theta (m, m, rad)")
    p.add_argument("--random-offset", action="store_true", help="draw both true offsets from the whole prior")
    p.add_argument("--actions", type=action_count, default="named",
                   help="'named' (the tool's 5) or N pokes chosen for the mesh from the belief")
    p.add_argument("--use-actions", type=_index_list, help="give the estimator only these actions, e.g. 1 or 1,3,5")
    p.add_argument("--noise", type=float, default=0.0, help="wrench noise as a fraction of |F| and |T| (e.g. 0.05)")
    add_aim_option(p)
    p.add_argument("--json", type=Path, help="write the trial record here")
    p.add_argument("--picture", type=Path, help="write the error picture (PNG) here")
    _add_mesh_options(p)
    _add_estimator_options(p)
    p.set_defaults(func=cmd_trial)

    p = subparsers.add_parser("estimate", help="estimate both in-hand poses from an episode file",
                              description="Run MultiSCOPE on an episode (simulated or recorded).")
    p.add_argument("episode", type=Path, help="episode.json")
    p.add_argument("--out", type=Path, required=True, help="result JSON to write")
    p.add_argument("--tool", help="override the episode's tool model (name or mesh)")
    p.add_argument("--probe", help="override the episode's probe model (name or mesh)")
    p.add_argument("--seed", type=int, default=0, help="estimator seed (default 0)")
    p.add_argument("--use-actions", type=_index_list, help="use only these actions, e.g. 1,3,5")
    _add_mesh_options(p)
    _add_estimator_options(p)
    p.set_defaults(func=cmd_estimate)

    p = subparsers.add_parser("config", help="print the estimator configuration (defaults, or a file's, validated)",
                              description="Print the full estimator configuration as YAML, to edit and pass back "
                                          "with --config.")
    p.add_argument("--config", type=Path, help="validate and print this file's configuration instead of the defaults")
    p.add_argument("--out", type=Path, help="write it here instead of printing it")
    p.set_defaults(func=cmd_config)

    p = subparsers.add_parser("evaluate", help="compare an estimate with a truth file",
                              description="Errors of a result (from `multiscope estimate`) against truth.json.")
    p.add_argument("result", type=Path)
    p.add_argument("truth", type=Path)
    p.add_argument("--json", type=Path, help="write the errors as JSON")
    p.set_defaults(func=cmd_evaluate)
