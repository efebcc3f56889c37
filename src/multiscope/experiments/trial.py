"""One simulated MultiSCOPE trial: poke, estimate, aim the next poke, evaluate (the README's main job).

The estimator sees only the episode; the truth is used afterwards, for the errors.
How each poke is aimed is the trial's ``aim`` (:mod:`multiscope.planning.belief`):

- ``estimate`` (the default, what a robot would do): the first poke is planned
  from the nominal grasp; after each poke the estimator updates (one
  :meth:`~multiscope.estimator.multiscope.MultiScope.update`, on that poke alone)
  and the next poke is planned from its estimate;
- ``nominal``: every poke from the nominal grasp (the paper's open loop), then the
  estimator runs over the episode;
- ``truth``: the oracle, planned from the true poses (the paper's protocol with
  its zero offsets, and comparisons).

The record's ``task_success`` is the bolt task (:mod:`multiscope.task`) done with the
final tool estimate: true or false for the wrench, None (null) for a tool without a
jaw; ``task`` holds the outcome (why, how far in, how much clearance).

A poke that touched nothing gives the estimator nothing (it is skipped from the
wrench, as a robot would); the trial still records it, with what it touched, and
the estimate stays where it was.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from multiscope.arms import ARMS
from multiscope.errors import ConfigError
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.credible import CHI2_3_90, belief_covariance, normalised_error
from multiscope.estimator.multiscope import ActionEstimate, MultiScope
from multiscope.experiments.evaluate import pose_errors
from multiscope.experiments.record import (TRIAL_FORMAT, TRIAL_VERSION, ABSENT, FinalArm, TrialArm, TrialFinal,
                                           TrialRecord, TrialStep)
from multiscope.models import load_model
from multiscope.models.object_model import ObjectModel
from multiscope.planning.belief import DEFAULT_AIM
from multiscope.planning.targets import has_named_targets, named_specs
from multiscope.robot.config import load_robot_config
from multiscope.session import CHOICES, PokeSession
from multiscope.task import task_for_trial

DEFAULT_CHOSEN_ACTIONS = 5  # pokes for a tool without a named set



@dataclass
class TrialSpec:
    """What to simulate: objects, true offsets, actions, how they are aimed, sensor noise, seed."""

    tool: str = "wrench"
    probe: str = "probe"
    seed: int = 0
    offset: tuple[float, float, float] | None = None  # tool's true offset; None with random_offset False = zero
    probe_offset: tuple[float, float, float] | None = None
    random_offset: bool = False
    actions: str | int = "named"
    use_actions: list[int] | None = None  # subset of the episode's actions given to the estimator
    noise: float = 0.0
    aim: str = DEFAULT_AIM
    choice: str = "robust"  # how chosen pokes are picked: robust (and new), information (--active), random
    until: object = None  # a credible.Tolerance: stop poking once both 90 % regions are inside it
    world: str = "ideal"  # the world apart from the model: ideal, realistic or a world file (multiscope.sim.world_spec)


def has_named_actions(model: ObjectModel) -> bool:
    """Whether the planner has a named poke set for this (built-in) tool."""
    return has_named_targets(model)


def _bound(estimator: MultiScope, observations: list, truth, config: EstimatorConfig) -> dict | None:
    """The Cramér–Rao bound on both poses from the pokes the estimator used (scoring only: it reads the truth)."""
    from multiscope.estimator.bounds import bound_summary, pose_crlb

    if not observations:
        return None
    idx = [ob.action for ob in observations]
    poses = {arm: np.asarray(truth.poses[arm], dtype=float) for arm in ARMS}
    try:
        cov = pose_crlb(estimator.objects, observations, poses, truth.contact_points_W[idx],
                        truth.forces_W["tool"][idx], config)
    except np.linalg.LinAlgError:
        return None
    return bound_summary(cov)


#: A refinement started at the truth that ends this much (whitened cost) below the estimate's own
#: fits the pokes better: the estimate is a failure of the global search, not of the likelihood.
SEARCH_MARGIN = 1.0


def search_gap(objects: dict, observations: list, true_poses: dict[str, np.ndarray], final: dict[str, np.ndarray],
               config: EstimatorConfig) -> dict | None:
    """Scoring only (it reads the truth): did the pokes prefer the truth to the estimate?

    The joint refinement (:func:`multiscope.estimator.refine.refine`) over every poke used, once
    started at the final estimate and once at the true poses. Where the truth's refinement ends
    at a lower whitened cost than the estimate's (by :data:`SEARCH_MARGIN`), the pokes fit the
    truth better and the global search missed it; where it does not, the pokes themselves leave
    the estimate as good an explanation. (Both refinements are local: from the truth it stays
    near the truth, so its error is no estimate of what a perfect search would reach.)
    """
    from multiscope.estimator.refine import refine

    if not observations:
        return None
    found = refine(objects, observations, final, config)
    poses = {arm: np.asarray(true_poses[arm], dtype=float) for arm in ARMS}
    at_truth = refine(objects, observations, poses, config)
    if found is None or at_truth is None:
        return None
    errors = {arm: pose_errors(at_truth.poses[arm], poses[arm]) for arm in ARMS}
    return {"estimate_cost": found.cost, "truth_start_cost": at_truth.cost,
            "truth_preferred": bool(at_truth.cost < found.cost - SEARCH_MARGIN),
            "truth_start": {arm: {"trans_err_cm": errors[arm][0], "rot_err_deg": errors[arm][1]} for arm in ARMS}}


def _step(a: int, executed, est: ActionEstimate | None, current: ActionEstimate | None, why: str | None,
          true_poses: dict[str, np.ndarray], on_action: Callable[[int, dict], None] | None) -> TrialStep:
    """Poke ``a``'s step of the record: what the simulator says happened (scoring only), the estimate
    after it (``current``: the latest, ``est`` if this poke gave one) and its errors against the truth."""
    info = {"name": executed.plan.target.name, **executed.truth_dict()}
    arms = {}
    for arm in ARMS:
        if current is None:
            arms[arm] = TrialArm(estimate=None, spread=None, trans_err_cm=None, rot_err_deg=None, particles=[])
            continue
        trans, rot = pose_errors(current.poses[arm], true_poses[arm])
        cov = belief_covariance(current, arm)
        nees = normalised_error(current.poses[arm], true_poses[arm], cov)
        arms[arm] = TrialArm(estimate=current.poses[arm].tolist(), spread=current.spread[arm].tolist(),
                             covariance=cov.tolist(), nees=nees, in_90=bool(nees <= CHI2_3_90),
                             trans_err_cm=trans, rot_err_deg=rot, particles=current.particles[arm].tolist())
    step = TrialStep(action=a, name=info["name"], contact=info.get("contact", "tool"),
                     slipped=bool(info.get("slipped", False)), used=est is not None,
                     memory_dropout=bool(est.dropped) if est is not None else False,
                     runtime_s=est.runtime_s if est is not None else 0.0,
                     stage_s=dict(est.stage_s) if est is not None else {},
                     skipped=why if why else ABSENT, detail=info["detail"] if info.get("detail") else ABSENT,
                     fit=current.fit.to_dict() if current is not None and current.fit is not None else ABSENT,
                     tool=arms["tool"], probe=arms["probe"],
                     weights=current.weights.tolist() if current is not None else [])
    if on_action is not None:
        on_action(a, step.to_dict())
    return step


def run_trial(spec: TrialSpec, config: EstimatorConfig | None = None,
              models: dict[str, ObjectModel] | None = None,
              on_action: Callable[[int, dict], None] | None = None) -> dict:
    """Run one trial and return its JSON-ready record (see the README for the fields).

    ``on_action(i, step)`` is called as each poke's step is recorded.

    The trial runs with one BLAS/OpenMP thread (:func:`threadpoolctl.threadpool_limits`): how
    many threads a library splits a product over can change its last bits, and a trial must
    give the same record in this process, a local worker or a Ray task (which starts with one
    thread), as a sweep's resume relies on. Its matrices are small: one thread costs nothing.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _run_trial(spec, config, models, on_action)


