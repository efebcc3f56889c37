"""The probe arm's base from ordinary poking episodes: how its error falls with the number of episodes.

    python benchmarks/base_from_episodes.py --out out/base-from-episodes [--world realistic] [--seeds 4000-4009]
        [--with SOURCE,...]   # the base residual and these sources alone, every other mismatch off

Protocol: one set-up (the world's base residual drawn once, from ``--setup-seed``, the same in every
episode; every other source of the world drawn per episode), the wrench and the probe, true offsets
drawn at random, the five named pokes aimed from the estimate so far (the honest protocol), no
``--noise`` beyond the world's own. Each episode's final estimate is its start
(:func:`multiscope.estimator.base_calibration.calibrate_from_episodes`); the base is calibrated
from the first 1, 2, 5 and 10 episodes and scored against the world's draw (the truth, for scoring
only): the translation error at the pokes' mean probe position (mm), the rotation error (deg),
the reported standard deviations, and the tool's mean error before and after.

Episodes, truths and estimates are written to OUT as they finish; a rerun resumes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from multiscope.arms import ARMS
from multiscope.episode import load_episode, save_episode
from multiscope.estimator.base_calibration import calibrate_from_episodes
from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.evaluate import pose_errors
from multiscope.models import load_model
from multiscope.sim.world_spec import MISMATCHES, load_world


def setup_world(world: str, setup_seed: int, out: Path, keep: list[str] | None = None) -> Path:
    """``world`` with its base residual drawn once from ``setup_seed``, written under ``out``; with ``keep``,
    every other mismatch but those switched off (what the robot states stays)."""
    data = load_world(world).to_dict()
    if not data["base_residual"].get("enabled"):
        raise SystemExit(f"--world {world}: its base_residual is off; nothing to calibrate")
    if keep is not None:
        unknown = sorted(set(keep) - set(MISMATCHES))
        if unknown:
            raise SystemExit(f"--with {','.join(unknown)}: expected sources among {', '.join(MISMATCHES)}")
        for source in MISMATCHES:
            if source != "base_residual" and source not in keep:
                data[source]["enabled"] = False
    data["base_residual"]["setup_seed"] = int(setup_seed)
    data["name"] = f"{data['name']}-setup{setup_seed}"
    path = out / "world.yaml"
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def episode(seed: int, world: Path, out: Path, models: dict) -> tuple[Path, dict, dict]:
    """The episode of ``seed`` (simulated, or read back), its true draw and its final estimate."""
    from multiscope.experiments.simulated import episode_meta
    from multiscope.robot.config import load_robot_config
    from multiscope.session import PokeSession, drive
    from multiscope.sim.executor import SimExecutor, true_offsets
    from multiscope.sim.mismatch import draw_world

    folder = out / f"seed{seed}"
    done = folder / "estimate.json"
    if done.is_file():
        saved = json.loads(done.read_text())
        return folder / "episode.json", saved["truth"], {a: np.array(v) for a, v in saved["estimate"].items()}
    robot = load_robot_config()
    drawn = draw_world(world, seed)
    true_models = drawn.true_models(models)
    poses = true_offsets(true_models, drawn.true_robot(robot), {"tool": None, "probe": None}, True, seed, world=drawn)
    with SimExecutor(true_models, poses, robot=drawn.true_robot(robot), seed=seed, world=drawn) as sim:
        session = PokeSession(robot, models, q_tool=sim.q_tool, widths=sim.widths, config=EstimatorConfig(seed=seed),
                              seed=seed)
        recorded = drive(session, sim)
        recorded.meta.update(episode_meta(session, sim, seed, "named", "estimate"))
        truth = sim.truth()
    folder.mkdir(parents=True, exist_ok=True)
    save_episode(recorded, folder / "episode.json")
    estimate = {arm: session.last.poses[arm].tolist() for arm in ARMS}
    record = {"truth": {"poses": {a: truth.poses[a].tolist() for a in ARMS},
                        "base_residual": truth.meta["world"]["draws"]["base_residual"]},
              "estimate": estimate}
    done.write_text(json.dumps(record))
    return folder / "episode.json", record["truth"], {a: np.array(v) for a, v in estimate.items()}


def base_errors(motion: np.ndarray, draw: dict, pivot: np.ndarray, W_T_base: np.ndarray) -> tuple[float, float]:
    """The calibrated motion against the true one: translation error at ``pivot`` (mm), rotation error (deg)."""
    R = Rotation.from_rotvec(draw["rotation_vector_rad"]).as_matrix()
    true = np.eye(4)
    true[:3, :3] = R
    b = W_T_base[:3, 3]
    true[:3, 3] = b - R @ b + np.asarray(draw["translation_m"])  # turned about the base's origin, then moved
    diff = np.linalg.inv(true) @ motion
    at_pivot = diff[:3, :3] @ pivot + diff[:3, 3] - pivot
    return 1000 * float(np.linalg.norm(at_pivot)), float(np.rad2deg(Rotation.from_matrix(diff[:3, :3]).magnitude()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/base-from-episodes"))
    p.add_argument("--world", default="realistic")
    p.add_argument("--setup-seed", type=int, default=1)
    p.add_argument("--seeds", default="4000-4009")
    p.add_argument("--counts", default="1,2,5,10")
    p.add_argument("--with", dest="keep", default=None,
                   help="comma-separated world sources kept on beside the base residual, every other mismatch off "
                        "('none': the base residual alone; default: the world as it is)")
    args = p.parse_args()
    from multiscope.robot.config import load_robot_config

    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    keep = None if args.keep is None else [k for k in args.keep.split(",") if k and k != "none"]
    world = setup_world(args.world, args.setup_seed, args.out, keep)
    models = {"tool": load_model("wrench"), "probe": load_model("probe")}
    runs = []
    for seed in seeds:
        runs.append(episode(seed, world, args.out, models))
        print(f"episode seed {seed}: ready", flush=True)
    W_T_base = load_robot_config().arm("probe").W_T_base
    print(f"\nworld {world} (base residual drawn once from setup seed {args.setup_seed}); seeds {seeds[0]}-{seeds[-1]}")
    print("| episodes | pokes | base error at the pokes (mm) | rotation error (deg) | stated sd (mm, deg) | "
          "tool cm before -> after | chi2 before -> after |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for n in [int(c) for c in args.counts.split(",") if int(c) <= len(runs)]:
        chosen = runs[:n]
        episodes = [load_episode(path) for path, _, _ in chosen]
        cal = calibrate_from_episodes(episodes, [models] * n, EstimatorConfig(), starts=[s for _, _, s in chosen])
        trans, rot = base_errors(cal.motion, chosen[0][1]["base_residual"], cal.pivot, W_T_base)
        before = np.mean([pose_errors(s["tool"], np.array(t["poses"]["tool"]))[0] for _, t, s in chosen])
        after = np.mean([pose_errors(ps["tool"], np.array(t["poses"]["tool"]))[0] for (_, t, _), ps in zip(chosen, cal.poses)])
        sd = (1000 * float(np.linalg.norm(cal.sigma[:3])), float(np.rad2deg(np.linalg.norm(cal.sigma[3:]))))
        rows.append({"episodes": n, "pokes": cal.pokes, "base_error_mm": trans, "rotation_error_deg": rot,
                     "stated_sd_mm": sd[0], "stated_sd_deg": sd[1], "tool_cm_before": before, "tool_cm_after": after,
                     "chi2_before": cal.chi2_before, "chi2_after": cal.chi2_after})
        print(f"| {n} | {cal.pokes} | {trans:.2f} | {rot:.3f} | {sd[0]:.2f}, {sd[1]:.3f} | {before:.2f} -> {after:.2f} | "
              f"{cal.chi2_before:.0f} -> {cal.chi2_after:.0f} |", flush=True)
    true_draw = runs[0][1]["base_residual"]
    print(f"\nthe true residual: {1000 * np.linalg.norm(true_draw['translation_m']):.2f} mm, "
          f"{np.rad2deg(np.linalg.norm(true_draw['rotation_vector_rad'])):.3f} deg (about the probe arm's base)")
    (args.out / "summary.json").write_text(json.dumps({"world": str(world), "seeds": seeds, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
