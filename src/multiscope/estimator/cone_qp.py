"""The batched contact-wrench QP: CPFGrasp's measurement-model kernel.

For a contact-location particle (CLP) at ``r`` (metres, in the end-effector
frame E) with a linearised friction cone ``D = [d_1 .. d_n]`` (unit force
directions in E), the contact force is ``f = D alpha, alpha >= 0`` and the wrench
it puts on the hand (at E's origin, in E) is ``B alpha`` with
``B = [D; [r]x D]`` (6 x n). Given a measured wrench ``Gamma = [F; T]``
(N, N*m) and a whitening matrix ``W = Sigma_m^(-1/2)`` the kernel solves,
for every CLP at once::

    min_alpha  1/2 || W (B alpha - Gamma) ||^2     s.t.  alpha >= 0.

``B`` has rank <= 3 (a point force has three dimensions), so this n-variable
NNLS is degenerate. It is solved *exactly* in force space instead: with
``A(r) = [I; [r]x]`` (6 x 3), ``M = A^T W^T W A`` (3 x 3, positive definite)
and ``b = A^T W^T W Gamma``, minimise ``1/2 f^T M f - b^T f`` over the polyhedral
cone ``K = cone(d_1 .. d_n)``. With the Cholesky factor ``M = L L^T`` and
``g = L^T f`` this is the Euclidean projection of ``c = L^-1 b`` onto the cone
spanned by ``e_i = L^T d_i``. Its optimum is the best *feasible* point among

* the unconstrained optimum ``f* = M^-1 b`` (feasible when it lies in K),
* the optimum on each 2-D face ``span(d_i, d_i+1)`` (feasible when both
  coefficients are >= 0),
* the optimum on each ray ``d_i`` (coefficient clipped at 0, so always
  feasible; a clipped ray is the origin).

Each candidate is a closed form (a 2 x 2 or 1 x 1 solve), so the kernel has no
iterations and no tolerances, and vectorises over problems (a fixed loop over
chunks, none over problems). The optimal force is unique (``M`` is positive
definite); ``alpha`` is not when the optimum is interior, and is then fixed by a
documented decomposition (:func:`solve_contact_wrench`). The loss is computed
from the residual of the returned ``alpha``, never from a difference of
objective values, because it goes into an exponential.

Two backends run the same algorithm. The fast path is a compiled numba kernel,
one problem at a time (~4-5 million problems/s per thread, GIL-free, run on
Python threads). The reference is the same algorithm plainly vectorised with
numpy (:func:`_solve_reference`, ~0.5 million/s), short enough to check against
the derivation above; the tests hold both to ``scipy.optimize.nnls`` and to
each other. ``benchmarks/qp_throughput.py`` measures both against
``scipy.optimize.nnls`` and cvxpy one problem at a time.
"""

from __future__ import annotations

import os
import threading
import warnings
from dataclasses import dataclass

import numpy as np

from multiscope.models.sdf import run_split
from multiscope.threads import threads_from_environment

__all__ = [
    "ContactSolution",
    "friction_cone_generators",
    "solve_contact_wrench",
]

#: The least number of problems per numba thread, and the problems per chunk of
#: the numpy reference (small enough for its temporaries to stay in cache).
DEFAULT_CHUNK_SIZE = 4096


@dataclass(frozen=True)
class ContactSolution:
    """The solution of N contact-wrench QPs (all in the E frame, SI units).

    Attributes:
        alpha: ``(N, n_fc)`` non-negative generator coefficients (newtons per
            unit generator).
        force: ``(N, 3)`` contact force on the object, ``D alpha`` (N).
        predicted_wrench: ``(N, 6)`` wrench ``B alpha = [f; r x f]`` at E's
            origin (N, N*m).
        loss: ``(N,)`` ``1/2 ||W (B alpha - Gamma)||^2`` (dimensionless after
            whitening; with ``W = I``, in N^2 mixed with (N*m)^2).
    """

    alpha: np.ndarray
    force: np.ndarray
    predicted_wrench: np.ndarray
    loss: np.ndarray


# --------------------------------------------------------------------------
# Input checking
# --------------------------------------------------------------------------