def _run_trial(spec: TrialSpec, config: EstimatorConfig | None, models: dict[str, ObjectModel] | None,
               on_action: Callable[[int, dict], None] | None) -> dict:
    from multiscope.estimator.api import estimate_episode
    from multiscope.experiments.simulated import episode_meta  # the simulator is needed for trials only
    from multiscope.sim.executor import SimExecutor, true_offsets
    from multiscope.sim.mismatch import draw_world

    config = config or EstimatorConfig(seed=spec.seed)
    t_start = time.perf_counter()
    models = models or {"tool": load_model(spec.tool), "probe": load_model(spec.probe)}
    t_models = time.perf_counter()
    actions = spec.actions
    if actions == "named" and not has_named_actions(models["tool"]):
        actions = DEFAULT_CHOSEN_ACTIONS  # a user's tool: pokes chosen for its mesh
    planned = len(named_specs(models["tool"].name)) if actions == "named" else int(actions)
    max_pokes = None
    if spec.use_actions is not None:
        bad = [a + 1 for a in spec.use_actions if not 0 <= a < planned]
        if not spec.use_actions or bad:
            raise ConfigError(f"--use-actions: action {bad[0] if bad else '(none)'} requested, but the trial has "
                              f"{planned} actions (choose from 1..{planned})")
        max_pokes = max(spec.use_actions) + 1  # no poke after the last one used
    if spec.choice not in CHOICES:
        raise ConfigError(f"choice: expected one of {', '.join(CHOICES)}, got {spec.choice!r}")
    active = spec.choice != "robust"
    if (active or spec.until is not None) and spec.aim != "estimate":
        raise ConfigError("--active and --until choose pokes from the estimate: they need --aim estimate")
    if active and actions == "named":
        actions = DEFAULT_CHOSEN_ACTIONS
    robot = load_robot_config()  # as the robot believes it; the world's draw makes the true one
    world = draw_world(spec.world, spec.seed)
    true_robot, true_models = world.true_robot(robot), world.true_models(models)
    poses = true_offsets(true_models, true_robot, {"tool": spec.offset, "probe": spec.probe_offset},
                         spec.random_offset, spec.seed, world=world)
    steps: list[TrialStep] = []
    estimate_s = 0.0
    with SimExecutor(true_models, poses, robot=true_robot, noise=spec.noise, seed=spec.seed, world=world) as sim:
        session = PokeSession(robot, models, q_tool=sim.q_tool, widths=sim.widths, config=config, actions=actions,
                              choice=spec.choice, aim=spec.aim, seed=spec.seed, use_actions=spec.use_actions,
                              until=spec.until, max_pokes=max_pokes, noise=spec.noise,
                              oracle=poses if spec.aim == "truth" else None)
        last = None
        # Each poke's step is scored as it lands (the truth stays here, on the scoring side: the
        # session plans and estimates from what the executor measured alone).
        while (poke := session.next_poke()) is not None:
            step = session.observe(poke, sim.execute(poke))
            if session.estimator is not None:
                last = step.estimate if step.estimate is not None else last
                estimate_s += step.estimate.runtime_s if step.estimate is not None else 0.0
                steps.append(_step(step.action, sim.executed[step.action], step.estimate, last, step.skipped,
                                   poses, on_action))
        episode = session.episode
        episode.meta.update(episode_meta(session, sim, spec.seed, actions, spec.aim))
        truth = sim.truth()
    if session.estimator is not None:
        initial = session.initial_poses
        estimator, state = session.estimator, session.state
    else:
        used = spec.use_actions if spec.use_actions is not None else list(range(episode.n_actions))
        ests, estimator = estimate_episode(episode, models, config, actions=used,
                                           source=f"simulated {models['tool'].name} episode")
        by_action = {est.action: est for est in ests}
        reasons = dict(estimator.skipped)
        for a in range(episode.n_actions):
            est = by_action.get(a)
            last = est if est is not None else last
            estimate_s += est.runtime_s if est is not None else 0.0
            steps.append(_step(a, sim.executed[a], est, last,
                               None if est is not None else reasons.get(a, "not used (--use-actions)"), poses,
                               on_action))
        initial = estimator.initial_poses
        state = estimator.state
    t_end = time.perf_counter()
    observations_used = [m.observation for m in state.memory if m.observation is not None]  # the pokes the estimate used
    bound = _bound(estimator, observations_used, truth, config)
    steps.sort(key=lambda step: step.action)
    truth_poses = {arm: np.asarray(truth.poses[arm], dtype=float) for arm in ARMS}
    if last is None:
        from multiscope.errors import EpisodeError

        raise EpisodeError(f"trial {spec.tool} seed {spec.seed}: no poke touched the tool, nothing to estimate "
                           f"({'; '.join(s.detail or s.contact for s in steps)})")
    contacts = [s.contact for s in steps]
    last_arm = {arm: steps[-1].arm(arm) for arm in ARMS}
    final = TrialFinal(**{arm: FinalArm(estimate=last_arm[arm].estimate, spread=last_arm[arm].spread,
                                        trans_err_cm=last_arm[arm].trans_err_cm, rot_err_deg=last_arm[arm].rot_err_deg)
                          for arm in ARMS})
    # The bolt task with the final tool estimate (paper Sec. IV-D); None for a tool without a jaw.
    task = task_for_trial(models["tool"], np.asarray(final.tool.estimate), truth_poses["tool"])
    final_poses = {arm: np.asarray(final.arm(arm).estimate) for arm in ARMS}
    search = search_gap(estimator.objects, observations_used, truth.poses, final_poses, config)
    record = TrialRecord(
        format=TRIAL_FORMAT,
        version=TRIAL_VERSION,
        tool=models["tool"].name,
        probe=models["probe"].name,
        seed=spec.seed,
        noise=spec.noise,
        aim=spec.aim,
        choice=spec.choice if not isinstance(actions, str) else "named",
        until=None if spec.until is None else {"translation_m": spec.until.translation,
                                               "rotation_rad": spec.until.rotation},
        offsets="random" if spec.random_offset else ("given" if spec.offset is not None else "zero"),
        losses=config.losses.letters(),
        actions=[s.name for s in steps],
        contact_rate=contacts.count("tool") / len(contacts),
        skipped_targets=episode.meta.get("skipped", []),
        truth={arm: truth_poses[arm].tolist() for arm in ARMS},
        initial={arm: np.asarray(initial[arm]).tolist() for arm in ARMS} if initial is not None else None,
        steps=steps,
        final=final,
        bound=bound,
        search=search,
        task_success=None if task is None else bool(task.success),
        task=None if task is None else task.to_dict(),
        runtime_s=t_end - t_start,
        timing_s={"models": t_models - t_start, "simulate": t_end - t_models - estimate_s, "estimate": estimate_s},
        config=config.to_dict(),
    )
    if not world.is_ideal:  # an ideal world leaves the record as it was, to the bit
        record.world = truth.meta["world"]
    return record.to_dict()
