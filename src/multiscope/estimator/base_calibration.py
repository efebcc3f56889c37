"""The arms' relative base from ordinary poking episodes: one correction shared by every poke of every episode.

A set-up's two arms are placed in one world by a calibration, which leaves a residual
(the paper's left 3-7 mm RMS between the arms). Every probe-arm pose that forward kinematics
gives is then off by one rigid motion ``M`` of the probe arm's base, the same in every episode
on that set-up. Within one episode, the pokes do not separate ``M`` from the two in-hand poses
where the world differs from the model in other ways too (docs/design/2026-12-19-fit-test-and-nuisances.md);
across episodes the in-hand poses change and ``M`` does not.

:func:`calibrate_base` solves the refinement's problem (the line model,
:class:`~multiscope.estimator.line_model.LineModel`) for every episode at once: per episode
both in-hand poses and each poke's contact, and for all of them six more unknowns, ``M``'s
translation ``t`` and rotation vector ``w`` about the probe arm's mean E position over every
poke (so that ``t`` and ``w`` are nearly independent), under a weak Gaussian prior
(``prior_sigma``, the calibration's stated accuracy). The probe arm's E poses are ``M @ W_T_E``.
Its uncertainty is the Gauss-Newton one with every pose and contact marginalised.

The solver is :func:`scipy.optimize.least_squares`, first plain least squares, then the
robust loss (soft-L1) from there: from residuals far in soft-L1's linear part (the base's
offset, seen by every poke) its trust region stalls (measured: a third of the way in 35
evaluations), where plain least squares converges in about ten. ``M``'s Jacobian columns are
finite differences (each a rebuild of the episodes' line models); the rest are the line
model's analytic ones, one block per episode.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from multiscope.arms import ARMS
from multiscope.estimator.line_model import LineModel

#: Finite-difference steps of ``M``'s translation (m) and rotation (rad) columns.
_STEP = 1e-5


def base_motion(delta: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """``(4, 4)`` the rigid motion ``x -> R(w) (x - pivot) + pivot + t`` of ``delta = [t; w]`` (m; rad)."""
    T = np.eye(4)
    R = Rotation.from_rotvec(np.asarray(delta[3:], dtype=float)).as_matrix()
    T[:3, :3] = R
    T[:3, 3] = pivot - R @ pivot + np.asarray(delta[:3], dtype=float)
    return T


def moved(observations: list, motion: np.ndarray, arm: str = "probe") -> list:
    """The observations with ``arm``'s E poses moved by ``motion`` ``(4, 4)`` (``motion @ W_T_E``)."""
    return [dataclasses.replace(ob, W_T_E={**ob.W_T_E, arm: motion @ ob.W_T_E[arm]}) for ob in observations]


@dataclasses.dataclass(frozen=True)
class BaseCalibration:
    """The probe arm's base correction from poking episodes.

    Attributes:
        motion: ``(4, 4)`` ``M``: the probe arm's true poses are ``M @`` the believed ones (its base ``M @ W_T_base``).
        delta: ``(6,)`` ``[t (m); w (rad)]`` of ``M`` about ``pivot``; ``sigma`` ``(6,)`` their standard deviations.
        pivot: ``(3,)`` (W) the probe arm's mean E position over every poke.
        poses: per episode, arm -> ``(3,)`` the in-hand poses fitted with it.
        chi2_before, chi2_after: the whitened sum of squares at the starts (``M`` = identity) and at the solution.
        pokes: how many pokes it rests on.
    """

    motion: np.ndarray
    delta: np.ndarray
    sigma: np.ndarray
    pivot: np.ndarray
    poses: list
    chi2_before: float
    chi2_after: float
    pokes: int

    @property
    def translation_mm(self) -> float:
        """How far ``M`` moves the pivot (mm)."""
        return 1000.0 * float(np.linalg.norm(self.delta[:3]))

    @property
    def rotation_deg(self) -> float:
        return float(np.rad2deg(np.linalg.norm(self.delta[3:])))


