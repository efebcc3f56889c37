"""The simulator as an executor of planned pokes: set up the world, execute a poke, measure it.

:class:`SimExecutor` builds the PyBullet world with the tool and the probe held at
their true in-hand poses, and :meth:`SimExecutor.execute` runs one
:class:`~multiscope.planning.plan.PlannedPoke` against the truth (a guarded move until
the true meshes meet, a stick/slip quasi-static force; :func:`multiscope.sim.poke.execute_poke`)
and returns what a robot measures (:class:`multiscope.measurement.Measurement`): both arms'
joints and gripper openings and the wrist wrenches (:mod:`multiscope.sim.wrench`), with
optional Gaussian noise and the sensor covariance it states. What happened (what was
touched, the true contact, normal and force, whether it slipped) stays here, for
:meth:`SimExecutor.truth`, which scoring reads once the session is over.

It calls nothing back: what to poke next is the caller's (a
:class:`~multiscope.session.PokeSession`).

Randomness: ``seed`` seeds one ``numpy.random.SeedSequence`` split into four streams; the
executor takes the true offsets' (child 0) and the sensor noise's (child 2), the session
the other two, so that changing the noise level leaves the poses and pokes as they were.

The world (``world``, a :class:`~multiscope.sim.mismatch.WorldDraw`; None or an ideal one is
the model's own world) acts here and only here: the arms stand at their commands plus the
joint offsets, the encoders and wrists read through its sensors, the probe arm's commanded
push turns with its base residual, and its friction is the world's. Its draws go to
:meth:`SimExecutor.truth` (``meta["world"]``), never into a :class:`Measurement`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from multiscope.arms import ARMS
from multiscope.episode import Truth
from multiscope.errors import ConfigError
from multiscope.measurement import Measurement
from multiscope.models.object_model import ObjectModel
from multiscope.planning.plan import PlannedPoke
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.config import RobotConfig, load_robot_config
from multiscope.sim.poke import NORMAL_FORCE, SIM_MU, ExecutedPoke, execute_poke
from multiscope.sim.wrench import TORQUE_FLOOR_LENGTH, add_wrench_noise, recorded_wrench, stated_covariance
from multiscope.sim.world import SimWorld, hold_problem
from multiscope.transforms import invert, rot_y

MAX_OFFSET_DRAWS = 1000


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


def true_offsets(models: dict[str, ObjectModel], robot: RobotConfig, given: dict[str, Sequence[float] | None],
                 random_offset: bool, seed: int, world=None) -> dict[str, np.ndarray]:
    """arm -> the true in-hand pose: the one given, a draw from the prior (``random_offset``), or 0.

    With a ``world`` (:class:`~multiscope.sim.mismatch.WorldDraw`) whose ``offsets`` source is on,
    the random draws come from its distribution and stream instead of the prior's.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[0])
    poses = {}
    for arm in ARMS:
        if given.get(arm) is not None:
            pose = np.asarray(given[arm], dtype=float)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise ConfigError(f"{arm}_offset: expected 3 finite numbers [x, z, theta], got {given[arm]!r}")
            poses[arm] = pose
        elif random_offset:
            drawn = None if world is None else world.draw_offset(models[arm], arm, robot.arm(arm).mount)
            poses[arm] = drawn if drawn is not None else draw_offset(models[arm], arm, rng, robot.arm(arm).mount)
        else:
            poses[arm] = np.zeros(3)
    return poses


