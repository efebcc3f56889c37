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

Two backends run the same algorithm: a numpy kernel (the reference:
edge-major, cache-blocked chunks of ``DEFAULT_CHUNK_SIZE`` problems, ~1.5-2
million problems/s on one core of a 2-core EPYC) and, when numba is installed,
a compiled per-problem kernel (~4-5 million/s per thread, GIL-free, run on
Python threads). ``benchmarks/qp_throughput.py`` measures both against
``scipy.optimize.nnls`` and cvxpy one problem at a time.
"""

from __future__ import annotations

import os
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ContactSolution",
    "friction_cone_generators",
    "solve_contact_wrench",
]

#: Problems per chunk of the numpy kernel: small enough for its temporaries to
#: stay in cache, large enough to amortise numpy's per-call overhead (measured).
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
    norms = np.linalg.norm(normals, axis=1)
    if normals.shape[0] and not np.all(norms > 0.0):
        i = int(np.argmin(norms))
        raise ValueError(f"inward_normals: row {i} has zero length")
    n = normals / norms[:, None] if normals.shape[0] else normals
    t1, t2 = _tangent_basis(n)
    cos_b = 1.0 / np.sqrt(1.0 + mu * mu)
    sin_b = mu * cos_b
    phi = 2.0 * np.pi * np.arange(n_fc) / n_fc
    if mu.ndim == 0:
        ct, st = sin_b * np.cos(phi), sin_b * np.sin(phi)
    else:  # per contact: (N, n_fc)
        ct, st = sin_b[:, None] * np.cos(phi), sin_b[:, None] * np.sin(phi)
    cos_n = cos_b * n if mu.ndim == 0 else cos_b[:, None] * n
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
# The QP
# --------------------------------------------------------------------------


def _metric_coefficients(P: np.ndarray) -> np.ndarray:
    """``C`` ``(10, 6)`` with ``M6(r) = phi(r) @ C`` for a shared precision ``P = W^T W``.

    ``M(r) = A(r)^T P A(r)`` is quadratic in ``r``; ``phi(r) = (1, r1, r2, r3,
    r1^2, r2^2, r3^2, r1 r2, r1 r3, r2 r3)`` and ``M6 = (M11, M22, M33, M12,
    M13, M23)``.
    """
    A0 = np.vstack([np.eye(3), np.zeros((3, 3))])
    Aa = []
    for a in range(3):
        e = np.zeros(3)
        e[a] = 1.0
        Aa.append(np.vstack([np.zeros((3, 3)), _skew(e)]))
    mats = [A0.T @ P @ A0]
    mats += [A0.T @ P @ Aa[a] + Aa[a].T @ P @ A0 for a in range(3)]
    mats += [Aa[a].T @ P @ Aa[a] for a in range(3)]
    mats += [Aa[a].T @ P @ Aa[b] + Aa[b].T @ P @ Aa[a] for a, b in ((0, 1), (0, 2), (1, 2))]
    iu = ([0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2])
    return np.array([m[iu] for m in mats])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _monomials(r: np.ndarray) -> np.ndarray:
    """``phi(r)`` ``(k, 10)`` for points ``(k, 3)`` (see :func:`_metric_coefficients`)."""
    k = r.shape[0]
    phi = np.empty((k, 10))
    phi[:, 0] = 1.0
    phi[:, 1:4] = r
    np.multiply(r, r, out=phi[:, 4:7])
    np.multiply(r[:, 0], r[:, 1], out=phi[:, 7])
    np.multiply(r[:, 0], r[:, 2], out=phi[:, 8])
    np.multiply(r[:, 1], r[:, 2], out=phi[:, 9])
    return phi


def _cross_cols(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


class _Workspace:
    """Scratch buffers for chunks of up to ``k_max`` problems with ``n`` edges.

    Every per-edge temporary lives here, edge-major (``(n, k)``: one long
    contiguous row per edge), so a chunk allocates almost nothing, its working
    set stays in cache and every ufunc runs long inner loops. Generator arrays
    have ``n + 1`` rows, the last repeating edge 0, so that ``[:n]`` and
    ``[1:]`` are the two edges of every face without a copy. ``view`` hands
    out C-contiguous arrays for the chunk's own ``k``, so flat indexing works.
    """

    _SHAPES = {
        "d": ("n1", 3),  # generators d_i (edge, xyz, problem)
        "e": (3, "n1"),  # whitened generators L^T d_i, later f* x d_i
        "g": ("n1",),  # e_i . e_i
        "h": ("n1",),  # e_i . c = d_i . b
        "t": ("n1",),
        "gij": ("n",),  # e_i . e_i+1
        "det": ("n",),
        "na": ("n",),
        "nb": ("n",),
        "sf": ("n",),  # face scores, larger is better
        "sr": ("n",),  # ray scores
        "side": ("n",),  # det(d_i, d_i+1, f*)
        "alpha": ("n",),
    }

    def __init__(self, k_max: int, n: int):
        self.n = n
        self._store = {}
        for name, shape in self._SHAPES.items():
            size = int(np.prod([self._dim(s) for s in shape])) * k_max
            self._store[name] = np.empty(size)
        self._mask = np.empty(n * k_max, dtype=bool)

    def _dim(self, s):
        return {"n": self.n, "n1": self.n + 1}.get(s, s)

    def view(self, name: str, k: int) -> np.ndarray:
        shape = tuple(self._dim(s) for s in self._SHAPES[name]) + (k,)
        return self._store[name][: int(np.prod(shape))].reshape(shape)

    def mask(self, k: int) -> np.ndarray:
        return self._mask[: self.n * k].reshape(self.n, k)


def _solve_chunk(r, D, gamma, W, P, coef, ws, out_alpha, out_force, out_wrench, out_loss):
    """Solve one chunk of ``k`` problems, writing into the ``out_*`` views.

    ``r`` (k, 3); ``D`` (k, n, 3); ``gamma`` (6,) or (k, 6); ``W`` None, (6, 6)
    or (k, 6, 6); ``P`` the shared precision ``W^T W`` (or None); ``coef`` the
    shared metric coefficients (or None when ``W`` is per problem); ``ws`` a
    :class:`_Workspace` with at least ``k`` columns.
    """
    k, n = D.shape[0], D.shape[1]
    mul, add, sub = np.multiply, np.add, np.subtract
    rx, ry, rz = np.ascontiguousarray(r.T)

    # Metric M = A^T P A (6 unique entries, rows) and linear term b = A^T P Gamma.
    if W is None or W.ndim == 2:
        phi = np.empty((10, k))
        phi[0] = 1.0
        phi[1], phi[2], phi[3] = rx, ry, rz
        mul(rx, rx, out=phi[4])
        mul(ry, ry, out=phi[5])
        mul(rz, rz, out=phi[6])
        mul(rx, ry, out=phi[7])
        mul(rx, rz, out=phi[8])
        mul(ry, rz, out=phi[9])
        m11, m22, m33, m12, m13, m23 = coef.T @ phi
        if gamma.ndim == 1:
            p = gamma if P is None else P @ gamma
            p = p[:, None]
        else:
            p = (gamma @ P).T if P is not None else gamma.T  # P symmetric
        # b = p_top + [r]x^T p_bot = p_top - r x p_bot
        cx, cy, cz = _cross_cols(rx, ry, rz, p[3], p[4], p[5])
        bx, by, bz = p[0] - cx, p[1] - cy, p[2] - cz
    else:
        A = np.zeros((k, 6, 3))
        A[:, 0, 0] = A[:, 1, 1] = A[:, 2, 2] = 1.0
        A[:, 3, 1], A[:, 3, 2] = -rz, ry
        A[:, 4, 0], A[:, 4, 2] = rz, -rx
        A[:, 5, 0], A[:, 5, 1] = -ry, rx
        WA = np.einsum("kij,kjl->kil", W, A)
        Mfull = np.einsum("kji,kjl->ilk", WA, WA)
        g_w = np.einsum("kij,kj->ki", W, np.broadcast_to(gamma, (k, 6)))
        bx, by, bz = np.einsum("kji,kj->ik", WA, g_w)
        m11, m22, m33 = Mfull[0, 0], Mfull[1, 1], Mfull[2, 2]
        m12, m13, m23 = Mfull[0, 1], Mfull[0, 2], Mfull[1, 2]

    # Cholesky M = L L^T.
    with np.errstate(invalid="ignore", divide="ignore"):
        l11 = np.sqrt(m11)
        l21 = m12 / l11
        l31 = m13 / l11
        l22 = np.sqrt(m22 - l21 * l21)
        l32 = (m23 - l31 * l21) / l22
        l33 = np.sqrt(m33 - l31 * l31 - l32 * l32)
    pivots_ok = np.isfinite(l33) & (l11 > 0) & (l22 > 0) & (l33 > 0)
    if not np.all(pivots_ok):
        raise ValueError(
            "whitening: W A(r) must have full column rank (W nonsingular), "
            f"got a singular metric for {int(np.sum(~pivots_ok))} problem(s)"
        )
    # c = L^-1 b; f* = L^-T c is the unconstrained optimum.
    c1 = bx / l11
    c2 = (by - l21 * c1) / l22
    c3 = (bz - l31 * c1 - l32 * c2) / l33
    fs3 = c3 / l33
    fs2 = (c2 - l32 * fs3) / l22
    fs1 = (c1 - l21 * fs2 - l31 * fs3) / l11

    # Generators, edge-major, edge 0 repeated at the end.
    d = ws.view("d", k)
    np.copyto(d[:n], D.reshape(k, 3 * n).T.reshape(n, 3, k))
    np.copyto(d[n], d[0])
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    t = ws.view("t", k)
    # Whitened generators e = L^T d, their Gram entries and h = e . c.
    ex, ey, ez = ws.view("e", k)
    mul(dx, l11, out=ex)
    mul(dy, l21, out=t)
    add(ex, t, out=ex)
    mul(dz, l31, out=t)
    add(ex, t, out=ex)
    mul(dy, l22, out=ey)
    mul(dz, l32, out=t)
    add(ey, t, out=ey)
    mul(dz, l33, out=ez)
    g = ws.view("g", k)
    mul(ex, ex, out=g)
    mul(ey, ey, out=t)
    add(g, t, out=g)
    mul(ez, ez, out=t)
    add(g, t, out=g)
    h = ws.view("h", k)
    mul(ex, c1, out=h)
    mul(ey, c2, out=t)
    add(h, t, out=h)
    mul(ez, c3, out=t)
    add(h, t, out=h)
    t = t[:n]
    gi, gj, hi, hj = g[:n], g[1:], h[:n], h[1:]
    gij = ws.view("gij", k)
    mul(ex[:n], ex[1:], out=gij)
    mul(ey[:n], ey[1:], out=t)
    add(gij, t, out=gij)
    mul(ez[:n], ez[1:], out=t)
    add(gij, t, out=gij)

    # Faces: 2x2 normal equations G (a, b) = (h_i, h_j); (a, b) = (na, nb) / det.
    # Score = h^T G^-1 h = -2 x (objective at the face optimum), >= 0.
    det, na, nb = ws.view("det", k), ws.view("na", k), ws.view("nb", k)
    mul(gi, gj, out=det)
    mul(gij, gij, out=t)
    sub(det, t, out=det)
    mul(gj, hi, out=na)
    mul(gij, hj, out=t)
    sub(na, t, out=na)
    mul(gi, hj, out=nb)
    mul(gij, hi, out=t)
    sub(nb, t, out=nb)
    sf, sr = ws.view("sf", k), ws.view("sr", k)
    mul(na, hi, out=sf)
    mul(nb, hj, out=t)
    add(sf, t, out=sf)
    np.divide(sf, det, out=sf)
    mask = ws.mask(k)
    np.minimum(na, nb, out=t)
    np.less(t, 0.0, out=mask)
    np.copyto(sf, -1.0, where=mask)  # infeasible face
    # Rays, clipped at 0 (the origin): score = max(h_i, 0)^2 / g_ii.
    np.maximum(hi, 0.0, out=sr)
    mul(sr, sr, out=sr)
    np.divide(sr, gi, out=sr)
    # Best boundary candidate: edge j's face (j, j+1) or its ray.
    np.maximum(sf, sr, out=t)
    best = np.argmax(t, axis=0)
    cols = np.arange(k)
    flat = best * k + cols  # index into an (n, k) array
    on_face = sf.reshape(-1)[flat] >= sr.reshape(-1)[flat]

    # Interior: f* in K iff det(d_i, d_i+1, f*) = m_i . f*, m_i = d_i x d_i+1,
    # has the cone's orientation for every face i.
    mx, my, mz = ws.view("e", k)[:, :n]  # e is no longer needed
    dxi, dyi, dzi = dx[:n], dy[:n], dz[:n]
    dxj, dyj, dzj = dx[1:], dy[1:], dz[1:]
    mul(dyi, dzj, out=mx)
    mul(dzi, dyj, out=t)
    sub(mx, t, out=mx)
    mul(dzi, dxj, out=my)
    mul(dxi, dzj, out=t)
    sub(my, t, out=my)
    mul(dxi, dyj, out=mz)
    mul(dyi, dxj, out=t)
    sub(mz, t, out=mz)
    side = ws.view("side", k)
    mul(mx, fs1, out=side)
    mul(my, fs2, out=t)
    add(side, t, out=side)
    mul(mz, fs3, out=t)
    add(side, t, out=side)
    orient = mx[0] * dx[2] + my[0] * dy[2] + mz[0] * dz[2]
    lo_side = np.min(side, axis=0)
    hi_side = np.max(side, axis=0)
    inside = np.where(orient > 0.0, lo_side >= 0.0, hi_side <= 0.0)

    # Coefficients of the chosen candidate (edge-major).
    alpha = ws.view("alpha", k)
    alpha.fill(0.0)
    af = alpha.reshape(-1)
    nxt = np.r_[1:n, 0]
    fr = np.flatnonzero(on_face & ~inside)
    fi = flat[fr]
    inv = 1.0 / det.reshape(-1)[fi]
    af[fi] = na.reshape(-1)[fi] * inv
    af[nxt[best[fr]] * k + fr] = nb.reshape(-1)[fi] * inv
    ri = flat[np.flatnonzero(~on_face & ~inside)]
    af[ri] = np.maximum(hi.reshape(-1)[ri], 0.0) / gi.reshape(-1)[ri]

    # Interior optimum: a fixed decomposition. With s = sum_i d_i (strictly
    # inside K), walk from f* away from s until the first face plane:
    # f* = t s + a d_j + b d_j+1, so alpha = t (1, .., 1) + a e_j + b e_j+1.
    ir = np.flatnonzero(inside)
    if ir.size:
        # Mostly interior: work on the whole chunk and keep the interior
        # columns; else gather the interior columns once.
        full = 2 * ir.size > k
        pick = (lambda x: x) if full else (lambda x: x[..., ir])
        dd = pick(d)  # (n + 1, 3, kk), C-contiguous
        fx, fy, fz = pick(fs1), pick(fs2), pick(fs3)
        mxi, myi, mzi = pick(mx), pick(my), pick(mz)
        kk = dd.shape[2]
        loc = np.arange(kk)
        sx, sy, sz = dd[:n, 0].sum(0), dd[:n, 1].sum(0), dd[:n, 2].sum(0)
        ms = mxi * sx + myi * sy + mzi * sz
        ratio = pick(side) / ms  # orientation-free
        j = np.argmin(ratio, axis=0)
        jn = nxt[j]
        at_j, at_jn = j * kk + loc, jn * kk + loc  # flat indices into (n, kk)
        step = np.maximum(ratio.reshape(-1)[at_j], 0.0)
        px, py, pz = fx - step * sx, fy - step * sy, fz - step * sz
        flat_d = dd.reshape(-1)
        dj = [flat_d[(3 * j + c) * kk + loc] for c in range(3)]
        djn = [flat_d[(3 * jn + c) * kk + loc] for c in range(3)]
        mjx, mjy, mjz = (np.ascontiguousarray(m).reshape(-1)[at_j] for m in (mxi, myi, mzi))
        mm = mjx * mjx + mjy * mjy + mjz * mjz
        qx, qy, qz = _cross_cols(px, py, pz, *djn)
        a = (qx * mjx + qy * mjy + qz * mjz) / mm
        qx, qy, qz = _cross_cols(*dj, px, py, pz)
        b = (qx * mjx + qy * mjy + qz * mjz) / mm
        sub_alpha = np.repeat(step[None, :], n, axis=0)
        sub_alpha.reshape(-1)[at_j] += a
        sub_alpha.reshape(-1)[at_jn] += b
        np.maximum(sub_alpha, 0.0, out=sub_alpha)
        if full:
            np.copyto(alpha, sub_alpha, where=inside)
        else:
            alpha[:, ir] = sub_alpha

    # Force, predicted wrench and exact loss, all from the returned alpha.
    pred = np.empty((6, k))
    for c, dc in enumerate((dxi, dyi, dzi)):
        mul(alpha, dc, out=t)
        np.sum(t, axis=0, out=pred[c])
    pred[3], pred[4], pred[5] = _cross_cols(rx, ry, rz, pred[0], pred[1], pred[2])
    out_alpha[...] = alpha.T
    out_wrench[...] = pred.T
    out_force[...] = out_wrench[:, :3]
    res = pred - (gamma[:, None] if gamma.ndim == 1 else gamma.T)
    if W is None:
        pass
    elif W.ndim == 2:
        res = W @ res
    else:
        res = np.einsum("kij,jk->ik", W, res)
    mul(res, res, out=res)
    np.sum(res, axis=0, out=out_loss)
    out_loss *= 0.5


# --------------------------------------------------------------------------
# Optional numba kernel: the same algorithm, one problem at a time, compiled
# --------------------------------------------------------------------------

_NUMBA_KERNEL = None  # None: not tried yet; False: unavailable; else the compiled kernel
_NUMBA_LOCK = threading.Lock()


def _numba_kernel():
    """The compiled per-problem kernel (built on first use; None without numba).

    It mirrors :func:`_solve_chunk` formula by formula (same candidates, same
    tie-breaking, same interior decomposition), so the two backends agree to
    rounding; the numpy kernel is the reference the tests hold it to.
    """
    with _NUMBA_LOCK:
        if _NUMBA_KERNEL is None:
            _build_numba_kernel()
        return _NUMBA_KERNEL or None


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
        if True:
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
                lo = np.inf
                hi = -np.inf
                for i in range(n):
                    j = i + 1 if i + 1 < n else 0
                    ax, ay, az = D[q, i, 0], D[q, i, 1], D[q, i, 2]
                    cx, cy, cz = D[q, j, 0], D[q, j, 1], D[q, j, 2]
                    mx = ay * cz - az * cy
                    my = az * cx - ax * cz
                    mz = ax * cy - ay * cx
                    side = mx * fs1 + my * fs2 + mz * fs3
                    lo = min(lo, side)
                    hi = max(hi, side)
                inside = lo >= 0.0 if orient > 0.0 else hi <= 0.0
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
    except Exception as exc:  # numba's own errors: fall back to the numpy kernel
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
        chunk_size: problems per chunk of the numpy kernel (cache blocking)
            and the least number of problems per thread. Results do not
            depend on it.
        workers: threads. ``None``: one per CPU for numba, 1 for numpy (whose
            ufunc-bound kernel gains nothing from threads on a 2-core
            machine). Results do not depend on it.
        backend: ``"numpy"`` (the reference kernel), ``"numba"`` (the same
            algorithm compiled: serial, GIL-free, run on ``workers`` Python
            threads, so fork- and thread-safe; it compiles once per machine,
            ~5 s, then loads from numba's cache in ~0.5 s), or ``"auto"``
            (numba when it imports and compiles, else numpy). The backends
            agree to rounding (~1e-14 relative).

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
    if workers is None:
        workers = 1

    if W is None or W.ndim == 2:
        P = None if W is None else W.T @ W
        coef = _metric_coefficients(np.eye(6) if P is None else P)
    else:
        P = coef = None

    starts = list(range(0, N, chunk_size))
    n_workers = min(max(1, int(workers)), len(starts))

    def run(group: list[int]) -> None:
        ws = _Workspace(min(chunk_size, N), n)
        for lo in group:
            hi = min(lo + chunk_size, N)
            g = gamma if gamma.ndim == 1 else gamma[lo:hi]
            w = W if (W is None or W.ndim == 2) else W[lo:hi]
            _solve_chunk(
                pts[lo:hi], gens[lo:hi], g, w, P, coef, ws,
                alpha[lo:hi], force[lo:hi], wrench[lo:hi], loss[lo:hi],
            )

    if n_workers == 1:
        run(starts)
    else:
        # Chunks dealt round-robin; numpy releases the GIL inside each ufunc.
        with ThreadPoolExecutor(max_workers=n_workers) as pool:
            for fut in [pool.submit(run, starts[i::n_workers]) for i in range(n_workers)]:
                fut.result()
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
    n_workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    n_workers = max(1, min(n_workers, N // chunk_size))
    if n_workers == 1:
        kernel(*args, 0, N, *outs)
    else:
        bounds = np.linspace(0, N, n_workers + 1).astype(int)
        with ThreadPoolExecutor(max_workers=n_workers) as pool:
            futures = [pool.submit(kernel, *args, int(lo), int(hi), *outs) for lo, hi in zip(bounds[:-1], bounds[1:])]
            for fut in futures:
                fut.result()
    bad = np.isnan(loss)
    if bad.any():
        raise ValueError(
            "whitening: W A(r) must have full column rank (W nonsingular), "
            f"got a singular metric for {int(np.sum(bad))} problem(s)"
        )
    return ContactSolution(alpha, force, wrench, loss)
