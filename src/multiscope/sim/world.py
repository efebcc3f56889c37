"""The PyBullet world: two Pandas on a table, each holding an object at its true in-hand pose.

PyBullet runs in DIRECT mode (no window). The world is *kinematic*: it is never
stepped. Arms are set with ``resetJointState``; each object is a mass-less body
built from its mesh and rigidly attached to its hand by placing it, after every
arm move, at ``W_T_hand (PyBullet link state) @ hand_T_E @ E_T_O``. This keeps
the object exactly at its true in-hand pose (a fixed constraint plus stepping
would let it drift by the solver's tolerance). Collisions are disabled between
the two objects (the probe passes through the tool where the poke asks it to)
and between each object and its own hand.

PyBullet facts relied on (checked in ``tests/test_sim_world.py``):

- ``calculateJacobian(localPosition=...)`` takes the point in the URDF link frame
  (not the inertial frame) and, for a fixed-base robot, returns the Jacobian in
  the robot's *base* frame, not the world: rotate by ``W_R_base``.
- ``getLinkState(...)[4:6]`` is the URDF link frame in the world (``[0:2]`` is the
  centre of mass).

Only :mod:`multiscope.sim` imports PyBullet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from multiscope.arms import ARMS
from multiscope.sim._pybullet import connect_direct, p
import pybullet_data
from scipy.spatial.transform import Rotation

from multiscope.errors import ConfigError
from multiscope.models.object_model import ObjectModel
from multiscope.robot.config import RobotConfig, load_robot_config
from multiscope.robot.hand import grasp_rule
from multiscope.sim.shapes import pybullet_mesh
from multiscope.transforms import invert, pose2d_to_matrix

PANDA_URDF = "franka_panda/panda.urdf"
HAND_LINK = 8  # panda_hand in pybullet_data's panda.urdf
N_ARM_JOINTS = 7
FINGER_JOINTS = (9, 10)

TABLE_HALF_EXTENTS = (0.9, 0.45, 0.02)  # m; its top face is the world's z = 0


def matrix_to_pos_quat(T: np.ndarray) -> tuple[list[float], list[float]]:
    """``(4, 4)`` -> PyBullet ``(position, quaternion xyzw)``."""
    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


def pos_quat_to_matrix(pos, quat) -> np.ndarray:
    """PyBullet ``(position, quaternion xyzw)`` -> ``(4, 4)``."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat).as_matrix()
    T[:3, 3] = pos
    return T


def grasp_problem(model: ObjectModel, pose: np.ndarray) -> str | None:
    """Why ``pose`` is not a valid grasp of ``model`` (None if it is).

    The one grasp rule (:class:`multiscope.robot.hand.GraspRule`), the same the
    estimator applies to its particles, at the model's ``grasp_width``.
    """
    return grasp_rule(model).problem(pose)


def hold_problem(model: ObjectModel, pose: np.ndarray, mount=None) -> str | None:
    """Why ``pose`` cannot be held (None if it can): the grasp rule, or on a rigid ``mount`` the mount's rule."""
    if mount is None:
        return grasp_problem(model, pose)
    from multiscope.robot.mount import MountRule

    return MountRule(model.sdf, mount).problem(pose)


@dataclass
class HeldObject:
    """An object body and where it sits in its hand."""

    model: ObjectModel
    body: int
    E_T_O: np.ndarray  # (4, 4)