def calibrate_base(objects: list[dict], observations: list[list], starts: list[dict[str, np.ndarray]], config,
                   prior_sigma: tuple[float, float] = (0.01, float(np.deg2rad(1.0))),
                   max_evaluations: int = 200, rounds: int = 4) -> BaseCalibration:
    """The probe arm's base correction shared by ``observations`` (one list per episode), from ``starts``
    (each episode's estimate, arm -> ``(3,)``), with each episode's ``objects``
    (arm -> :class:`~multiscope.estimator.filter_state.ObjectSetup`).

    ``prior_sigma`` (m, rad an axis) keeps the problem posed where the pokes see little of ``M``;
    the default (1 cm, 1 deg) is far wider than any calibration's residual, so the pokes decide.

    Raises:
        ValueError: no pokes, or the lists disagree in length.
    """
    if not (len(objects) == len(observations) == len(starts)) or not any(observations):
        raise ValueError("calibrate_base: one objects, observations and start per episode, and some pokes")
    episodes = [(o, obs, s) for o, obs, s in zip(objects, observations, starts) if obs]
    pivot = np.mean([ob.W_T_E["probe"][:3, 3] for _, obs, _ in episodes for ob in obs], axis=0)
    prior_sd = np.array([prior_sigma[0]] * 3 + [prior_sigma[1]] * 3, dtype=float)
    blocks, x0, lo, hi, scale, anchors = [], [np.zeros(6)], [np.full(6, -np.inf)], [np.full(6, np.inf)], [prior_sd], []
    for objs, obs, start in episodes:
        contacts = LineModel(objs, obs, config).seated_contacts(start)
        levers = {arm: np.array([np.linalg.norm(ob.W_T_E[arm][:3, :3].T @ (c - ob.W_T_E[arm][:3, 3]))
                                 for ob, c in zip(obs, contacts)]) for arm in ARMS}
        half = np.concatenate([objs["tool"].prior.half_widths, objs["probe"].prior.half_widths])
        pose0 = np.clip(np.concatenate([start["tool"], start["probe"]]), -half + 1e-9, half - 1e-9)
        blocks.append((objs, obs, levers, half, 6 + 3 * len(obs)))
        x0.append(np.concatenate([pose0, contacts.ravel()]))
        lo.append(np.concatenate([-half, np.full(3 * len(obs), -np.inf)]))
        hi.append(np.concatenate([half, np.full(3 * len(obs), np.inf)]))
        scale.append(np.concatenate([[0.005, 0.005, 0.05] * 2, np.full(3 * len(obs), 0.005)]))
        anchors.append((pose0.copy(), 2.0 * half))
    x0, lo, hi, scale = (np.concatenate(v) for v in (x0, lo, hi, scale))
    offsets = np.cumsum([6] + [b[4] for b in blocks])
    rows = [LineModel.rows * len(b[1]) for b in blocks]
    n_rows = sum(rows)

    def models(delta):
        motion = base_motion(delta, pivot)
        return [LineModel(objs, moved(obs, motion), config, levers) for objs, obs, levers, _, _ in blocks]

    # The friction cones' rows are left out: their nearest-sample normals change in steps as a contact
    # moves, which stalls the trust region (the contacts start where the episode's estimate put them,
    # so the cones have done their part); the lines and surfaces are smooth.
    keep = np.concatenate([np.tile(np.r_[np.ones(LineModel.rows - 2), 0.0, 0.0], len(b[1])) for b in blocks])

    def measured(x, delta=None):
        ms = models(x[:6] if delta is None else delta)
        r = np.concatenate([m.residuals(x[a:b]) for m, a, b in zip(ms, offsets[:-1], offsets[1:])])
        return r * keep, ms

    def fun(x):
        r, _ = measured(x)
        anchor = [(x[a:a + 6] - p0) / sd for (p0, sd), a in zip(anchors, offsets[:-1])]
        return np.concatenate([r, x[:6] / prior_sd, *anchor])

    def jac(x):
        J = np.zeros((n_rows + 6 + 6 * len(blocks), len(x)))
        r0, ms = measured(x)
        row = 0
        for m, a, b, k in zip(ms, offsets[:-1], offsets[1:], rows):
            J[row:row + k, a:b] = m.jacobian(x[a:b]) * keep[row:row + k, None]
            row += k
        for j in range(6):
            d = x[:6].copy()
            d[j] += _STEP
            J[:n_rows, j] = (measured(x, d)[0] - r0) / _STEP
        J[n_rows:n_rows + 6, :6] = np.diag(1.0 / prior_sd)
        for i, ((_, sd), a) in enumerate(zip(anchors, offsets[:-1])):
            J[n_rows + 6 + 6 * i:n_rows + 12 + 6 * i, a:a + 6] = np.diag(1.0 / sd)
        return J

    chi2_before = float(np.sum(measured(x0)[0] ** 2))

    def solve(start, loss):
        return least_squares(fun, np.clip(start, lo + 1e-9, hi - 1e-9), jac=jac, bounds=(lo, hi), method="trf",
                             loss=loss, f_scale=config.refine_robust_scale, x_scale=scale, max_nfev=max_evaluations)

    result = solve(x0, "linear")
    # A contact the solver cannot carry across a facet (the cones change in steps) stalls it: each round
    # re-seats every contact at the poses and base reached (as the refinement does), and solves again.
    for _ in range(rounds):
        x = result.x.copy()
        motion = base_motion(x[:6], pivot)
        for (objs, obs, _, _, _), a in zip(blocks, offsets[:-1]):
            poses = {"tool": x[a:a + 3], "probe": x[a + 3:a + 6]}
            x[a + 6:a + 6 + 3 * len(obs)] = LineModel(objs, moved(obs, motion), config).seated_contacts(poses).ravel()
        again = solve(x, "linear")
        if again.cost >= result.cost * (1 - 1e-3):
            break
        result = again
    result = solve(result.x, "soft_l1")
    r = result.fun[:n_rows]
    weight = 1.0 / np.sqrt(1.0 + (r / config.refine_robust_scale) ** 2)
    J = jac(result.x)[:n_rows] * np.sqrt(weight)[:, None]
    H = J.T @ J
    H[:6, :6] += np.diag(1.0 / prior_sd**2)
    for (_, _, _, half, _), a in zip(blocks, offsets[:-1]):
        H[a:a + 6, a:a + 6] += np.diag(3.0 / half**2)
    sigma = np.sqrt(np.diag(np.linalg.pinv(H))[:6])
    delta = result.x[:6].copy()
    poses = [{"tool": result.x[a:a + 3].copy(), "probe": result.x[a + 3:a + 6].copy()} for a in offsets[:-1]]
    return BaseCalibration(base_motion(delta, pivot), delta, sigma, pivot, poses, chi2_before, float(r @ r),
                           sum(len(b[1]) for b in blocks))


