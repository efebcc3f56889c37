"""The line model's residuals and Jacobian for one arm, compiled (numba).

:meth:`multiscope.estimator.line_model.LineModel.terms` is evaluated at every step of
every refinement (some 2,500 times a trial), on a handful of pokes: in numpy each
evaluation was some sixty small array operations and a kd-tree query per arm, a fifth of
a trial's time spent on overhead. This kernel computes one arm's rows for every poke in a
single call: its measured line (2 rows), its surface (the grid's exact derivative of the
interpolated distance, :meth:`multiscope.models.sdf.GridSDF.distance_and_derivative`) and
its friction cone (the samples within the radius, as
:func:`multiscope.estimator.sample_grid.cone_at`; with none within it, the nearest sample,
found by a scan of all of them). The numpy ``terms`` stays as the reference
(``tests/test_refine.py`` holds the two together) and for the smooth cone and other SDFs.

Written here, not found in a library: it is the model's own arithmetic; numba is already
the estimator's compiler.
"""

from __future__ import annotations

import numpy as np

from multiscope.models.sdf import HAVE_NUMBA

if HAVE_NUMBA:
    import numba

    from multiscope.estimator.sample_grid import LONELY_RINGS, cone_at, nearest_sample, sample_excess
    from multiscope.models.sdf import grid_box, grid_sample

    @numba.njit(nogil=True, cache=True)
    def _distance_and_derivative(table, origin, resolution, box_min, box_max, px, py, pz):  # pragma: no cover - compiled
        """:meth:`GridSDF.distance_and_derivative` at one point: the value corner by corner in its order."""
        q = (min(max(px, box_min[0]), box_max[0]), min(max(py, box_min[1]), box_max[1]),
             min(max(pz, box_min[2]), box_max[2]))
        shape = (table.shape[0], table.shape[1], table.shape[2])
        i0 = np.empty(3, dtype=np.int64)
        f = np.empty(3)
        for a in range(3):
            u = (q[a] - origin[a]) / resolution
            i0[a] = min(int(np.floor(u)), shape[a] - 2)
            f[a] = u - i0[a]
        value = 0.0
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        for corner in range(8):
            b0, b1, b2 = (corner >> 2) & 1, (corner >> 1) & 1, corner & 1
            w0 = f[0] if b0 else 1.0 - f[0]
            w1 = f[1] if b1 else 1.0 - f[1]
            w2 = f[2] if b2 else 1.0 - f[2]
            node = np.float64(table[i0[0] + b0, i0[1] + b1, i0[2] + b2, 0])
            value += node * (w0 * w1 * w2)
            d0 += node * ((1.0 if b0 else -1.0) * (w1 * w2))
            d1 += node * ((1.0 if b1 else -1.0) * (w0 * w2))
            d2 += node * ((1.0 if b2 else -1.0) * (w0 * w1))
        return value, d0 / resolution, d1 / resolution, d2 / resolution

    @numba.njit(nogil=True, cache=True)
    def arm_terms(k, pose, contacts, E_R_W, E_t_W, force_E, line_point, line_basis, line_sigma, angle_sigma,
                  table, origin, resolution, box_min, box_max,
                  samples, normals, extra, g_origin, inv_cell, dims, starts, items, radius, n_near,
                  half_angle, surface_sigma, jacobian, res, jac):  # pragma: no cover - compiled
        """Arm ``k``'s (0 tool, 1 probe) rows of every poke into ``res`` ``(n, 8)`` and, with ``jacobian``,
        ``jac`` ``(n, 8, 6 + 3 n)`` (zero where the arm has no entry): as ``LineModel.terms``."""
        n = contacts.shape[0]
        x_a, z_a, theta = pose[0], pose[1], pose[2]
        c, s = np.cos(theta), np.sin(theta)
        near_d = np.empty(n_near)
        near_i = np.empty(n_near, dtype=np.int64)
        off = 3 * k
        for i in range(n):
            R = E_R_W[i]
            w0 = contacts[i, 0] - E_t_W[i, 0]
            w1 = contacts[i, 1] - E_t_W[i, 1]
            w2 = contacts[i, 2] - E_t_W[i, 2]
            # c_E = E_R_W (c - t); rel = c_E - [x, 0, z]; c_O = R_y(theta)^T rel
            r0 = R[0, 0] * w0 + R[0, 1] * w1 + R[0, 2] * w2 - x_a
            r1 = R[1, 0] * w0 + R[1, 1] * w1 + R[1, 2] * w2
            r2 = R[2, 0] * w0 + R[2, 1] * w1 + R[2, 2] * w2 - z_a
            o0, o1, o2 = c * r0 - s * r2, r1, s * r0 + c * r2
            fe0, fe1, fe2 = force_E[i, 0], force_E[i, 1], force_E[i, 2]
            f0, f1, f2 = c * fe0 - s * fe2, fe1, s * fe0 + c * fe2
            distance, g0, g1, g2 = _distance_and_derivative(table, origin, resolution, box_min, box_max, o0, o1, o2)
            beyond, chosen = cone_at(samples, normals, extra, g_origin, inv_cell, dims, starts, items, radius,
                                     o0, o1, o2, f0, f1, f2, half_angle, near_d, near_i)
            if chosen < 0:  # none within the radius: the nearest sample (in the grid's rings, else by a scan)
                chosen = nearest_sample(samples, g_origin, inv_cell, dims, starts, items, o0, o1, o2, LONELY_RINGS)
            if chosen < 0:
                best = np.inf
                for j in range(samples.shape[0]):
                    dx, dy, dz = o0 - samples[j, 0], o1 - samples[j, 1], o2 - samples[j, 2]
                    d = dx * dx + dy * dy + dz * dz
                    if d < best:
                        best, chosen = d, j
            if beyond == np.inf:
                beyond = sample_excess(normals, extra, chosen, f0, f1, f2, half_angle)
            for r in range(2):
                res[i, 2 * k + r] = (line_basis[i, r, 0] * (contacts[i, 0] - line_point[i, 0])
                                     + line_basis[i, r, 1] * (contacts[i, 1] - line_point[i, 1])
                                     + line_basis[i, r, 2] * (contacts[i, 2] - line_point[i, 2])) / line_sigma[i]
            res[i, 4 + k] = distance / surface_sigma
            active = beyond > 0
            res[i, 6 + k] = (beyond if active else 0.0) / angle_sigma[i]
            if not jacobian:
                continue
            col = 6 + 3 * i
            for r in range(2):
                for j in range(3):
                    jac[i, 2 * k + r, col + j] = line_basis[i, r, j] / line_sigma[i]
            # surface: d c_O / d (x, z) = -R^T e_x, -R^T e_z; d c_O / d theta = dR^T rel; d c_O / d c = R^T E_R_W
            h0, h1, h2 = g0 / surface_sigma, g1 / surface_sigma, g2 / surface_sigma
            jac[i, 4 + k, off + 0] = -(h0 * c + h2 * s)
            jac[i, 4 + k, off + 1] = -(-h0 * s + h2 * c)
            jac[i, 4 + k, off + 2] = h0 * (-s * r0 - c * r2) + h2 * (c * r0 - s * r2)
            u0, u1, u2 = c * h0 + s * h2, h1, -s * h0 + c * h2
            for j in range(3):
                jac[i, 4 + k, col + j] = u0 * R[0, j] + u1 * R[1, j] + u2 * R[2, j]
            # cone: d angle / d theta = -1/sin(angle) * d cos / d theta, cos = -f_O . n (the sample's normal)
            n0, n1, n2 = normals[chosen, 0], normals[chosen, 1], normals[chosen, 2]
            cos = min(max(-(f0 * n0 + f1 * n1 + f2 * n2), -1.0), 1.0)
            sin = np.sqrt(max(1.0 - cos * cos, 1e-12))
            dcos = -((-s * fe0 - c * fe2) * n0 + (c * fe0 - s * fe2) * n2)
            jac[i, 6 + k, off + 2] = (-dcos / sin if active else 0.0) / angle_sigma[i]

    @numba.njit(nogil=True, cache=True)
    def arm_partial(pose, points_W, poke, E_R_W, E_t_W, line_point, line_basis, line_sigma, table, origin,
                    resolution, surface_sigma, out):  # pragma: no cover - compiled
        """``out[m] +=`` the squares of one arm's line (2) and surface rows (as ``LineModel.point_residuals``
        without the cones) of candidate contacts ``points_W`` ``(N, 3)`` for pokes ``poke`` ``(N,)``."""
        x_a, z_a, theta = pose[0], pose[1], pose[2]
        c, s = np.cos(theta), np.sin(theta)
        inv_h, hx, hy, hz = grid_box(table, origin, resolution)
        for m in range(points_W.shape[0]):
            i = poke[m]
            R = E_R_W[i]
            p0, p1, p2 = points_W[m, 0], points_W[m, 1], points_W[m, 2]
            w0, w1, w2 = p0 - E_t_W[i, 0], p1 - E_t_W[i, 1], p2 - E_t_W[i, 2]
            r0 = R[0, 0] * w0 + R[0, 1] * w1 + R[0, 2] * w2 - x_a
            r1 = R[1, 0] * w0 + R[1, 1] * w1 + R[1, 2] * w2
            r2 = R[2, 0] * w0 + R[2, 1] * w1 + R[2, 2] * w2 - z_a
            distance = grid_sample(table, origin, inv_h, hx, hy, hz, c * r0 - s * r2, r1, s * r0 + c * r2, False)[0]
            total = 0.0
            for r in range(2):
                v = (line_basis[i, r, 0] * (p0 - line_point[i, 0]) + line_basis[i, r, 1] * (p1 - line_point[i, 1])
                     + line_basis[i, r, 2] * (p2 - line_point[i, 2])) / line_sigma[i]
                total += v * v
            v = distance / surface_sigma
            out[m] += total + v * v
