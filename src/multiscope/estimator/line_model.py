"""The line model: both poses and every poke's contact against the measured lines of action.

A poke's wrench, measured at a wrist, fixes the line its contact force acted along
(:func:`multiscope.estimator.losses.line_of_action`), in that arm's E. The line
model is the measurement model the joint refinement solves (:mod:`multiscope.estimator.refine`),
the joint search profiles (:mod:`multiscope.estimator.joint_search`) and active
planning weighs hypotheses with (:mod:`multiscope.planning.active`): per poke a
contact ``c`` (W) near each arm's measured line, on both surfaces, inside both
friction cones, each residual whitened by its standard deviation.

The line's sideways spread under stated sensor noise is :func:`line_offset`, the one
formula the filter's loss scales (:func:`multiscope.estimator.pair_model.action_scales`)
use too.

Poses are ``[x, z, theta]`` of O in that arm's E (m, m, rad); contacts and lines in W.
"""

from __future__ import annotations

import numpy as np

from multiscope.arms import ARMS
from multiscope.estimator import fast_paths
from multiscope.estimator import losses as L
from multiscope.estimator.geometry import CONE_NEIGHBOURS, NORMAL_RADIUS
from multiscope.models.sdf import HAVE_NUMBA, GridSDF, signed_distance
from multiscope.transforms import pose2d_to_matrix, rot_y


if HAVE_NUMBA:
    from multiscope.estimator.line_kernel import arm_partial, arm_terms


def force_norm(wrench: np.ndarray) -> float:
    """``|f|`` (N) of a ``(6,)`` wrench ``[f, tau]``, floored at 1e-9 (a divisor)."""
    return max(float(np.linalg.norm(wrench[:3])), 1e-9)


def line_offset(sigma_f: float, sigma_t: float, force: float, lever: float) -> float:
    """How far (m) sensor noise moves a measured line of action sideways at ``lever`` m from E.

    For a point force ``f`` at ``r`` the measured line passes the true contact at about
    ``sqrt(sigma_T^2 + (|r| sigma_F)^2) / |f|``: the torque noise (``sigma_t``, N m), and
    the force direction's noise (``sigma_f``, N) turning the line about E. ``force`` is
    ``|f|`` (N, :func:`force_norm`).
    """
    return float(np.sqrt(sigma_t**2 + (lever * sigma_f) ** 2) / force)


def measured_line_sigma(ob, arm: str, lever: float, floor: float) -> float:
    """How far (m) ``arm``'s measured line of ``ob`` may pass from the contact ``lever`` m from E: the
    sensor noise's :func:`line_offset`, added in quadrature to the model's own ``floor`` (m); the
    floor alone without a stated noise."""
    if not ob.sensor_sigma:
        return floor
    sigma_f, sigma_t = ob.sensor_sigma[arm]
    return float(np.hypot(floor, line_offset(sigma_f, sigma_t, force_norm(ob.wrench[arm]), lever)))


