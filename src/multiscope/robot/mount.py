"""A rigid mount in place of a gripper (the paper's Fig. 7: the probe on an ATI Gamma), and its validity rule.

An arm whose robot description says ``"fixed": true`` holds its object rigidly: on
an F/T sensor's tool plate, with no fingers. Its in-hand pose is still unknown and
still estimated as ``[x, z, theta]`` in that arm's E frame (which for a mount is
the mount's frame: the point where the object is fixed, y normal to the object's
mid-plane), over a prior the description states (``"prior"``).

Without fingers there is nothing for the :class:`~multiscope.robot.hand.GraspRule`
to check. :class:`MountRule` has the same interface (``verdict``, ``valid``,
``problem``) and checks only the mount itself: when the description gives the
mount's face (``"mount": {"face_z": m, "radius": m}``, the disc ``z = face_z`` in
E, centred on E's z axis), no point of that disc (a 3 mm grid) may lie more than
``tolerance`` inside the object; without a face, every pose is valid.

File fields (in an arm of a ``multiscope.robot`` description)::

    "fixed": true,
    "mount": {"face_z": -0.045, "radius": 0.0377},         # optional
    "prior": {"x": 0.01, "z": 0.01, "theta_deg": 10.0}      # optional (any arm): the prior box's half-widths
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from multiscope.errors import ConfigError
from multiscope.prior import PoseBox
from multiscope.robot.hand import FINGER_GRID, FINGER_TOLERANCE, GraspVerdict
from multiscope.transforms import invert, pose2d_to_matrix, transform_points

#: Largest mount face radius and distance from E (m): a sensor's tool plate, not a table.
MAX_MOUNT_SIZE = 0.3
#: Largest prior half-widths: 10 cm, 180 degrees.
MAX_PRIOR_SHIFT = 0.1


@dataclass(frozen=True)
class Mount:
    """A rigid mount: its face, the disc ``z = face_z`` (m, in E) of ``radius`` (m), or no face (None)."""

    face_z: float | None = None
    radius: float = 0.0

    def to_dict(self) -> dict:
        return {} if self.face_z is None else {"face_z": self.face_z, "radius": self.radius}


def _number(value, where: str, lo: float, hi: float, *, open_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    value = float(value)
    if (value <= lo if open_low else value < lo) or value > hi:
        raise ConfigError(f"{where}: {value:g} is outside {'(' if open_low else '['}{lo:g}, {hi:g}]")
    return value


def mount_from_dict(fixed, mount, source: str, prefix: str) -> Mount | None:
    """The arm's mount from its ``fixed`` and ``mount`` fields (None: a gripper).

    Raises:
        ConfigError: ``<source>: <prefix>.fixed|mount...: <problem>``.
    """
    if fixed is None or fixed is False:
        if mount is not None:
            raise ConfigError(f"{source}: {prefix}.mount: given, but the arm is not fixed (add \"fixed\": true)")
        return None
    if fixed is not True:
        raise ConfigError(f"{source}: {prefix}.fixed: expected true or false, got {fixed!r}")
    if mount is None:
        return Mount()
    if not isinstance(mount, dict):
        raise ConfigError(f"{source}: {prefix}.mount: expected {{'face_z': m, 'radius': m}}, got {mount!r}")
    unknown = sorted(set(mount) - {"face_z", "radius"})
    if unknown:
        raise ConfigError(f"{source}: {prefix}.mount.{unknown[0]}: unknown field (expected face_z, radius)")
    for key in ("face_z", "radius"):
        if key not in mount:
            raise ConfigError(f"{source}: {prefix}.mount.{key}: missing")
    face_z = _number(mount["face_z"], f"{source}: {prefix}.mount.face_z", -MAX_MOUNT_SIZE, MAX_MOUNT_SIZE)
    radius = _number(mount["radius"], f"{source}: {prefix}.mount.radius", 0.0, MAX_MOUNT_SIZE, open_low=True)
    return Mount(face_z, radius)


def prior_from_dict(value, source: str, prefix: str) -> PoseBox | None:
    """An arm's stated prior box ``{"x": m, "z": m, "theta": rad}`` (or ``"theta_deg"``), None if absent."""
    if value is None:
        return None
    where = f"{source}: {prefix}.prior"
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected {{'x': m, 'z': m, 'theta_deg': deg}}, got {value!r}")
    unknown = sorted(set(value) - {"x", "z", "theta", "theta_deg"})
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown field (expected x, z and theta or theta_deg)")
    if ("theta" in value) == ("theta_deg" in value):
        raise ConfigError(f"{where}: give one of theta (rad) or theta_deg")
    for key in ("x", "z"):
        if key not in value:
            raise ConfigError(f"{where}.{key}: missing")
    x = _number(value["x"], f"{where}.x", 0.0, MAX_PRIOR_SHIFT, open_low=True)
    z = _number(value["z"], f"{where}.z", 0.0, MAX_PRIOR_SHIFT, open_low=True)
    if "theta" in value:
        theta = _number(value["theta"], f"{where}.theta", 0.0, math.pi, open_low=True)
    else:
        theta = math.radians(_number(value["theta_deg"], f"{where}.theta_deg", 0.0, 180.0, open_low=True))
    return PoseBox(x=x, z=z, theta=theta)


