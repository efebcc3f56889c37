"""Forward kinematics and Jacobians of a serial chain read from a URDF, in plain numpy.

Why a small parser of our own rather than a URDF library: the estimator must run
where PyBullet (and any heavy robotics stack) is absent, and it needs only a
*serial chain* (base link -> end-effector link) of revolute/prismatic/fixed
joints. That is ~100 lines over ``xml.etree``, vectorised over batches of
configurations, with no dependency to pin. Libraries that do more (``yourdfpy``,
``pinocchio``, ``pytorch_kinematics``) pull in mesh loaders, compilers or torch.
The chain is checked against PyBullet's link states in ``tests/test_robot_kinematics.py``.

Frames: ``base_T_link`` is the pose of a link frame in the chain's base link
frame (the URDF link frame, not the inertial frame). Configurations ``q`` are
``(..., n_dof)`` radians (metres for prismatic joints), in chain order.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multiscope.errors import ConfigError
from multiscope.transforms import skew


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, then y, then z) ``(3,)`` to a ``(3, 3)`` rotation."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def xyz_rpy_to_matrix(xyz, rpy) -> np.ndarray:
    """``(4, 4)`` transform from a translation ``(3,)`` (m) and URDF rpy ``(3,)`` (rad)."""
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(np.asarray(rpy, dtype=float))
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` over the last axis, without its overhead on small arrays."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _axis_angle_matrices(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: unit ``axis`` (3,), angles ``(...)`` -> rotations ``(..., 3, 3)``."""
    K = skew(axis)
    angle = np.asarray(angle, dtype=float)[..., None, None]
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class Joint:
    """One URDF joint: ``parent_T_child(q) = origin @ motion(q)``."""

    name: str
    type: str  # "revolute", "continuous", "prismatic" or "fixed"
    parent: str
    child: str
    origin: np.ndarray  # (4, 4)
    axis: np.ndarray  # (3,) unit, in the child (= joint) frame
    lower: float = -np.inf
    upper: float = np.inf

    @property
    def movable(self) -> bool:
        return self.type != "fixed"


