"""Running the estimator on an episode: the entry point for users' own data.

``estimate_episode(episode, models)`` builds each arm's estimator view of its
object (samples, SDF, finger points at the recorded gripper width), converts
the episode's joint positions into E poses by forward kinematics, and runs
MultiSCOPE. :class:`multiscope.estimator.result.EstimateResult` is the JSON that
``multiscope estimate`` writes.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from multiscope.arms import ARMS
from multiscope.episode import Episode
from multiscope.errors import EpisodeError
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.driver import Driver
from multiscope.estimator.credible import Tolerance
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.inputs import check_estimation_inputs
from multiscope.estimator.multiscope import ActionEstimate, MultiScope, ObjectSetup
from multiscope.estimator.observations import observations_from_episode
from multiscope.models.object_model import ObjectModel
from multiscope.prior import DEFAULT_PRIOR, PoseBox
from multiscope.robot.hand import GraspRule
from multiscope.robot.mount import Mount, MountRule

from multiscope.estimator.result import RESULT_FORMAT, RESULT_VERSION  # noqa: F401 - where they used to be

#: The pair score is a sum of losses each divided by its noise-widened scale, so it
#: grows with every action. On simulated episodes whose data are right (4 tools,
#: 6 seeds, sensor noise 0, 5 and 8 %) the final score stayed below 9 per action;
#: on episodes whose wrenches cannot come from the objects (random wrenches, a
#: flipped torque) it was 20 to 80. Above this many per action, the data fit no
#: pose well and the result says so.
MAX_SCORE_PER_ACTION = 20.0


def fit_report(estimates: list[ActionEstimate]) -> dict:
    """How well the final estimate explains the data: ``score``, ``actions``, ``score_per_action``,
    ``limit_per_action`` (:data:`MAX_SCORE_PER_ACTION`), ``fits`` and, when it does not, ``warning``;
    ``chi2_test``, the refined fit's chi-square test (:class:`~multiscope.estimator.consistency.FitTest`), when
    a refinement ran.

    An infinite final score (no candidate pair was a valid grasp) never fits.
    """
    n = len(estimates)
    score = float(estimates[-1].score) if estimates else float("inf")
    per_action = score / max(n, 1)
    fits = bool(np.isfinite(score) and per_action <= MAX_SCORE_PER_ACTION)
    report = {"score": score if np.isfinite(score) else None, "actions": n,
              "score_per_action": per_action if np.isfinite(per_action) else None,
              "limit_per_action": MAX_SCORE_PER_ACTION, "fits": fits}
    last_test = getattr(estimates[-1], "fit", None) if estimates else None
    if last_test is not None:
        # The refined fit's chi-square test against the stated noise (estimator/consistency.py).
        report["chi2_test"] = last_test.to_dict()
    if not fits:
        shown = f"{per_action:.1f} per action" if np.isfinite(per_action) else "infinite (no valid grasp)"
        report["warning"] = (f"the data fit no pose well: the final score is {shown}, far above the "
                             f"{MAX_SCORE_PER_ACTION:g} that the stated sensor noise allows; check the episode's "
                             "objects, robot description and wrench frames before trusting this estimate")
    return report


def object_setup(model: ObjectModel, gripper_width: float, config: EstimatorConfig, prior: PoseBox,
                 mount: Mount | None = None) -> ObjectSetup:
    """The estimator's view of one held object, with the finger geometry at ``gripper_width`` (m).

    An object on a rigid ``mount`` (an arm with ``"fixed": true``) has no fingers: its
    grasp rule is the mount's (:class:`multiscope.robot.mount.MountRule`).
    """
    geometry = ObjectGeometry.from_model(model, config.clp_motion_radius)
    rule = (GraspRule(model.sdf, gripper_width, finger_grid=config.grasp_finger_grid, pad_grid=config.grasp_pad_grid)
            if mount is None else MountRule(model.sdf, mount))
    return ObjectSetup(geometry=geometry, prior=prior, grasp=rule)


#: Prior poses tried per arm by :func:`grasp_problem` (the filter's own prior sampling tries up to ~6000).
GRASP_CHECK_SAMPLES = 4096


def grasp_problem(episode: Episode, models: dict[str, ObjectModel], config: EstimatorConfig,
                  prior: dict[str, PoseBox], source: str) -> str | None:
    """Why some arm's object has no valid grasp anywhere in its prior (None if each has one).

    The grasp rule is the estimator's (:func:`object_setup`: the fingers at the recorded median
    width, or the arm's mount). When the other arm's object would fit each hand instead, the
    message says the tool and probe look swapped.
    """
    robot = episode.robot_config()

    def fits(model: ObjectModel, arm: str) -> bool:
        mount = robot.arm(arm).mount
        rule = (GraspRule(model.sdf, float(np.median(episode.gripper_widths[arm])),
                          finger_grid=config.grasp_finger_grid, pad_grid=config.grasp_pad_grid)
                if mount is None else MountRule(model.sdf, mount))
        rng = np.random.default_rng(0)
        for _ in range(GRASP_CHECK_SAMPLES // 256):  # in batches: a graspable object stops at the first
            if rule.valid(prior[arm].sample(rng, 256)).any():
                return True
        return False

    for arm, other in (("tool", "probe"), ("probe", "tool")):
        if fits(models[arm], arm):
            continue
        width = 1000 * float(np.median(episode.gripper_widths[arm]))
        held = "on its mount" if robot.arm(arm).mount is not None else f"in fingers {width:.1f} mm apart"
        if fits(models[other], arm) and fits(models[arm], other):
            hint = (f"; {models[other].name} would fit this hand and {models[arm].name} the other: are the tool and "
                    "probe swapped (objects.tool and objects.probe, or --tool and --probe)?")
        else:
            hint = f"; check objects.{arm}, its mesh's units and the recorded gripper width"
        return (f"{source}: objects.{arm}: no pose in the {arm} arm's prior is a valid grasp of {models[arm].name} "
                f"held {held}{hint}")
    return None


def episode_prior(episode: Episode) -> dict[str, PoseBox]:
    """arm -> the prior box the episode's robot description states for it, else the default."""
    robot = episode.robot_config()
    return {arm: robot.arm(arm).prior or DEFAULT_PRIOR[arm] for arm in ARMS}


