"""Joint refinement: both poses and every contact, from all the pokes at once (Gauss-Newton / trust region).

The particle filter searches globally but its particles are coarse. This stage
polishes its best modes against every poke together, as a nonlinear least-squares
problem solved by :func:`scipy.optimize.least_squares` (trust-region reflective,
bounded to the prior box):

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

from multiscope.estimator import losses as L
from multiscope.transforms import pose2d_to_matrix, rot_y

ARMS = ("tool", "probe")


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
    """

    poses: dict[str, np.ndarray]
    covariance: np.ndarray
    contacts_W: np.ndarray
    cost: float
    rms: float
    max_residual: float
    success: bool

    def covariance_of(self, arm: str) -> np.ndarray:
        k = 0 if arm == "tool" else 3
        return self.covariance[k:k + 3, k:k + 3]


def _drot_y_T(theta: float) -> np.ndarray:
    """d R_y(theta)^T / d theta."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[-s, 0.0, -c], [0.0, 0.0, 0.0], [c, 0.0, -s]])


class _Problem:
    """The residuals and their Jacobian (analytic; the grid SDF's gradient for the surfaces), vectorised over pokes."""

    def __init__(self, objects, observations, config, levers: dict[str, np.ndarray] | None = None):
        self.objects, self.config = objects, config
        self.n = n = len(observations)
        self.E_R_W, self.E_t_W, self.force_E = {}, {}, {}
        self.line_point, self.line_basis, self.line_sigma, self.angle_sigma = {}, {}, {}, {}
        for arm in ARMS:
            W_T_E = np.array([ob.W_T_E[arm] for ob in observations])
            self.E_R_W[arm] = np.swapaxes(W_T_E[:, :3, :3], 1, 2)
            self.E_t_W[arm] = W_T_E[:, :3, 3]
            wrench = np.array([ob.wrench[arm] for ob in observations])
            self.force_E[arm] = wrench[:, :3] / np.linalg.norm(wrench[:, :3], axis=1, keepdims=True)
            points, bases, sigmas, angles = np.empty((n, 3)), np.empty((n, 2, 3)), np.empty(n), np.empty(n)
            for i, ob in enumerate(observations):
                r0, d = L.line_of_action(ob.wrench[arm])
                points[i] = W_T_E[i, :3, :3] @ r0 + W_T_E[i, :3, 3]
                d_W = W_T_E[i, :3, :3] @ d
                e1 = np.cross(d_W, [0.0, 0.0, 1.0])
                if np.linalg.norm(e1) < 1e-6:
                    e1 = np.cross(d_W, [1.0, 0.0, 0.0])
                e1 /= np.linalg.norm(e1)
                bases[i] = (e1, np.cross(d_W, e1))
                lever = float(np.linalg.norm(r0)) + 0.05 if levers is None else float(levers[arm][i])
                sigmas[i] = self._line_sigma(ob, arm, lever)
                # The measured force's direction is known to sigma_F / |f| (rad) besides the model's own slack.
                turn = ob.sensor_sigma[arm][0] / np.linalg.norm(ob.wrench[arm][:3]) if ob.sensor_sigma else 0.0
                angles[i] = np.hypot(np.deg2rad(config.refine_angle_sigma_deg), turn)
            self.line_point[arm], self.line_basis[arm], self.line_sigma[arm] = points, bases, sigmas
            self.angle_sigma[arm] = angles

    def _line_sigma(self, ob, arm: str, lever: float) -> float:
        """How far (m) the measured line may pass from the contact ``lever`` m from E: the torque
        noise, and the force direction's noise turning the line about E."""
        floor = self.config.refine_line_sigma
        if not ob.sensor_sigma:
            return floor
        sigma_f, sigma_t = ob.sensor_sigma[arm]
        f = max(float(np.linalg.norm(ob.wrench[arm][:3])), 1e-9)
        return float(np.hypot(floor, np.sqrt(sigma_t**2 + (lever * sigma_f) ** 2) / f))

    def unpack(self, x: np.ndarray):
        return {"tool": x[0:3], "probe": x[3:6]}, x[6:].reshape(self.n, 3)

    def _terms(self, x: np.ndarray, jacobian: bool):
        """Residuals ``(n, 8)`` per poke: line t (2), line p (2), surface t, surface p, cone t, cone p; and Jacobian."""
        c = self.config
        poses, contacts = self.unpack(x)
        n = self.n
        res = np.empty((n, 8))
        jac = np.zeros((n, 8, 6 + 3 * n)) if jacobian else None
        cone = np.arctan(c.mu)
        for k, arm in enumerate(ARMS):
            x_a, z_a, theta = poses[arm]
            R_T = rot_y(theta).T
            c_E = np.einsum("nij,nj->ni", self.E_R_W[arm], contacts - self.E_t_W[arm])
            rel = c_E - np.array([x_a, 0.0, z_a])
            c_O = rel @ R_T.T
            sdf = self.objects[arm].geometry.sdf
            distance, gradient = sdf.distance_and_derivative(c_O) if hasattr(sdf, "distance_and_derivative") else sdf(c_O)
            f_O = self.force_E[arm] @ R_T.T
            beyond, normals = self.objects[arm].geometry.cone_violation(c_O, f_O, cone)
            cos = np.clip(-np.einsum("ij,ij->i", f_O, normals), -1.0, 1.0)
            active = beyond > 0
            delta = contacts - self.line_point[arm]
            res[:, 2 * k:2 * k + 2] = np.einsum("nkj,nj->nk", self.line_basis[arm], delta) / self.line_sigma[arm][:, None]
            res[:, 4 + k] = distance / c.refine_surface_sigma
            sigma_a = self.angle_sigma[arm]
            res[:, 6 + k] = np.where(active, beyond, 0.0) / sigma_a
            if not jacobian:
                continue
            for i in range(n):
                jac[i, 2 * k:2 * k + 2, 6 + 3 * i:9 + 3 * i] = self.line_basis[arm][i] / self.line_sigma[arm][i]
            # surface: d c_O / d c = R^T E_R_W; d c_O / d (x, z) = -R^T e_x, -R^T e_z; d c_O / d theta = dR^T rel
            dRT = _drot_y_T(theta)
            g = gradient / c.refine_surface_sigma  # (n, 3)
            off = 3 * k
            jac[:, 4 + k, off + 0] = -(g @ R_T[:, 0])
            jac[:, 4 + k, off + 1] = -(g @ R_T[:, 2])
            jac[:, 4 + k, off + 2] = np.einsum("nj,nj->n", g, rel @ dRT.T)
            dc = np.einsum("nj,jk,nkl->nl", g, R_T, self.E_R_W[arm])  # (n, 3)
            for i in range(n):
                jac[i, 4 + k, 6 + 3 * i:9 + 3 * i] = dc[i]
            # cone: d angle / d theta = -1/sin(angle) * d cos / d theta, cos = -f_O . n
            # (the nearest samples' normals change in steps: no derivative along the surface)
            sin = np.sqrt(np.maximum(1.0 - cos**2, 1e-12))
            dcos = -np.einsum("nj,nj->n", self.force_E[arm] @ dRT.T, normals)
            sigma_a = self.angle_sigma[arm]
            jac[:, 6 + k, off + 2] = np.where(active, -dcos / sin, 0.0) / sigma_a
        return res, jac

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self._terms(x, False)[0].ravel()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return self._terms(x, True)[1].reshape(8 * self.n, -1)

    def initial_contacts(self, poses: dict[str, np.ndarray], observations) -> np.ndarray:
        """Start each contact where the tool arm's line enters the tool under ``poses`` (else the line's nearest point)."""
        geo = self.objects["tool"].geometry
        out = np.empty((self.n, 3))
        for i, ob in enumerate(observations):
            r0, d = L.line_of_action(ob.wrench["tool"])
            pts_E, _, hit = L.line_entry_points(r0, d, pose2d_to_matrix(poses["tool"])[None], geo.sdf, geo.center_O,
                                                geo.radius)
            point_E = pts_E[0] if hit[0] else r0
            W_T_E = ob.W_T_E["tool"]
            out[i] = W_T_E[:3, :3] @ point_E + W_T_E[:3, 3]
        return out

    def reseated_contacts(self, poses: dict[str, np.ndarray], observations, contacts: np.ndarray,
                          which: np.ndarray) -> np.ndarray:
        """``contacts`` with those in ``which`` moved to where both objects can take the force.

        On each object, the surface sample (edges included) nearest that arm's measured line
        among those whose (widened) friction cone holds the measured force; the contact goes
        midway between the two. What CPFGrasp's best particle would be: a way off a facet the
        solver cannot leave (its cone test changes in steps, so it has no slope to follow).
        """
        cone = np.arctan(self.config.mu)
        out = contacts.copy()
        for i in np.flatnonzero(which):
            ob = observations[i]
            out[i] = 0.0
            for arm in ARMS:
                geo = self.objects[arm].geometry
                r0, d = L.line_of_action(ob.wrench[arm])
                E_T_O = pose2d_to_matrix(poses[arm])
                pts_E = geo.points_O @ E_T_O[:3, :3].T + E_T_O[:3, 3]
                rel = pts_E - r0
                off = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)
                angle = np.arccos(np.clip(-((geo.normals_O @ E_T_O[:3, :3].T) @ d), -1.0, 1.0))
                fits = angle <= cone + geo.cone_extra
                k = int(np.argmin(np.where(fits, off, np.inf))) if fits.any() else int(np.argmin(off))
                W_T_E = ob.W_T_E[arm]
                out[i] += 0.5 * (W_T_E[:3, :3] @ pts_E[k] + W_T_E[:3, 3])
        return out