def _as_float_array(name: str, value, shapes: tuple[tuple, ...]) -> np.ndarray:
    """``value`` as a float64 array of one of ``shapes`` (``None`` = any size), finite."""
    arr = np.asarray(value, dtype=np.float64)
    for shape in shapes:
        if arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape)):
            break
    else:
        wanted = " or ".join(str(tuple("N" if s is None else s for s in sh)) for sh in shapes)
        raise ValueError(f"{name}: expected shape {wanted}, got {arr.shape}")
    _check_finite(name, arr)
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    # A finite sum proves every entry finite; only if it is not (NaN, inf, or
    # an overflow of huge finite values) do we look entry by entry.
    if arr.size and not np.isfinite(arr.sum()):
        bad = ~np.isfinite(arr)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name}: non-finite value {arr[where]!r} at index {where}")


# --------------------------------------------------------------------------
# Friction cones
# --------------------------------------------------------------------------


def _tangent_basis(n: np.ndarray) -> tuple[tuple, tuple]:
    """Orthonormal tangents ``(t1, t2)`` with ``t1 x t2 = n`` for unit ``n`` ``(N, 3)``.

    Returned as component tuples ``((t1x, t1y, t1z), (t2x, t2y, t2z))`` of
    ``(N,)`` arrays. Branchless construction of Duff et al., "Building an
    Orthonormal Basis, Revisited" (JCGT 2017): exact for every unit normal, no
    near-parallel helper axis to fail on.
    """
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    sign = np.where(nz >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx), (b, sign + ny * ny * a, -ny)


def friction_cone_generators(inward_normals: np.ndarray, mu: float | np.ndarray, n_fc: int) -> np.ndarray:
    """Unit edges of the linearised (pyramidal) friction cone at each contact.

    Args:
        inward_normals: ``(N, 3)`` contact normals pointing into the object
            (any frame; normalised here, must be non-zero).
        mu: Coulomb friction coefficient, ``> 0``, one for all contacts or ``(N,)``
            one per contact; the pyramid's edges lie on the circular cone of
            half-angle ``atan(mu)`` (an inscribed pyramid).
        n_fc: number of edges, ``>= 3``.

    Returns:
        ``D`` of shape ``(N, n_fc, 3)``, in the normals' frame:
        ``d_k = cos(b) n + sin(b) (cos(phi_k) t1 + sin(phi_k) t2)`` with
        ``b = atan(mu)``, ``phi_k = 2 pi k / n_fc`` and ``(t1, t2, n)`` a
        right-handed orthonormal frame. Edges are in counter-clockwise order
        seen from the tip of ``n`` looking back, so consecutive pairs
        ``(d_k, d_k+1 mod n_fc)`` span the cone's faces and ``d_k x d_k+1``
        points into the cone.
    """
    normals = _as_float_array("inward_normals", inward_normals, ((None, 3),))
    mu = np.asarray(mu, dtype=float)
    if mu.ndim > 1 or (mu.ndim == 1 and mu.shape[0] != normals.shape[0]):
        raise ValueError(f"mu: expected one coefficient or one per contact ({normals.shape[0]}), got shape {mu.shape}")
    if not np.all(np.isfinite(mu)) or np.any(mu <= 0.0):
        raise ValueError(f"mu: expected finite friction coefficients > 0, got {mu if mu.ndim == 0 else mu.min()}")
    if int(n_fc) != n_fc or n_fc < 3:
        raise ValueError(f"n_fc: expected an integer >= 3, got {n_fc}")
    n_fc = int(n_fc)
    cos_b = 1.0 / np.sqrt(1.0 + mu * mu)
    sin_b = mu * cos_b
    phi = 2.0 * np.pi * np.arange(n_fc) / n_fc
    kernel = _generators_kernel()
    if kernel is not None and normals.shape[0]:
        D = np.empty((normals.shape[0], n_fc, 3))
        short = kernel(np.ascontiguousarray(normals), np.atleast_1d(cos_b), np.atleast_1d(sin_b), np.cos(phi),
                       np.sin(phi), D)
        if short >= 0:
            raise ValueError(f"inward_normals: row {short} has zero length")
        return D
    norms = np.linalg.norm(normals, axis=1)
    if normals.shape[0] and not np.all(norms > 0.0):
        i = int(np.argmin(norms))
        raise ValueError(f"inward_normals: row {i} has zero length")
    n = normals / norms[:, None] if normals.shape[0] else normals
    return _generators_reference(n, cos_b, sin_b, phi, mu.ndim)


