"""Where a line of action first enters the object, for every pose, compiled (numba).

:func:`multiscope.estimator.losses.line_entry_points` walks each measured line through the
object's bounding sphere in 128 steps and takes the first crossing of the surface from
outside to inside. In numpy every pose's 128 points are placed and their distances read,
at every SCOPE step for every earlier poke (the line memory: most of the pair losses'
time). This kernel walks a pose at a time and stops at the first crossing, with the numpy
path's arithmetic step for step but its own sums (numpy's matrix products may round
differently): the entry is the numpy path's to rounding (``tests/test_losses.py`` holds
the two together), and the numpy path stays as the reference
(:mod:`multiscope.estimator.fast_paths`) and as the path without numba or without a grid
SDF.

Written here, not found in a library: a first-crossing search along one line per pose
through a trilinear grid is a loop with an early exit, which no array library expresses.
Serial and GIL-free, split over the SDF's thread pool (:func:`multiscope.models.sdf.run_split`).
"""

from __future__ import annotations

import numpy as np

from multiscope.estimator import fast_paths
from multiscope.models import sdf as _sdf
from multiscope.models.sdf import HAVE_NUMBA, GridSDF, run_split

#: Poses per thread below which one thread does it all.
_MIN_PER_THREAD = 64

if HAVE_NUMBA:
    import numba

    from multiscope.models.sdf import grid_box, grid_sample

    @numba.njit(nogil=True, cache=True)
    def _entry_kernel(r0, d, R, t, center, radius, steps, inflate, table, origin, resolution, lo, hi,
                      u_star, hit):  # pragma: no cover - compiled
        """For poses ``lo:hi`` (E_T_O = ``[R | t]``): the line parameter of the first outside-to-inside
        crossing, ``u_star``, and whether there is one (``hit``); where there is none, ``u_star`` is the
        walk's first point's (as the numpy path's)."""
        inv_h, hx, hy, hz = grid_box(table, origin, resolution)
        L = steps.shape[0]
        for k in range(lo, hi):
            Rk, tk = R[k], t[k]
            c0 = Rk[0, 0] * center[0] + Rk[0, 1] * center[1] + Rk[0, 2] * center[2] + tk[0]
            c1 = Rk[1, 0] * center[0] + Rk[1, 1] * center[1] + Rk[1, 2] * center[2] + tk[1]
            c2 = Rk[2, 0] * center[0] + Rk[2, 1] * center[1] + Rk[2, 2] * center[2] + tk[2]
            e0, e1, e2 = c0 - r0[0], c1 - r0[1], c2 - r0[2]
            u_c = e0 * d[0] + e1 * d[1] + e2 * d[2]
            miss2 = e0 * e0 + e1 * e1 + e2 * e2 - u_c * u_c
            half = np.sqrt(max(radius * radius - miss2, 0.0))
            # O_T_E: R^T (p - t) = R^T p - R^T t.
            s0 = Rk[0, 0] * tk[0] + Rk[1, 0] * tk[1] + Rk[2, 0] * tk[2]
            s1 = Rk[0, 1] * tk[0] + Rk[1, 1] * tk[1] + Rk[2, 1] * tk[2]
            s2 = Rk[0, 2] * tk[0] + Rk[1, 2] * tk[1] + Rk[2, 2] * tk[2]
            first = u_c + half * steps[0]
            u_star[k] = first
            hit[k] = False
            if not miss2 < radius * radius:
                continue
            before = 0.0
            u_before = first
            for j in range(L):
                u = u_c + half * steps[j]
                p0, p1, p2 = r0[0] + u * d[0], r0[1] + u * d[1], r0[2] + u * d[2]
                x0 = Rk[0, 0] * p0 + Rk[1, 0] * p1 + Rk[2, 0] * p2 - s0
                x1 = Rk[0, 1] * p0 + Rk[1, 1] * p1 + Rk[2, 1] * p2 - s1
                x2 = Rk[0, 2] * p0 + Rk[1, 2] * p1 + Rk[2, 2] * p2 - s2
                dist = grid_sample(table, origin, inv_h, hx, hy, hz, x0, x1, x2, False)[0] - inflate
                if j > 0 and before >= 0 and dist < 0:
                    u_star[k] = u_before + before / (before - dist) * (u - u_before)
                    hit[k] = True
                    break
                before, u_before = dist, u


def entry_parameters(r0_E: np.ndarray, d_E: np.ndarray, E_T_O: np.ndarray, sdf, center_O: np.ndarray,
                     radius: float, n_samples: int, inflate: float) -> tuple[np.ndarray, np.ndarray] | None:
    """``(u_star (n,), hit (n,))``: the line parameter of each pose's entry (the point ``r0_E + u_star d_E``)
    and whether the line enters at all, as :func:`~multiscope.estimator.losses.line_entry_points` walks
    it (``radius`` already grown by ``inflate``); None where the compiled path does not apply (the fast
    paths off, no numba, an SDF that is not a grid)."""
    if not (fast_paths.ENABLED and HAVE_NUMBA and isinstance(sdf, GridSDF)):
        return None
    f = np.ascontiguousarray
    n = len(E_T_O)
    u_star, hit = np.empty(n), np.empty(n, dtype=np.bool_)
    args = (f(r0_E, dtype=float), f(d_E, dtype=float), f(E_T_O[:, :3, :3], dtype=float), f(E_T_O[:, :3, 3], dtype=float),
            f(center_O, dtype=float), float(radius), np.linspace(-1.0, 1.0, n_samples), float(inflate),
            sdf.table, sdf.origin, sdf.resolution)
    run_split(_entry_kernel, args, n, (u_star, hit), max(1, min(_sdf.WORKERS, n // _MIN_PER_THREAD)))
    return u_star, hit