def refine(objects: dict, observations: list, start: dict[str, np.ndarray], config,
           max_evaluations: int | None = None) -> Refinement | None:
    """Refine one mode ``start`` (arm -> ``(3,)``) against ``observations``; None when there are none.

    Args:
        objects: arm -> :class:`~multiscope.estimator.multiscope.ObjectSetup`.
        observations: the :class:`~multiscope.estimator.multiscope.ActionObservation` s so far.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig`.
        max_evaluations: the solver's budget (default ``config.refine_max_evaluations``).
    """
    if not observations:
        return None
    problem = _Problem(objects, observations, config)
    contacts0 = problem.initial_contacts(start, observations)
    # Each line's noise is evaluated at the starting contact's distance from that arm's E.
    levers = {arm: np.array([np.linalg.norm(ob.W_T_E[arm][:3, :3].T @ (c - ob.W_T_E[arm][:3, 3]))
                             for ob, c in zip(observations, contacts0)]) for arm in ARMS}
    problem = _Problem(objects, observations, config, levers)
    box = {arm: objects[arm].prior.half_widths for arm in ARMS}
    x0 = np.concatenate([np.clip(start["tool"], -box["tool"], box["tool"]),
                         np.clip(start["probe"], -box["probe"], box["probe"]),
                         contacts0.ravel()])
    lo = np.concatenate([-box["tool"], -box["probe"], np.full(3 * problem.n, -np.inf)])
    hi = np.concatenate([box["tool"], box["probe"], np.full(3 * problem.n, np.inf)])
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    scale = np.concatenate([[0.005, 0.005, 0.05] * 2, np.full(3 * problem.n, 0.005)])
    # A weak pull towards the start (two prior half-widths per standard deviation): where the
    # pokes leave a direction open the solution stays at the start (a mode of the filter, its
    # guess there) instead of wandering along the valley, and the problem stays well posed
    # (one poke fixes little) and quick; where the pokes decide, it costs next to nothing.
    half = np.concatenate([box["tool"], box["probe"]])
    anchor, anchor_sigma = x0[:6].copy(), 2.0 * half
    n_meas = 8 * problem.n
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
        cone_res = np.abs(result.fun[:n_meas].reshape(problem.n, 8)[:, 6:]).max(axis=1)
        stuck = cone_res > config.refine_restart_residual
        if not stuck.any():
            break
        poses_now, contacts_now = problem.unpack(result.x)
        x1 = np.concatenate([result.x[:6], problem.reseated_contacts(poses_now, observations, contacts_now, stuck).ravel()])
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
    try:
        cov = np.linalg.inv(H)[:6, :6]
    except np.linalg.LinAlgError:
        cov = np.diag(half**2 / 3.0)
    r = r[:n_meas]  # the measurements' residuals, without the prior's
    return Refinement(poses={arm: np.asarray(poses[arm]).copy() for arm in ARMS}, covariance=cov,
                      contacts_W=contacts.copy(), cost=float(result.cost), rms=float(np.sqrt(np.mean(r**2))),
                      max_residual=float(np.abs(r).max()), success=bool(result.success))
