"""One poke loop, for a robot and for the simulator alike: belief -> choose -> plan -> observe -> update.

A :class:`PokeSession` is what a robot's controller drives::

    session = PokeSession(robot, models, q_tool=q_now, widths=widths_now, seed=0)
    while (poke := session.next_poke()) is not None:
        # go to poke.q_start, then a guarded move along poke.push_W for at most poke.max_travel
        measured = my_robot.execute(poke)          # -> Measurement (joints, widths, wrenches)
        step = session.observe(poke, measured)     # a StepResult: the estimate after it, or why none
        print(step.estimate.poses if step.estimate is not None else step.skipped)
    done = not session.more_pokes_needed(Tolerance(0.002, np.deg2rad(1.0)))   # regions fit, pokes consistent

It holds what the robot knows and nothing else: its set-up (as it believes it), the
two object models, the tool arm's joints (the tool arm holds still) and the gripper
openings, and what each poke measured. :meth:`next_poke` plans from the current
belief (the estimate so far; the nominal grasp before any contact) and returns a
:class:`~multiscope.planning.plan.PlannedPoke` in the robot's terms (the stand-off
joints ``q_start``, the push direction ``push_W`` in W, the travel ``max_travel``,
the believed contact). :meth:`observe` takes a :class:`Measurement` and updates the
estimator on it at once (one :meth:`~multiscope.estimator.multiscope.MultiScope.update`).

The simulator is one executor among others (:class:`multiscope.sim.executor.SimExecutor`:
``execute(poke) -> Measurement``); :func:`drive` runs a session against any executor.

``aim`` says what the plan's belief is: ``"estimate"`` (the estimator's, above),
``"nominal"`` (the nominal grasp at every poke: the paper's open loop; the session
runs no estimator) or ``"truth"`` (the oracle: the true poses, given as ``oracle``;
for the paper's protocol and comparisons only, never on a robot).

Randomness: ``seed`` gives the session its three streams (poke choice, the first
belief's samples, each later belief's samples), split as the simulator of format 2
split them, so that a trial's record is the same as before the loop moved here.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from multiscope.arms import ARMS
from multiscope.episode import Episode, ObjectRef
from multiscope.measurement import Measurement
from multiscope.errors import ConfigError, UnreachableError
from multiscope.models.object_model import ObjectModel
from multiscope.planning.belief import AIMS, PoseBelief
from multiscope.planning.choose import RandomChooser, TargetChooser
from multiscope.planning.plan import PlannedPoke, PlanningScene, plan_poke
from multiscope.planning.targets import PokeTarget, named_targets
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.config import RobotConfig

log = logging.getLogger(__name__)

#: How chosen pokes are picked: robust-and-new (default), expected information (``--active``), random.
CHOICES = ("robust", "information", "random")
#: A chosen poke is taken as soon as the planner predicts it touches the tool this often under the belief.
GOOD_PREDICTION = 0.8


@dataclass(frozen=True)
class PokeOutcome:
    """A poke as the robot knows it afterwards: the plan, where it stopped, whether it felt a contact.

    What :class:`~multiscope.planning.choose.TargetChooser` and the information chooser read
    of the pokes done (``plan``, ``q_probe``, ``travel``, ``measured``).
    """

    plan: PlannedPoke
    q_probe: np.ndarray
    travel: float
    measured: bool


@dataclass
class StepResult:
    """What one poke gave the estimator: its estimate after the poke, or why it gave none."""

    action: int
    estimate: object | None  # an ActionEstimate, or None
    skipped: str | None = None


def object_ref(model: ObjectModel) -> ObjectRef:
    """How an episode names an object: a built-in by name, a mesh file by its path and scale."""
    import os

    info = model.info or {}
    source = info.get("source")
    if not source or source == "built-in":
        return ObjectRef(name=model.name)
    scale = info.get("scale", 1.0)
    # An absolute path: save_episode stores it relative to the episode's own folder.
    mesh = str(info.get("path") or os.path.abspath(source))
    return ObjectRef(name=model.name, mesh=mesh, scale=float(scale) if isinstance(scale, (int, float)) else 1.0)


def as_targets(actions: Sequence) -> list[PokeTarget]:
    """A list of :class:`PokeTarget` or dicts with ``point_O`` and ``push_O`` (tool's O) -> targets, checked."""
    targets = []
    for i, a in enumerate(actions):
        if isinstance(a, PokeTarget):
            targets.append(a)
            continue
        try:
            point = np.asarray(a["point_O"], dtype=float)
            push = np.asarray(a["push_O"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"actions[{i}]: expected a PokeTarget or a dict with point_O and push_O") from None
        if point.shape != (3,) or push.shape != (3,) or not np.all(np.isfinite(np.r_[point, push])):
            raise ConfigError(f"actions[{i}]: point_O and push_O must be 3 finite numbers")
        norm = np.linalg.norm(push)
        if not norm > 0:
            raise ConfigError(f"actions[{i}]: push_O is zero")
        height = a.get("flank_height")
        targets.append(PokeTarget(str(a.get("name", f"action_{i}")), point, push / norm,
                                  None if height is None else float(height), float(a.get("tilt", 0.0))))
    return targets


def session_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The session's (choice, first-belief, later-belief) streams for ``seed``.

    ``SeedSequence(seed).spawn(4)`` children 1 and 3 (the simulator takes 0, the true offsets, and 2,
    the sensor noise) and ``SeedSequence([seed, 7])``: the streams the loop used before it was one.
    """
    children = np.random.SeedSequence(seed).spawn(4)
    return (np.random.default_rng(children[1]), np.random.default_rng(children[3]),
            np.random.default_rng(np.random.SeedSequence([seed, 7])))


class PokeSession:
    """A robot's poke loop: plans each next poke from its belief and updates the belief on what it measured.

    Args:
        robot: the set-up as the robot believes it (its calibration), for planning and the record.
        models: arm -> the :class:`~multiscope.models.object_model.ObjectModel` it holds.
        q_tool: ``(7,)`` the tool arm's joints (it holds still for the whole session).
        widths: arm -> the measured gripper opening (m).
        config: the estimator's configuration (``aim="estimate"``); default ``EstimatorConfig(seed=seed)``.
        actions: ``"named"`` (the tool's named set), an int ``N`` (N pokes chosen from the belief),
            or a list of targets (:func:`as_targets`).
        choice: how chosen pokes are picked (:data:`CHOICES`).
        aim: ``"estimate"``, ``"nominal"`` or ``"truth"`` (see the module docstring).
        oracle: arm -> the pose each plan takes as known, with ``aim="truth"`` only (the true one, for the
            paper's protocol; any other to test planning from a given belief).
        seed: the session's random streams (:func:`session_streams`).
        use_actions: 0-based pokes to give the estimator (the others are measured and recorded only).
        until: a :class:`~multiscope.estimator.credible.Tolerance`: stop once both 90 % regions fit it.
        max_pokes: at most this many planning attempts (each poke, planned or not, counts).
        noise: the sensor noise fraction the information chooser assumes.
        prior: arm -> prior box; default the robot's, else :data:`multiscope.prior.DEFAULT_PRIOR`.
        source: ``Episode.source`` of the record (``"simulation"`` or ``"recording"``).
    """

    def __init__(self, robot: RobotConfig, models: dict[str, ObjectModel], *, q_tool: np.ndarray,
                 widths: dict[str, float], config=None, actions: str | int | Sequence = "named",
                 choice: str = "robust", aim: str = "estimate", oracle: dict[str, np.ndarray] | None = None,
                 seed: int = 0, use_actions: list[int] | None = None, until=None, max_pokes: int | None = None,
                 noise: float = 0.0, prior: dict | None = None, source: str = "simulation"):
        if aim not in AIMS:
            raise ConfigError(f"aim: expected one of {', '.join(AIMS)}, got {aim!r}")
        if (aim == "truth") != (oracle is not None):
            raise ConfigError("aim 'truth' (and only it) plans from the true poses: give them as oracle")
        if choice not in CHOICES:
            raise ConfigError(f"choice: expected one of {', '.join(CHOICES)}, got {choice!r}")
        if (choice != "robust" or until is not None) and aim != "estimate":
            raise ConfigError("--active and --until choose pokes from the estimate: they need --aim estimate")
        self.robot, self.models, self.aim, self.use_actions, self.until = robot, models, aim, use_actions, until
        self.source = source
        self.prior = prior or {arm: robot.arm(arm).prior or DEFAULT_PRIOR[arm] for arm in ARMS}
        self.oracle = oracle
        self._choice_rng, self._plan_rng, self._aim_rng = session_streams(seed)
        self.scene = PlanningScene(robot, models["tool"], models["probe"], np.asarray(q_tool, dtype=float).copy(),
                                   dict(widths))
        self.driver = self.config = None
        if aim == "estimate":
            from multiscope.estimator.api import make_estimator
            from multiscope.estimator.config import EstimatorConfig
            from multiscope.estimator.driver import Driver

            self.config = (config or EstimatorConfig(seed=seed)).validate()
            self.driver = Driver(make_estimator(models, widths, robot, self.config, self.prior), self.config,
                                 "the session's episode")
        self.targets, self.chooser = self._targets(actions, choice, noise)
        budget = len(self.targets) if self.chooser is None else int(actions)
        self.budget = budget if max_pokes is None else min(budget, int(max_pokes))
        self.attempts = 0
        self.finished = False
        self.outcomes: list[PokeOutcome] = []
        self.measurements: list[Measurement] = []
        self.skipped_targets: list[dict] = []
        self.steps: list[StepResult] = []
        self.last = None  # the latest ActionEstimate
        self.episode: Episode | None = None

    @property
    def estimator(self):
        """The :class:`~multiscope.estimator.multiscope.MultiScope` (None unless aim is ``estimate``)."""
        return self.driver.estimator if self.driver is not None else None

    @property
    def state(self):
        """The filter state after the last poke (None unless aim is ``estimate``)."""
        return self.driver.state if self.driver is not None else None

    @property
    def initial_poses(self):
        """arm -> the first update's prior draws (None before one)."""
        return self.driver.initial_poses if self.driver is not None else None

    # ------------------------------------------------------------------ the loop

    def belief(self) -> dict[str, PoseBelief]:
        """arm -> the belief the next poke is planned from (draws samples: each call is a new draw)."""
        if self.aim == "truth":
            return {arm: PoseBelief.exact(self.oracle[arm]) for arm in ARMS}
        if self.aim == "nominal" or not self.outcomes:
            return {arm: PoseBelief.nominal(self.prior[arm], self._plan_rng) for arm in ARMS}
        if self.last is None:
            return {arm: PoseBelief.nominal(self.prior[arm], self._aim_rng) for arm in ARMS}
        spread = self.last.covariance or self.last.spread
        return {arm: PoseBelief.from_estimate(self.last.poses[arm], spread[arm], self.prior[arm], self._aim_rng)
                for arm in ARMS}

    def tolerance_met(self) -> bool:
        """Whether both 90 % regions fit ``until`` (False without one, or before an estimate)."""
        from multiscope.estimator.credible import more_pokes_needed

        return (self.until is not None and self.last is not None and self.last.covariance is not None
                and not more_pokes_needed(self.last.covariance, self.until, self.consistent))

    def next_poke(self) -> PlannedPoke | None:
        """The next poke to execute, or None: the budget is spent, or the belief fits ``until``.

        A target that cannot be planned (no reachable stand-off) is listed in ``skipped_targets``
        and the next one is tried; it counts against the budget.
        """
        while not self.finished and self.attempts < self.budget:
            beliefs = self.belief()
            if self.outcomes and self.tolerance_met():
                break
            k = self.attempts
            self.attempts += 1
            if self.chooser is None:
                try:
                    plan = plan_poke(self.scene, self.targets[k], beliefs)
                except UnreachableError as exc:
                    self.skipped_targets.append({"name": self.targets[k].name, "reason": str(exc)})
                    log.info("poke %d (%s) skipped: %s", k + 1, self.targets[k].name, exc)
                    continue
            else:
                plan = self._plan_first_good(self.chooser.candidates(beliefs, self.outcomes), beliefs)
            if plan is not None:
                log.info("poke %d: %s, predicted to touch the tool under %.0f %% of the belief", k + 1,
                         plan.target.name, 100 * plan.predicted_contact)
                return plan
            self.skipped_targets.append({"name": f"chosen poke {k + 1}", "reason": "no candidate could be planned"})
            log.info("poke %d skipped: no candidate could be planned", k + 1)
        self.finished = True
        if not self.outcomes:
            raise UnreachableError(f"no poke on {self.models['tool'].name!r} could be planned: "
                                   + "; ".join(f"{s['name']}: {s['reason']}" for s in self.skipped_targets[:3]))
        return None

    def observe(self, plan: PlannedPoke, measured: Measurement) -> StepResult:
        """Record poke ``plan``'s measurement and update the belief on it (aim ``estimate``)."""
        self.outcomes.append(PokeOutcome(plan, np.asarray(measured.q["probe"], dtype=float), float(measured.travel),
                                         bool(measured.contact_detected)))
        self.measurements.append(measured)
        self.episode = self._record()
        a = len(self.outcomes) - 1
        if self.driver is None:
            step = StepResult(a, None, "estimated after the episode (aim nominal or truth)")
        elif self.use_actions is not None and a not in self.use_actions:
            step = StepResult(a, None, "not used (--use-actions)")
        else:
            (estimate,) = self.driver.feed(self.episode, [a]) or (None,)
            if estimate is None:
                step = StepResult(a, None, self.driver.skipped[-1][1])
                if self.driver.estimates and self.driver.estimates[-1].from_miss:  # the miss re-weighed the belief
                    self.last = self.driver.estimates[-1]
            else:
                self.last = estimate
                step = StepResult(a, estimate)
        self.steps.append(step)
        return step

    def more_pokes_needed(self, tolerance) -> bool:
        """Whether a 90 % region still reaches beyond ``tolerance``, or the pokes fit no pose of the belief
        (True before any estimate)."""
        from multiscope.estimator.credible import more_pokes_needed

        if self.last is None or self.last.covariance is None:
            return True
        return more_pokes_needed(self.last.covariance, tolerance, self.consistent)

    @property
    def consistent(self) -> bool:
        """Whether the pokes so far pass the fit test (:mod:`multiscope.estimator.consistency`; True untested)."""
        return self.last is None or self.last.fit is None or bool(self.last.fit.consistent)

    def observations_used(self) -> list:
        """The observations the estimate rests on, in order."""
        return [m.observation for m in self.state.memory if m.observation is not None] if self.state else []

    # ------------------------------------------------------------------ helpers

    def _targets(self, actions, choice: str, noise: float):
        tool, scene = self.models["tool"], self.scene
        if isinstance(actions, str):
            if actions != "named":
                raise ConfigError(f"actions: expected 'named', a number or a list, got {actions!r}")
            return named_targets(tool), None
        if isinstance(actions, (int, np.integer)) and not isinstance(actions, bool):
            if int(actions) < 1:
                raise ConfigError(f"actions: expected at least 1 action, got {int(actions)}")
            if choice == "information":
                from multiscope.planning.active import InformationChooser

                return [], InformationChooser(scene, self.estimator.objects, self.config, self._choice_rng,
                                              noise=noise, observations=self._measured_observations)
            return [], (RandomChooser if choice == "random" else TargetChooser)(scene, self._choice_rng)
        return as_targets(actions), None

    def _measured_observations(self) -> dict:
        return {m.observation.action: m.observation for m in self.state.memory if m.observation is not None}

    def _plan_first_good(self, candidates: list[PokeTarget], beliefs) -> PlannedPoke | None:
        """Plan candidates in order; the first predicted to touch the tool often enough, else the best one."""
        best = None
        for target in candidates:
            try:
                plan = plan_poke(self.scene, target, beliefs, max_ik_starts=6)
            except UnreachableError:
                continue
            if plan.predicted_contact >= GOOD_PREDICTION:
                return plan
            if best is None or plan.predicted_contact > best.predicted_contact:
                best = plan
        return best

    def _record(self) -> Episode:
        """The episode so far: what the robot measured and commanded, nothing else."""
        ms, robot = self.measurements, self.robot
        noisy = all(m.covariance is not None for m in ms)
        return Episode(
            robot=robot.to_dict(),
            objects={arm: object_ref(self.models[arm]) for arm in ARMS},
            joint_positions={arm: np.array([m.q[arm] for m in ms]) for arm in ARMS},
            # An arm on a rigid mount has no gripper: it reports an opening of 0.
            gripper_widths={arm: np.array([0.0 if robot.arm(arm).fixed else m.widths[arm] for m in ms])
                            for arm in ARMS},
            wrenches={arm: np.array([m.wrench[arm] for m in ms]) for arm in ARMS},
            sensor_covariance={arm: np.array([m.covariance[arm] for m in ms]) for arm in ARMS} if noisy else {},
            commanded=[o.plan.to_dict() for o in self.outcomes],
            source=self.source,
            meta={},
        )


def drive(session: PokeSession, executor, on_poke=None) -> Episode:
    """Run ``session`` against ``executor`` (anything with ``execute(poke) -> Measurement``) to its end.

    ``on_poke(index, step)`` is called after each poke's update. Returns the recorded episode.
    """
    while (poke := session.next_poke()) is not None:
        step = session.observe(poke, executor.execute(poke))
        if on_poke is not None:
            on_poke(len(session.outcomes) - 1, step)
    return session.episode