class SimWorld:
    """Two Pandas from ``pybullet_data`` and their held objects, in a PyBullet DIRECT client.

    Use as a context manager (or call :meth:`close`). Joint positions are set, never
    simulated; see the module docstring.
    """

    def __init__(self, robot: RobotConfig | None = None, *, table: bool = True):
        self.robot = robot if robot is not None else load_robot_config()
        self.client = connect_direct()
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.bodies: dict[str, int] = {}
        self.held: dict[str, HeldObject] = {}
        self.q: dict[str, np.ndarray] = {}
        self.widths: dict[str, float] = {}
        for arm_name in ARMS:
            arm = self.robot.arm(arm_name)
            pos, quat = matrix_to_pos_quat(arm.W_T_base)
            body = p.loadURDF(
                PANDA_URDF, pos, quat, useFixedBase=True,
                flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES, physicsClientId=self.client,
            )
            names = tuple(p.getJointInfo(body, j, physicsClientId=self.client)[1].decode() for j in range(N_ARM_JOINTS))
            if names != arm.joint_names:
                raise ConfigError(f"robot config arms.{arm_name}.joint_names {arm.joint_names} != PyBullet's {names}")
            self.bodies[arm_name] = body
            self.set_arm(arm_name, arm.home)
            self.set_gripper(arm_name, arm.max_gripper_width)
        self.table: int | None = None
        if table:
            visual = p.createVisualShape(
                p.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS, rgbaColor=[0.55, 0.42, 0.3, 1.0], physicsClientId=self.client
            )
            collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS, physicsClientId=self.client)
            self.table = p.createMultiBody(
                0.0, collision, visual, basePosition=[0, 0, -TABLE_HALF_EXTENTS[2]], physicsClientId=self.client
            )

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ arms
    def set_arm(self, arm_name: str, q: np.ndarray) -> None:
        """Set the 7 arm joints (rad) and carry the held object along."""
        q = np.asarray(q, dtype=float)
        body = self.bodies[arm_name]
        for j in range(N_ARM_JOINTS):
            p.resetJointState(body, j, float(q[j]), physicsClientId=self.client)
        self.q[arm_name] = q.copy()
        self._place(arm_name)

    def set_gripper(self, arm_name: str, width: float) -> None:
        """Open the fingers to ``width`` metres (each finger at ``width / 2``)."""
        body = self.bodies[arm_name]
        for j in FINGER_JOINTS:
            p.resetJointState(body, j, 0.5 * float(width), physicsClientId=self.client)
        self.widths[arm_name] = float(width)

    def link_pose(self, arm_name: str, link: int = HAND_LINK) -> np.ndarray:
        """``W_T_link`` ``(4, 4)`` of a link's URDF frame, from PyBullet's link state."""
        state = p.getLinkState(
            self.bodies[arm_name], link, computeForwardKinematics=True, physicsClientId=self.client
        )
        return pos_quat_to_matrix(state[4], state[5])

    def W_T_E(self, arm_name: str) -> np.ndarray:
        """E's pose in the world as PyBullet has it (hand link state @ ``ee_T_E``)."""
        return self.link_pose(arm_name) @ self.robot.arm(arm_name).ee_T_E

    def hand_point_jacobian(self, arm_name: str, point_W: np.ndarray) -> np.ndarray:
        """PyBullet's ``(3, 7)`` linear Jacobian, in W, of a point fixed to the hand link.

        Args:
            point_W: ``(3,)`` the point (m, world) at the current configuration.
        """
        body = self.bodies[arm_name]
        W_T_hand = self.link_pose(arm_name)
        local = (invert(W_T_hand) @ np.append(point_W, 1.0))[:3]
        q_all = list(self.q[arm_name]) + [0.5 * self.widths[arm_name]] * 2
        zeros = [0.0] * len(q_all)
        linear, _ = p.calculateJacobian(body, HAND_LINK, local.tolist(), q_all, zeros, zeros, physicsClientId=self.client)
        W_R_base = self.robot.arm(arm_name).W_T_base[:3, :3]
        return W_R_base @ np.asarray(linear)[:, :N_ARM_JOINTS]

    def hand_frame_jacobian(self, arm_name: str, point_W: np.ndarray) -> np.ndarray:
        """PyBullet's ``(6, 7)`` geometric Jacobian ``[v; w]`` in W at a point fixed to the hand."""
        body = self.bodies[arm_name]
        W_T_hand = self.link_pose(arm_name)
        local = (invert(W_T_hand) @ np.append(point_W, 1.0))[:3]
        q_all = list(self.q[arm_name]) + [0.5 * self.widths[arm_name]] * 2
        zeros = [0.0] * len(q_all)
        linear, angular = p.calculateJacobian(
            body, HAND_LINK, local.tolist(), q_all, zeros, zeros, physicsClientId=self.client
        )
        W_R_base = self.robot.arm(arm_name).W_T_base[:3, :3]
        J = np.vstack([np.asarray(linear)[:, :N_ARM_JOINTS], np.asarray(angular)[:, :N_ARM_JOINTS]])
        return np.vstack([W_R_base @ J[:3], W_R_base @ J[3:]])

    # ------------------------------------------------------------------ objects
    def hold(self, arm_name: str, model: ObjectModel, pose: np.ndarray, *, color=None,
             extra_E_T_O: np.ndarray | None = None) -> HeldObject:
        """Put ``model`` in an arm's hand at in-hand pose ``pose`` ``[x, z, theta]`` (in E).

        ``extra_E_T_O`` ``(4, 4)``, if given, follows the in-plane pose (``E_T_O = pose @ extra``):
        a world's offset along y and tilt out of the x-z plane (the grasp rule checks ``pose``).

        Closes the fingers to ``model.grasp_width``. An arm on a rigid mount (``fixed``) holds
        the object at ``pose`` with its fingers wide open, out of the way: the hand stands in
        for the mount's body, and the mount's rule replaces the grasp rule.

        Raises:
            ConfigError: the pose would not keep the object between the finger pads
            (see :func:`grasp_problem`), or the grasp width exceeds the gripper's.
        """
        pose = np.asarray(pose, dtype=float)
        arm = self.robot.arm(arm_name)
        problem = hold_problem(model, pose, arm.mount)
        if problem:
            raise ConfigError(
                f"{arm_name} offset {np.round(pose, 4).tolist()} for {model.name!r}: {problem}"
            )
        if arm.mount is None and not 0 < model.grasp_width <= arm.max_gripper_width:
            raise ConfigError(
                f"{model.name!r}: grasp_width {model.grasp_width} m is outside the {arm_name} gripper's "
                f"0..{arm.max_gripper_width} m"
            )
        if arm_name in self.held:
            p.removeBody(self.held[arm_name].body, physicsClientId=self.client)
        vertices, faces = pybullet_mesh(model.mesh, model.name)  # simplified if over PyBullet's limits
        indices = faces.reshape(-1)
        rgba = color or ([0.25, 0.45, 0.85, 1.0] if arm_name == "tool" else [0.85, 0.35, 0.2, 1.0])
        visual = p.createVisualShape(
            p.GEOM_MESH, vertices=vertices.tolist(), indices=indices.tolist(), rgbaColor=rgba,
            physicsClientId=self.client,
        )
        collision = p.createCollisionShape(
            p.GEOM_MESH, vertices=vertices.tolist(), physicsClientId=self.client
        )  # convex hull: only for filtering, the world is never stepped
        body = p.createMultiBody(0.0, collision, visual, physicsClientId=self.client)
        E_T_O = pose2d_to_matrix(pose) if extra_E_T_O is None else pose2d_to_matrix(pose) @ extra_E_T_O
        self.held[arm_name] = HeldObject(model=model, body=body, E_T_O=E_T_O)
        self.set_gripper(arm_name, model.grasp_width if arm.mount is None else arm.max_gripper_width)
        # No collisions with its own hand, nor between the two objects.
        hand_body = self.bodies[arm_name]
        for link in range(-1, p.getNumJoints(hand_body, physicsClientId=self.client)):
            p.setCollisionFilterPair(hand_body, body, link, -1, 0, physicsClientId=self.client)
        other = "probe" if arm_name == "tool" else "tool"
        if other in self.held:
            p.setCollisionFilterPair(self.held[other].body, body, -1, -1, 0, physicsClientId=self.client)
        self._place(arm_name)
        return self.held[arm_name]

    def set_in_hand(self, arm_name: str, E_T_O: np.ndarray) -> None:
        """Move a held object to ``E_T_O`` ``(4, 4)`` in its hand (no grasp check: a grasp that gives)."""
        self.held[arm_name].E_T_O = np.asarray(E_T_O, dtype=float).copy()
        self._place(arm_name)

    def _place(self, arm_name: str) -> None:
        held = self.held.get(arm_name)
        if held is None:
            return
        pos, quat = matrix_to_pos_quat(self.W_T_E(arm_name) @ held.E_T_O)
        p.resetBasePositionAndOrientation(held.body, pos, quat, physicsClientId=self.client)

    def object_pose(self, arm_name: str) -> np.ndarray:
        """``W_T_O`` ``(4, 4)`` of a held object, read back from PyBullet's body state."""
        pos, quat = p.getBasePositionAndOrientation(self.held[arm_name].body, physicsClientId=self.client)
        return pos_quat_to_matrix(pos, quat)

    def finger_gap(self, arm_name: str) -> float:
        """Distance (m) between the two finger links' frames along the hand's y, from link states."""
        left = self.link_pose(arm_name, FINGER_JOINTS[0])
        right = self.link_pose(arm_name, FINGER_JOINTS[1])
        y_hand = self.link_pose(arm_name)[:3, 1]
        return float(np.dot(left[:3, 3] - right[:3, 3], y_hand))

    def arm_clearance(self, *, exclude_objects: bool = False) -> tuple[float, str]:
        """Smallest signed distance (m) between the probe side and the tool arm, the tool or the table; and what.

        PyBullet's closest points on the URDF's collision shapes (each link's convex
        hull; the held objects as their convex hulls). Negative is penetration. The
        probe arm's two lowest links stand on the table and are not checked against
        it. ``exclude_objects`` leaves out the probe arm's hand and fingers against the
        tool and the probe against the tool arm's hand: the guarded move checks those
        on the exact meshes (:mod:`multiscope.collision`), where a hull would fill the
        wrench's jaw slot.
        """
        probe_arm, tool_arm = self.bodies["probe"], self.bodies["tool"]
        probe, tool = self.held["probe"].body, self.held["tool"].body
        # (body A, body B, what B is, lowest link of A checked, highest link of A checked, highest link of B)
        pairs = [
            (probe_arm, tool_arm, "the tool arm", 0, None, None),
            (probe, tool_arm, "the tool arm (with the probe)", -1, None, HAND_LINK - 1 if exclude_objects else None),
            (probe_arm, tool, "the tool (with the probe arm)", 0, HAND_LINK - 1 if exclude_objects else None, None),
        ]
        if self.table is not None:
            pairs += [(probe_arm, self.table, "the table", 2, None, None), (probe, self.table, "the table", -1, None, None)]
        closest, what = np.inf, ""
        for a, b, label, first_link, last_link, last_link_b in pairs:
            for c in p.getClosestPoints(a, b, 0.02, physicsClientId=self.client):
                if c[3] < first_link or (last_link is not None and c[3] > last_link):
                    continue
                if last_link_b is not None and c[4] > last_link_b:
                    continue
                if c[8] < closest:
                    closest, what = float(c[8]), label
        return closest, what
