"""The pair losses of SCOPE and MultiSCOPE (paper Eqs. 1-3, 5, 9) as pure array kernels.

Every function is batched: over OPPs (``n``), over tool x probe OPP combinations
(``(n_t, n_p)``), or over a list of pairs (``P``). Points and forces are in the
world frame W unless a name says otherwise; distances in metres, forces in newtons.
"""

from __future__ import annotations

import numpy as np

from multiscope.estimator import fast_paths
from multiscope.estimator.entry_kernel import entry_parameters
from multiscope.models.object_model import SignedDistance
from multiscope.models.sdf import HAVE_NUMBA, GridSDF, count_deeper, signed_distance
from multiscope.transforms import invert, transform_points


def pairwise_contact_loss(points_t_W: np.ndarray, scores_t: np.ndarray,
                          points_p_W: np.ndarray, scores_p: np.ndarray) -> np.ndarray:
    """L_C (Eq. 2) for every tool x probe OPP combination.

    ``sum_ab s_t,a s_p,b |r_t,a - r_p,b|``: tool CLPs ``(n_t, K, 3)`` with scores
    ``(n_t, K)`` against probe CLPs ``(n_p, K, 3)`` with scores ``(n_p, K)`` -> ``(n_t, n_p)`` (m).
    """
    diff = points_t_W[:, None, :, None, :] - points_p_W[None, :, None, :, :]
    dist = np.sqrt(np.einsum("tpabj,tpabj->tpab", diff, diff))
    return np.einsum("ta,pb,tpab->tp", scores_t, scores_p, dist)


def pairwise_force_loss(forces_t_W: np.ndarray, scores_t: np.ndarray,
                        forces_p_W: np.ndarray, scores_p: np.ndarray) -> np.ndarray:
    """L_F (Eq. 3): ``sum_ab s_t,a s_p,b |-w_t,a - w_p,b|`` -> ``(n_t, n_p)`` (N).

    The contact forces on the two objects should be equal and opposite in W.
    """
    total = forces_t_W[:, None, :, None, :] + forces_p_W[None, :, None, :, :]
    norm = np.sqrt(np.einsum("tpabj,tpabj->tpab", total, total))
    return np.einsum("ta,pb,tpab->tp", scores_t, scores_p, norm)


def penetration_counts(points_A_O: np.ndarray, O_T_A_in_B: np.ndarray, sdf_B: SignedDistance,
                       depth: float) -> np.ndarray:
    """Points of object A inside object B deeper than ``depth``, per pair (the N_pp of Eq. 1).

    Args:
        points_A_O: ``(P, Q, 3)`` points of A in A's object frame, per pair.
        O_T_A_in_B: ``(P, 4, 4)`` pose of A's object frame in B's object frame, per pair.
        sdf_B: B's object-frame signed distance (negative inside).
        depth: penetration depth (m) beyond which a point counts.
    Returns:
        ``(P,)`` integer counts.
    """
    if fast_paths.ENABLED and HAVE_NUMBA and isinstance(sdf_B, GridSDF):  # compiled, reading only cells inside
        return count_deeper(sdf_B, O_T_A_in_B[:, :3, :3], O_T_A_in_B[:, :3, 3], points_A_O, depth)
    points_B = transform_points(O_T_A_in_B, points_A_O)
    dist = signed_distance(sdf_B, points_B.reshape(-1, 3))  # the distance alone (a grid computes no gradient)
    return (dist.reshape(points_B.shape[:2]) < -depth).sum(axis=1)


def penetration_loss(counts: np.ndarray, eps_pp: int) -> np.ndarray:
    """L_P (Eq. 1): ``max(0, N_pp - eps_pp)``."""
    return np.maximum(0, counts - eps_pp).astype(float)


def wrench_loss(wrench_error: np.ndarray, error_min: float) -> np.ndarray:
    """One object's part of L_Gamma (Eq. 5): ``eps_Gamma - eps_min`` per OPP ``(n,)``."""
    return wrench_error - error_min


def memory_loss(cloud_E: np.ndarray, cloud_weights: np.ndarray, E_T_O: np.ndarray,
                sdf: SignedDistance) -> np.ndarray:
    """One object's part of L_M (Eq. 9): weighted |SDF| of the contact cloud under each pose.

    Args:
        cloud_E: ``(Q, 3)`` earlier contact points, in this arm's E (the object does
            not move in the hand between actions).
        cloud_weights: ``(Q,)`` weights (each action's entries sum to 1).
        E_T_O: ``(n, 4, 4)`` candidate poses.
    Returns:
        ``(n,)`` in metres; zeros when the cloud is empty.
    """
    n = E_T_O.shape[0]
    if len(cloud_E) == 0:
        return np.zeros(n)
    points_O = transform_points(invert(E_T_O), np.broadcast_to(cloud_E, (n,) + cloud_E.shape))
    dist = signed_distance(sdf, points_O.reshape(-1, 3))  # the distance alone (a grid computes no gradient)
    return np.abs(dist.reshape(n, -1)) @ cloud_weights


