"""The joint search's profile cost, steps 1-3 for one poke, compiled (numba).

:meth:`multiscope.estimator.joint_search.PokeProfile.cost` evaluates, for hundreds of
candidate pose pairs at every iteration, each poke's best contact: the probe samples
nearest both measured lines, the tool's surface there, one linear slide of the best few,
and the exact lines and surfaces at the slid points. In numpy that is a dozen
``(K, samples)`` temporaries a poke (most of them only to pick a shortlist), and it took
half of a default trial's time. This kernel does the same arithmetic a candidate at a
time, keeping only the shortlists: the cost it returns is the numpy path's to rounding
(``tests/test_joint_search_kernel.py`` compares the two), and the numpy path stays as the
reference and as the fallback for a signed distance that is not a grid
(:class:`multiscope.models.sdf.ExactSDF`) or a machine without numba.

Written here, not found in a library: no library offers a batched "nearest samples to a
pair of lines, then a slid contact on an SDF"; numba is already the QP's and the SDF's
compiler. The friction cones (step 3's last part) stay in numpy: they are evaluated at
three contacts a candidate, where numpy is not the cost.

The kernel is serial and GIL-free; :func:`poke_contacts` splits the candidates over a
thread per core (as the SDF's queries: not numba's ``parallel=True``, whose default
threading layer aborts when two Python threads call a parallel kernel at once).
"""

from __future__ import annotations

import numpy as np

from multiscope.models import sdf as _sdf
from multiscope.models.sdf import HAVE_NUMBA, GridSDF, run_split

#: Candidates per thread below which one thread does it all.
_MIN_PER_THREAD = 64

