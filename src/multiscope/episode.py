"""Episodes (observations only) and their truth, as versioned JSON files.

An episode holds what a robot has: per action, both arms' joint positions and
gripper widths and each arm's external wrench ``Gamma_EE = [F; T]`` on the hand,
at E's origin, in E (N, N·m). A truth file (simulation only, a separate file)
holds what the estimator must never see. Arms are keyed ``"tool"`` and ``"probe"``.

(I/O, validation and format versioning: see ``save_episode`` / ``load_episode``.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ARMS = ("tool", "probe")


@dataclass
class ObjectRef:
    """Which object an arm holds: a built-in name, or a mesh file (path relative to the episode file)."""

    name: str
    mesh: str | None = None
    scale: float = 1.0


@dataclass
class Episode:
    """Observations of one MultiSCOPE run.

    Attributes:
        robot: robot description as a plain dict (see :mod:`multiscope.robot.config`).
        objects: arm -> ObjectRef.
        joint_positions: arm -> ``(A, 7)`` radians.
        gripper_widths: arm -> ``(A,)`` metres.
        wrenches: arm -> ``(A, 6)`` external wrench on the hand at E, in E.
        sensor_covariance: arm -> ``(A, 6, 6)`` ``Sigma_m`` when known, else absent.
        source: "simulation" or "recording"; meta: free-form provenance.
    """

    robot: dict
    objects: dict[str, ObjectRef]
    joint_positions: dict[str, np.ndarray]
    gripper_widths: dict[str, np.ndarray]
    wrenches: dict[str, np.ndarray]
    sensor_covariance: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = "simulation"
    meta: dict = field(default_factory=dict)

    @property
    def n_actions(self) -> int:
        return int(self.wrenches["tool"].shape[0])


@dataclass
class Truth:
    """Ground truth of a simulated episode.

    Attributes:
        poses: arm -> ``(3,)`` true in-hand pose ``[x, z, theta]`` in that arm's E.
        contact_points_W: ``(A, 3)`` true contact point per action, world frame.
        contact_points_E: arm -> ``(A, 3)`` the same point in that arm's E.
        forces_W: arm -> ``(A, 3)`` contact force on that arm's object, world frame.
        actions: per action, a dict describing it (name, tool surface point and normal in O).
    """

    poses: dict[str, np.ndarray]
    contact_points_W: np.ndarray
    contact_points_E: dict[str, np.ndarray]
    forces_W: dict[str, np.ndarray]
    actions: list[dict] = field(default_factory=list)
