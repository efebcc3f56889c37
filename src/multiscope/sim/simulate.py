"""One simulated MultiSCOPE episode: hold, plan from belief, poke the truth, record (paper Sec. IV-A, IV-C).

``simulate_episode`` builds the PyBullet world and puts the tool and the probe in
the hands at their true in-hand poses. Then, poke after poke:

1. **Belief.** What the robot believes about both in-hand poses, by ``aim``:
   ``"nominal"`` (the nominal grasp over the whole prior), ``"truth"`` (the
   oracle: the true poses, for the paper's protocol and comparisons only), or a
   callable given the episode so far (observations only) that returns the
   belief, e.g. the estimator's estimate (:mod:`multiscope.experiments.trial`).
2. **Plan** (:func:`multiscope.planning.plan_poke`) the next target from that
   belief alone.
3. **Execute** (:func:`multiscope.sim.poke.execute_poke`) against the truth: a
   guarded move until the true meshes meet, a stick/slip quasi-static force.
4. **Record** what a robot has: both arms' joint positions, gripper widths and
   estimated wrist wrenches (:mod:`multiscope.sim.wrench`), with optional
   Gaussian noise and the sensor covariance it states, and what it commanded
   (push direction, stand-off start). Everything else (what was touched, the true
   contact, normal and force, whether it slipped) goes into the
   :class:`~multiscope.episode.Truth`.

A poke that touches nothing (or is blocked at its stand-off) is recorded with the
wrench the sensor then reads (zero, plus noise); the estimator decides from the
wrench that it made no contact, as it would on a robot.

Randomness: ``seed`` seeds one ``numpy.random.SeedSequence``, split into four
independent streams -- true offsets, poke choice, sensor noise, planning samples --
so that, say, changing the noise level leaves the poses and pokes as they were.
The same arguments give the same episode, byte for byte, once saved.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from multiscope.arms import ARMS
from multiscope.episode import Episode, ObjectRef, Truth
from multiscope.errors import ConfigError, UnreachableError
from multiscope.models.object_model import ObjectModel
from multiscope.planning.belief import AIMS, PoseBelief
from multiscope.planning.choose import TargetChooser
from multiscope.planning.plan import PlanningScene, plan_poke
from multiscope.planning.targets import PokeTarget, named_targets
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.config import RobotConfig, load_robot_config
from multiscope.sim.poke import NORMAL_FORCE, SIM_MU, ExecutedPoke, execute_poke
from multiscope.sim.wrench import TORQUE_FLOOR_LENGTH, add_wrench_noise, recorded_wrench, stated_covariance
from multiscope.sim.world import SimWorld, hold_problem
from multiscope.transforms import invert

MAX_OFFSET_DRAWS = 1000
GENERATOR = "multiscope.sim 2"

#: ``aim`` may be a callable: the episode so far (observations only) -> arm -> PoseBelief.
BeliefSource = Callable[[Episode | None], dict[str, PoseBelief]]


def draw_offset(model: ObjectModel, arm: str, rng: np.random.Generator, mount=None) -> np.ndarray:
    """A true in-hand pose drawn uniformly from the whole prior box of ``arm``, kept only if it is a valid grasp.

    Rejection sampling over :data:`multiscope.prior.DEFAULT_PRIOR` (never a smaller
    box), with the one grasp rule the estimator uses (:func:`grasp_problem`), or the
    rule of the arm's rigid ``mount``.

    Raises:
        ConfigError: no valid draw in ``MAX_OFFSET_DRAWS`` tries (the object cannot be held
        over its prior).
    """
    box = DEFAULT_PRIOR[arm]
    problem = None
    for _ in range(MAX_OFFSET_DRAWS):
        pose = box.sample(rng)
        problem = hold_problem(model, pose, mount)
        if problem is None:
            return pose
    raise ConfigError(
        f"{arm} {model.name!r}: no valid random offset in {MAX_OFFSET_DRAWS} draws from the prior; last: {problem}"
    )


def _as_targets(actions: Sequence) -> list[PokeTarget]:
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


def _object_ref(model: ObjectModel) -> ObjectRef:
    """How the episode names an object: a built-in by name, a mesh file by its path and scale."""
    info = model.info or {}
    source = info.get("source")
    if not source or source == "built-in":
        return ObjectRef(name=model.name)
    scale = info.get("scale", 1.0)
    # An absolute path: save_episode stores it relative to the episode's own folder.
    mesh = str(info.get("path") or os.path.abspath(source))
    return ObjectRef(name=model.name, mesh=mesh, scale=float(scale) if isinstance(scale, (int, float)) else 1.0)


@dataclass
class _Poke:
    executed: ExecutedPoke
    q_tool: np.ndarray
    widths: dict[str, float]
    wrench: dict[str, np.ndarray]
    covariance: dict[str, np.ndarray] | None


def simulate_episode(
    tool: ObjectModel,
    probe: ObjectModel,
    *,
    tool_offset: Sequence[float] | None = None,
    probe_offset: Sequence[float] | None = None,
    random_offset: bool = False,
    actions: str | int | Sequence = "named",
    aim: str | BeliefSource = "nominal",
    noise: float = 0.0,
    seed: int = 0,
    robot: RobotConfig | None = None,
    torque_noise_floor: float = TORQUE_FLOOR_LENGTH,
    normal_force: float = NORMAL_FORCE,
    mu: float = SIM_MU,
    on_poke: Callable[[int, ExecutedPoke, dict[str, np.ndarray]], None] | None = None,
    max_pokes: int | None = None,
    keep_world: bool = False,
    chooser: Callable | None = None,
    stop: Callable[[], bool] | None = None,
    belief_robot: RobotConfig | None = None,
) -> tuple[Episode, Truth]:
    """Simulate one episode of pokes.

    Args:
        tool, probe: the held objects.
        tool_offset, probe_offset: ``(3,)`` true in-hand pose ``[x, z, theta]`` (m, m, rad)
            in that arm's E; None means 0, or a random draw when ``random_offset``.
        random_offset: draw the offsets not given from the whole prior (valid grasps only).
        actions: ``"named"`` (the tool's named set of 5), an int ``N`` (N pokes chosen for
            the mesh from the belief, seeded), or a list of :class:`PokeTarget` / dicts with
            ``point_O`` and ``push_O`` in the tool's O.
        aim: ``"nominal"``, ``"truth"`` (the oracle) or a callable (see the module docstring);
            ``"estimate"`` needs the estimator and is composed by the trial.
        noise: ``n`` as a fraction (0.05 = 5 %) of Sec. IV-C's wrench noise; > 0 also
            records the stated ``sensor_covariance``.
        seed: seeds offsets, poke choice, noise and planning samples (independent streams).
        robot: the set-up; the default bimanual Panda one if None.
        torque_noise_floor: lever arm (m) of the torque-noise floor (see
            :func:`multiscope.sim.wrench.add_wrench_noise`); 0 is the paper's rule exactly.
        normal_force: N, each poke's normal force. mu: the simulator's friction coefficient.
        on_poke: called with ``(index, executed poke, true poses)`` after each poke: for progress lines
            and scoring (a trial's records), never for planning.
        max_pokes: stop after this many pokes (the first ones of ``actions``).
        keep_world: also return the open :class:`SimWorld` (the caller closes it).
        chooser: with an int ``actions``, ``(scene, rng) -> chooser`` making what picks each next poke
            from the belief (its ``candidates(beliefs, done)``); default the robust-and-new
            :class:`~multiscope.planning.choose.TargetChooser`.
        stop: called before each poke after the first, once the belief is updated: True ends the
            episode there (a belief inside its tolerance).
        belief_robot: the set-up as the robot believes it (e.g. a base pose off by a calibration
            error): pokes are planned with it and the episode records it, while the world (and the
            truth) follows ``robot``. None: ``robot`` itself.
    Returns:
        ``(episode, truth)``, or ``(episode, truth, world)`` with ``keep_world``.
    Raises:
        ConfigError: a bad argument or an offset that does not keep an object between the pads.
        UnreachableError: no poke could be planned at all.
    """
    if not (isinstance(noise, (int, float)) and np.isfinite(noise) and 0.0 <= noise < 1.0):
        raise ConfigError(f"noise: expected a fraction in [0, 1) (0.05 for 5 %), got {noise!r}")
    if isinstance(aim, str) and aim not in ("nominal", "truth"):
        raise ConfigError(f"aim: expected one of {', '.join(AIMS)}, got {aim!r}"
                          + (" (the estimate aim runs the estimator: use multiscope.experiments.trial)"
                             if aim == "estimate" else ""))
    robot = robot if robot is not None else load_robot_config()
    believed = belief_robot if belief_robot is not None else robot
    offset_rng, choice_rng, noise_rng, plan_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))

    poses = {}
    for arm, model, given in (("tool", tool, tool_offset), ("probe", probe, probe_offset)):
        if given is not None:
            pose = np.asarray(given, dtype=float)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise ConfigError(f"{arm}_offset: expected 3 finite numbers [x, z, theta], got {given!r}")
            poses[arm] = pose
        elif random_offset:
            poses[arm] = draw_offset(model, arm, offset_rng, robot.arm(arm).mount)
        else:
            poses[arm] = np.zeros(3)

    world = SimWorld(robot)
    try:
        world.hold("tool", tool, poses["tool"])
        world.hold("probe", probe, poses["probe"])
        scene = PlanningScene(believed, tool, probe, world.q["tool"].copy(), dict(world.widths))
        targets, chooser = _targets(tool, probe, actions, scene, choice_rng, chooser)

        def belief(episode_so_far: Episode | None) -> dict[str, PoseBelief]:
            if aim == "truth":
                return {arm: PoseBelief.exact(poses[arm]) for arm in ARMS}
            if aim == "nominal" or episode_so_far is None:
                return {arm: PoseBelief.nominal(DEFAULT_PRIOR[arm], plan_rng) for arm in ARMS}
            return aim(episode_so_far)

        pokes: list[_Poke] = []
        skipped: list[dict] = []
        n_pokes = len(targets) if chooser is None else int(actions)
        if max_pokes is not None:
            n_pokes = min(n_pokes, int(max_pokes))
        episode = None
        for k in range(n_pokes):
            beliefs = belief(episode)
            if stop is not None and episode is not None and stop():
                break
            if chooser is None:
                try:
                    plan = plan_poke(scene, targets[k], beliefs)
                except UnreachableError as exc:
                    skipped.append({"name": targets[k].name, "reason": str(exc)})
                    continue
            else:
                plan = _plan_first_good(scene, chooser.candidates(beliefs, [pk.executed for pk in pokes]), beliefs)
                if plan is None:
                    skipped.append({"name": f"chosen poke {k + 1}", "reason": "no candidate could be planned"})
                    continue
            executed = execute_poke(world, plan, normal_force=normal_force, mu=mu)
            pokes.append(_measure(world, executed, noise, noise_rng, torque_noise_floor))
            episode = _episode(believed, tool, probe, pokes, noise)
            if on_poke is not None:
                on_poke(len(pokes) - 1, executed, poses)
        if not pokes:
            raise UnreachableError(f"no poke on {tool.name!r} could be planned: "
                                   + "; ".join(f"{s['name']}: {s['reason']}" for s in skipped[:3]))
        truth = _truth(robot, poses, pokes)
        episode.meta.update({
            "generator": GENERATOR,
            "seed": int(seed),
            "actions": actions if isinstance(actions, (str, int)) else "list",
            "aim": aim if isinstance(aim, str) else "estimate",
            "noise": float(noise),
            "torque_noise_floor_m": float(torque_noise_floor),
            "normal_force_N": float(normal_force),
            "skipped": skipped,
        })
        truth.meta = {"mu": float(mu), "normal_force_N": float(normal_force)}
    except BaseException:
        world.close()
        raise
    if keep_world:
        return episode, truth, world
    world.close()
    return episode, truth


#: A chosen poke is taken as soon as the planner predicts it touches the tool this often under the belief.
GOOD_PREDICTION = 0.8


def _plan_first_good(scene, candidates: list[PokeTarget], beliefs):
    """Plan candidates in order; the first predicted to touch the tool often enough, else the best one."""
    best = None
    for target in candidates:
        try:
            plan = plan_poke(scene, target, beliefs, max_ik_starts=6)
        except UnreachableError:
            continue
        if plan.predicted_contact >= GOOD_PREDICTION:
            return plan
        if best is None or plan.predicted_contact > best.predicted_contact:
            best = plan
    return best


def _targets(tool, probe, actions, scene, rng, make_chooser=None) -> tuple[list[PokeTarget], TargetChooser | None]:
    if isinstance(actions, str):
        if actions != "named":
            raise ConfigError(f"actions: expected 'named', a number or a list, got {actions!r}")
        return named_targets(tool), None
    if isinstance(actions, (int, np.integer)) and not isinstance(actions, bool):
        if int(actions) < 1:
            raise ConfigError(f"actions: expected at least 1 action, got {int(actions)}")
        return [], (make_chooser or TargetChooser)(scene, rng)
    return _as_targets(actions), None


def _measure(world: SimWorld, executed: ExecutedPoke, noise: float, rng: np.random.Generator,
             torque_floor: float) -> _Poke:
    """The wrist wrenches both arms report for an executed poke (at the configuration where it stopped)."""
    wrench, cov = {}, {} if noise > 0 else None
    force = {"tool": executed.force_W, "probe": -executed.force_W}
    for arm in ARMS:
        true = recorded_wrench(world, arm, executed.contact_W, force[arm]) if executed.measured else np.zeros(6)
        if noise > 0:
            noisy, _ = add_wrench_noise(true, noise, rng, torque_floor_length=torque_floor)
            wrench[arm], cov[arm] = noisy, stated_covariance(noisy, noise, torque_floor_length=torque_floor)
        else:
            wrench[arm] = true
    return _Poke(executed, world.q["tool"].copy(), dict(world.widths), wrench, cov)


def _episode(robot, tool, probe, pokes: list[_Poke], noise: float) -> Episode:
    return Episode(
        robot=robot.to_dict(),
        objects={"tool": _object_ref(tool), "probe": _object_ref(probe)},
        joint_positions={"tool": np.array([pk.q_tool for pk in pokes]),
                         "probe": np.array([pk.executed.q_probe for pk in pokes])},
        # An arm on a rigid mount has no gripper: it reports an opening of 0.
        gripper_widths={arm: np.array([0.0 if robot.arm(arm).fixed else pk.widths[arm] for pk in pokes])
                        for arm in ARMS},
        wrenches={arm: np.array([pk.wrench[arm] for pk in pokes]) for arm in ARMS},
        sensor_covariance={arm: np.array([pk.covariance[arm] for pk in pokes]) for arm in ARMS} if noise > 0 else {},
        commanded=[pk.executed.plan.to_dict() for pk in pokes],
        source="simulation",
        meta={},
    )


def _truth(robot, poses, pokes: list[_Poke]) -> Truth:
    n = len(pokes)
    contact_W = np.array([pk.executed.contact_W for pk in pokes]).reshape(n, 3)
    contact_E = {}
    for arm in ARMS:
        q = np.array([pk.q_tool if arm == "tool" else pk.executed.q_probe for pk in pokes])
        E_T_W = invert(robot.arm(arm).fk(q))
        contact_E[arm] = np.einsum("nij,nj->ni", E_T_W[:, :3, :3], contact_W) + E_T_W[:, :3, 3]
    forces = {"tool": np.array([pk.executed.force_W for pk in pokes]).reshape(n, 3)}
    forces["probe"] = -forces["tool"]
    actions = [{"name": pk.executed.plan.target.name, "target": pk.executed.plan.target.to_dict(),
                **pk.executed.truth_dict()} for pk in pokes]
    return Truth(poses={arm: poses[arm].copy() for arm in ARMS}, contact_points_W=contact_W,
                 contact_points_E=contact_E, forces_W=forces, actions=actions)