if HAVE_NUMBA:
    import numba

    from multiscope.estimator.sample_grid import keep_least
    from multiscope.models.sdf import grid_box, grid_cell, grid_sample

    @numba.njit(nogil=True, cache=True)
    def _affine(M, v, x0, x1, x2):  # pragma: no cover - compiled
        """``M x + v`` for a 3 x 3 ``M`` (scalars: numba's ``@`` calls BLAS, far slower at this size)."""
        return (M[0, 0] * x0 + M[0, 1] * x1 + M[0, 2] * x2 + v[0],
                M[1, 0] * x0 + M[1, 1] * x1 + M[1, 2] * x2 + v[1],
                M[2, 0] * x0 + M[2, 1] * x1 + M[2, 2] * x2 + v[2])

    @numba.njit(nogil=True, cache=True)
    def _solve_spd3(H, g):  # pragma: no cover - compiled
        """``H^-1 g`` for a symmetric positive definite 3 x 3 ``H`` (Cholesky, by hand for the same reason)."""
        l00 = np.sqrt(H[0, 0])
        l10 = H[1, 0] / l00
        l20 = H[2, 0] / l00
        l11 = np.sqrt(H[1, 1] - l10 * l10)
        l21 = (H[2, 1] - l20 * l10) / l11
        l22 = np.sqrt(H[2, 2] - l20 * l20 - l21 * l21)
        y0 = g[0] / l00
        y1 = (g[1] - l10 * y0) / l11
        y2 = (g[2] - l20 * y0 - l21 * y1) / l22
        x2 = y2 / l22
        x1 = (y1 - l21 * x2) / l11
        x0 = (y0 - l10 * x1 - l20 * x2) / l00
        return x0, x1, x2

    @numba.njit(nogil=True, cache=True)
    def _kth_smallest(values, k, scratch):  # pragma: no cover - compiled
        """The ``k``-th smallest of ``values`` (0-based), by quickselect on ``scratch`` (a copy). Written here:
        numba's ``np.partition`` gives the same value but takes seconds to compile, on every fresh install."""
        n = values.shape[0]
        for i in range(n):
            scratch[i] = values[i]
        lo, hi = 0, n - 1
        while lo < hi:
            mid = (lo + hi) // 2
            a, b, c = scratch[lo], scratch[mid], scratch[hi]
            pivot = max(min(a, b), min(max(a, b), c))  # the median of three
            i, j = lo, hi
            while i <= j:
                while scratch[i] < pivot:
                    i += 1
                while scratch[j] > pivot:
                    j -= 1
                if i <= j:
                    scratch[i], scratch[j] = scratch[j], scratch[i]
                    i += 1
                    j -= 1
            if k <= j:
                hi = j
            elif k >= i:
                lo = i
            else:
                return scratch[k]
        return scratch[k]

    @numba.njit(nogil=True, cache=True)
    def _smallest(values, count, out):  # pragma: no cover - compiled
        """The indices of the ``count`` smallest of ``values`` into ``out`` (a partial selection sort:
        ``count`` is a handful here)."""
        n = values.shape[0]
        taken = np.zeros(n, dtype=np.bool_)
        for s in range(count):
            best, where = np.inf, -1
            for j in range(n):
                if not taken[j] and (where < 0 or values[j] < best):
                    best, where = values[j], j
            taken[where] = True
            out[s] = where

    @numba.njit(nogil=True, cache=True)
    def _shortlist(count, near, line_cost, samples, Ak, ak, Ck, ck, table, origin, inv_h, hi, sigma_s, least, best,
                   restricted):  # pragma: no cover - compiled
        """The ``n_contact`` (``len(least)``) least scores (line cost plus squared whitened distance from the tool)
        over samples ``near[:count]`` (``restricted``) or ``0:count``, in ``least`` and their samples in ``best``
        (see :func:`_poke_kernel`, step 2). Returns how many were kept."""
        n_contact = least.shape[0]
        kept = 0
        for j in range(count):
            p = near[j] if restricted else j
            if kept == n_contact and line_cost[p] > least[n_contact - 1]:
                continue
            q0, q1, q2 = _affine(Ak, ak, samples[p, 0], samples[p, 1], samples[p, 2])
            x0, x1, x2 = _affine(Ck, ck, q0, q1, q2)
            dist = grid_sample(table, origin, inv_h, hi[0], hi[1], hi[2], x0, x1, x2, False)[0]
            kept = keep_least(least, best, kept, line_cost[p] + (dist / sigma_s) ** 2, p)
        return kept

    @numba.njit(nogil=True, cache=True)
    def _poke_kernel(samples, normals, A, a, C, c, D, d, B, offset, sigma_s, slide_sigma, n_line, n_contact,
                     n_cone, tool_table, tool_origin, tool_h, probe_table, probe_origin, probe_h,
                     lo, hi, out_contact, out_tool, out_probe, out_cost):  # pragma: no cover - compiled
        """For candidates ``lo:hi``: the ``n_cone`` best slid contacts of one poke (see
        :func:`poke_contacts`)."""
        P = samples.shape[0]
        sx = np.ascontiguousarray(samples[:, 0])
        sy = np.ascontiguousarray(samples[:, 1])
        sz = np.ascontiguousarray(samples[:, 2])
        line_cost = np.empty(P)
        scratch = np.empty(P)
        near = np.empty(n_line, dtype=np.int64)
        best = np.empty(n_contact, dtype=np.int64)
        least = np.empty(n_contact)
        slid = np.empty((n_contact, 3))
        tool_O = np.empty((n_contact, 3))
        probe_O = np.empty((n_contact, 3))
        cost = np.empty(n_contact)
        top = np.empty(n_cone, dtype=np.int64)
        H = np.empty((3, 3))
        g = np.empty(3)
        J = np.empty((6, 3))
        r0 = np.empty(6)
        inv_t, t_hx, t_hy, t_hz = grid_box(tool_table, tool_origin, tool_h)
        inv_p, p_hx, p_hy, p_hz = grid_box(probe_table, probe_origin, probe_h)
        t_hi = (t_hx, t_hy, t_hz)
        p_hi = (p_hx, p_hy, p_hz)
        M = np.empty((4, 3))
        b = np.empty(4)
        zero = np.zeros(3)
        for k in range(lo, hi):
            Ak, ak, Ck, ck, Dk, dk = A[k], a[k], C[k], c[k], D[k], d[k]
            # 1. Every sample's whitened line rows, B (A p + a) - offset = (B A) p + (B a - offset).
            for r in range(4):
                for j in range(3):
                    M[r, j] = B[r, 0] * Ak[0, j] + B[r, 1] * Ak[1, j] + B[r, 2] * Ak[2, j]
                b[r] = B[r, 0] * ak[0] + B[r, 1] * ak[1] + B[r, 2] * ak[2] - offset[r]
            # Written out in scalars over the samples' coordinates apart (sx, sy, sz), the loop is one the compiler
            # turns into vector instructions: the same operations in the same order, so the same sums to the bit.
            m00, m01, m02, b0 = M[0, 0], M[0, 1], M[0, 2], b[0]
            m10, m11, m12, b1 = M[1, 0], M[1, 1], M[1, 2], b[1]
            m20, m21, m22, b2 = M[2, 0], M[2, 1], M[2, 2], b[2]
            m30, m31, m32, b3 = M[3, 0], M[3, 1], M[3, 2], b[3]
            for p in range(P):
                s0, s1, s2 = sx[p], sy[p], sz[p]
                v0 = m00 * s0 + m01 * s1 + m02 * s2 + b0
                v1 = m10 * s0 + m11 * s1 + m12 * s2 + b1
                v2 = m20 * s0 + m21 * s1 + m22 * s2 + b2
                v3 = m30 * s0 + m31 * s1 + m32 * s2 + b3
                line_cost[p] = 0.0 + v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3
            # 2. The tool's surface at the n_line samples nearest both lines; the best n_contact slid by one
            # linear step. A sample whose line cost alone is above the n_contact-th best score so far cannot be
            # among the best (the surface adds a square): its surface is not read. The n_contact least scores
            # are kept in order as they come (a later equal score after an earlier one, and not in at all when
            # the list is full): the shortlist a selection over them all in sample order gives, ties included.
            # First over every sample, with no shortlist by the lines: when no more than n_line samples have a
            # line cost at or below the shortlist's worst score, each sample in it is among the n_line nearest,
            # and so is every sample that could have displaced it: the shortlist is the n_line nearest's, to
            # the bit. Else (about 1 in 100 candidate-pokes of a trial) again over the n_line nearest alone.
            kept = _shortlist(P, near, line_cost, samples, Ak, ak, Ck, ck, tool_table, tool_origin, inv_t, t_hi,
                              sigma_s, least, best, False)
            if n_line < P:
                worst = least[n_contact - 1]
                within = 0
                for p in range(P):
                    within += line_cost[p] <= worst
                if within > n_line:
                    threshold = _kth_smallest(line_cost, n_line - 1, scratch)
                    filled = 0
                    for p in range(P):  # those below the n_line-th, then those at it, in sample order
                        if line_cost[p] < threshold:
                            near[filled] = p
                            filled += 1
                    for p in range(P):
                        if filled == n_line:
                            break
                        if line_cost[p] == threshold:
                            near[filled] = p
                            filled += 1
                    kept = _shortlist(n_line, near, line_cost, samples, Ak, ak, Ck, ck, tool_table, tool_origin,
                                      inv_t, t_hi, sigma_s, least, best, True)
            for j in range(n_contact):
                p = best[j]
                q0, q1, q2 = _affine(Ak, ak, samples[p, 0], samples[p, 1], samples[p, 2])
                n0, n1, n2 = _affine(Ak, zero, normals[p, 0], normals[p, 1], normals[p, 2])
                x0, x1, x2 = _affine(Ck, ck, q0, q1, q2)
                dist, g0, g1, g2 = grid_sample(tool_table, tool_origin, inv_t, t_hi[0], t_hi[1], t_hi[2],
                                         x0, x1, x2, True)
                for i in range(3):  # the tool's gradient in W: C^T grad_O
                    J[4, i] = (Ck[0, i] * g0 + Ck[1, i] * g1 + Ck[2, i] * g2) / sigma_s
                J[5, 0], J[5, 1], J[5, 2] = n0 / sigma_s, n1 / sigma_s, n2 / sigma_s
                for r in range(4):
                    J[r, 0], J[r, 1], J[r, 2] = B[r, 0], B[r, 1], B[r, 2]
                    r0[r] = B[r, 0] * q0 + B[r, 1] * q1 + B[r, 2] * q2 - offset[r]
                r0[4] = dist / sigma_s
                r0[5] = 0.0
                for u in range(3):
                    gu = 0.0
                    for r in range(6):
                        gu += J[r, u] * r0[r]
                    g[u] = gu
                    for v in range(3):
                        h = 0.0
                        for r in range(6):
                            h += J[r, u] * J[r, v]
                        H[u, v] = h + (1.0 / slide_sigma**2 if u == v else 0.0)
                e0, e1, e2 = _solve_spd3(H, g)
                slid[j, 0], slid[j, 1], slid[j, 2] = q0 - e0, q1 - e1, q2 - e2
                # 3. Exactly at the slid contact: both lines, both surfaces.
                total = 0.0
                for r in range(4):
                    v = B[r, 0] * slid[j, 0] + B[r, 1] * slid[j, 1] + B[r, 2] * slid[j, 2] - offset[r]
                    total += v * v
                total *= 0.5
                xt = _affine(Ck, ck, slid[j, 0], slid[j, 1], slid[j, 2])
                xp = _affine(Dk, dk, slid[j, 0], slid[j, 1], slid[j, 2])
                dt = grid_sample(tool_table, tool_origin, inv_t, t_hi[0], t_hi[1], t_hi[2],
                           xt[0], xt[1], xt[2], False)[0]
                dp = grid_sample(probe_table, probe_origin, inv_p, p_hi[0], p_hi[1], p_hi[2],
                           xp[0], xp[1], xp[2], False)[0]
                cost[j] = total + 0.5 * (dt / sigma_s) ** 2 + 0.5 * (dp / sigma_s) ** 2
                tool_O[j, 0], tool_O[j, 1], tool_O[j, 2] = xt
                probe_O[j, 0], probe_O[j, 1], probe_O[j, 2] = xp
            _smallest(cost, n_cone, top)
            for j in range(n_cone):
                t = top[j]
                out_cost[k, j] = cost[t]
                for i in range(3):
                    out_contact[k, j, i] = slid[t, i]
                    out_tool[k, j, i] = tool_O[t, i]
                    out_probe[k, j, i] = probe_O[t, i]


    @numba.njit(nogil=True, cache=True)
    def _penetration_kernel(points, G, g, tolerance, table, cells, origin, h, lo, hi, out):  # pragma: no cover - compiled
        """For candidates ``lo:hi``: ``out[k] += sum over points of max(depth - tolerance, 0) / tolerance``.
        A point outside the grid box, or in a cell with no corner inside (``cells``, ``GridSDF.inside_cells``),
        is at distance >= 0 and adds nothing: it is not read."""
        inv_h, hx, hy, hz = grid_box(table, origin, h)
        nx, ny, nz = table.shape[0], table.shape[1], table.shape[2]
        for k in range(lo, hi):
            total = 0.0
            for j in range(points.shape[0]):
                x0, x1, x2 = _affine(G[k], g[k], points[j, 0], points[j, 1], points[j, 2])
                qx, qy, qz, i, jj, m, fx, fy, fz = grid_cell(origin, inv_h, hx, hy, hz, nx, ny, nz, x0, x1, x2)
                if qx != x0 or qy != x1 or qz != x2 or cells[i, jj, m] == 0:
                    continue
                depth = -grid_sample(table, origin, inv_h, hx, hy, hz, x0, x1, x2, False)[0]
                if depth > tolerance:
                    total += depth - tolerance
            out[k] += total / tolerance