def parse_urdf_joints(path: str | Path) -> dict[str, Joint]:
    """All joints of a URDF file, by child link name.

    Raises:
        ConfigError: the file is missing, not XML, or a joint lacks parent/child.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise ConfigError(f"{path}: URDF file not found") from None
    except ET.ParseError as exc:
        raise ConfigError(f"{path}: not a valid URDF (XML error: {exc})") from None
    joints: dict[str, Joint] = {}
    for el in root.iter("joint"):
        name = el.get("name", "?")
        jtype = el.get("type", "fixed")
        parent_el, child_el = el.find("parent"), el.find("child")
        if parent_el is None or child_el is None:
            raise ConfigError(f"{path}: joint {name!r} lacks <parent> or <child>")
        origin_el = el.find("origin")
        xyz = [0.0, 0.0, 0.0]
        rpy = [0.0, 0.0, 0.0]
        if origin_el is not None:
            xyz = [float(v) for v in origin_el.get("xyz", "0 0 0").split()]
            rpy = [float(v) for v in origin_el.get("rpy", "0 0 0").split()]
        axis_el = el.find("axis")
        axis = np.array([1.0, 0.0, 0.0])
        if axis_el is not None:
            axis = np.array([float(v) for v in axis_el.get("xyz", "1 0 0").split()])
        if jtype != "fixed":
            norm = np.linalg.norm(axis)
            if not norm > 0:
                raise ConfigError(f"{path}: joint {name!r} has a zero axis")
            axis = axis / norm
        limit_el = el.find("limit")
        lower, upper = -np.inf, np.inf
        if limit_el is not None and jtype in ("revolute", "prismatic"):
            lower = float(limit_el.get("lower", "-inf"))
            upper = float(limit_el.get("upper", "inf"))
        child = child_el.get("link")
        joints[child] = Joint(
            name=name,
            type=jtype,
            parent=parent_el.get("link"),
            child=child,
            origin=xyz_rpy_to_matrix(xyz, rpy),
            axis=axis,
            lower=lower,
            upper=upper,
        )
    return joints


class SerialChain:
    """The joints from ``base_link`` to ``tip_link`` of a URDF, with batched FK and Jacobians.

    Attributes:
        joints: the chain's joints, base to tip (fixed ones included).
        joint_names: names of the movable joints, in the order ``q`` uses.
        lower, upper: ``(n_dof,)`` joint limits.
    """

    def __init__(self, urdf_path: str | Path, base_link: str, tip_link: str):
        self.urdf_path = Path(urdf_path)
        by_child = parse_urdf_joints(self.urdf_path)
        chain: list[Joint] = []
        link = tip_link
        while link != base_link:
            if link not in by_child:
                raise ConfigError(
                    f"{self.urdf_path}: no chain from link {base_link!r} to {tip_link!r} "
                    f"(link {link!r} has no parent joint)"
                )
            joint = by_child[link]
            chain.append(joint)
            link = joint.parent
        self.base_link = base_link
        self.tip_link = tip_link
        self.joints: tuple[Joint, ...] = tuple(reversed(chain))
        movable = [j for j in self.joints if j.movable]
        self.joint_names: tuple[str, ...] = tuple(j.name for j in movable)
        self._steps = [
            (j, skew(j.axis), skew(j.axis) @ skew(j.axis)) if j.movable else (j, None, None) for j in self.joints
        ]
        self.lower = np.array([j.lower for j in movable])
        self.upper = np.array([j.upper for j in movable])

    @property
    def n_dof(self) -> int:
        return len(self.joint_names)

    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (self.n_dof,):
            raise ValueError(f"q has shape {q.shape}; expected (..., {self.n_dof}) for joints {self.joint_names}")
        return q

    def joint_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frames of the movable joints and of the tip.

        Args:
            q: ``(..., n_dof)``.
        Returns:
            ``base_T_joint`` ``(..., n_dof, 4, 4)`` (each movable joint's child frame,
            where its axis is expressed) and ``base_T_tip`` ``(..., 4, 4)``.
        """
        q = self._check_q(q)
        if q.ndim == 1:
            return self._joint_frames_single(q)
        batch = q.shape[:-1]
        T = np.broadcast_to(np.eye(4), batch + (4, 4)).copy()
        frames = []
        k = 0
        for joint in self.joints:
            T = T @ joint.origin
            if joint.movable:
                motion = np.broadcast_to(np.eye(4), batch + (4, 4)).copy()
                if joint.type == "prismatic":
                    motion[..., :3, 3] = q[..., k, None] * joint.axis
                else:
                    motion[..., :3, :3] = _axis_angle_matrices(joint.axis, q[..., k])
                T = T @ motion
                frames.append(T)
                k += 1
        return np.stack(frames, axis=-3), T

    def _joint_frames_single(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fast path of :meth:`joint_frames` for one configuration ``(n_dof,)`` (IK calls it a lot)."""
        T = np.eye(4)
        frames = np.empty((self.n_dof, 4, 4))
        k = 0
        eye3 = np.eye(3)
        for joint, K, KK in self._steps:
            T = T @ joint.origin
            if K is not None:
                if joint.type == "prismatic":
                    T[:3, 3] += T[:3, :3] @ (q[k] * joint.axis)
                else:
                    T[:3, :3] = T[:3, :3] @ (eye3 + np.sin(q[k]) * K + (1.0 - np.cos(q[k])) * KK)
                frames[k] = T
                k += 1
        return frames, T

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``base_T_tip`` ``(..., 4, 4)`` for ``q`` ``(..., n_dof)``."""
        return self.joint_frames(q)[1]

    def jacobian(self, q: np.ndarray, tip_T_point: np.ndarray | None = None) -> np.ndarray:
        """Geometric Jacobian ``(..., 6, n_dof)`` of a frame fixed to the tip link, in the base frame.

        Rows are ``[v; w]``: the linear velocity of the point's origin and the angular
        velocity, both in base coordinates, per unit joint rate.

        Args:
            q: ``(..., n_dof)``.
            tip_T_point: ``(4, 4)`` (or ``(..., 4, 4)``) the point's frame in the tip link; identity if None.
        """
        return self.jacobian_from_frames(*self.joint_frames(q), tip_T_point)

    def jacobian_from_frames(
        self, frames: np.ndarray, base_T_tip: np.ndarray, tip_T_point: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`jacobian` from the output of :meth:`joint_frames` (saves a second FK)."""
        base_T_point = base_T_tip if tip_T_point is None else base_T_tip @ tip_T_point
        p = base_T_point[..., :3, 3]
        axes = np.stack([j.axis for j in self.joints if j.movable])  # (n_dof, 3) in each joint frame
        axes_base = np.einsum("...kij,kj->...ki", frames[..., :3, :3], axes)  # (..., n_dof, 3)
        origins = frames[..., :3, 3]
        prismatic = np.array([j.type == "prismatic" for j in self.joints if j.movable])
        linear = np.where(prismatic[:, None], axes_base, _cross(axes_base, p[..., None, :] - origins))
        angular = np.where(prismatic[:, None], 0.0, axes_base)
        return np.concatenate([np.swapaxes(linear, -1, -2), np.swapaxes(angular, -1, -2)], axis=-2)