def _generators_reference(n: np.ndarray, cos_b, sin_b, phi: np.ndarray, per_contact: int) -> np.ndarray:
    """:func:`friction_cone_generators`' edges from unit normals ``n`` (N, 3), plainly vectorised: the reference
    (and the path without numba) of the compiled :func:`_generators_kernel`, which does the same arithmetic a
    contact at a time."""
    n_fc = len(phi)
    t1, t2 = _tangent_basis(n)
    if not per_contact:
        ct, st = sin_b * np.cos(phi), sin_b * np.sin(phi)
    else:  # per contact: (N, n_fc)
        ct, st = sin_b[:, None] * np.cos(phi), sin_b[:, None] * np.sin(phi)
    cos_n = cos_b * n if not per_contact else cos_b[:, None] * n
    # One (N, n_fc) pass per component; unit to rounding (cos^2 + sin^2 = 1).
    D = np.empty((n.shape[0], n_fc, 3))
    comp = np.empty((n.shape[0], n_fc))
    for c in range(3):
        np.multiply(t1[c][:, None], ct, out=comp)
        comp += t2[c][:, None] * st
        comp += cos_n[:, c][:, None]
        D[:, :, c] = comp
    return D


# --------------------------------------------------------------------------
# The reference kernel: the algorithm above, plainly vectorised with numpy
# --------------------------------------------------------------------------