def available(objects: dict) -> bool:
    """Whether the kernel can stand in for the numpy path: numba, and grid SDFs for both objects."""
    return HAVE_NUMBA and all(isinstance(objects[arm].geometry.sdf, GridSDF) for arm in ("tool", "probe"))


def poke_contacts(samples, normals, A, a, C, c, D, d, B, offset, *, sigma_s: float, slide_sigma: float,
                  n_line: int, n_contact: int, n_cone: int, tool_sdf: GridSDF, probe_sdf: GridSDF):
    """One poke's ``n_cone`` best slid contacts for each of ``K`` candidate pose pairs.

    The candidates' frames come as affine maps, one per candidate ``k``: a probe sample
    ``p`` (O) lies in W at ``A[k] p + a[k]``; a W point ``x`` lies in the tool's O at
    ``C[k] x + c[k]`` and in the probe's at ``D[k] x + d[k]``. ``B`` ``(4, 3)`` and
    ``offset`` ``(4,)`` are both lines' whitened rows (a W point's rows are ``B x - offset``).

    Returns:
        ``contact (K, n_cone, 3)`` in W, the same points in the tool's and the probe's O,
        and ``cost (K, n_cone)``: both lines and both surfaces, whitened, halved (as
        :meth:`~multiscope.estimator.joint_search.PokeProfile.cost` before the cones).
    """
    K, P = len(A), len(samples)
    n_line = min(n_line, P)
    n_contact = min(n_contact, n_line)
    n_cone = min(n_cone, n_contact)
    out = (np.empty((K, n_cone, 3)), np.empty((K, n_cone, 3)), np.empty((K, n_cone, 3)), np.empty((K, n_cone)))
    f = np.ascontiguousarray
    args = (f(samples, dtype=float), f(normals, dtype=float), f(A, dtype=float), f(a, dtype=float),
            f(C, dtype=float), f(c, dtype=float), f(D, dtype=float), f(d, dtype=float),
            f(B, dtype=float), f(offset, dtype=float), float(sigma_s), float(slide_sigma),
            int(n_line), int(n_contact), int(n_cone),
            tool_sdf.table, tool_sdf.origin, tool_sdf.resolution, probe_sdf.table, probe_sdf.origin,
            probe_sdf.resolution)
    _split(_poke_kernel, args, K, out)
    return out


def _split(kernel, args, K, out):
    """Run ``kernel(*args, lo, hi, *out)`` over the candidates ``0:K``, split over a thread per core."""
    run_split(kernel, args, K, out, max(1, min(_sdf.WORKERS, K // _MIN_PER_THREAD)))


def add_penetration(out, points, G, g, *, tolerance: float, tool_sdf: GridSDF) -> None:
    """``out[k] +=`` the depth (in ``tolerance`` units) of ``points`` ``(Q, 3)`` beyond ``tolerance`` inside
    the tool, the points lying in the tool's O at ``G[k] p + g[k]`` for candidate ``k``
    (:meth:`~multiscope.estimator.joint_search.PokeProfile.penetration`, one poke)."""
    f = np.ascontiguousarray
    args = (f(points, dtype=float), f(G, dtype=float), f(g, dtype=float), float(tolerance),
            tool_sdf.table, tool_sdf.inside_cells, tool_sdf.origin, tool_sdf.resolution)
    _split(_penetration_kernel, args, len(G), (out,))