def estimate_episode(episode: Episode, models: dict[str, ObjectModel], config: EstimatorConfig | None = None,
                     *, actions: list[int] | None = None, prior: dict[str, PoseBox] | None = None,
                     on_action: Callable[[int, ActionEstimate], None] | None = None,
                     source: str = "episode") -> tuple[list[ActionEstimate], Driver]:
    """Estimate both in-hand poses from an episode, one estimate after each action used.

    Args:
        episode: observations only (never truth).
        models: arm -> ObjectModel of the object it holds.
        actions: 0-based indices of the episode's actions to use, in order (default: all).
        prior: arm -> PoseBox (default: what the episode's robot description states, else
            :data:`multiscope.prior.DEFAULT_PRIOR`).
        on_action: called with ``(index, estimate)`` as each action finishes.
        source: names the episode in error messages (its file, usually).

    Actions whose wrenches show no contact are skipped (see
    :func:`multiscope.estimator.observations.contact_problem`); the returned
    :class:`~multiscope.estimator.driver.Driver`'s ``skipped`` lists them as
    ``(index, reason)`` (its ``estimator``, ``state`` and ``initial_poses`` are the
    rest of the run), and each estimate's ``action`` says which episode action it follows.

    Raises:
        ConfigError: ``actions`` empty or out of range for the episode.
        EpisodeError: no action made contact, or the hands are too far apart for the objects to touch
            (:func:`multiscope.estimator.inputs.check_estimation_inputs`).
    """
    config = (config or EstimatorConfig()).validate()
    driver = Driver(episode_estimator(episode, models, config, prior=prior, source=source), config, source)
    return driver.feed(episode, actions, on_action=on_action, require_contact=True), driver


def episode_estimator(episode: Episode, models: dict[str, ObjectModel], config: EstimatorConfig,
                      *, prior: dict[str, PoseBox] | None = None, source: str = "episode") -> MultiScope:
    """The estimator for an episode's objects and grippers (its inputs checked), before any action."""
    prior = prior or episode_prior(episode)
    check_estimation_inputs(episode, models, source, prior)
    problem = grasp_problem(episode, models, config, prior, source)
    if problem:
        raise EpisodeError(problem)
    widths = {arm: float(np.median(episode.gripper_widths[arm])) for arm in ARMS}
    return make_estimator(models, widths, episode.robot_config(), config, prior)


def make_estimator(models: dict[str, ObjectModel], widths: dict[str, float], robot, config: EstimatorConfig,
                   prior: dict[str, PoseBox]) -> MultiScope:
    """The estimator for two held objects, before any action: the one way every driver sets it up.

    ``widths``: arm -> the gripper opening (m) the fingers are modelled at; ``robot``: the
    :class:`~multiscope.robot.config.RobotConfig` (an arm on a rigid mount gets the mount's rule).
    """
    setups = {arm: object_setup(models[arm], float(widths[arm]), config, prior[arm], robot.arm(arm).mount)
              for arm in ARMS}
    return MultiScope(setups, config)


def estimate_to_dict(estimates: list[ActionEstimate], config: EstimatorConfig, actions: list[int] | None = None,
                     tolerance: Tolerance | None = None, *, robot=None) -> dict:
    """The JSON of :meth:`multiscope.estimator.result.EstimateResult.from_estimates` (poses in m and rad, as
    ``[x, z, theta]``, and as xyz + quaternion in E and in the ee link of ``robot``: default
    :func:`multiscope.robot.config.load_robot_config`'s)."""
    from multiscope.estimator.result import EstimateResult
    from multiscope.robot.config import load_robot_config

    return EstimateResult.from_estimates(estimates, config, actions, tolerance,
                                         robot=robot if robot is not None else load_robot_config()).to_dict()