def measured_line(ob, arm: str) -> tuple[np.ndarray, np.ndarray, float]:
    """``arm``'s measured line of action of ``ob`` in W: a point on it ``(3,)``, two unit directions across it
    ``(2, 3)``, and the distance (m) of E's origin from it. Computed once per observation and arm, and kept
    on the observation (which is frozen: its wrench and frames do not change): every refinement builds
    the line model of every poke so far again."""
    store = ob.__dict__.setdefault("_measured_lines", {})
    if arm not in store:
        W_T_E = ob.W_T_E[arm]
        r0, d = L.line_of_action(ob.wrench[arm])
        point = W_T_E[:3, :3] @ r0 + W_T_E[:3, 3]
        d_W = W_T_E[:3, :3] @ d
        e1 = np.cross(d_W, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(d_W, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        basis = np.array([e1, np.cross(d_W, e1)])
        for a in (point, basis):
            a.flags.writeable = False
        store[arm] = (point, basis, float(np.linalg.norm(r0)))
    return store[arm]


def drot_y_T(theta: float) -> np.ndarray:
    """d R_y(theta)^T / d theta."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[-s, 0.0, -c], [0.0, 0.0, 0.0], [c, 0.0, -s]])


class LineModel:
    """The residuals and their Jacobian (analytic; the grid SDF's gradient for the surfaces), vectorised over pokes.

    Lines of action as measurements: per poke a contact ``c`` (W) near each arm's measured line
    (its spread from the stated noise at the contact's lever), on both surfaces, inside both
    friction cones (``refine_model: lines``).

    Args:
        objects: arm -> :class:`~multiscope.estimator.filter_state.ObjectSetup`.
        observations: the ``n`` :class:`~multiscope.estimator.observations.ActionObservation` s.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig`.
        levers: arm -> ``(n,)`` each contact's distance (m) from that arm's E, where each line's
            noise is evaluated; default the line's closest point to E plus 5 cm.

    Attributes (arm -> per poke):
        E_R_W, E_t_W: ``(n, 3, 3)``, ``(n, 3)`` W into that arm's E (rotation; E's origin in W).
        force_E: ``(n, 3)`` the measured force's direction in E.
        line_point, line_basis: ``(n, 3)`` a point of the measured line (W) and ``(n, 2, 3)`` two unit
            vectors across it: a point ``p`` (W) is off the line by ``line_basis @ (p - line_point)``.
        line_sigma: ``(n,)`` (m) the line's spread (:func:`measured_line_sigma`).
        angle_sigma: ``(n,)`` (rad) the friction cone residual's spread.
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
                points[i], bases[i], reach = measured_line(ob, arm)
                lever = reach + 0.05 if levers is None else float(levers[arm][i])
                sigmas[i] = measured_line_sigma(ob, arm, lever, config.refine_line_sigma)
                # The measured force's direction is known to sigma_F / |f| (rad) besides the model's own slack.
                turn = ob.sensor_sigma[arm][0] / np.linalg.norm(ob.wrench[arm][:3]) if ob.sensor_sigma else 0.0
                angles[i] = np.hypot(np.deg2rad(config.refine_angle_sigma_deg), turn)
            self.line_point[arm], self.line_basis[arm], self.line_sigma[arm] = points, bases, sigmas
            self.angle_sigma[arm] = angles

    def unpack(self, x: np.ndarray):
        return {"tool": x[0:3], "probe": x[3:6]}, x[6:].reshape(self.n, 3)

    def _compiled_args(self) -> dict[str, tuple] | None:
        """arm -> the arguments :func:`multiscope.estimator.line_kernel.arm_terms` takes besides the point, or None
        where the compiled path does not apply (no numba, the smooth cone, an SDF that is not a grid)."""
        if not fast_paths.ENABLED:
            return None
        if "_kernel_args" not in self.__dict__:
            args = None
            if HAVE_NUMBA and self.config.refine_cone == "samples" and all(
                    isinstance(self.objects[arm].geometry.sdf, GridSDF) for arm in ARMS):
                args = {}
                f = np.ascontiguousarray
                for arm in ARMS:
                    geo = self.objects[arm].geometry
                    sdf, grid = geo.sdf, geo.sample_grid(NORMAL_RADIUS)
                    args[arm] = (f(self.E_R_W[arm]), f(self.E_t_W[arm]), f(self.force_E[arm]), f(self.line_point[arm]),
                                 f(self.line_basis[arm]), f(self.line_sigma[arm]), f(self.angle_sigma[arm]),
                                 sdf.table, sdf.origin, sdf.resolution, f(sdf.box_min), f(sdf.box_max),
                                 grid.points, grid.normals, grid.extra, grid.origin, grid.inv_cell, grid.dims,
                                 grid.starts, grid.items, grid.radius, CONE_NEIGHBOURS)
            self._kernel_args = args
        return self._kernel_args

    def terms(self, x: np.ndarray, jacobian: bool):
        """Residuals ``(n, 8)`` per poke: line t (2), line p (2), surface t, surface p, cone t, cone p; and Jacobian.

        Compiled (:mod:`multiscope.estimator.line_kernel`) where it applies; :meth:`terms_numpy` otherwise, and
        as its reference."""
        compiled = self._compiled_args()
        if compiled is None:
            return self.terms_numpy(x, jacobian)
        c = self.config
        poses, contacts = self.unpack(x)
        contacts = np.ascontiguousarray(contacts)
        n = self.n
        res = np.empty((n, 8))
        jac = np.zeros((n, 8, 6 + 3 * n)) if jacobian else np.zeros((1, 1, 1))
        cone = float(np.arctan(c.mu))
        for k, arm in enumerate(ARMS):
            arm_terms(k, np.ascontiguousarray(poses[arm], dtype=float), contacts, *compiled[arm], cone,
                      float(c.refine_surface_sigma), jacobian, res, jac)
        return res, (jac if jacobian else None)

    def terms_numpy(self, x: np.ndarray, jacobian: bool):
        """:meth:`terms` in numpy (any SDF, either cone)."""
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
            dRT = drot_y_T(theta)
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
        """``terms(x, True)``, kept for the last ``x``: the solver asks for the Jacobian at the point whose
        residuals it has just evaluated, and the surfaces and cones (the costly part) are the same for both.
        The Jacobian's own rows add little, so every evaluation computes them."""
        memo = self._memo
        if memo is None or not np.array_equal(memo[0], x):
            memo = self._memo = (np.array(x, copy=True), *self.terms(x, True))
        return memo[1], memo[2]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self._evaluated(x)[0].ravel()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return self._evaluated(x)[1].reshape(self.rows * self.n, -1)

    def point_residuals(self, poses: dict[str, np.ndarray], points_W: np.ndarray, poke: np.ndarray,
                        cones: bool = True) -> np.ndarray:
        """``(m, 8)`` the residual rows (as :meth:`terms`) of candidate contacts ``points_W (m, 3)`` for pokes
        ``poke (m,)``; the cone rows are left 0 without ``cones`` (the costly part)."""
        cone = np.arctan(self.config.mu)
        out = np.zeros((len(points_W), 8))
        for k, arm in enumerate(ARMS):
            x_a, z_a, theta = poses[arm]
            R_T = rot_y(theta).T
            c_E = np.einsum("nij,nj->ni", self.E_R_W[arm][poke], points_W - self.E_t_W[arm][poke])
            c_O = (c_E - np.array([x_a, 0.0, z_a])) @ R_T.T
            sdf = self.objects[arm].geometry.sdf
            distance = signed_distance(sdf, c_O)  # the compiled grid query, no gradient: many points at once
            delta = points_W - self.line_point[arm][poke]
            out[:, 2 * k:2 * k + 2] = (np.einsum("nkj,nj->nk", self.line_basis[arm][poke], delta)
                                       / self.line_sigma[arm][poke][:, None])
            out[:, 4 + k] = distance / self.config.refine_surface_sigma
            if cones:
                beyond = self.objects[arm].geometry.cone_excess(c_O, self.force_E[arm][poke] @ R_T.T, cone,
                                                                smooth=self.config.refine_cone == "smooth")
                out[:, 6 + k] = beyond / self.angle_sigma[arm][poke]
        return out

    def _partial_cost(self, poses: dict[str, np.ndarray], points_W: np.ndarray, poke: np.ndarray) -> np.ndarray:
        """``(m,)`` the squared rows of :meth:`point_residuals` without the cones, summed (compiled where
        :meth:`terms` is: the seating asks it for every surface sample of both objects at every poke)."""
        compiled = self._compiled_args()
        if compiled is None:
            return np.sum(self.point_residuals(poses, points_W, poke, cones=False) ** 2, axis=1)
        out = np.zeros(len(points_W))
        points_W = np.ascontiguousarray(points_W, dtype=float)
        poke = np.ascontiguousarray(poke, dtype=np.int64)
        for arm in ARMS:
            (E_R_W, E_t_W, _, line_point, line_basis, line_sigma, _, table, origin, resolution) = compiled[arm][:10]
            arm_partial(np.ascontiguousarray(poses[arm], dtype=float), points_W, poke, E_R_W, E_t_W, line_point,
                        line_basis, line_sigma, table, origin, resolution, float(self.config.refine_surface_sigma), out)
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
            if fast_paths.ENABLED:  # a batched matrix product: the same sums, rounded as BLAS rounds them
                rotated = np.matmul(pts_E, self.E_R_W[arm][pokes])
            else:  # the reference (the records' arithmetic)
                rotated = np.einsum("mj,nji->nmi", pts_E, self.E_R_W[arm][pokes])
            per_poke.append(rotated + self.E_t_W[arm][pokes][:, None, :])
        points = np.concatenate(per_poke, axis=1)  # (len(pokes), M, 3)
        m = points.shape[1]
        poke_of = np.repeat(pokes, m)
        partial = self._partial_cost(poses, points.reshape(-1, 3), poke_of)
        k = min(shortlist, m)
        short = np.argpartition(partial.reshape(len(pokes), m), k - 1, axis=1)[:, :k]  # (len(pokes), k)
        chosen = points[np.arange(len(pokes))[:, None], short].reshape(-1, 3)
        full = np.sum(self.point_residuals(poses, chosen, np.repeat(pokes, k)) ** 2, axis=1).reshape(len(pokes), k)
        best = short[np.arange(len(pokes)), np.argmin(full, axis=1)]
        out[pokes] = points[np.arange(len(pokes)), best]
        return out