class SimExecutor:
    """A simulated robot holding ``models`` at ``poses``: executes planned pokes and measures them.

    Args:
        models: arm -> the true object (the mesh the world is built from).
        poses: arm -> ``(3,)`` true in-hand pose ``[x, z, theta]`` (m, m, rad) in that arm's E.
        robot: the true set-up; the default bimanual Panda one if None.
        noise: ``n`` as a fraction (0.05 = 5 %) of Sec. IV-C's wrench noise; > 0 also states ``Sigma_m``.
        seed: the sensor noise's stream (see the module docstring).
        torque_noise_floor: lever arm (m) of the torque-noise floor
            (:func:`multiscope.sim.wrench.add_wrench_noise`); 0 is the paper's rule exactly.
        normal_force: N, each poke's normal force. mu: the world's friction coefficient (a ``world``
            with its ``friction`` source on overrides it).
        world: the trial's :class:`~multiscope.sim.mismatch.WorldDraw` (None: the model's own world).
            ``robot`` and ``models`` are then the true ones (``world.true_robot``, ``world.true_models``).

    Use it as a context manager (or call :meth:`close`): it holds a PyBullet client.
    """

    def __init__(self, models: dict[str, ObjectModel], poses: dict[str, np.ndarray], *,
                 robot: RobotConfig | None = None, noise: float = 0.0, seed: int = 0,
                 torque_noise_floor: float = TORQUE_FLOOR_LENGTH, normal_force: float = NORMAL_FORCE,
                 mu: float = SIM_MU, world=None):
        if not (isinstance(noise, (int, float)) and np.isfinite(noise) and 0.0 <= noise < 1.0):
            raise ConfigError(f"noise: expected a fraction in [0, 1) (0.05 for 5 %), got {noise!r}")
        self.robot = robot if robot is not None else load_robot_config()
        self.models, self.noise, self.torque_floor = models, float(noise), float(torque_noise_floor)
        self.mismatch = world if world is not None and not world.is_ideal else None
        if self.mismatch is not None and self.mismatch.mu is not None:
            mu = self.mismatch.mu
        self.normal_force, self.mu = float(normal_force), float(mu)
        self.poses = {arm: np.asarray(poses[arm], dtype=float).copy() for arm in ARMS}
        self._noise_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[2])
        self.executed: list[ExecutedPoke] = []
        self._q_tool: list[np.ndarray] = []
        self._q_tool_read: np.ndarray | None = None
        self.world = SimWorld(self.robot)
        try:
            if self.mismatch is not None:
                for arm in ARMS:  # the arms servo their encoders: they stand at the command plus the offsets
                    self.world.set_arm(arm, self.mismatch.joint_command(arm, self.world.q[arm]))
            for arm in ARMS:
                extra = None if self.mismatch is None else self.mismatch.extra_E_T_O(arm)
                self.world.hold(arm, models[arm], self.poses[arm], extra_E_T_O=extra)
        except BaseException:
            self.world.close()
            raise

    def __enter__(self) -> "SimExecutor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.world.close()

    @property
    def q_tool(self) -> np.ndarray:
        """The tool arm's joints, as its encoders read them (before the first poke)."""
        if self.mismatch is None:
            return self.world.q["tool"].copy()
        if self._q_tool_read is None:
            self._q_tool_read = self.mismatch.encoder_reading("tool", self.world.q["tool"], None)
        return self._q_tool_read.copy()

    @property
    def widths(self) -> dict[str, float]:
        """arm -> the gripper opening, as the gripper reports it."""
        return dict(self.world.widths)

    def execute(self, plan: PlannedPoke) -> Measurement:
        """Execute ``plan`` against the truth; what the wrists and encoders then read."""
        if self.mismatch is not None:
            return self._execute_in_world(plan)
        executed = execute_poke(self.world, plan, normal_force=self.normal_force, mu=self.mu)
        self.executed.append(executed)
        self._q_tool.append(self.world.q["tool"].copy())
        wrench, cov = {}, {} if self.noise > 0 else None
        force = {"tool": executed.force_W, "probe": -executed.force_W}
        for arm in ARMS:
            true = recorded_wrench(self.world, arm, executed.contact_W, force[arm]) if executed.measured else np.zeros(6)
            if self.noise > 0:
                noisy, _ = add_wrench_noise(true, self.noise, self._noise_rng, torque_floor_length=self.torque_floor)
                wrench[arm] = noisy
                cov[arm] = stated_covariance(noisy, self.noise, torque_floor_length=self.torque_floor)
            else:
                wrench[arm] = true
        return Measurement(q={"tool": self._q_tool[-1], "probe": executed.q_probe}, widths=dict(self.world.widths),
                           wrench=wrench, covariance=cov, travel=float(executed.travel),
                           contact_detected=bool(executed.measured))

    def _execute_in_world(self, plan: PlannedPoke) -> Measurement:
        """:meth:`execute` in a world apart from the model (``self.mismatch``; see the module docstring)."""
        import dataclasses

        world = self.mismatch
        k = len(self.executed)
        true_plan = plan
        rotation = world.push_rotation()
        changes = {}
        if "probe" in world.joint_offsets:
            changes["q_start"] = world.joint_command("probe", plan.q_start)
        if rotation is not None:
            changes["push_W"] = rotation @ plan.push_W
        if changes:
            true_plan = dataclasses.replace(plan, **changes)
        executed = execute_poke(self.world, true_plan, normal_force=self.normal_force, mu=self.mu)
        if world.grasp_stiffness is not None and executed.contact == "tool":
            executed = self._execute_turned(true_plan, executed, k)
        executed.plan = plan  # the record keeps what was commanded
        self.executed.append(executed)
        self._q_tool.append(self.world.q["tool"].copy())
        q_true = {"tool": self._q_tool[-1], "probe": executed.q_probe}
        q_read = {arm: world.encoder_reading(arm, q_true[arm], k) for arm in ARMS}
        stated = world.stated_covariance()
        wrench, cov = {}, {} if self.noise > 0 or stated is not None else None
        force = {"tool": executed.force_W, "probe": -executed.force_W}
        for arm in ARMS:
            # The wrist's estimate: the true joint torques, through the robot's model at the joints it reads.
            true = (recorded_wrench(self.world, arm, executed.contact_W, force[arm], q_model=q_read[arm])
                    if executed.measured else np.zeros(6))
            read = world.wrench_reading(arm, true, k)
            if self.noise > 0:
                read, _ = add_wrench_noise(read, self.noise, self._noise_rng, torque_floor_length=self.torque_floor)
            read = world.quantise(read)
            wrench[arm] = read
            if self.noise > 0:
                cov[arm] = stated_covariance(read, self.noise, torque_floor_length=self.torque_floor)
            if stated is not None:
                cov[arm] = stated + cov.get(arm, 0.0)
        return Measurement(q=q_read, widths=dict(self.world.widths), wrench=wrench, covariance=cov,
                           travel=float(executed.travel), contact_detected=bool(executed.measured))

    def _execute_turned(self, plan: PlannedPoke, rigid, k: int):
        """The poke again with both held objects turned in their grasps by the rigid poke's moment
        (``grasp_compliance``), then turned back; the turned poke is what happened."""
        world, turns, before = self.mismatch, {}, {}
        force = {"tool": rigid.force_W, "probe": -rigid.force_W}
        for arm in ARMS:
            turns[arm] = world.grasp_turn(self.world.W_T_E(arm), rigid.contact_W, force[arm])
            before[arm] = self.world.held[arm].E_T_O.copy()
            turn = np.eye(4)
            turn[:3, :3] = rot_y(turns[arm])
            self.world.set_in_hand(arm, turn @ before[arm])  # about E's origin, the pads' centre
        try:
            turned = execute_poke(self.world, plan, normal_force=self.normal_force, mu=self.mu)
        finally:
            for arm in ARMS:
                self.world.set_in_hand(arm, before[arm])
        world.record_turn(k, turns)
        # A turned object the probe no longer meets as the rigid one (a miss, or another part) keeps the rigid poke.
        return turned if turned.contact == "tool" else rigid

    def truth(self) -> Truth:
        """What happened, for scoring only: the true poses and each executed poke's contact and force."""
        n = len(self.executed)
        contact_W = np.array([ex.contact_W for ex in self.executed]).reshape(n, 3)
        contact_E = {}
        for arm in ARMS:
            q = np.array(self._q_tool if arm == "tool" else [ex.q_probe for ex in self.executed])
            E_T_W = invert(self.robot.arm(arm).fk(q))
            contact_E[arm] = np.einsum("nij,nj->ni", E_T_W[:, :3, :3], contact_W) + E_T_W[:, :3, 3]
        forces = {"tool": np.array([ex.force_W for ex in self.executed]).reshape(n, 3)}
        forces["probe"] = -forces["tool"]
        actions = [{"name": ex.plan.target.name, "target": ex.plan.target.to_dict(), **ex.truth_dict()}
                   for ex in self.executed]
        truth = Truth(poses={arm: self.poses[arm].copy() for arm in ARMS}, contact_points_W=contact_W,
                      contact_points_E=contact_E, forces_W=forces, actions=actions)
        truth.meta = {"mu": self.mu, "normal_force_N": self.normal_force}
        if self.mismatch is not None:
            truth.meta["world"] = self.mismatch.to_dict()
        return truth
