"""The friction-cone test against the surface samples near a point, compiled (numba).

:meth:`multiscope.estimator.geometry.ObjectGeometry.cone_violation` asks, for each contact,
how far its force leaves the cone of the best of the surface samples within ``radius``
(the nearest ``k``). The joint search asks it for thousands of contacts per iteration, the
refinement for five at every solver evaluation, the line memory at every SCOPE step: with
a kd-tree query and a dozen numpy passes a call, it was a seventh of a trial's time.

This does the same a contact at a time, over a uniform grid of cells one radius wide
(every sample within the radius of a point lies in the 27 cells around it): the samples
within the radius, the nearest ``k`` of them in order of distance, the first with the
least excess. A contact with no sample within the radius takes its nearest sample's cone, as
the tree-only path does: found in rings of cells around it, or, beyond :data:`LONELY_RINGS`
rings, by the caller's kd-tree. The kd-tree path stays as the reference
(``tests/test_geometry_kernels.py`` holds the two together) and as the path without numba.

Written here, not found in a library: scipy's kd-tree answers the neighbours but not the
cone test, and its per-call cost is what five contacts a call pay for.
"""

from __future__ import annotations

import numpy as np

from multiscope.models import sdf as _sdf
from multiscope.models.sdf import HAVE_NUMBA, run_split

#: Contacts per thread below which one thread does it all.
_MIN_PER_THREAD = 512
#: The most nearby samples a contact's test keeps (the kd-tree path's ``k`` may not be larger).
MAX_K = 64
#: Rings of cells searched for the nearest sample of a contact with none within the radius; beyond, the kd-tree.
LONELY_RINGS = 8

if HAVE_NUMBA:
    import numba

    @numba.njit(nogil=True, cache=True)
    def keep_least(values, indices, count, value, index):  # pragma: no cover - compiled
        """Offer ``(value, index)`` to the ``count`` least values kept in ``values``, ``indices`` (ascending, at
        most their length): a later equal value goes after an earlier one, and none goes in when the list is
        full and it is not below the largest. Returns the new count."""
        k = values.shape[0]
        if count == k and not value < values[k - 1]:
            return count
        m = count if count < k else k - 1
        while m > 0 and values[m - 1] > value:
            values[m] = values[m - 1]
            indices[m] = indices[m - 1]
            m -= 1
        values[m] = value
        indices[m] = index
        return count + 1 if count < k else count

    @numba.njit(nogil=True, cache=True)
    def cone_at(samples, normals, extra, origin, inv_cell, dims, starts, items, radius, qx, qy, qz, fx, fy, fz,
                half_angle, near_d, near_i):  # pragma: no cover - compiled
        """One contact ``q`` with force direction ``f`` (inward): ``(beyond, chosen sample)``, the least
        excess (rad) over the nearest ``len(near_d)`` samples within ``radius``; ``(inf, -1)`` where
        none is within it. ``near_d``, ``near_i``: scratch of length ``k``."""
        k = near_d.shape[0]
        nx, ny, nz = dims[0], dims[1], dims[2]
        gx = (qx - origin[0]) * inv_cell
        gy = (qy - origin[1]) * inv_cell
        gz = (qz - origin[2]) * inv_cell
        count = 0
        if -1.0 <= gx < nx + 1.0 and -1.0 <= gy < ny + 1.0 and -1.0 <= gz < nz + 1.0:
            cx, cy, cz = int(np.floor(gx)), int(np.floor(gy)), int(np.floor(gz))
            for ax in range(max(cx - 1, 0), min(cx + 2, nx)):
                for ay in range(max(cy - 1, 0), min(cy + 2, ny)):
                    for az in range(max(cz - 1, 0), min(cz + 2, nz)):
                        cell = (ax * ny + ay) * nz + az
                        for s in range(starts[cell], starts[cell + 1]):
                            j = items[s]
                            dx = qx - samples[j, 0]
                            dy = qy - samples[j, 1]
                            dz = qz - samples[j, 2]
                            d = np.sqrt(dx * dx + dy * dy + dz * dz)
                            if d <= radius:  # the nearest k in order (ties: the first found first)
                                count = keep_least(near_d, near_i, count, d, j)
        least = np.inf
        chosen = -1
        for m in range(count):
            j = near_i[m]
            b = sample_excess(normals, extra, j, fx, fy, fz, half_angle)
            if b < least:
                least = b
                chosen = j
        return least, chosen

    @numba.njit(nogil=True, cache=True)
    def nearest_sample(samples, origin, inv_cell, dims, starts, items, qx, qy, qz, max_ring):  # pragma: no cover - compiled
        """The sample nearest ``q``, searched ring of cells by ring (Chebyshev distance 0, 1, 2, ... from ``q``'s
        cell, which may lie outside the grid) until no nearer one can lie further out; -1 if none is found
        within ``max_ring`` rings (the caller then asks the kd-tree)."""
        nx, ny, nz = dims[0], dims[1], dims[2]
        gx = (qx - origin[0]) * inv_cell
        gy = (qy - origin[1]) * inv_cell
        gz = (qz - origin[2]) * inv_cell
        far = max_ring + 2.0
        if not (-far < gx < nx + far and -far < gy < ny + far and -far < gz < nz + far):
            return -1
        cx, cy, cz = int(np.floor(gx)), int(np.floor(gy)), int(np.floor(gz))
        cell = 1.0 / inv_cell
        best_d2 = np.inf
        best = -1
        for ring in range(max_ring + 1):
            for ax in range(max(cx - ring, 0), min(cx + ring + 1, nx)):
                for ay in range(max(cy - ring, 0), min(cy + ring + 1, ny)):
                    for az in range(max(cz - ring, 0), min(cz + ring + 1, nz)):
                        if max(abs(ax - cx), abs(ay - cy), abs(az - cz)) != ring:
                            continue  # the ring's shell only
                        c = (ax * ny + ay) * nz + az
                        for s in range(starts[c], starts[c + 1]):
                            j = items[s]
                            dx = qx - samples[j, 0]
                            dy = qy - samples[j, 1]
                            dz = qz - samples[j, 2]
                            d2 = dx * dx + dy * dy + dz * dz
                            if d2 < best_d2:
                                best_d2, best = d2, j
            # Every sample in ring + 1 or beyond is at least ring cells away from q.
            if best >= 0 and np.sqrt(best_d2) <= ring * cell:
                return best
        return -1

    @numba.njit(nogil=True, cache=True)
    def sample_excess(normals, extra, j, fx, fy, fz, half_angle):  # pragma: no cover - compiled
        """How far (rad, >= 0) the inward force ``f`` leaves sample ``j``'s (widened) cone."""
        cos = -(normals[j, 0] * fx + normals[j, 1] * fy + normals[j, 2] * fz)
        cos = min(max(cos, -1.0), 1.0)
        return max(np.arccos(cos) - half_angle - extra[j], 0.0)

    @numba.njit(nogil=True, cache=True)
    def _cone_kernel(samples, normals, extra, origin, inv_cell, dims, starts, items, query, inward, half_angle,
                     radius, k, lo, hi, beyond, best):  # pragma: no cover - compiled
        # best[i] = the chosen sample (-1: none within radius); beyond[i] its excess (rad).
        near_d = np.empty(k)
        near_i = np.empty(k, dtype=np.int64)
        for i in range(lo, hi):
            qx, qy, qz, fx, fy, fz = query[i, 0], query[i, 1], query[i, 2], inward[i, 0], inward[i, 1], inward[i, 2]
            beyond[i], best[i] = cone_at(samples, normals, extra, origin, inv_cell, dims, starts, items, radius,
                                         qx, qy, qz, fx, fy, fz, half_angle, near_d, near_i)
            if best[i] < 0:  # none within the radius: the nearest sample's cone (or -1, for the kd-tree)
                j = nearest_sample(samples, origin, inv_cell, dims, starts, items, qx, qy, qz, LONELY_RINGS)
                if j >= 0:
                    best[i] = j
                    beyond[i] = sample_excess(normals, extra, j, fx, fy, fz, half_angle)


