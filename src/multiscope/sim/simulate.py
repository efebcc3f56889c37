"""One simulated MultiSCOPE episode: hold, poke, record (paper Sec. IV-A, IV-C).

``simulate_episode`` builds the PyBullet world, puts the tool and the probe in the
hands at their true in-hand poses, executes each action (the tool arm stays at its
presentation configuration, the probe arm moves to the poke), applies
``FORCE_N`` = 3 N along the tool's normal at the contact (``-3 n`` on the tool,
``+3 n`` on the probe) and records what a robot has: both arms' joint positions,
gripper widths and estimated wrist wrenches (:mod:`multiscope.sim.wrench`), with
optional Gaussian noise. Everything the estimator must not see goes into the
:class:`~multiscope.episode.Truth`.

Randomness: ``seed`` seeds one ``numpy.random.SeedSequence``, split into three
independent streams -- true offsets, actions, sensor noise -- so that, say, changing
the noise level leaves the poses and actions as they were. The same arguments give
the same episode, byte for byte, once saved.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from multiscope.episode import Episode, ObjectRef, Truth
from multiscope.errors import ConfigError, UnreachableError
from multiscope.models.object_model import ObjectModel
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.config import RobotConfig, load_robot_config
from multiscope.sim.actions import ActionSpec, ReachedAction, named_actions, random_action_candidates, reach_action
from multiscope.sim.wrench import TORQUE_FLOOR_LENGTH, add_wrench_noise, recorded_wrench
from multiscope.sim.world import SimWorld, grasp_problem
from multiscope.transforms import invert

ARMS = ("tool", "probe")
FORCE_N = 3.0  # normal force of a poke (N), as in the paper
MAX_OFFSET_DRAWS = 1000
#: Random actions: candidates tried per requested action before giving up.
RANDOM_TRIES_PER_ACTION = 40
#: Random actions: IK starts tried per candidate (nearest first); a miss draws the next candidate.
RANDOM_MAX_STARTS = 4
GENERATOR = "multiscope.sim 1"


def draw_offset(model: ObjectModel, arm: str, rng: np.random.Generator) -> np.ndarray:
    """A true in-hand pose drawn uniformly from the whole prior box of ``arm``, kept only if it is a valid grasp.

    Rejection sampling over :data:`multiscope.prior.DEFAULT_PRIOR` (never a smaller
    box): draws until :func:`multiscope.sim.world.grasp_problem` finds nothing wrong.

    Raises:
        ConfigError: no valid draw in ``MAX_OFFSET_DRAWS`` tries (the object cannot be held
        over its prior).
    """
    box = DEFAULT_PRIOR[arm]
    problem = None
    for _ in range(MAX_OFFSET_DRAWS):
        pose = box.sample(rng)
        problem = grasp_problem(model, pose)
        if problem is None:
            return pose
    raise ConfigError(
        f"{arm} {model.name!r}: no valid random offset in {MAX_OFFSET_DRAWS} draws from the prior; last: {problem}"
    )


def _as_specs(actions: Sequence) -> list[ActionSpec]:
    specs = []
    for i, a in enumerate(actions):
        if isinstance(a, ActionSpec):
            specs.append(a)
            continue
        try:
            point = np.asarray(a["point_O"], dtype=float)
            normal = np.asarray(a["normal_O"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"actions[{i}]: expected an ActionSpec or a dict with point_O and normal_O") from None
        if point.shape != (3,) or normal.shape != (3,) or not np.all(np.isfinite(np.r_[point, normal])):
            raise ConfigError(f"actions[{i}]: point_O and normal_O must be 3 finite numbers")
        norm = np.linalg.norm(normal)
        if not norm > 0:
            raise ConfigError(f"actions[{i}]: normal_O is zero")
        specs.append(ActionSpec(str(a.get("name", f"action_{i}")), point, normal / norm))
    return specs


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


def simulate_episode(
    tool: ObjectModel,
    probe: ObjectModel,
    *,
    tool_offset: Sequence[float] | None = None,
    probe_offset: Sequence[float] | None = None,
    random_offset: bool = False,
    actions: str | int | Sequence = "named",
    noise: float = 0.0,
    seed: int = 0,
    robot: RobotConfig | None = None,
    torque_noise_floor: float = TORQUE_FLOOR_LENGTH,
    keep_world: bool = False,
) -> tuple[Episode, Truth]:
    """Simulate one episode of pokes.

    Args:
        tool, probe: the held objects (the probe needs a ``tip``).
        tool_offset, probe_offset: ``(3,)`` true in-hand pose ``[x, z, theta]`` (m, m, rad)
            in that arm's E; None means 0, or a random draw when ``random_offset``.
        random_offset: draw the offsets not given from the whole prior (valid grasps only).
        actions: ``"named"`` (the tool's named set of 5), an int ``N`` (N seeded random
            reachable actions), or a list of :class:`ActionSpec` / dicts with
            ``point_O`` and ``normal_O`` in the tool's O.
        noise: ``n`` as a fraction (0.05 = 5 %) of Sec. IV-C's wrench noise; > 0 also
            records ``sensor_covariance``.
        seed: seeds offsets, random actions and noise (independent streams).
        robot: the set-up; the default bimanual Panda one if None.
        torque_noise_floor: lever arm (m) of the torque-noise floor, ``sigma_T >= noise*|F|*this``
            (see :func:`multiscope.sim.wrench.add_wrench_noise`); 0 is the paper's rule exactly.
        keep_world: also return the open :class:`SimWorld` (the caller closes it).
    Returns:
        ``(episode, truth)``, or ``(episode, truth, world)`` with ``keep_world``.
    Raises:
        ConfigError: a bad argument or an offset that does not keep an object between the pads.
        UnreachableError: a named or given action that cannot be reached (the message says why),
            or too few reachable random actions.
    """
    if not (isinstance(noise, (int, float)) and np.isfinite(noise) and 0.0 <= noise < 1.0):
        raise ConfigError(f"noise: expected a fraction in [0, 1) (0.05 for 5 %), got {noise!r}")
    robot = robot if robot is not None else load_robot_config()
    offset_rng, action_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))

    poses = {}
    for arm, model, given in (("tool", tool, tool_offset), ("probe", probe, probe_offset)):
        if given is not None:
            pose = np.asarray(given, dtype=float)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise ConfigError(f"{arm}_offset: expected 3 finite numbers [x, z, theta], got {given!r}")
            poses[arm] = pose
        elif random_offset:
            poses[arm] = draw_offset(model, arm, offset_rng)
        else:
            poses[arm] = np.zeros(3)

    world = SimWorld(robot)
    try:
        world.hold("tool", tool, poses["tool"])
        world.hold("probe", probe, poses["probe"])
        reached = _run_actions(world, tool, actions, action_rng)
        episode, truth = _record(world, robot, tool, probe, poses, reached, noise, noise_rng, torque_noise_floor)
        episode.meta.update(
            {
                "generator": GENERATOR,
                "seed": int(seed),
                "actions": actions if isinstance(actions, (str, int)) else "list",
                "noise": float(noise),
                "torque_noise_floor_m": float(torque_noise_floor),
                "force_N": FORCE_N,
            }
        )
    except BaseException:
        world.close()
        raise
    if keep_world:
        return episode, truth, world
    world.close()
    return episode, truth


def _run_actions(world: SimWorld, tool: ObjectModel, actions, rng: np.random.Generator) -> list[ReachedAction]:
    if isinstance(actions, str):
        if actions != "named":
            raise ConfigError(f"actions: expected 'named', a number or a list, got {actions!r}")
        return [reach_action(world, spec) for spec in named_actions(tool)]
    if isinstance(actions, (int, np.integer)) and not isinstance(actions, bool):
        n = int(actions)
        if n < 1:
            raise ConfigError(f"actions: expected at least 1 action, got {n}")
        reached: list[ReachedAction] = []
        tries = 0
        last = ""
        while len(reached) < n:
            if tries >= RANDOM_TRIES_PER_ACTION * n:
                raise UnreachableError(
                    f"only {len(reached)} of {n} random actions on {tool.name!r} were reachable in {tries} tries; "
                    f"last rejection: {last}"
                )
            (spec,) = random_action_candidates(tool, rng, 1)
            tries += 1
            try:
                reached.append(reach_action(world, spec, max_starts=RANDOM_MAX_STARTS))
            except UnreachableError as exc:
                last = str(exc)
        return reached
    return [reach_action(world, spec) for spec in _as_specs(actions)]


def _record(world, robot, tool, probe, poses, reached, noise, noise_rng, torque_floor) -> tuple[Episode, Truth]:
    n = len(reached)
    q = {arm: np.zeros((n, 7)) for arm in ARMS}
    widths = {arm: np.zeros(n) for arm in ARMS}
    wrenches = {arm: np.zeros((n, 6)) for arm in ARMS}
    covs = {arm: np.zeros((n, 6, 6)) for arm in ARMS}
    contact_W = np.zeros((n, 3))
    contact_E = {arm: np.zeros((n, 3)) for arm in ARMS}
    forces_W = {arm: np.zeros((n, 3)) for arm in ARMS}
    action_info = []
    for i, r in enumerate(reached):
        world.set_arm("tool", r.q_tool)
        world.set_arm("probe", r.q_probe)
        force = {"tool": -FORCE_N * r.normal_W, "probe": FORCE_N * r.normal_W}
        contact_W[i] = r.contact_W
        for arm in ARMS:
            q[arm][i] = world.q[arm]
            widths[arm][i] = world.widths[arm]
            forces_W[arm][i] = force[arm]
            W_T_E = robot.arm(arm).fk(world.q[arm])
            contact_E[arm][i] = (invert(W_T_E) @ np.append(r.contact_W, 1.0))[:3]
            wrench = recorded_wrench(world, arm, r.contact_W, force[arm])
            if noise > 0:
                wrench, covs[arm][i] = add_wrench_noise(wrench, noise, noise_rng, torque_floor_length=torque_floor)
            wrenches[arm][i] = wrench
        action_info.append(
            {
                **r.spec.to_dict(),
                "normal_W": r.normal_W.tolist(),
                "ik_error_m": r.ik_error[0],
                "ik_error_rad": r.ik_error[1],
                "penetration_m": r.penetration,
            }
        )
    episode = Episode(
        robot=robot.to_dict(),
        objects={"tool": _object_ref(tool), "probe": _object_ref(probe)},
        joint_positions=q,
        gripper_widths=widths,
        wrenches=wrenches,
        sensor_covariance=covs if noise > 0 else {},
        source="simulation",
        meta={},
    )
    truth = Truth(
        poses={arm: poses[arm].copy() for arm in ARMS},
        contact_points_W=contact_W,
        contact_points_E=contact_E,
        forces_W=forces_W,
        actions=action_info,
    )
    return episode, truth
