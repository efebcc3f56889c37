"""From an episode to what the estimator consumes: per action, E's pose in W, the wrenches, the whitening.

E's pose comes from forward kinematics on the robot's URDF (never from a simulator).
"""

from __future__ import annotations

import numpy as np

from multiscope.episode import Episode
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.multiscope import ARMS, ActionObservation, default_whitening, whitening_from_covariance
from multiscope.robot.config import RobotConfig, robot_from_episode_dict


def observations_from_episode(episode: Episode, config: EstimatorConfig, robot: RobotConfig | None = None,
                              actions: list[int] | None = None, source: str = "episode") -> list[ActionObservation]:
    """One :class:`ActionObservation` per action (or per index in ``actions``, in that order)."""
    robot = robot or robot_from_episode_dict(episode.robot, source=source)
    chosen = range(episode.n_actions) if actions is None else actions
    W_T_E = {arm: robot.arm(arm).fk(np.asarray(episode.joint_positions[arm], dtype=float)) for arm in ARMS}
    fallback = default_whitening(config)
    out = []
    for a in chosen:
        whitening = {}
        for arm in ARMS:
            cov = episode.sensor_covariance.get(arm) if episode.sensor_covariance else None
            whitening[arm] = fallback if cov is None else whitening_from_covariance(np.asarray(cov[a], dtype=float))
        out.append(ActionObservation(
            W_T_E={arm: W_T_E[arm][a] for arm in ARMS},
            wrench={arm: np.asarray(episode.wrenches[arm][a], dtype=float) for arm in ARMS},
            whitening=whitening,
        ))
    return out
