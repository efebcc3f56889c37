"""Variants of a set-up for simulation: a base off by a known error, the probe on a rigid F/T mount.

Both return a new :class:`~multiscope.robot.config.RobotConfig`; the one given is
left as it is. No PyBullet is needed.
"""

from __future__ import annotations

import copy

import numpy as np
from scipy.spatial.transform import Rotation

from multiscope.errors import ConfigError
from multiscope.robot.config import DATA_DIR, RobotConfig
from multiscope.robot.hand import PALM_Z

#: The simulated fixed probe's mount face: where the hand's palm is (E z), and an ATI Gamma's tool-plate radius.
FIXED_MOUNT = {"face_z": PALM_Z, "radius": 0.0377}


def base_error_matrix(error: np.ndarray) -> np.ndarray:
    """``(4, 4)`` from ``[dx, dy, dz, droll, dpitch, dyaw]`` (m, rad; rotation as URDF rpy)."""
    error = np.asarray(error, dtype=float)
    if error.shape != (6,) or not np.isfinite(error).all():
        raise ConfigError(f"base error: expected 6 finite numbers dx,dy,dz,roll,pitch,yaw, got {error.tolist()}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", error[3:]).as_matrix()
    T[:3, 3] = error[:3]
    return T


def _rebuilt(data: dict, robot: RobotConfig, what: str) -> RobotConfig:
    return RobotConfig.from_dict(data, source=f"{robot.source} ({what})", base_dir=DATA_DIR)


def with_base_error(robot: RobotConfig, arm: str, error: np.ndarray) -> RobotConfig:
    """``robot`` with ``arm``'s base moved by ``error`` ``[dx, dy, dz, droll, dpitch, dyaw]`` (m, rad).

    The translation is added in W and the rotation turns the base about its own origin
    (``R_true = R_error @ R_nominal``): the true base is ``[R_e R, t + t_e]``.
    """
    from multiscope.recordings.robot_file import pose_to_dict

    E = base_error_matrix(error)
    base = robot.arm(arm).W_T_base
    true = np.eye(4)
    true[:3, :3] = E[:3, :3] @ base[:3, :3]
    true[:3, 3] = base[:3, 3] + E[:3, 3]
    data = copy.deepcopy(robot.to_dict())
    data["arms"][arm]["base_pose_W"] = pose_to_dict(true)
    return _rebuilt(data, robot, f"{arm} base off by {np.round(error, 6).tolist()}")


def with_fixed_probe(robot: RobotConfig) -> RobotConfig:
    """``robot`` with its probe arm holding the probe on a rigid mount (``fixed``, the :data:`FIXED_MOUNT` face)."""
    data = copy.deepcopy(robot.to_dict())
    data["arms"]["probe"]["fixed"] = True
    data["arms"]["probe"]["mount"] = dict(FIXED_MOUNT)
    return _rebuilt(data, robot, "fixed probe")
