"""From an episode to what the estimator consumes: per action, E's pose in W, the wrenches, the whitening.

E's pose comes from forward kinematics on the robot's URDF (never from a simulator).
"""

from __future__ import annotations

import numpy as np

from multiscope.episode import Episode
from multiscope.errors import ConfigError
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.multiscope import ARMS, ActionObservation, default_whitening, whitening_from_covariance
from multiscope.robot.config import RobotConfig, robot_from_episode_dict


def observations_from_episode(episode: Episode, config: EstimatorConfig, robot: RobotConfig | None = None,
                              actions: list[int] | None = None, source: str = "episode") -> list[ActionObservation]:
    """One :class:`ActionObservation` per action (or per index in ``actions``, in that order).

    ``actions`` holds 0-based indices into the episode's actions; repeats are allowed.

    Raises:
        ConfigError: ``actions`` is empty or holds an index outside the episode (the
            message counts actions from 1, as ``--use-actions`` does, and names ``source``).
    """
    robot = robot or robot_from_episode_dict(episode.robot, source=source)
    chosen = list(range(episode.n_actions)) if actions is None else list(actions)
    n = episode.n_actions
    if not chosen:
        raise ConfigError(f"{source}: no actions chosen (the episode has {n}; choose from 1..{n})")
    for a in chosen:
        if isinstance(a, bool) or not isinstance(a, (int, np.integer)) or not 0 <= a < n:
            shown = a + 1 if isinstance(a, (int, np.integer)) and not isinstance(a, bool) else repr(a)
            raise ConfigError(f"{source}: action {shown} requested, but the episode has {n} "
                              f"action{'s' if n != 1 else ''} (choose from 1..{n})")
    W_T_E = {arm: robot.arm(arm).fk(np.asarray(episode.joint_positions[arm], dtype=float)) for arm in ARMS}
    fallback = default_whitening(config)
    out = []
    for a in chosen:
        whitening, sigma = {}, {}
        for arm in ARMS:
            cov = episode.sensor_covariance.get(arm) if episode.sensor_covariance else None
            if cov is None:
                whitening[arm] = fallback
            else:
                cov_a = np.asarray(cov[a], dtype=float)
                whitening[arm] = whitening_from_covariance(cov_a)
                diag = np.diag(cov_a)
                sigma[arm] = (float(np.sqrt(diag[:3].mean())), float(np.sqrt(diag[3:].mean())))
        out.append(ActionObservation(
            W_T_E={arm: W_T_E[arm][a] for arm in ARMS},
            wrench={arm: np.asarray(episode.wrenches[arm][a], dtype=float) for arm in ARMS},
            whitening=whitening,
            sensor_sigma=sigma if len(sigma) == len(ARMS) else None,
        ))
    return out
