"""The batched contact-wrench QP against scipy's NNLS, one problem at a time."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import nnls

from multiscope.estimator.cone_qp import (
    ContactSolution,
    friction_cone_generators,
    solve_contact_wrench,
)

TOL = 1e-8

try:
    import numba  # noqa: F401

    BACKENDS = ["numpy", "numba"]
except ImportError:  # numba is a core dependency; without it only the numpy reference runs
    BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skip(reason="numba not installed"))]


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param


def wrench_matrix(points_E: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """``B = [D; [r]x D]`` of shape ``(N, 6, n_fc)``, built independently with np.cross."""
    torques = np.cross(points_E[:, None, :], generators)
    return np.concatenate([generators, torques], axis=2).transpose(0, 2, 1)


def as_whitening_stack(whitening, n: int) -> np.ndarray:
    if whitening is None:
        return np.broadcast_to(np.eye(6), (n, 6, 6))
    whitening = np.asarray(whitening)
    return np.broadcast_to(whitening, (n, 6, 6))


def nnls_reference(points_E, generators, wrench_E, whitening):
    """Per-problem ``scipy.optimize.nnls`` on the whitened 6 x n_fc problem."""
    n = points_E.shape[0]
    B = wrench_matrix(points_E, generators)
    W = as_whitening_stack(whitening, n)
    G = np.broadcast_to(wrench_E, (n, 6))
    loss = np.empty(n)
    pred = np.empty((n, 6))
    for i in range(n):
        a, rnorm = nnls(W[i] @ B[i], W[i] @ G[i], maxiter=1000)
        pred[i] = B[i] @ a
        resid = W[i] @ (pred[i] - G[i])
        loss[i] = 0.5 * resid @ resid
        assert abs(0.5 * rnorm**2 - loss[i]) < 1e-10
    return loss, pred


def random_whitening(rng, n=None):
    """``Sigma^(-1/2)`` for a random SPD covariance with force/torque scales."""
    shape = (6, 6) if n is None else (n, 6, 6)
    X = rng.normal(size=shape)
    scales = np.array([0.05, 0.05, 0.05, 0.005, 0.005, 0.005])
    S = np.einsum("...ij,...kj->...ik", X, X) / 6 + 0.2 * np.eye(6)
    S = S * np.outer(scales, scales)
    evals, evecs = np.linalg.eigh(S)
    return np.einsum("...ij,...j,...kj->...ik", evecs, evals**-0.5, evecs)


def random_problems(rng, n, n_fc=8, r_scale=0.1):
    normals = rng.normal(size=(n, 3))
    mu = rng.uniform(0.2, 1.2)
    D = friction_cone_generators(normals, mu, n_fc)
    r = rng.normal(size=(n, 3)) * r_scale
    return r, D


def assert_matches_nnls(r, D, G, W, backend):
    sol = solve_contact_wrench(r, D, G, W, backend=backend)
    loss_ref, pred_ref = nnls_reference(r, D, G, W)
    np.testing.assert_allclose(sol.loss, loss_ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(sol.predicted_wrench, pred_ref, rtol=0, atol=TOL)
    assert_consistent(sol, r, D, G, W)
    return sol


def assert_consistent(sol: ContactSolution, r, D, G, W):
    n = r.shape[0]
    assert np.all(sol.alpha >= 0.0)
    B = wrench_matrix(r, D)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", B, sol.alpha), sol.predicted_wrench, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.einsum("nkj,nk->nj", D, sol.alpha), sol.force, rtol=0, atol=1e-10)
    resid = np.einsum("nij,nj->ni", as_whitening_stack(W, n), sol.predicted_wrench - G)
    np.testing.assert_allclose(sol.loss, 0.5 * np.sum(resid**2, axis=1), rtol=1e-12, atol=1e-300)


# ---------------------------------------------------------------- generators


def test_generators_are_unit_edges_at_the_friction_angle_in_cyclic_order():
    rng = np.random.default_rng(0)
    normals = np.vstack(
        [
            rng.normal(size=(500, 3)) * rng.uniform(0.01, 10, size=(500, 1)),
            np.eye(3),
            -np.eye(3),
            [[0.0, 1e-13, -1.0], [1e-9, 0.0, -1.0], [0.0, 0.0, -1.0 + 1e-15]],
        ]
    )
    mu, n_fc = 0.6, 8
    D = friction_cone_generators(normals, mu, n_fc)
    assert D.shape == (normals.shape[0], n_fc, 3)
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(D, axis=2), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("nkj,nj->nk", D, n), 1.0 / np.sqrt(1 + mu**2), atol=1e-14)
    # Consecutive edges are equally spaced and turn counter-clockwise about n.
    Dn = np.roll(D, -1, axis=1)
    step = np.cos(2 * np.pi / n_fc) * mu**2 / (1 + mu**2) + 1 / (1 + mu**2)
    np.testing.assert_allclose(np.sum(D * Dn, axis=2), step, atol=1e-13)
    assert np.all(np.einsum("nkj,nj->nk", np.cross(D, Dn), n) > 0)
    # The edges' mean is the (scaled) normal.
    np.testing.assert_allclose(D.mean(axis=1), n / np.sqrt(1 + mu**2), atol=1e-14)


@pytest.mark.parametrize("per_contact", [False, True])
def test_compiled_generators_match_the_numpy_reference(per_contact):
    """The compiled edges (the path CPFGrasp takes) against the plainly vectorised reference, both mu forms."""
    from multiscope.estimator.cone_qp import _generators_kernel, _generators_reference

    assert _generators_kernel() is not None  # numba is a dependency: the compiled path is the one tested
    rng = np.random.default_rng(4)
    normals = np.vstack([rng.normal(size=(2000, 3)) * rng.uniform(0.01, 10, size=(2000, 1)), np.eye(3), -np.eye(3)])
    mu = rng.uniform(0.2, 5.0, size=len(normals)) if per_contact else 0.7
    n_fc = 8
    D = friction_cone_generators(normals, mu, n_fc)
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    cos_b = 1.0 / np.sqrt(1.0 + np.asarray(mu) ** 2)
    reference = _generators_reference(n, cos_b, np.asarray(mu) * cos_b, 2 * np.pi * np.arange(n_fc) / n_fc,
                                      int(per_contact))
    np.testing.assert_allclose(D, reference, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="row 2 has zero length"):
        friction_cone_generators(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), mu if not per_contact
                                 else mu[:3], n_fc)


@pytest.mark.parametrize(
    "normals, mu, n_fc, match",
    [
        (np.zeros((2, 3)), 0.5, 8, "inward_normals"),
        (np.ones((2, 2)), 0.5, 8, "inward_normals"),
        (np.array([[0, 0, np.nan]]), 0.5, 8, "inward_normals"),
        (np.ones((2, 3)), 0.0, 8, "mu"),
        (np.ones((2, 3)), 0.5, 2, "n_fc"),
    ],
)
def test_generators_reject_bad_input(normals, mu, n_fc, match):
    with pytest.raises(ValueError, match=match):
        friction_cone_generators(normals, mu, n_fc)


# ---------------------------------------------------------------- vs NNLS


@pytest.mark.parametrize("whitening_kind", ["identity", "shared", "per_problem"])
def test_random_problems_match_nnls(whitening_kind, backend):
    rng = np.random.default_rng(1)
    n = 1500
    r, D = random_problems(rng, n)
    G = np.hstack([rng.normal(size=(n, 3)) * 3.0, rng.normal(size=(n, 3)) * 0.3])
    W = {"identity": None, "shared": random_whitening(rng), "per_problem": random_whitening(rng, n)}[whitening_kind]
    assert_matches_nnls(r, D, G, W, backend)


def degenerate_problems(rng, n_fc=8):
    """Blocks of 300: zero, interior, face, ray, outward, near-face, r = 0, tiny, far wrenches."""
    blocks = []
    for kind in ["zero", "interior", "face", "ray", "outward", "near_face", "r_zero", "tiny", "far"]:
        n = 300
        r, D = random_problems(rng, n, n_fc)
        alpha = np.zeros((n, n_fc))
        j = rng.integers(0, n_fc, size=n)
        rows = np.arange(n)
        if kind in ("interior", "r_zero", "tiny", "far"):
            alpha = rng.uniform(0, 2, size=(n, n_fc))
        elif kind in ("face", "near_face"):
            alpha[rows, j] = rng.uniform(0, 3, size=n)
            alpha[rows, (j + 1) % n_fc] = rng.uniform(0, 3, size=n)
        elif kind == "ray":
            alpha[rows, j] = rng.uniform(0, 3, size=n)
        if kind == "r_zero":
            r[:] = 0.0
        if kind == "far":
            r *= 30.0
        f = np.einsum("nk,nkj->nj", alpha, D)
        G = np.hstack([f, np.cross(r, f)])
        if kind == "outward":
            # Pushing away from the surface with no torque: the origin is optimal.
            normal = D.mean(axis=1)
            G = np.hstack([-normal * rng.uniform(0.1, 5, size=(n, 1)), np.zeros((n, 3))])
        if kind == "near_face":
            G = G + rng.normal(size=G.shape) * 1e-7
        if kind == "tiny":
            G = G * 1e-9 + rng.normal(size=G.shape) * 1e-10
        if kind == "zero":
            G = np.zeros_like(G)
        blocks.append((r, D, G))
    return tuple(np.concatenate(x) for x in zip(*blocks))


def test_degenerate_problems_match_nnls(backend):
    """Zero, reachable (interior, face, ray), outward wrenches, r = 0, near faces."""
    rng = np.random.default_rng(2)
    r, D, G = degenerate_problems(rng)
    for W in (None, random_whitening(rng)):
        sol = assert_matches_nnls(r, D, G, W, backend)
        zero = slice(0, 300)
        assert np.all(sol.alpha[zero] == 0.0) and np.all(sol.loss[zero] == 0.0)
        outward = slice(4 * 300, 5 * 300)
        if W is None:
            assert np.all(sol.alpha[outward] == 0.0)
            np.testing.assert_allclose(sol.loss[outward], 0.5 * np.sum(G[outward] ** 2, axis=1), rtol=1e-14)


def test_hand_worked_ray_and_interior_optima(backend):
    """A 4-edge cone at 45 deg about z, contact at E's origin (so M = I): projections by hand."""
    D = friction_cone_generators(np.array([[0.0, 0.0, 1.0]] * 2), 1.0, 4)
    s = np.sqrt(0.5)
    np.testing.assert_allclose(D[0], [[s, 0, s], [0, s, s], [-s, 0, s], [0, -s, s]], atol=1e-15)
    # A pure x force is outside the cone: its projection is onto edge 0, alpha = x . d_0 = s,
    # f = s d_0 = (1/2, 0, 1/2), loss = 1/2 |(1/2, 0, -1/2)|^2 = 1/4. A z force is inside: loss 0.
    G = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 2.0, 0, 0, 0]])
    sol = solve_contact_wrench(np.zeros((2, 3)), D, G, backend=backend)
    np.testing.assert_allclose(sol.alpha[0], [s, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(sol.force, [[0.5, 0, 0.5], [0, 0, 2.0]], atol=1e-15)
    np.testing.assert_allclose(sol.loss, [0.25, 0.0], atol=1e-15)
    # The interior decomposition: f* = 2 z = t s_sum + a d_j + b d_j+1 with s_sum = 4 s z, so t = 1/(2 s), a = b = 0.
    np.testing.assert_allclose(sol.alpha[1], np.full(4, 1 / (2 * s)), atol=1e-14)


@pytest.mark.skipif("numba" not in BACKENDS, reason="numba not installed")
def test_numba_agrees_with_the_numpy_reference():
    rng = np.random.default_rng(10)
    r, D, G = degenerate_problems(rng)
    for W in (None, random_whitening(rng), random_whitening(rng, r.shape[0])):
        ref = solve_contact_wrench(r, D, G, W, backend="numpy")
        sol = solve_contact_wrench(r, D, G, W, backend="numba")
        # Rounding only; the "far" block's 3 m lever arms make M ill-conditioned, hence not 1e-14.
        for name in ("alpha", "force", "predicted_wrench"):
            np.testing.assert_allclose(getattr(sol, name), getattr(ref, name), rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(sol.loss, ref.loss, rtol=1e-10, atol=1e-16)


def test_general_generators_match_nnls(backend):
    """Cones not built by friction_cone_generators: reversed order, non-unit, n_fc 3 and 5."""
    rng = np.random.default_rng(3)
    for n_fc in (3, 4, 5, 12):
        n = 300
        r, D = random_problems(rng, n, n_fc)
        D = D[:, ::-1] * rng.uniform(0.2, 5.0, size=(n, n_fc, 1))
        G = np.hstack([rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 0.1])
        assert_matches_nnls(r, D, G, random_whitening(rng), backend)
        alpha = rng.uniform(0, 1, size=(n, n_fc))
        f = np.einsum("nk,nkj->nj", alpha, D)
        assert_matches_nnls(r, D, np.hstack([f, np.cross(r, f)]), None, backend)


def test_noiseless_wrench_recovers_the_force(backend):
    rng = np.random.default_rng(4)
    n = 2000
    r, D = random_problems(rng, n)
    f = np.einsum("nk,nkj->nj", rng.uniform(0, 2, size=(n, 8)), D)
    G = np.hstack([f, np.cross(r, f)])
    for W in (None, random_whitening(rng)):
        sol = solve_contact_wrench(r, D, G, W, backend=backend)
        assert np.max(sol.loss) < 1e-20
        np.testing.assert_allclose(sol.force, f, rtol=0, atol=1e-10)
        assert_consistent(sol, r, D, G, W)


# ---------------------------------------------------------------- edges, API


def test_empty_batch(backend):
    sol = solve_contact_wrench(np.zeros((0, 3)), np.zeros((0, 8, 3)), np.zeros(6), np.eye(6), backend=backend)
    assert sol.alpha.shape == (0, 8) and sol.force.shape == (0, 3)
    assert sol.predicted_wrench.shape == (0, 6) and sol.loss.shape == (0,)


def test_broadcast_chunking_and_threads_do_not_change_results(backend):
    rng = np.random.default_rng(5)
    n = 5000
    r, D = random_problems(rng, n)
    G = rng.normal(size=6)
    W = random_whitening(rng)
    ref = solve_contact_wrench(r, D, G, W, backend="numpy", workers=1)
    variants = [
        solve_contact_wrench(r, D, np.tile(G, (n, 1)), W, backend=backend),
        solve_contact_wrench(r, D, G, np.broadcast_to(W, (n, 6, 6)), backend=backend),
        solve_contact_wrench(r, D, G, W, chunk_size=37, backend=backend),
        solve_contact_wrench(r, D, G, W, chunk_size=1000, workers=2, backend=backend),
        solve_contact_wrench(r, D, G, W, workers=1, backend=backend),
    ]
    for sol in variants:
        for name in ("alpha", "force", "predicted_wrench", "loss"):
            np.testing.assert_allclose(getattr(sol, name), getattr(ref, name), rtol=1e-9, atol=1e-11)


def test_solution_is_frozen():
    rng = np.random.default_rng(6)
    r, D = random_problems(rng, 3)
    sol = solve_contact_wrench(r, D, np.ones(6))
    with pytest.raises(AttributeError):
        sol.loss = None


@pytest.mark.parametrize("bad", ["points_E", "generators", "wrench_E", "whitening"])
def test_non_finite_input_names_the_argument(bad):
    rng = np.random.default_rng(7)
    r, D = random_problems(rng, 4)
    args = {"points_E": r, "generators": D, "wrench_E": np.ones(6), "whitening": np.eye(6)}
    args[bad] = args[bad].copy()
    args[bad].flat[1] = np.nan if bad != "whitening" else np.inf
    with pytest.raises(ValueError, match=bad):
        solve_contact_wrench(**args)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"points_E": np.zeros((3, 3))}, "points_E"),
        ({"generators": np.zeros((4, 2, 3))}, "generators"),
        ({"wrench_E": np.zeros(5)}, "wrench_E"),
        ({"whitening": np.eye(3)}, "whitening"),
        ({"whitening": np.zeros((6, 6))}, "whitening"),
    ],
)
def test_bad_shapes_and_singular_whitening(kwargs, match, backend):
    rng = np.random.default_rng(8)
    r, D = random_problems(rng, 4)
    args = {"points_E": r, "generators": D, "wrench_E": np.ones(6), "whitening": None} | kwargs
    with pytest.raises(ValueError, match=match):
        solve_contact_wrench(**args, backend=backend)


def test_unknown_backend():
    rng = np.random.default_rng(9)
    r, D = random_problems(rng, 2)
    with pytest.raises(ValueError, match="backend"):
        solve_contact_wrench(r, D, np.ones(6), backend="cuda")


def test_auto_falls_back_to_numpy_without_numba(monkeypatch):
    import multiscope.estimator.cone_qp as cone_qp

    monkeypatch.setattr(cone_qp, "_NUMBA_KERNEL", False)  # as if numba were missing
    rng = np.random.default_rng(11)
    r, D = random_problems(rng, 50)
    G = rng.normal(size=6)
    ref = solve_contact_wrench(r, D, G, backend="numpy")
    np.testing.assert_array_equal(solve_contact_wrench(r, D, G, backend="auto").loss, ref.loss)
    with pytest.raises(ValueError, match="numba"):
        solve_contact_wrench(r, D, G, backend="numba")