def line_of_action(wrench_E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The line a point force must act along to produce ``wrench_E = [f; tau]`` (at E's origin, in E).

    Returns ``(r0, d)``: the line's point closest to E's origin, ``r0 = f x tau / |f|^2``,
    and the unit force direction ``d``. (Any ``r`` on the line has ``r x f = tau``
    up to the part of ``tau`` along ``f``, which a point force cannot make.)
    """
    f, tau = wrench_E[:3], wrench_E[3:]
    f2 = float(f @ f)
    if f2 <= 0:
        raise ValueError("line_of_action: zero force")
    return np.cross(f, tau) / f2, f / np.sqrt(f2)


def line_entry_points(r0_E: np.ndarray, d_E: np.ndarray, E_T_O: np.ndarray, sdf: SignedDistance,
                      center_O: np.ndarray, radius: float, n_samples: int = 128,
                      normal_at=None, inflate: float = 0.0, cone_at=None,
                      cone_half_angle: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a line of action first enters the object, for every pose at once.

    Walking along ``+d`` (the force pushes into the object) from outside the
    object's bounding sphere, the contact is the first crossing of the surface
    from outside (SDF > 0) to inside (SDF < 0), linearly interpolated.

    Args:
        r0_E, d_E: the line (``(3,)`` each, E frame), from :func:`line_of_action`.
        E_T_O: ``(n, 4, 4)`` candidate poses.
        center_O, radius: a sphere in O that bounds the object.
        normal_at: optional ``points_O (n, 3) -> outward unit normals (n, 3)``; by
            default the SDF's gradient (which a grid smooths at sharp edges and tips).
        cone_at: optional ``(points_O (n, 3), inward (n, 3)) -> beyond (n,)``: the angle (rad)
            by which the force leaves the surface's friction cone there beyond ``cone_half_angle``
            (:meth:`multiscope.estimator.geometry.ObjectGeometry.cone_violation`); when given, the
            returned ``angle`` is that excess instead of the angle to the normal.
        inflate: grow the object by this much (m) first: the entry into ``SDF < inflate``,
            then projected back onto the surface along the SDF's gradient.
    Returns:
        ``(points_E (n, 3), angle (n,), hit (n,))``: the entry point, the angle (rad)
        between ``-d`` and the outward surface normal there, and whether the line
        meets the object at all (where it does not, point and angle are NaN).
    """
    n = E_T_O.shape[0]
    radius = radius + inflate
    O_T_E = invert(E_T_O)
    compiled = entry_parameters(r0_E, d_E, E_T_O, sdf, center_O, radius, n_samples, inflate)
    if compiled is not None:  # the walk below, a pose at a time, stopped at the first crossing
        u_star, hit = compiled
    else:
        center_E = transform_points(E_T_O, center_O[None, None, :])[:, 0]
        rel = center_E - r0_E
        u_c = rel @ d_E
        miss2 = np.einsum("nj,nj->n", rel, rel) - u_c**2
        half = np.sqrt(np.maximum(radius**2 - miss2, 0.0))
        steps = np.linspace(-1.0, 1.0, n_samples)
        u = u_c[:, None] + half[:, None] * steps  # (n, L)
        points_E = r0_E + u[..., None] * d_E  # (n, L, 3)
        points_O = transform_points(O_T_E, points_E)
        dist = signed_distance(sdf, points_O.reshape(-1, 3))  # the distance alone (a grid computes no gradient)
        dist = dist.reshape(n, n_samples) - inflate
        crossing = (dist[:, :-1] >= 0) & (dist[:, 1:] < 0)
        hit = crossing.any(axis=1) & (miss2 < radius**2)
        k = np.argmax(crossing, axis=1)
        rows = np.arange(n)
        d0, d1 = dist[rows, k], dist[rows, k + 1]
        frac = np.where(hit, d0 / np.where(hit, d0 - d1, 1.0), 0.0)
        u_star = u[rows, k] + frac * (u[rows, k + 1] - u[rows, k])
    entry_E = r0_E + u_star[:, None] * d_E
    entry_O = transform_points(O_T_E, entry_E[:, None, :])[:, 0]
    if inflate > 0:
        # Back from the grown object onto the real surface (one projection step along the SDF).
        d_entry, g_entry = sdf(np.nan_to_num(entry_O))
        entry_O = entry_O - d_entry[:, None] * g_entry
        entry_E = transform_points(E_T_O, entry_O[:, None, :])[:, 0]
    d_O = np.einsum("nji,j->ni", E_T_O[:, :3, :3], d_E)  # R^T d per pose
    if cone_at is not None:
        angle = cone_at(np.nan_to_num(entry_O), d_O)
    else:
        grad_O = sdf(entry_O)[1] if normal_at is None else normal_at(np.nan_to_num(entry_O))
        cos = -np.einsum("nj,nj->n", d_O, grad_O) / np.maximum(np.linalg.norm(grad_O, axis=1), 1e-12)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
    entry_E[~hit] = np.nan
    angle[~hit] = np.nan
    return entry_E, angle, hit
