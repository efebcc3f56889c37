"""``multiscope simulate`` (write a simulated episode and its truth) and ``multiscope inspect`` (check one).

Examples::

    multiscope simulate --tool wrench --random-offset --seed 3 --out runs/wrench3 --picture runs/wrench3/scene.png
    multiscope simulate --tool gear --offset 0.01,-0.005,0.1 --actions 8 --noise 0.05 --seed 1 --out runs/gear
    multiscope inspect runs/wrench3/episode.json
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.arms import ARMS
from multiscope.cli.args import (action_count, add_aim_option, add_world_option, noise_fraction, pose_triple,
                                 positive_int, seed)
from multiscope.cli.objects import add_mesh_options, load_objects
from multiscope.errors import ConfigError


def cmd_simulate(args) -> int:
    from multiscope.episode import save_episode, save_truth
    from multiscope.planning.targets import has_named_targets, named_targets

    try:
        from multiscope.experiments.simulated import simulate_episode
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ConfigError(f"the simulator needs PyBullet: pip install 'multiscope[sim]' ({exc})") from None

    if args.offset is not None and args.random_offset:
        raise ConfigError("--offset and --random-offset: give one or the other")
    from multiscope.cli import recordings_cmd

    out = files.check_output_dir(args.out, "--out")
    meshes = {"the tool mesh": args.tool, "the probe mesh": args.probe}
    for name in ("episode.json", "truth.json"):
        files.check_output_file(out / name, "--out")
        files.check_distinct(out / name, meshes, "--out")
    recordings_cmd.check_recording_outputs(args, out)
    nominal, true_robot = recordings_cmd.recording_robots(args)
    if args.picture:
        files.check_picture_path(args.picture, "--picture")
        files.check_distinct(args.picture, {**meshes, "the episode it writes": out / "episode.json",
                                            "the truth it writes": out / "truth.json",
                                            "the robot file it writes": out / "robot.yaml" if args.bag else None},
                             "--picture")
    if isinstance(args.actions, int) and args.picture_action > args.actions:
        raise ConfigError(f"--picture-action {args.picture_action}: the episode will have {args.actions} actions")
    models = load_objects({"tool": args.tool, "probe": args.probe}, args)
    tool, probe = models["tool"], models["probe"]
    if args.picture and args.actions == "named" and has_named_targets(tool):
        # Checked before the simulation: the named pokes are known now (a skipped one is checked after).
        n_named = len(named_targets(tool))
        if args.picture_action > n_named:
            raise ConfigError(f"--picture-action {args.picture_action}: the episode has {n_named} actions "
                              f"(choose from 1..{n_named}); nothing was written")
    # With --aim estimate the estimator runs after each poke and the next is aimed from its estimate.
    episode, truth = simulate_episode(
        tool, probe,
        tool_offset=args.offset, probe_offset=args.probe_offset, random_offset=args.random_offset,
        actions=args.actions, aim=args.aim, noise=args.noise, seed=args.seed, robot=true_robot, belief_robot=nominal,
        world=args.world,
    )
    if args.picture and args.picture_action > episode.n_actions:
        raise ConfigError(f"--picture-action {args.picture_action}: the episode has {episode.n_actions} actions "
                          f"(choose from 1..{episode.n_actions}); nothing was written")
    recorded = recordings_cmd.write_recording(args, out, episode, truth, nominal) if args.bag else []
    save_episode(episode, out / "episode.json")
    save_truth(truth, out / "truth.json")

    print(f"simulated {episode.n_actions} pokes of {tool.name} with {probe.name} "
          f"(seed {args.seed}, aim {args.aim}, noise {args.noise:g}, world {args.world})")
    for arm in ARMS:
        x, z, theta = truth.poses[arm]
        print(f"  true {arm:5s} offset: x {x * 100:+6.2f} cm  z {z * 100:+6.2f} cm  theta {np.rad2deg(theta):+6.2f} deg")
    print("  #  poke                   touched  contact_W (cm)              |F_tool| N  |F_probe| N")
    for i in range(episode.n_actions):
        info = truth.actions[i] if truth.actions else {}
        c = truth.contact_points_W[i] * 100
        f_t = np.linalg.norm(episode.wrenches["tool"][i][:3])
        f_p = np.linalg.norm(episode.wrenches["probe"][i][:3])
        note = f"  {info['detail']}" if info.get("detail") else ("  (slipped)" if info.get("slipped") else "")
        print(f"  {i + 1:<2d} {info.get('name', ''):22s} {info.get('contact', 'tool'):7s}  "
              f"({c[0]:+6.2f}, {c[1]:+6.2f}, {c[2]:+6.2f})   {f_t:9.3f}  {f_p:10.3f}{note}")
    touched = sum(a.get("contact", "tool") == "tool" for a in truth.actions)
    print(f"  {touched} of {episode.n_actions} pokes touched the tool")
    print(f"wrote {out / 'episode.json'} and {out / 'truth.json'}")
    for path in recorded:
        print(f"wrote {path}")
    if args.picture:
        from multiscope.sim.render import render_scene

        path = render_scene(tool, probe, episode, truth, args.picture, action=args.picture_action - 1)
        print(f"wrote {path}")
    return 0


def cmd_inspect(args) -> int:
    from multiscope.episode import check_opposed_forces, load_episode, load_truth
    from multiscope.estimator.inputs import check_estimation_inputs, episode_models

    episode = load_episode(args.episode)
    if args.truth:
        truth = load_truth(args.truth)
        if truth.n_actions != episode.n_actions:
            raise ConfigError(
                f"{args.truth}: {truth.n_actions} actions but {args.episode} has {episode.n_actions}"
            )
    # Everything `estimate` will need: the objects resolve, and the hands are close enough to touch.
    models = episode_models(episode, str(args.episode))
    check_estimation_inputs(episode, models, str(args.episode))
    check_opposed_forces(episode, str(args.episode))
    from multiscope.estimator.api import episode_prior, grasp_problem
    from multiscope.estimator.config import EstimatorConfig

    problem = grasp_problem(episode, models, EstimatorConfig(), episode_prior(episode), str(args.episode))
    if problem:
        raise ConfigError(problem)
    print(f"{args.episode}: valid episode, {episode.n_actions} actions, source {episode.source}")
    for arm in ARMS:
        ref = episode.objects[arm]
        noise = " with sensor covariance" if arm in episode.sensor_covariance else ""
        print(f"  {arm}: {ref.name}" + (f" ({ref.mesh}, scale {ref.scale:g})" if ref.mesh else "") + noise)
    from multiscope.estimator.config import EstimatorConfig
    from multiscope.estimator.observations import contact_problem

    empty = 0
    for i in range(episode.n_actions):
        parts = []
        for arm in ARMS:
            g = episode.wrenches[arm][i]
            parts.append(f"{arm} |F| {np.linalg.norm(g[:3]):.3f} N |T| {np.linalg.norm(g[3:]):.4f} N·m")
        problem = contact_problem(episode, i, EstimatorConfig())
        empty += problem is not None
        print(f"  action {i + 1}: " + ", ".join(parts) + (f"  ({problem}: estimate will skip it)" if problem else ""))
    if empty == episode.n_actions:
        raise ConfigError(f"{args.episode}: no action made contact (every wrench is at noise level); nothing to estimate")
    if args.truth:
        print(f"{args.truth}: valid truth")
    print(f"ready for `multiscope estimate {args.episode}`")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a poking episode in PyBullet; write episode.json and truth.json",
        description=(
            "Two Pandas on a table, one holding the tool, one the probe, each at its true in-hand pose. Each poke "
            "is planned from what the robot believes (--aim), then executed against the truth: a guarded move "
            "until the true meshes meet, pushing with 3 N. Writes DIR/episode.json (observations only: joint "
            "positions, gripper widths, wrist wrenches, commanded pushes) and DIR/truth.json (true poses, what "
            "each poke touched, contacts, forces)."
        ),
    )
    p.add_argument("--tool", default="wrench", help="built-in tool (wrench, hex_key, pawl, gear) or a mesh file")
    p.add_argument("--probe", default="probe", help="built-in probe or a mesh file (default: probe)")
    p.add_argument("--offset", type=pose_triple, help="the tool's true in-hand offset x,z,theta (m, m, rad); default 0")
    p.add_argument("--probe-offset", type=pose_triple, help="the probe's true in-hand offset x,z,theta (m, m, rad)")
    p.add_argument("--random-offset", action="store_true",
                   help="draw the offsets not given from the whole prior (valid grasps only)")
    p.add_argument("--actions", type=action_count, default="named",
                   help="'named' (the tool's 5 named pokes, default) or N pokes chosen for the mesh from the belief")
    add_aim_option(p)
    add_world_option(p)
    p.add_argument("--noise", type=noise_fraction, default=0.0,
                   help="wrench noise: sigma = this fraction of |F| and of |T| per action, in [0, 1) (e.g. 0.05)")
    p.add_argument("--seed", type=seed, required=True, help="seed for offsets, random actions and noise (>= 0)")
    p.add_argument("--out", required=True, help="folder to write episode.json and truth.json into")
    p.add_argument("--picture", help="also render the scene at a contact to this PNG")
    p.add_argument("--picture-action", type=positive_int, default=1, help="which action the picture shows (1-based)")
    add_mesh_options(p)
    from multiscope.cli.recordings_cmd import add_recording_options

    add_recording_options(p)
    p.set_defaults(func=cmd_simulate)

    p = subparsers.add_parser(
        "inspect",
        help="validate an episode (and truth) file and summarise it",
        description="Load and validate an episode file (shapes, units, finiteness, a plausible sensor covariance) "
                    "and check all that `estimate` needs (its objects load, the hands can touch); exit 2 with the bad "
                    "field if not.",
    )
    p.add_argument("episode", type=Path, help="episode.json")
    p.add_argument("--truth", type=Path, help="its truth.json, to validate too")
    p.set_defaults(func=cmd_inspect)
