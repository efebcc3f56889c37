"""Joint refinement: both poses and every contact, from all the pokes at once (Gauss-Newton / trust region).

The particle filter searches globally but its particles are coarse. This stage
polishes its best modes against every poke together, as a nonlinear least-squares
problem (the line model, :class:`~multiscope.estimator.line_model.LineModel`, or with
``refine_model: wrench`` the :class:`~multiscope.estimator.wrench_model.WrenchModel`) solved by
:func:`scipy.optimize.least_squares` (trust-region reflective, bounded to the prior box):

- unknowns: the tool's and the probe's in-hand poses ``[x, z, theta]`` and, per
  poke, the contact point ``c_i`` in the world (3 numbers);
- residuals per poke, each divided by its standard deviation:
  the distance of ``c_i`` from the line of action the tool arm measured and from
  the one the probe arm measured (2 + 2; the line's spread from the stated sensor
  noise at that lever, floored by ``refine_line_sigma``), the signed distance of
  ``c_i`` to each surface under its pose (exact, from the mesh; ``refine_surface_sigma``),
  and how far the measured force leaves each surface's friction cone there
  (``refine_angle_sigma``; a sharp edge's cone spans its faces');
- a robust loss (``soft_l1``): a poke that no pose explains (a slip, a bump, a
  contact on a hand) pulls with a bounded force instead of a squared one.

- a weak pull towards the start, as six more residuals (two prior half-widths
  per standard deviation): it holds only where the pokes leave a pose open.

The Gauss-Newton normal matrix at the solution gives the poses' covariance with
the contacts marginalised (its inverse, pose block): the Laplace approximation
of the posterior around this mode. Directions the pokes leave open keep the
prior's spread.

Nothing here reads a true pose: it sees the same observations as the filter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from multiscope.arms import ARMS
from multiscope.estimator.line_model import LineModel
from multiscope.estimator.wrench_model import WrenchModel


@dataclass(frozen=True)
class Refinement:
    """The refined mode.

    Attributes:
        poses: arm -> ``(3,)`` ``[x, z, theta]``.
        covariance: ``(6, 6)`` of ``[tool x, z, theta, probe x, z, theta]`` (m, m, rad), contacts marginalised.
        contacts_W: ``(n, 3)`` the contact of each poke (world).
        cost: ``0.5 * sum rho(r^2)`` at the solution (whitened).
        rms: root mean square of the whitened residuals.
        max_residual: the largest whitened residual (a poke the mode does not explain).
        success: the solver converged.
        chi2: the sum of the squared whitened residuals of the measurements (not the robust cost).
        dof: its effective degrees of freedom: the measuring rows (a friction cone's hinge only where it is
            active) less the parameters the pokes determine (the hat matrix's trace; a pose direction the
            pokes leave open is not counted); <= 0 when the pokes cannot over-determine the fit.
    """

    poses: dict[str, np.ndarray]
    covariance: np.ndarray
    contacts_W: np.ndarray
    cost: float
    rms: float
    max_residual: float
    success: bool
    chi2: float = 0.0
    dof: float = 0.0

    def covariance_of(self, arm: str) -> np.ndarray:
        k = 0 if arm == "tool" else 3
        return self.covariance[k:k + 3, k:k + 3]


def refine(objects: dict, observations: list, start: dict[str, np.ndarray], config,
           max_evaluations: int | None = None) -> Refinement | None:
    """Refine one mode ``start`` (arm -> ``(3,)``) against ``observations``; None when there are none.

    Args:
        objects: arm -> :class:`~multiscope.estimator.filter_state.ObjectSetup`.
        observations: the :class:`~multiscope.estimator.observations.ActionObservation` s so far.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig`.
        max_evaluations: the solver's budget (default ``config.refine_max_evaluations``).
    """
    if not observations:
        return None
    seater = LineModel(objects, observations, config)
    if config.refine_model == "wrench":
        problem = WrenchModel(objects, observations, config)
        params0 = problem.initial_params(start, observations)
        param_scale = np.tile([0.005, 0.005, 0.005, 0.3, 0.3, 0.3], problem.n)
    else:
        contacts0 = seater.seated_contacts(start)
        # Each line's noise is evaluated at the starting contact's distance from that arm's E.
        levers = {arm: np.array([np.linalg.norm(ob.W_T_E[arm][:3, :3].T @ (c - ob.W_T_E[arm][:3, 3]))
                                 for ob, c in zip(observations, contacts0)]) for arm in ARMS}
        problem = LineModel(objects, observations, config, levers)
        params0 = contacts0
        param_scale = np.full(3 * problem.n, 0.005)
    rows, per_poke = problem.rows, problem.per_poke
    box = {arm: objects[arm].prior.half_widths for arm in ARMS}
    x0 = np.concatenate([np.clip(start["tool"], -box["tool"], box["tool"]),
                         np.clip(start["probe"], -box["probe"], box["probe"]),
                         params0.ravel()])
    lo = np.concatenate([-box["tool"], -box["probe"], np.full(per_poke * problem.n, -np.inf)])
    hi = np.concatenate([box["tool"], box["probe"], np.full(per_poke * problem.n, np.inf)])
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    scale = np.concatenate([[0.005, 0.005, 0.05] * 2, param_scale])
    # A weak pull towards the start (two prior half-widths per standard deviation): where the
    # pokes leave a direction open the solution stays at the start (a mode of the filter, its
    # guess there) instead of wandering along the valley, and the problem stays well posed
    # (one poke fixes little) and quick; where the pokes decide, it costs next to nothing.
    half = np.concatenate([box["tool"], box["probe"]])
    anchor, anchor_sigma = x0[:6].copy(), 2.0 * half
    n_meas = rows * problem.n
    anchor_jac = np.zeros((6, len(x0)))
    anchor_jac[:, :6] = np.diag(1.0 / anchor_sigma)

    def fun(x):
        return np.concatenate([problem.residuals(x), (x[:6] - anchor) / anchor_sigma])

    def jac(x):
        return np.vstack([problem.jacobian(x), anchor_jac])

    def solve(start):
        return least_squares(fun, np.clip(start, lo + 1e-9, hi - 1e-9), jac=jac, bounds=(lo, hi), method="trf",
                             loss="soft_l1", f_scale=config.refine_robust_scale, x_scale=scale,
                             max_nfev=max_evaluations or config.refine_max_evaluations)

    result = solve(x0)
    # A contact stuck outside its friction cone (on a facet it cannot leave) is re-seated where
    # both objects can take the force, and the problem solved again; kept if it fits better.
    for _ in range(2):
        cone_res = np.abs(result.fun[:n_meas].reshape(problem.n, rows)[:, -2:]).max(axis=1)
        stuck = cone_res > config.refine_restart_residual
        if not stuck.any():
            break
        poses_now, contacts_now = problem.unpack(result.x)
        params = result.x[6:].reshape(problem.n, per_poke).copy()
        params[:, :3] = seater.seated_contacts(poses_now, stuck, contacts_now)
        x1 = np.concatenate([result.x[:6], params.ravel()])
        again = solve(x1)
        if again.cost >= result.cost:
            break
        result = again
    poses, contacts = problem.unpack(result.x)
    # Covariance from the robustly weighted Gauss-Newton matrix, contacts marginalised: each
    # measurement row weighted by soft-L1's rho'(z) = 1 / sqrt(1 + z), the prior's rows by 1.
    # (scipy's result.jac is already scaled by the loss, in its own way: it is not used here.)
    r = result.fun
    weight = 1.0 / np.sqrt(1.0 + (r[:n_meas] / config.refine_robust_scale) ** 2)
    J = problem.jacobian(result.x) * np.sqrt(weight)[:, None]
    H = J.T @ J
    H[:6, :6] += np.diag(3.0 / half**2)  # the uniform prior box's variance, half_width^2 / 3
    prior_precision = 3.0 / half**2
    try:
        cov = np.linalg.inv(H)[:6, :6]
    except np.linalg.LinAlgError:
        cov = np.diag(half**2 / 3.0)
    r = r[:n_meas]  # the measurements' residuals, without the prior's
    # The fit test's degrees of freedom: the rows that measure (a friction cone's hinge only where it
    # is active) less the parameters the pokes determine, counted as the trace of the hat matrix
    # (n_params - tr(C P), P the prior's precision): a pose direction the pokes leave open absorbs no
    # residual, so it is not counted as fitted.
    hinge = r.reshape(problem.n, rows)[:, -2:]
    measuring = (rows - 2) * problem.n + int(np.count_nonzero(hinge))
    fitted = len(x0) - float(np.sum(np.diag(cov) * prior_precision))
    return Refinement(poses={arm: np.asarray(poses[arm]).copy() for arm in ARMS}, covariance=cov,
                      contacts_W=contacts.copy(), cost=float(result.cost), rms=float(np.sqrt(np.mean(r**2))),
                      max_residual=float(np.abs(r).max()), success=bool(result.success),
                      chi2=float(r @ r), dof=float(measuring - fitted))