class SampleGrid:
    """The surface samples binned into cells ``radius`` wide, for :meth:`cone_violation`.

    Args:
        points: ``(M, 3)`` samples (O); normals ``(M, 3)`` outward unit; extra ``(M,)`` rad each
            sample's cone widening (:attr:`~multiscope.estimator.geometry.ObjectGeometry.cone_extra`).
        radius: m, the neighbourhood the test looks in.
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, extra: np.ndarray, radius: float):
        self.points = np.ascontiguousarray(points, dtype=float)
        self.normals = np.ascontiguousarray(normals, dtype=float)
        self.extra = np.ascontiguousarray(extra, dtype=float)
        self.radius = float(radius)
        self.origin = self.points.min(axis=0)
        self.inv_cell = 1.0 / self.radius
        cells = np.floor((self.points - self.origin) * self.inv_cell).astype(np.int64)
        self.dims = cells.max(axis=0) + 1
        flat = (cells[:, 0] * self.dims[1] + cells[:, 1]) * self.dims[2] + cells[:, 2]
        self.items = np.argsort(flat, kind="stable").astype(np.int64)
        self.starts = np.searchsorted(flat[self.items], np.arange(int(np.prod(self.dims)) + 1)).astype(np.int64)

    def cone_violation(self, points_O: np.ndarray, inward_O: np.ndarray, half_angle: float,
                       k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(beyond (n,), chosen sample (n,))``: the least excess (rad) over the nearest ``k`` samples within the
        radius, and that sample; where none is within it, the nearest sample's, found in the grid when it lies
        within :data:`LONELY_RINGS` cells (else -1, and beyond inf: the caller asks the kd-tree)."""
        query = np.ascontiguousarray(points_O, dtype=float).reshape(-1, 3)
        inward = np.ascontiguousarray(inward_O, dtype=float).reshape(-1, 3)
        n = len(query)
        beyond, best = np.empty(n), np.empty(n, dtype=np.int64)
        run_split(_cone_kernel, (self.points, self.normals, self.extra, self.origin, self.inv_cell, self.dims,
                                 self.starts, self.items, query, inward, float(half_angle), self.radius, int(k)),
                  n, (beyond, best), max(1, min(_sdf.WORKERS, n // _MIN_PER_THREAD)))
        return beyond, best
