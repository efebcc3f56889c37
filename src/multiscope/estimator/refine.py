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

from multiscope.arms import ARMS
from multiscope.estimator import losses as L
from multiscope.transforms import pose2d_to_matrix, rot_y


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
    """The residuals and their Jacobian (analytic; the grid SDF's gradient for the surfaces), vectorised over pokes.

    Lines of action as measurements: per poke a contact ``c`` (W) near each arm's measured line
    (its spread from the stated noise at the contact's lever), on both surfaces, inside both
    friction cones (``refine_model: lines``).
    """

    rows = 8
    per_poke = 3
    _memo: tuple | None = None  # (x, residuals, Jacobian) of the last point evaluated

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
            geo = self.objects[arm].geometry
            smooth = c.refine_cone == "smooth"
            if smooth:
                beyond, d_point, d_inward = geo.smooth_cone_violation(c_O, f_O, cone)
            else:
                beyond, normals = geo.cone_violation(c_O, f_O, cone)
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
            if smooth:
                # d c_O / d (x, z) = -R^T e_x, -R^T e_z; d c_O / d theta = dR^T rel; d f_O / d theta = dR^T f_E
                jac[:, 6 + k, off + 0] = -(d_point @ R_T[:, 0]) / sigma_a
                jac[:, 6 + k, off + 1] = -(d_point @ R_T[:, 2]) / sigma_a
                jac[:, 6 + k, off + 2] = (np.einsum("nj,nj->n", d_point, rel @ dRT.T)
                                          + np.einsum("nj,nj->n", d_inward, self.force_E[arm] @ dRT.T)) / sigma_a
                d_contact = np.einsum("nj,jk,nkl->nl", d_point, R_T, self.E_R_W[arm]) / sigma_a[:, None]
                for i in range(n):
                    jac[i, 6 + k, 6 + 3 * i:9 + 3 * i] = d_contact[i]
                continue
            # cone: d angle / d theta = -1/sin(angle) * d cos / d theta, cos = -f_O . n
            # (the nearest samples' normals change in steps: no derivative along the surface)
            sin = np.sqrt(np.maximum(1.0 - cos**2, 1e-12))
            dcos = -np.einsum("nj,nj->n", self.force_E[arm] @ dRT.T, normals)
            jac[:, 6 + k, off + 2] = np.where(active, -dcos / sin, 0.0) / sigma_a
        return res, jac

    def _evaluated(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_terms(x, True)``, kept for the last ``x``: the solver asks for the Jacobian at the point whose
        residuals it has just evaluated, and the surfaces and cones (the costly part) are the same for both.
        The Jacobian's own rows add little, so every evaluation computes them."""
        memo = self._memo
        if memo is None or not np.array_equal(memo[0], x):
            memo = self._memo = (np.array(x, copy=True), *self._terms(x, True))
        return memo[1], memo[2]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self._evaluated(x)[0].ravel()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return self._evaluated(x)[1].reshape(self.rows * self.n, -1)

    def point_residuals(self, poses: dict[str, np.ndarray], points_W: np.ndarray, poke: np.ndarray,
                        cones: bool = True) -> np.ndarray:
        """``(m, 8)`` the residual rows (as :meth:`_terms`) of candidate contacts ``points_W (m, 3)`` for pokes
        ``poke (m,)``; the cone rows are left 0 without ``cones`` (the costly part)."""
        cone = np.arctan(self.config.mu)
        out = np.zeros((len(points_W), 8))
        for k, arm in enumerate(ARMS):
            x_a, z_a, theta = poses[arm]
            R_T = rot_y(theta).T
            c_E = np.einsum("nij,nj->ni", self.E_R_W[arm][poke], points_W - self.E_t_W[arm][poke])
            c_O = (c_E - np.array([x_a, 0.0, z_a])) @ R_T.T
            sdf = self.objects[arm].geometry.sdf
            distance = sdf(c_O)[0]  # the compiled grid query: many points at once
            delta = points_W - self.line_point[arm][poke]
            out[:, 2 * k:2 * k + 2] = (np.einsum("nkj,nj->nk", self.line_basis[arm][poke], delta)
                                       / self.line_sigma[arm][poke][:, None])
            out[:, 4 + k] = distance / self.config.refine_surface_sigma
            if cones:
                beyond = self.objects[arm].geometry.cone_excess(c_O, self.force_E[arm][poke] @ R_T.T, cone,
                                                                smooth=self.config.refine_cone == "smooth")
                out[:, 6 + k] = beyond / self.angle_sigma[arm][poke]
        return out

    def seated_contacts(self, poses: dict[str, np.ndarray], which: np.ndarray | None = None,
                        contacts: np.ndarray | None = None, shortlist: int = 48) -> np.ndarray:
        """Each poke's contact (W) at the surface sample of either object, under ``poses``, that best explains it.

        Candidates are both objects' surface samples (edges included) placed in the world at
        each poke; the one with the smallest whitened cost (both measured lines, both
        surfaces, both friction cones) is the contact (the cones are tested on the
        ``shortlist`` best by the other terms). The solver moves a contact smoothly along a
        line but cannot carry it across facets (the cone test changes in steps), so a contact
        is seated here, where it starts and again when it is stuck, instead of at the first
        point where one arm's line enters the tool (which the force noise can put on the
        wrong facet). ``which`` (bool ``(n,)``) limits the pokes seated; the others keep
        ``contacts``.
        """
        out = np.empty((self.n, 3)) if contacts is None else contacts.copy()
        pokes = np.arange(self.n) if which is None else np.flatnonzero(which)
        if not len(pokes):
            return out
        per_poke = []
        for arm in ARMS:
            E_T_O = pose2d_to_matrix(poses[arm])
            pts_E = self.objects[arm].geometry.points_O @ E_T_O[:3, :3].T + E_T_O[:3, 3]
            # E -> W at each poke: p_W = W_R_E p_E + t, with W_R_E = E_R_W^T.
            per_poke.append(np.einsum("mj,nji->nmi", pts_E, self.E_R_W[arm][pokes])
                            + self.E_t_W[arm][pokes][:, None, :])
        points = np.concatenate(per_poke, axis=1)  # (len(pokes), M, 3)
        m = points.shape[1]
        poke_of = np.repeat(pokes, m)
        partial = np.sum(self.point_residuals(poses, points.reshape(-1, 3), poke_of, cones=False) ** 2, axis=1)
        k = min(shortlist, m)
        short = np.argpartition(partial.reshape(len(pokes), m), k - 1, axis=1)[:, :k]  # (len(pokes), k)
        chosen = points[np.arange(len(pokes))[:, None], short].reshape(-1, 3)
        full = np.sum(self.point_residuals(poses, chosen, np.repeat(pokes, k)) ** 2, axis=1).reshape(len(pokes), k)
        best = short[np.arange(len(pokes)), np.argmin(full, axis=1)]
        out[pokes] = points[np.arange(len(pokes)), best]
        return out


def _skew(v: np.ndarray) -> np.ndarray:
    """``(n, 3) -> (n, 3, 3)``: ``skew(v) @ w = v x w``."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


class _WrenchProblem(_Problem):
    """The measurement model itself: per poke a contact ``c`` and a force ``f`` (on the tool; the probe
    feels ``-f``), both in W, explain both arms' wrenches through their whitening (``Sigma_m``).

    Residuals per poke (16): the tool arm's wrench ``W_t ([R_t^T f; R_t^T ((c - p_t) x f)] - Gamma_t)``
    (6), the probe arm's likewise with ``-f`` (6), the contact's signed distance from each surface (2),
    and how far ``f`` leaves each surface's friction cone there (2). This is the joint likelihood
    of every poke under the stated noise, the force's own noise included (the line of action is
    not taken as exact), with the contacts on the surfaces as nuisance parameters.
    """

    rows = 16
    per_poke = 6

    def __init__(self, objects, observations, config):
        self.objects, self.config = objects, config
        self.n = len(observations)
        self.E_R_W, self.E_t_W, self.W, self.gamma = {}, {}, {}, {}
        for arm in ARMS:
            W_T_E = np.array([ob.W_T_E[arm] for ob in observations])
            self.E_R_W[arm] = np.swapaxes(W_T_E[:, :3, :3], 1, 2)
            self.E_t_W[arm] = W_T_E[:, :3, 3]
            self.W[arm] = np.array([ob.whitening[arm] for ob in observations])
            self.gamma[arm] = np.array([ob.wrench[arm] for ob in observations])
        self.angle_sigma = {arm: np.full(self.n, np.deg2rad(config.refine_angle_sigma_deg)) for arm in ARMS}

    def unpack(self, x: np.ndarray):
        params = x[6:].reshape(self.n, 6)
        return {"tool": x[0:3], "probe": x[3:6]}, params[:, :3]

    def forces(self, x: np.ndarray) -> np.ndarray:
        return x[6:].reshape(self.n, 6)[:, 3:]

    def initial_params(self, poses: dict[str, np.ndarray], observations) -> np.ndarray:
        """Contacts seated as in the lines model (:meth:`_Problem.seated_contacts`); forces as the tool arm measured them (W)."""
        contacts = _Problem(self.objects, observations, self.config).seated_contacts(poses)
        forces = np.einsum("nji,nj->ni", self.E_R_W["tool"], self.gamma["tool"][:, :3])  # R_t F_t
        return np.concatenate([contacts, forces], axis=1)

    def _terms(self, x: np.ndarray, jacobian: bool):
        c = self.config
        poses, contacts = self.unpack(x)
        force = self.forces(x)
        n = self.n
        res = np.empty((n, 16))
        jac = np.zeros((n, 16, 6 + 6 * n)) if jacobian else None
        cone = np.arctan(c.mu)
        for k, arm in enumerate(ARMS):
            sign = 1.0 if arm == "tool" else -1.0
            f_arm = sign * force  # the force on this arm's object, W
            lever = contacts - self.E_t_W[arm]
            model = np.concatenate([np.einsum("nij,nj->ni", self.E_R_W[arm], f_arm),
                                    np.einsum("nij,nj->ni", self.E_R_W[arm], np.cross(lever, f_arm))], axis=1)
            res[:, 6 * k:6 * k + 6] = np.einsum("nij,nj->ni", self.W[arm], model - self.gamma[arm])
            # the surface and the cone, in the object's frame
            x_a, z_a, theta = poses[arm]
            R_T = rot_y(theta).T
            c_E = np.einsum("nij,nj->ni", self.E_R_W[arm], lever)
            rel = c_E - np.array([x_a, 0.0, z_a])
            c_O = rel @ R_T.T
            sdf = self.objects[arm].geometry.sdf
            distance, gradient = sdf.distance_and_derivative(c_O) if hasattr(sdf, "distance_and_derivative") else sdf(c_O)
            f_E = np.einsum("nij,nj->ni", self.E_R_W[arm], f_arm)
            f_O = f_E @ R_T.T
            f_norm = np.maximum(np.linalg.norm(f_O, axis=1), 1e-9)
            f_hat = f_O / f_norm[:, None]
            beyond, normals = self.objects[arm].geometry.cone_violation(c_O, f_hat, cone)
            active = beyond > 0
            res[:, 12 + k] = distance / c.refine_surface_sigma
            sigma_a = self.angle_sigma[arm]
            res[:, 14 + k] = np.where(active, beyond, 0.0) / sigma_a
            if not jacobian:
                continue
            off = 3 * k
            # wrench rows: d/df = sign [R^T; R^T skew(c - p)], d/dc = [0; -R^T skew(f_arm)]
            d_df = np.concatenate([self.E_R_W[arm], self.E_R_W[arm] @ _skew(lever)], axis=1) * sign  # (n, 6, 3)
            d_dc = np.concatenate([np.zeros((n, 3, 3)), -self.E_R_W[arm] @ _skew(f_arm)], axis=1)
            w_df = self.W[arm] @ d_df
            w_dc = self.W[arm] @ d_dc
            for i in range(n):
                cols = 6 + 6 * i
                jac[i, 6 * k:6 * k + 6, cols:cols + 3] = w_dc[i]
                jac[i, 6 * k:6 * k + 6, cols + 3:cols + 6] = w_df[i]
            # surface rows
            dRT = _drot_y_T(theta)
            g = gradient / c.refine_surface_sigma
            jac[:, 12 + k, off + 0] = -(g @ R_T[:, 0])
            jac[:, 12 + k, off + 1] = -(g @ R_T[:, 2])
            jac[:, 12 + k, off + 2] = np.einsum("nj,nj->n", g, rel @ dRT.T)
            dc = np.einsum("nj,jk,nkl->nl", g, R_T, self.E_R_W[arm])
            for i in range(n):
                jac[i, 12 + k, 6 + 6 * i:9 + 6 * i] = dc[i]
            # cone rows: angle = acos(-f_hat . n); d angle / d f_O = (I - f_hat f_hat^T) n / (|f_O| sin)
            cos = np.clip(-np.einsum("ij,ij->i", f_hat, normals), -1.0, 1.0)
            sin = np.sqrt(np.maximum(1.0 - cos**2, 1e-12))
            proj = normals - np.einsum("ij,ij->i", f_hat, normals)[:, None] * f_hat
            d_angle_dfO = np.where(active[:, None], proj / (f_norm * sin)[:, None], 0.0) / sigma_a[:, None]
            # f_O = R_T E_R_W f_arm, f_arm = sign f
            d_angle_df = sign * np.einsum("nj,jk,nkl->nl", d_angle_dfO, R_T, self.E_R_W[arm])
            for i in range(n):
                jac[i, 14 + k, 9 + 6 * i:12 + 6 * i] = d_angle_df[i]
            jac[:, 14 + k, off + 2] = np.einsum("nj,nj->n", d_angle_dfO, f_E @ dRT.T)
        return res, jac


def refine(objects: dict, observations: list, start: dict[str, np.ndarray], config,
           max_evaluations: int | None = None) -> Refinement | None:
    """Refine one mode ``start`` (arm -> ``(3,)``) against ``observations``; None when there are none.

    Args:
        objects: arm -> :class:`~multiscope.estimator.multiscope.ObjectSetup`.
        observations: the :class:`~multiscope.estimator.observations.ActionObservation` s so far.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig`.
        max_evaluations: the solver's budget (default ``config.refine_max_evaluations``).
    """
    if not observations:
        return None
    seater = _Problem(objects, observations, config)
    if config.refine_model == "wrench":
        problem = _WrenchProblem(objects, observations, config)
        params0 = problem.initial_params(start, observations)
        param_scale = np.tile([0.005, 0.005, 0.005, 0.3, 0.3, 0.3], problem.n)
    else:
        problem = _Problem(objects, observations, config)
        contacts0 = seater.seated_contacts(start)
        # Each line's noise is evaluated at the starting contact's distance from that arm's E.
        levers = {arm: np.array([np.linalg.norm(ob.W_T_E[arm][:3, :3].T @ (c - ob.W_T_E[arm][:3, 3]))
                                 for ob, c in zip(observations, contacts0)]) for arm in ARMS}
        problem = _Problem(objects, observations, config, levers)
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
    try:
        cov = np.linalg.inv(H)[:6, :6]
    except np.linalg.LinAlgError:
        cov = np.diag(half**2 / 3.0)
    r = r[:n_meas]  # the measurements' residuals, without the prior's
    return Refinement(poses={arm: np.asarray(poses[arm]).copy() for arm in ARMS}, covariance=cov,
                      contacts_W=contacts.copy(), cost=float(result.cost), rms=float(np.sqrt(np.mean(r**2))),
                      max_residual=float(np.abs(r).max()), success=bool(result.success))
