"""Running the estimator on an episode: the entry point for users' own data.

``estimate_episode(episode, models)`` builds each arm's estimator view of its
object (samples, SDF, finger points at the recorded gripper width), converts
the episode's joint positions into E poses by forward kinematics, and runs
MultiSCOPE. ``estimate_to_dict`` turns the result into the JSON that
``multiscope estimate`` writes.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from multiscope.episode import Episode
from multiscope.errors import EpisodeError
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.multiscope import ARMS, ActionEstimate, MultiScope, ObjectSetup
from multiscope.estimator.observations import observations_from_episode
from multiscope.models.object_model import ObjectModel
from multiscope.prior import DEFAULT_PRIOR, PoseBox
from multiscope.robot.hand import GraspRule

RESULT_FORMAT = "multiscope.estimate"
RESULT_VERSION = 1


def object_setup(model: ObjectModel, gripper_width: float, config: EstimatorConfig, prior: PoseBox) -> ObjectSetup:
    """The estimator's view of one held object, with the finger geometry at ``gripper_width`` (m)."""
    geometry = ObjectGeometry.from_model(model, config.clp_motion_radius)
    return ObjectSetup(geometry=geometry, prior=prior, grasp=GraspRule(model.sdf, gripper_width))


def estimate_episode(episode: Episode, models: dict[str, ObjectModel], config: EstimatorConfig | None = None,
                     *, actions: list[int] | None = None, prior: dict[str, PoseBox] | None = None,
                     on_action: Callable[[int, ActionEstimate], None] | None = None,
                     source: str = "episode") -> tuple[list[ActionEstimate], MultiScope]:
    """Estimate both in-hand poses from an episode, one estimate after each action used.

    Args:
        episode: observations only (never truth).
        models: arm -> ObjectModel of the object it holds.
        actions: 0-based indices of the episode's actions to use, in order (default: all).
        prior: arm -> PoseBox (default :data:`multiscope.prior.DEFAULT_PRIOR`).
        on_action: called with ``(index, estimate)`` as each action finishes.
        source: names the episode in error messages (its file, usually).

    Actions whose wrenches show no contact are skipped (see
    :func:`multiscope.estimator.observations.contact_problem`); the estimator's
    ``skipped`` lists them as ``(index, reason)``, and each estimate's ``action``
    says which episode action it follows.

    Raises:
        ConfigError: ``actions`` empty or out of range for the episode.
        EpisodeError: no action made contact.
    """
    config = (config or EstimatorConfig()).validate()
    prior = prior or DEFAULT_PRIOR
    setups = {arm: object_setup(models[arm], float(np.median(episode.gripper_widths[arm])), config, prior[arm])
              for arm in ARMS}
    skipped: list[tuple[int, str]] = []
    observations = observations_from_episode(episode, config, actions=actions, source=source, skipped=skipped)
    if not observations:
        raise EpisodeError(f"{source}: no action made contact ({'; '.join(f'action {a + 1}: {why}' for a, why in skipped[:3])})")
    estimator = MultiScope(setups, config)
    estimator.skipped = skipped
    return estimator.run(observations, on_action=on_action), estimator


def estimate_to_dict(estimates: list[ActionEstimate], config: EstimatorConfig, actions: list[int] | None = None) -> dict:
    """A JSON-ready record of the estimates (poses in m and rad, as ``[x, z, theta]``)."""
    steps = []
    for i, est in enumerate(estimates):
        steps.append({
            "action": int(est.action) if est.action >= 0 else (int(actions[i]) if actions is not None else i),
            **{arm: {"estimate": est.poses[arm].tolist(), "spread": est.spread[arm].tolist(),
                     "contact_E": est.contact_E[arm].tolist()} for arm in ARMS},
            "score": est.score,
            "memory_dropout": est.dropped,
            "runtime_s": est.runtime_s,
        })
    final = estimates[-1] if estimates else None
    return {
        "format": RESULT_FORMAT,
        "version": RESULT_VERSION,
        "steps": steps,
        "final": {arm: {"estimate": final.poses[arm].tolist(), "spread": final.spread[arm].tolist()} for arm in ARMS}
        if final else None,
        "config": config.to_dict(),
    }
