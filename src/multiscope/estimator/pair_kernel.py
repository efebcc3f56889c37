"""L_C and L_F over every tool x probe combination, compiled (numba).

:func:`multiscope.estimator.losses.pairwise_contact_loss` and
:func:`~multiscope.estimator.losses.pairwise_force_loss` are ``sum_ab s_t,a s_p,b |x_t,a -+ x_p,b|``
for every pair of OPPs: in numpy an ``(n_t, n_p, K, K, 3)`` temporary and two einsums each,
at every SCOPE step (a sixth of a trial's time). This kernel computes both sums a pair at a
time, nothing stored but the ``(n_t, n_p)`` results. The numpy functions stay as the
reference (``tests/test_losses.py`` holds the two together) and as the path without numba.

Written here, not found in a library: the sum is a weighted all-pairs distance between two
small point sets, for every pair of sets; scipy's ``cdist`` takes one pair of sets a call.
Serial and GIL-free, split over the SDF's thread pool (:func:`multiscope.models.sdf.run_split`).
"""

from __future__ import annotations

import numpy as np

from multiscope.models import sdf as _sdf
from multiscope.models.sdf import HAVE_NUMBA, run_split

#: Tool OPPs per thread below which one thread does it all.
_MIN_ROWS_PER_THREAD = 32

if HAVE_NUMBA:
    import numba

    @numba.njit(nogil=True, cache=True)
    def _pair_sums(points_t, scores_t, points_p, scores_p, forces_t, forces_p, lo, hi, contact, force):  # pragma: no cover - compiled
        K_t, K_p, n_p = points_t.shape[1], points_p.shape[1], points_p.shape[0]
        for t in range(lo, hi):
            for p in range(n_p):
                c_sum = 0.0
                f_sum = 0.0
                for a in range(K_t):
                    c_row = 0.0
                    f_row = 0.0
                    for b in range(K_p):
                        dx = points_t[t, a, 0] - points_p[p, b, 0]
                        dy = points_t[t, a, 1] - points_p[p, b, 1]
                        dz = points_t[t, a, 2] - points_p[p, b, 2]
                        c_row += scores_p[p, b] * np.sqrt(dx * dx + dy * dy + dz * dz)
                        fx = forces_t[t, a, 0] + forces_p[p, b, 0]
                        fy = forces_t[t, a, 1] + forces_p[p, b, 1]
                        fz = forces_t[t, a, 2] + forces_p[p, b, 2]
                        f_row += scores_p[p, b] * np.sqrt(fx * fx + fy * fy + fz * fz)
                    c_sum += scores_t[t, a] * c_row
                    f_sum += scores_t[t, a] * f_row
                contact[t, p] = c_sum
                force[t, p] = f_sum


def pair_sums(points_t: np.ndarray, forces_t: np.ndarray, scores_t: np.ndarray,
              points_p: np.ndarray, forces_p: np.ndarray, scores_p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(L_C, L_F)``, each ``(n_t, n_p)``: the tool's top CLPs ``(n_t, K, 3)`` (points, W; forces, W) with scores
    ``(n_t, K)`` against the probe's; None without numba (the caller then takes the numpy reference)."""
    if not HAVE_NUMBA:
        return None
    f = np.ascontiguousarray
    n_t, n_p = len(points_t), len(points_p)
    contact, force = np.empty((n_t, n_p)), np.empty((n_t, n_p))
    workers = max(1, min(_sdf.WORKERS, n_t // _MIN_ROWS_PER_THREAD))
    run_split(_pair_sums, (f(points_t, dtype=float), f(scores_t, dtype=float), f(points_p, dtype=float),
                           f(scores_p, dtype=float), f(forces_t, dtype=float), f(forces_p, dtype=float)),
              n_t, (contact, force), workers)
    return contact, force