def calibrate_from_episodes(episodes: list, models: list[dict], config, starts: list[dict] | None = None,
                            sources: list[str] | None = None, on_estimate=None) -> BaseCalibration:
    """:func:`calibrate_base` on :class:`~multiscope.episode.Episode` s (with each one's arm ->
    :class:`~multiscope.models.object_model.ObjectModel`): each episode's observations and object set-ups
    as :func:`multiscope.estimator.api.estimate_episode` makes them, and its start the final estimate
    ``starts[i]`` (arm -> ``(3,)``), or, where None, one made here (``on_estimate(i, poses)`` after each).

    Raises:
        EpisodeError: an episode with no contact (as :func:`~multiscope.estimator.api.estimate_episode`).
    """
    from multiscope.estimator.api import episode_estimator, estimate_episode
    from multiscope.estimator.observations import observations_from_episode

    sources = sources or [f"episodes[{i}]" for i in range(len(episodes))]
    starts = list(starts) if starts is not None else [None] * len(episodes)
    objects, observations = [], []
    for i, (episode, arm_models, source) in enumerate(zip(episodes, models, sources)):
        if starts[i] is None:
            estimates, _ = estimate_episode(episode, arm_models, config, source=source)
            starts[i] = {arm: estimates[-1].poses[arm].copy() for arm in ARMS}
            if on_estimate is not None:
                on_estimate(i, starts[i])
        objects.append(episode_estimator(episode, arm_models, config, source=source).objects)
        observations.append(observations_from_episode(episode, config, source=source))
    return calibrate_base(objects, observations, starts, config)