def _solve_reference(r, D, gamma, W):
    """Solve ``k`` QPs by the force-space algorithm of the module docstring.

    ``r`` ``(k, 3)``, ``D`` ``(k, n, 3)``, ``gamma`` ``(k, 6)`` and ``W`` ``(k, 6, 6)``, one
    of each per problem. Returns ``(alpha (k, n), force (k, 3), wrench (k, 6), loss (k,))``.
    Raises ``ValueError`` when a metric ``M`` is singular.
    """
    k, n = D.shape[:2]
    rows = np.arange(k)
    # A(r) = [I; [r]x], so that B alpha = A(r) D alpha; the metric M and linear term b.
    A = np.zeros((k, 6, 3))
    A[:, :3] = np.eye(3)
    A[:, 3:] = np.cross(np.eye(3), r[:, None, :])  # [r]x, whose row c is e_c x r
    WA = W @ A
    M = np.swapaxes(WA, 1, 2) @ WA
    b = np.einsum("kji,kj->ki", WA, np.einsum("kij,kj->ki", W, gamma))
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        singular = max(1, int(np.sum(np.linalg.eigvalsh(M)[:, 0] <= 0.0)))
        raise ValueError(
            "whitening: W A(r) must have full column rank (W nonsingular), "
            f"got a singular metric for {singular} problem(s)"
        ) from None
    c = np.linalg.solve(L, b[..., None])[..., 0]
    f_star = np.linalg.solve(np.swapaxes(L, 1, 2), c[..., None])[..., 0]  # the unconstrained optimum

    # Boundary candidates in whitened coordinates e_i = L^T d_i: each face (i, i+1) and each ray i.
    E = D @ L  # row i is e_i
    E_next = np.roll(E, -1, axis=1)
    g_i = np.sum(E * E, axis=2)  # e_i . e_i
    g_j = np.roll(g_i, -1, axis=1)
    g_ij = np.sum(E * E_next, axis=2)
    h_i = E @ c[..., None]  # e_i . c
    h_i = h_i[..., 0]
    h_j = np.roll(h_i, -1, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        # Face: 2 x 2 normal equations; (a, b) = (na, nb) / det; score = -2 x its objective.
        det = g_i * g_j - g_ij * g_ij
        na = g_j * h_i - g_ij * h_j
        nb = g_i * h_j - g_ij * h_i
        face_score = np.where(np.minimum(na, nb) < 0.0, -1.0, (na * h_i + nb * h_j) / det)
        ray_t = np.maximum(h_i, 0.0) / g_i  # clipped at 0: the origin
        ray_score = np.maximum(h_i, 0.0) ** 2 / g_i
    best = np.argmax(np.maximum(face_score, ray_score), axis=1)  # the first edge of the best score
    best_next = (best + 1) % n
    on_face = face_score[rows, best] >= ray_score[rows, best]

    # Interior: f* is in K iff det(d_i, d_i+1, f*) = m_i . f* has the cone's orientation for every i.
    m = np.cross(D, np.roll(D, -1, axis=1))  # (k, n, 3)
    side = np.einsum("kij,kj->ki", m, f_star)
    orient = np.einsum("kj,kj->k", m[:, 0], D[:, 2])
    inside = np.where(orient > 0.0, side.min(axis=1) >= 0.0, side.max(axis=1) <= 0.0)

    alpha = np.zeros((k, n))
    face = on_face & ~inside
    ray = ~on_face & ~inside
    alpha[rows[face], best[face]] = (na / det)[rows[face], best[face]]
    alpha[rows[face], best_next[face]] = (nb / det)[rows[face], best[face]]
    alpha[rows[ray], best[ray]] = ray_t[rows[ray], best[ray]]
    # Interior optimum, a fixed decomposition: with s = sum_i d_i, walk from f* away from s to the
    # first face plane (j, j+1): f* = t s + a d_j + b d_j+1, so alpha = t (1, .., 1) + a e_j + b e_j+1.
    ii = rows[inside]
    if ii.size:
        s = D[ii].sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = side[ii] / np.einsum("kij,kj->ki", m[ii], s)
        j = np.argmin(ratio, axis=1)
        jn = (j + 1) % n
        step = np.maximum(ratio[np.arange(ii.size), j], 0.0)
        p = f_star[ii] - step[:, None] * s
        d_j, d_jn, m_j = D[ii, j], D[ii, jn], m[ii, j]
        mm = np.sum(m_j * m_j, axis=1)
        a = np.sum(np.cross(p, d_jn) * m_j, axis=1) / mm
        b_ = np.sum(np.cross(d_j, p) * m_j, axis=1) / mm
        alpha[ii] = step[:, None]
        alpha[ii, j] = np.maximum(step + a, 0.0)
        alpha[ii, jn] = np.maximum(step + b_, 0.0)

    # Force, predicted wrench and exact loss, all from the returned alpha.
    force = np.einsum("kn,knj->kj", alpha, D)
    wrench = np.concatenate([force, np.cross(r, force)], axis=1)
    residual = np.einsum("kij,kj->ki", W, wrench - gamma)
    loss = 0.5 * np.sum(residual * residual, axis=1)
    return alpha, force, wrench, loss


# --------------------------------------------------------------------------
# Optional numba kernel: the same algorithm, one problem at a time, compiled
# --------------------------------------------------------------------------

_NUMBA_KERNEL = None  # None: not tried yet; False: unavailable; else the compiled kernel
_NUMBA_LOCK = threading.Lock()


def _numba_kernel():
    """The compiled per-problem kernel (built on first use; None without numba).

    It follows :func:`_solve_reference` step by step (same candidates, same
    tie-breaking, same interior decomposition), so the two backends agree to
    rounding.
    """
    with _NUMBA_LOCK:
        if _NUMBA_KERNEL is None:
            _build_numba_kernel()
        return _NUMBA_KERNEL or None


_GENERATORS_KERNEL = None  # as _NUMBA_KERNEL, for the friction cones' edges
_GENERATORS_LOCK = threading.Lock()  # its own: the QP kernel's build calls friction_cone_generators


def _generators_kernel():
    """The compiled :func:`_generators_reference` (built on first use; None without numba).

    CPFGrasp builds the cones of every CLP at every step (thousands of contacts a call), where
    numpy's dozen ``(N, n_fc)`` temporaries took as long as the QP itself. This writes each edge
    once, with the reference's operations in its order (Duff et al.'s basis, then
    ``(t1 cos + t2 sin) + cos_b n``), so the two agree to rounding.
    """
    global _GENERATORS_KERNEL
    with _GENERATORS_LOCK:
        if _GENERATORS_KERNEL is None:
            try:
                import numba
            except ImportError:
                _GENERATORS_KERNEL = False
                return None

            @numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
            def generators(normals, cos_b, sin_b, cos_phi, sin_phi, D):  # pragma: no cover - compiled
                # Returns the first row of zero length (then D is unfinished), or -1.
                shared = cos_b.shape[0] == 1
                for i in range(normals.shape[0]):
                    x, y, z = normals[i, 0], normals[i, 1], normals[i, 2]
                    norm = np.sqrt(x * x + y * y + z * z)  # np.linalg.norm's sum, in its order
                    if not norm > 0.0:
                        return i
                    nx, ny, nz = x / norm, y / norm, z / norm
                    sign = 1.0 if nz >= 0.0 else -1.0
                    a = -1.0 / (sign + nz)
                    b = nx * ny * a
                    t1x, t1y, t1z = 1.0 + sign * nx * nx * a, sign * b, -sign * nx
                    t2x, t2y, t2z = b, sign + ny * ny * a, -ny
                    cb = cos_b[0] if shared else cos_b[i]
                    sb = sin_b[0] if shared else sin_b[i]
                    cnx, cny, cnz = cb * nx, cb * ny, cb * nz
                    for k in range(cos_phi.shape[0]):
                        ct = sb * cos_phi[k]
                        st = sb * sin_phi[k]
                        D[i, k, 0] = t1x * ct + t2x * st + cnx
                        D[i, k, 1] = t1y * ct + t2y * st + cny
                        D[i, k, 2] = t1z * ct + t2z * st + cnz
                return -1

            _GENERATORS_KERNEL = generators
        return _GENERATORS_KERNEL or None


def _build_numba_kernel() -> None:
    global _NUMBA_KERNEL
    try:
        import numba
    except ImportError:
        _NUMBA_KERNEL = False
        return

    # Serial and GIL-free: the caller runs it on slices in its own threads
    # (no OpenMP pool, so it is fork-safe and thread-safe).
    @numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
    def kernel(r, D, gamma, W, lo, hi, alpha, force, wrench, loss):  # pragma: no cover - compiled
        n = D.shape[1]
        shared_g = gamma.shape[0] == 1
        shared_w = W.shape[0] == 1
        ex = np.empty(n + 1)
        ey = np.empty(n + 1)
        ez = np.empty(n + 1)
        g = np.empty(n + 1)
        h = np.empty(n + 1)
        WA = np.empty((6, 3))
        Wg = np.empty(6)
        res = np.empty(6)
        for q in range(lo, hi):
            Wq = W[0] if shared_w else W[q]
            gq = gamma[0] if shared_g else gamma[q]
            rx, ry, rz = r[q, 0], r[q, 1], r[q, 2]
            # W A(r), A = [I; [r]x], and W Gamma.
            for i in range(6):
                w0, w1, w2, w3, w4, w5 = Wq[i, 0], Wq[i, 1], Wq[i, 2], Wq[i, 3], Wq[i, 4], Wq[i, 5]
                WA[i, 0] = w0 + w4 * rz - w5 * ry
                WA[i, 1] = w1 - w3 * rz + w5 * rx
                WA[i, 2] = w2 + w3 * ry - w4 * rx
                Wg[i] = w0 * gq[0] + w1 * gq[1] + w2 * gq[2] + w3 * gq[3] + w4 * gq[4] + w5 * gq[5]
            m11 = m22 = m33 = m12 = m13 = m23 = 0.0
            bx = by = bz = 0.0
            for i in range(6):
                a0, a1, a2 = WA[i, 0], WA[i, 1], WA[i, 2]
                m11 += a0 * a0
                m22 += a1 * a1
                m33 += a2 * a2
                m12 += a0 * a1
                m13 += a0 * a2
                m23 += a1 * a2
                bx += a0 * Wg[i]
                by += a1 * Wg[i]
                bz += a2 * Wg[i]
            # Cholesky M = L L^T.
            l11 = np.sqrt(m11)
            l21 = m12 / l11
            l31 = m13 / l11
            l22 = np.sqrt(m22 - l21 * l21)
            l32 = (m23 - l31 * l21) / l22
            l33 = np.sqrt(m33 - l31 * l31 - l32 * l32)
            if not (l11 > 0.0 and l22 > 0.0 and l33 > 0.0 and np.isfinite(l33)):
                loss[q] = np.nan  # reported by the caller
                continue
            c1 = bx / l11
            c2 = (by - l21 * c1) / l22
            c3 = (bz - l31 * c1 - l32 * c2) / l33
            fs3 = c3 / l33
            fs2 = (c2 - l32 * fs3) / l22
            fs1 = (c1 - l21 * fs2 - l31 * fs3) / l11
            for i in range(n + 1):
                ii = i if i < n else 0
                dx, dy, dz = D[q, ii, 0], D[q, ii, 1], D[q, ii, 2]
                ex[i] = dx * l11 + dy * l21 + dz * l31
                ey[i] = dy * l22 + dz * l32
                ez[i] = dz * l33
                g[i] = ex[i] * ex[i] + ey[i] * ey[i] + ez[i] * ez[i]
                h[i] = ex[i] * c1 + ey[i] * c2 + ez[i] * c3
            # Faces and rays; best = first edge with the largest score.
            best_v = -np.inf
            best = 0
            best_face = False
            best_a = best_b = best_t = 0.0
            for i in range(n):
                gij = ex[i] * ex[i + 1] + ey[i] * ey[i + 1] + ez[i] * ez[i + 1]
                det = g[i] * g[i + 1] - gij * gij
                na = g[i + 1] * h[i] - gij * h[i + 1]
                nb = g[i] * h[i + 1] - gij * h[i]
                sf = (na * h[i] + nb * h[i + 1]) / det
                if min(na, nb) < 0.0:
                    sf = -1.0
                hp = max(h[i], 0.0)
                sr = hp * hp / g[i]
                v = max(sf, sr)
                if v > best_v:
                    best_v = v
                    best = i
                    best_face = sf >= sr
                    inv = 1.0 / det
                    best_a = na * inv
                    best_b = nb * inv
                    best_t = hp / g[i]
            # Interior test: det(d_i, d_i+1, f*) of one sign for all i.
            d0x, d0y, d0z = D[q, 0, 0], D[q, 0, 1], D[q, 0, 2]
            d1x, d1y, d1z = D[q, 1, 0], D[q, 1, 1], D[q, 1, 2]
            mx = d0y * d1z - d0z * d1y
            my = d0z * d1x - d0x * d1z
            mz = d0x * d1y - d0y * d1x
            orient = mx * D[q, 2, 0] + my * D[q, 2, 1] + mz * D[q, 2, 2]
            side_min = np.inf
            side_max = -np.inf
            for i in range(n):
                j = i + 1 if i + 1 < n else 0
                ax, ay, az = D[q, i, 0], D[q, i, 1], D[q, i, 2]
                cx, cy, cz = D[q, j, 0], D[q, j, 1], D[q, j, 2]
                mx = ay * cz - az * cy
                my = az * cx - ax * cz
                mz = ax * cy - ay * cx
                side = mx * fs1 + my * fs2 + mz * fs3
                side_min = min(side_min, side)
                side_max = max(side_max, side)
            inside = side_min >= 0.0 if orient > 0.0 else side_max <= 0.0
            for i in range(n):
                alpha[q, i] = 0.0
            if inside:
                sx = sy = sz = 0.0
                for i in range(n):
                    sx += D[q, i, 0]
                    sy += D[q, i, 1]
                    sz += D[q, i, 2]
                best_r = np.inf
                jb = 0
                for i in range(n):
                    j = i + 1 if i + 1 < n else 0
                    ax, ay, az = D[q, i, 0], D[q, i, 1], D[q, i, 2]
                    cx, cy, cz = D[q, j, 0], D[q, j, 1], D[q, j, 2]
                    mx = ay * cz - az * cy
                    my = az * cx - ax * cz
                    mz = ax * cy - ay * cx
                    ratio = (mx * fs1 + my * fs2 + mz * fs3) / (mx * sx + my * sy + mz * sz)
                    if ratio < best_r:
                        best_r = ratio
                        jb = i
                jn = jb + 1 if jb + 1 < n else 0
                step = max(best_r, 0.0)
                px, py, pz = fs1 - step * sx, fs2 - step * sy, fs3 - step * sz
                ax, ay, az = D[q, jb, 0], D[q, jb, 1], D[q, jb, 2]
                cx, cy, cz = D[q, jn, 0], D[q, jn, 1], D[q, jn, 2]
                mx = ay * cz - az * cy
                my = az * cx - ax * cz
                mz = ax * cy - ay * cx
                mm = mx * mx + my * my + mz * mz
                qx, qy, qz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx
                a = (qx * mx + qy * my + qz * mz) / mm
                qx, qy, qz = ay * pz - az * py, az * px - ax * pz, ax * py - ay * px
                b = (qx * mx + qy * my + qz * mz) / mm
                for i in range(n):
                    alpha[q, i] = step
                alpha[q, jb] = max(alpha[q, jb] + a, 0.0)
                alpha[q, jn] = max(alpha[q, jn] + b, 0.0)
            elif best_face:
                alpha[q, best] = best_a
                alpha[q, best + 1 if best + 1 < n else 0] = best_b
            else:
                alpha[q, best] = best_t
            # Force, wrench and loss from alpha.
            fx = fy = fz = 0.0
            for i in range(n):
                fx += alpha[q, i] * D[q, i, 0]
                fy += alpha[q, i] * D[q, i, 1]
                fz += alpha[q, i] * D[q, i, 2]
            force[q, 0], force[q, 1], force[q, 2] = fx, fy, fz
            wrench[q, 0], wrench[q, 1], wrench[q, 2] = fx, fy, fz
            wrench[q, 3] = ry * fz - rz * fy
            wrench[q, 4] = rz * fx - rx * fz
            wrench[q, 5] = rx * fy - ry * fx
            for i in range(6):
                res[i] = wrench[q, i] - gq[i]
            total = 0.0
            for i in range(6):
                s = 0.0
                for j in range(6):
                    s += Wq[i, j] * res[j]
                total += s * s
                loss[q] = 0.5 * total

    # Compile (or load from cache) now, on a tiny problem, so that a numba that
    # cannot build the kernel sends "auto" to numpy instead of failing later.
    try:
        D = friction_cone_generators(np.array([[0.0, 0.0, 1.0]]), 0.5, 4)
        out = (np.empty((1, 4)), np.empty((1, 3)), np.empty((1, 6)), np.empty(1))
        kernel(np.zeros((1, 3)), D, np.ones((1, 6)), np.eye(6)[None], 0, 1, *out)
    except Exception as exc:  # numba's own errors: fall back to the numpy reference
        warnings.warn(f"cone_qp: numba kernel unavailable ({exc!r}); using numpy", RuntimeWarning, stacklevel=4)
        _NUMBA_KERNEL = False
        return
    _NUMBA_KERNEL = kernel


def solve_contact_wrench(
    points_E: np.ndarray,
    generators: np.ndarray,
    wrench_E: np.ndarray,
    whitening: np.ndarray | None = None,
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    workers: int | None = None,
    backend: str = "auto",
) -> ContactSolution:
    """Solve N contact-wrench QPs ``min_a 1/2 ||W (B a - Gamma)||^2, a >= 0`` exactly.

    ``B = [D; [r]x D]`` (6 x n_fc) per problem. Solved in force space (see the
    module docstring): exact up to rounding, no iterations, no tolerances.

    Args:
        points_E: ``(N, 3)`` contact points ``r`` in E (m).
        generators: ``(N, n_fc, 3)`` friction-cone edges in E, ``n_fc >= 3``,
            in cyclic order around the cone (consecutive pairs span its faces;
            either orientation), spanning a pointed convex cone — e.g. from
            :func:`friction_cone_generators`. Not necessarily unit.
        wrench_E: measured wrench ``Gamma = [F; T]`` at E's origin in E
            (N, N*m): ``(6,)`` shared by all problems, or ``(N, 6)``.
        whitening: ``W = Sigma_m^(-1/2)``: ``None`` (identity), ``(6, 6)``
            shared, or ``(N, 6, 6)``. ``W A(r)`` must have full column rank
            (true for any nonsingular ``W``).
        chunk_size: the least number of problems per numba thread, and the
            problems per chunk of the numpy reference (which bounds its
            memory). Results do not depend on it.
        workers: numba threads; ``None``: one per CPU (``MULTISCOPE_THREADS`` caps it). The numpy reference
            runs on one thread. Results do not depend on it.
        backend: ``"numba"`` (the fast path: a compiled per-problem kernel,
            serial and GIL-free, run on ``workers`` Python threads, so fork-
            and thread-safe; it compiles once per machine, ~5 s, then loads
            from numba's cache in ~0.5 s), ``"numpy"`` (the reference: the
            same algorithm, plainly vectorised), or ``"auto"`` (numba when it
            compiles, else numpy). The backends agree to rounding; the tests
            hold both to ``scipy.optimize.nnls`` within 1e-8 and to each other
            within 1e-9 relative.

    Returns:
        :class:`ContactSolution`. ``alpha >= 0`` always; ``force = D alpha`` and
        ``predicted_wrench = B alpha`` are computed from the returned ``alpha``
        and ``loss`` from that residual directly. When the optimum lies on a
        face or ray, ``alpha`` has one or two non-zero entries. When it is
        interior (then ``alpha`` is not unique), ``alpha = t 1 + a e_j + b
        e_j+1`` with ``s = sum_i d_i``: ``t >= 0`` the largest step for which
        ``f* - t s`` stays in K, and ``(a, b) >= 0`` the coordinates of that
        point on the face ``(j, j+1)`` it reaches. A zero wrench gives
        ``alpha = 0`` and loss 0; a wrench no cone force can push towards gives
        ``alpha = 0`` and loss ``1/2 ||W Gamma||^2``. ``N = 0`` gives empty
        arrays.

    Raises:
        ValueError: a bad shape, a non-finite entry (the message names the
            argument), or a singular metric.
    """
    gens = _as_float_array("generators", generators, ((None, None, 3),))
    N, n = gens.shape[0], gens.shape[1]
    if n < 3:
        raise ValueError(f"generators: expected n_fc >= 3 edges per cone, got shape {gens.shape}")
    pts = _as_float_array("points_E", points_E, ((N, 3),))
    gamma = _as_float_array("wrench_E", wrench_E, ((6,), (N, 6)))
    W = None
    if whitening is not None:
        W = _as_float_array("whitening", whitening, ((6, 6), (N, 6, 6)))
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size: expected >= 1, got {chunk_size}")
    chunk_size = int(chunk_size)

    alpha = np.empty((N, n))
    force = np.empty((N, 3))
    wrench = np.empty((N, 6))
    loss = np.empty((N,))
    if N == 0:
        return ContactSolution(alpha, force, wrench, loss)

    if backend not in ("numpy", "numba", "auto"):
        raise ValueError(f"backend: expected 'numpy', 'numba' or 'auto', got {backend!r}")
    kernel = _numba_kernel() if backend in ("numba", "auto") else None
    if backend == "numba" and kernel is None:
        raise ValueError("backend: 'numba' requested but numba is not installed")
    if kernel is not None:
        return _solve_numba(kernel, pts, gens, gamma, W, chunk_size, workers, alpha, force, wrench, loss)
    # The reference, chunk by chunk (its temporaries are a few times the chunk's inputs).
    gamma_all = np.broadcast_to(gamma, (N, 6))
    W_all = np.broadcast_to(np.eye(6) if W is None else W, (N, 6, 6))
    for lo in range(0, N, chunk_size):
        hi = min(lo + chunk_size, N)
        alpha[lo:hi], force[lo:hi], wrench[lo:hi], loss[lo:hi] = _solve_reference(
            pts[lo:hi], gens[lo:hi], gamma_all[lo:hi], W_all[lo:hi]
        )
    return ContactSolution(alpha, force, wrench, loss)


def _solve_numba(kernel, pts, gens, gamma, W, chunk_size, workers, alpha, force, wrench, loss):
    N = pts.shape[0]
    args = (
        np.ascontiguousarray(pts),
        np.ascontiguousarray(gens),
        np.ascontiguousarray(gamma.reshape(-1, 6)),
        np.ascontiguousarray(np.eye(6)[None] if W is None else W.reshape(-1, 6, 6)),
    )
    outs = (alpha, force, wrench, loss)
    n_workers = threads_from_environment(os.cpu_count() or 1) if workers is None else max(1, int(workers))
    n_workers = max(1, min(n_workers, N // chunk_size))
    # The process's thread pool (multiscope.models.sdf.thread_pool), not a new one a call: CPFGrasp solves
    # thousands of problems at every SCOPE step, and starting threads cost a third of the solve.
    run_split(kernel, args, N, outs, n_workers)
    bad = np.isnan(loss)
    if bad.any():
        raise ValueError(
            "whitening: W A(r) must have full column rank (W nonsingular), "
            f"got a singular metric for {int(np.sum(bad))} problem(s)"
        )
    return ContactSolution(alpha, force, wrench, loss)