def prior_to_dict(box: PoseBox) -> dict:
    """The file form of a prior box (theta in degrees)."""
    return {"x": float(box.x), "z": float(box.z), "theta_deg": float(np.rad2deg(box.theta))}


def _disc_points(face_z: float, radius: float, spacing: float) -> np.ndarray:
    n = max(2, int(np.ceil(2 * radius / spacing)) + 1)
    axis = np.linspace(-radius, radius, n)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    keep = x**2 + y**2 <= radius**2 + 1e-12
    return np.stack([x[keep], y[keep], np.full(keep.sum(), face_z)], axis=-1)


class MountRule:
    """Which poses of an object on a rigid :class:`Mount` are possible: those that do not pass through its face.

    The same interface as :class:`~multiscope.robot.hand.GraspRule` (the estimator
    and the simulator call either): ``verdict(poses)``, ``valid(poses)``, ``problem(pose)``.

    Args:
        sdf: the object's signed distance in O (negative inside).
        mount: the mount (its face, if any).
    """

    width = 0.0  # no gripper opening

    def __init__(self, sdf, mount: Mount, *, tolerance: float = FINGER_TOLERANCE):
        self.sdf = sdf
        self.mount = mount
        self.tolerance = float(tolerance)

    @cached_property
    def face_points_E(self) -> np.ndarray:
        """``(F, 3)`` points of the mount's face in E (empty without a face)."""
        if self.mount.face_z is None:
            return np.zeros((0, 3))
        return _disc_points(self.mount.face_z, self.mount.radius, FINGER_GRID)

    def verdict(self, poses: np.ndarray) -> GraspVerdict:
        """Apply the rule to ``poses`` ``(n, 3)`` (or ``(3,)``) ``[x, z, theta]`` (m, rad).

        ``pad_coverage`` is 1 (a mount needs no pads); ``finger_depth`` is how deep the
        mount's face would be inside the object (m).
        """
        poses = np.atleast_2d(np.asarray(poses, dtype=float))
        n = poses.shape[0]
        depth = np.zeros(n)
        if len(self.face_points_E):
            E_T_O = pose2d_to_matrix(poses)
            points_O = transform_points(invert(E_T_O), np.broadcast_to(self.face_points_E, (n,) + self.face_points_E.shape))
            distance, _ = self.sdf(points_O.reshape(-1, 3))
            depth = np.maximum(-distance.reshape(n, -1).min(axis=1), 0.0)
        return _MountVerdict(depth <= self.tolerance, np.ones(n), depth)

    def valid(self, poses: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: which ``poses`` ``(n, 3)`` the mount allows."""
        return self.verdict(poses).valid

    def problem(self, pose: np.ndarray) -> str | None:
        """Why one ``pose`` ``(3,)`` is impossible on the mount (None if it is possible)."""
        return self.verdict(np.asarray(pose, dtype=float)[None]).reason(0)


class _MountVerdict(GraspVerdict):
    def reason(self, i: int = 0) -> str | None:
        if self.valid[i]:
            return None
        return f"the mount's face would be {self.finger_depth[i] * 1000:.1f} mm inside the object"
