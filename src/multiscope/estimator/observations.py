"""From an episode to what the estimator consumes: per action, E's pose in W, the wrenches, the whitening.

E's pose comes from forward kinematics on the robot's URDF (never from a simulator).

A poke that touched nothing is not a measurement. A robot sees a miss in its F/T
trace: the force stays at the sensor's noise. :func:`contact_problem` applies the
same test to each action, from the wrench and the noise the episode states
(or the configured one): both arms must feel at least ``min_contact_force`` and
five standard deviations of their force noise. Actions that fail it are left out
of the observations, and :func:`observations_from_episode` says which and why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.arms import ARMS
from multiscope.episode import Episode
from multiscope.errors import ConfigError, EpisodeError
from multiscope.estimator.config import EstimatorConfig
from multiscope.robot.config import RobotConfig

#: A contact's force must exceed this many standard deviations of the force noise.
CONTACT_SIGMAS = 5.0


@dataclass(frozen=True)
class ActionObservation:
    """What one action gives the estimator, per arm: ``W_T_E`` ``(4, 4)``, wrench ``(6,)`` in E, whitening ``(6, 6)``.

    ``sensor_sigma`` (arm -> ``(sigma_F, sigma_T)``, N and N*m) is set when the
    episode states its sensor noise; the pair losses then widen their scales by
    what that noise does to a contact point and a force direction.
    """

    W_T_E: dict[str, np.ndarray]
    wrench: dict[str, np.ndarray]
    whitening: dict[str, np.ndarray]
    sensor_sigma: dict[str, tuple[float, float]] | None = None
    action: int = -1  # its index in the episode
    push_W: np.ndarray | None = None  # the commanded push direction (world), when the episode records it


def whitening_from_covariance(cov: np.ndarray) -> np.ndarray:
    """``Sigma^{-1/2}`` of a ``(6, 6)`` covariance (symmetric positive definite)."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.any(vals <= 0) or not np.all(np.isfinite(vals)):
        raise EpisodeError("sensor_covariance: not positive definite")
    return (vecs / np.sqrt(vals)) @ vecs.T


def default_whitening(config: EstimatorConfig) -> np.ndarray:
    """Whitening for ``Sigma_m = diag(sigma_F^2 I, sigma_T^2 I)`` from the configuration."""
    return np.diag([1 / config.sigma_force] * 3 + [1 / config.sigma_torque] * 3)


def _force_sigma(episode: Episode, arm: str, action: int, config: EstimatorConfig) -> float:
    cov = episode.sensor_covariance.get(arm) if episode.sensor_covariance else None
    if cov is None:
        return float(config.sigma_force)
    return float(np.sqrt(np.diag(np.asarray(cov[action], dtype=float))[:3].mean()))


def contact_problem(episode: Episode, action: int, config: EstimatorConfig) -> str | None:
    """Why an action's wrenches show no contact (None if they do), e.g. ``"tool |F| 0.02 N ..."``."""
    for arm in ARMS:
        force = float(np.linalg.norm(episode.wrenches[arm][action][:3]))
        threshold = max(float(config.min_contact_force), CONTACT_SIGMAS * _force_sigma(episode, arm, action, config))
        if force < threshold:
            return (f"no contact: the {arm} arm's |F| = {force:.3g} N is below {threshold:.3g} N "
                    f"(min_contact_force, and {CONTACT_SIGMAS:g} sigma of its force noise)")
    return None


def observations_from_episode(episode: Episode, config: EstimatorConfig, robot: RobotConfig | None = None,
                              actions: list[int] | None = None, source: str = "episode",
                              skipped: list[tuple[int, str]] | None = None) -> list[ActionObservation]:
    """One :class:`ActionObservation` per action with a contact (or per index in ``actions``, in that order).

    ``actions`` holds 0-based indices into the episode's actions; repeats are allowed.
    Actions whose wrenches show no contact (:func:`contact_problem`) are left out; when
    ``skipped`` is a list, ``(index, reason)`` is appended to it for each.

    Raises:
        ConfigError: ``actions`` is empty or holds an index outside the episode (the
            message counts actions from 1, as ``--use-actions`` does, and names ``source``).
    """
    robot = robot or episode.robot_config(source=source)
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
        problem = contact_problem(episode, a, config)
        if problem is not None:
            if skipped is not None:
                skipped.append((int(a), problem))
            continue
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
            action=int(a),
            push_W=episode.push_W(a),
        ))
    return out
