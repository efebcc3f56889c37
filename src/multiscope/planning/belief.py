"""What the robot believes about an in-hand pose when it plans a poke.

A :class:`PoseBelief` is a best guess (``mean``, ``[x, z, theta]`` in the arm's
E, m and rad) and samples of the poses still thought possible. The planner aims
at the mean and uses the samples to choose a stand-off that clears every one of
them and a travel that reaches every one, and to predict how often the poke will
touch the tool.

The three aims of a trial (``--aim``):

- ``nominal``: both objects at the nominal grasp, samples over the whole prior
  (the paper's open-loop protocol);
- ``estimate``: the estimator's current estimate and spread (closed loop; the
  first poke is planned from the nominal grasp);
- ``truth``: the simulator's true pose, exactly. An oracle, kept only to
  reproduce the paper (whose true offsets are zero) and for comparisons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.prior import PoseBox

AIMS = ("estimate", "nominal", "truth")
DEFAULT_AIM = "estimate"
#: Planning samples per object.
N_SAMPLES = 24
#: The smallest spread (m, m, rad) a belief from an estimate is given for planning: an estimate's
#: reported spread can be far too small (a collapsed particle set), and a stand-off must clear the truth.
ESTIMATE_SPREAD_FLOOR = np.array([0.003, 0.003, np.deg2rad(2.0)])


@dataclass(frozen=True)
class PoseBelief:
    """A belief about one in-hand pose: ``mean`` ``(3,)`` and ``samples`` ``(S, 3)`` (m, m, rad, in E)."""

    mean: np.ndarray
    samples: np.ndarray
    covariance: np.ndarray | None = None  # (3, 3) when the belief states one (for choosing pokes by information)

    @classmethod
    def nominal(cls, prior: PoseBox, rng: np.random.Generator, n: int = N_SAMPLES) -> "PoseBelief":
        """The nominal grasp, with samples over the whole prior box (its corners and uniform draws)."""
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3, indexing="ij")).reshape(3, -1).T * prior.half_widths
        draws = prior.sample(rng, max(0, n - len(corners)))
        return cls(np.zeros(3), np.concatenate([corners, draws]), np.diag(prior.half_widths**2 / 3.0))

    @classmethod
    def exact(cls, pose: np.ndarray) -> "PoseBelief":
        """A pose known exactly (the oracle aim)."""
        pose = np.asarray(pose, dtype=float)
        return cls(pose.copy(), pose[None].copy())

    @classmethod
    def from_estimate(cls, mean: np.ndarray, covariance: np.ndarray, prior: PoseBox, rng: np.random.Generator,
                      n: int = N_SAMPLES) -> "PoseBelief":
        """An estimate ``mean`` with its ``covariance`` ``(3, 3)`` (or per-axis standard deviations ``(3,)``).

        Samples are the mean and Gaussian draws at twice the spread of the covariance
        widened by ``ESTIMATE_SPREAD_FLOOR`` (added in quadrature, per axis), clipped to the
        prior box: what the pokes left open keeps the prior's width.
        """
        mean = np.asarray(mean, dtype=float)
        cov = np.asarray(covariance, dtype=float)
        cov = np.diag(cov**2) if cov.ndim == 1 else 0.5 * (cov + cov.T)
        cov = cov + np.diag(ESTIMATE_SPREAD_FLOOR**2)
        L = np.linalg.cholesky(cov)
        draws = mean + 2.0 * rng.standard_normal((n - 1, 3)) @ L.T
        box = prior.half_widths
        return cls(mean.copy(), np.concatenate([mean[None], np.clip(draws, -box, box)]), cov)
