"""One simulated MultiSCOPE trial: simulate, estimate, evaluate (the README's main job).

The estimator sees only the episode; the truth is used afterwards, for the errors.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from multiscope.estimator.api import estimate_episode
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.multiscope import ARMS, ActionEstimate
from multiscope.experiments.evaluate import pose_errors
from multiscope.models import load_model
from multiscope.models.object_model import ObjectModel

DEFAULT_RANDOM_ACTIONS = 5  # pokes for a tool without a named set

TRIAL_FORMAT = "multiscope.trial"
TRIAL_VERSION = 1


@dataclass
class TrialSpec:
    """What to simulate: objects, true offsets, actions, sensor noise, seed."""

    tool: str = "wrench"
    probe: str = "probe"
    seed: int = 0
    offset: tuple[float, float, float] | None = None  # tool's true offset; None with random_offset False = zero
    probe_offset: tuple[float, float, float] | None = None
    random_offset: bool = False
    actions: str | int = "named"
    use_actions: list[int] | None = None  # subset of the episode's actions given to the estimator
    noise: float = 0.0


def has_named_actions(model: ObjectModel) -> bool:
    """Whether the simulator has a named poke set for this (built-in) tool."""
    from multiscope.sim.actions import NAMED_TOOLS

    return model.info.get("source") == "built-in" and model.name in NAMED_TOOLS


def run_trial(spec: TrialSpec, config: EstimatorConfig | None = None,
              models: dict[str, ObjectModel] | None = None,
              on_action: Callable[[int, dict], None] | None = None) -> dict:
    """Run one trial and return its JSON-ready record (see the README for the fields)."""
    from multiscope.sim import simulate_episode  # the simulator is needed for trials only

    config = config or EstimatorConfig(seed=spec.seed)
    t_start = time.perf_counter()
    models = models or {"tool": load_model(spec.tool), "probe": load_model(spec.probe)}
    t_models = time.perf_counter()
    actions = spec.actions
    if actions == "named" and not has_named_actions(models["tool"]):
        actions = DEFAULT_RANDOM_ACTIONS  # a user's tool: seeded random pokes
    episode, truth = simulate_episode(
        models["tool"], models["probe"],
        tool_offset=spec.offset, probe_offset=spec.probe_offset, random_offset=spec.random_offset,
        actions=actions, noise=spec.noise, seed=spec.seed,
    )
    t_sim = time.perf_counter()
    truth_poses = {arm: np.asarray(truth.poses[arm], dtype=float) for arm in ARMS}
    used = spec.use_actions if spec.use_actions is not None else list(range(episode.n_actions))
    action_names = [truth.actions[a].get("name", f"action {a}") if a < len(truth.actions) else f"action {a}"
                    for a in used]
    steps: list[dict] = []

    def record(i: int, est: ActionEstimate) -> None:
        step = {"action": int(used[i]), "name": action_names[i], "memory_dropout": est.dropped,
                "runtime_s": est.runtime_s}
        for arm in ARMS:
            trans, rot = pose_errors(est.poses[arm], truth_poses[arm])
            step[arm] = {"estimate": est.poses[arm].tolist(), "spread": est.spread[arm].tolist(),
                         "trans_err_cm": trans, "rot_err_deg": rot,
                         "particles": est.particles[arm].tolist()}
        step["weights"] = est.weights.tolist()
        steps.append(step)
        if on_action is not None:
            on_action(i, step)

    estimates, estimator = estimate_episode(episode, models, config, actions=used, on_action=record,
                                            source=f"simulated {models['tool'].name} episode")
    t_est = time.perf_counter()
    initial = {arm: estimator.initial_poses[arm].tolist() for arm in ARMS}
    final = {arm: {k: steps[-1][arm][k] for k in ("estimate", "spread", "trans_err_cm", "rot_err_deg")} for arm in ARMS}
    return {
        "format": TRIAL_FORMAT,
        "version": TRIAL_VERSION,
        "tool": models["tool"].name,
        "probe": models["probe"].name,
        "seed": spec.seed,
        "noise": spec.noise,
        "losses": config.losses.letters(),
        "actions": action_names,
        "truth": {arm: truth_poses[arm].tolist() for arm in ARMS},
        "initial": initial,
        "steps": steps,
        "final": final,
        "task_success": None,
        "runtime_s": t_est - t_start,
        "timing_s": {"models": t_models - t_start, "simulate": t_sim - t_models, "estimate": t_est - t_sim},
        "config": config.to_dict(),
    }
