"""Throughput of the contact-wrench QP: batched kernel vs one solver call per problem.

Prints problems/s for

* the batched exact solver (``multiscope.estimator.cone_qp.solve_contact_wrench``)
  at N = 1e5 and 1e6, n_fc = 8: its numba kernel (the fast path), one thread
  and one thread per CPU, and its numpy reference kernel (one thread);
* a per-problem ``scipy.optimize.nnls`` loop (whitened 6 x n_fc problems built
  beforehand, vectorised, outside the timer: only the solver calls are timed);
* a per-problem cvxpy loop, one small QP built and solved at a time (the way
  SCOPE's public code does it);

the speed-up ratios, the peak memory of the batched solve (tracemalloc, and
the process's max RSS), and the largest loss / predicted-wrench difference vs
nnls on the nnls sample.

The problems imitate one CPFGrasp measurement update: one measured wrench
``Gamma = [f0; r0 x f0] + noise`` (3 N push, sigma_F = 0.05 N, sigma_T =
0.005 N m), whitening ``W = diag(1/sigma)``, and CLPs scattered over a
5 cm box with random inward normals, mu = 0.5.

Usage: ``python benchmarks/qp_throughput.py [--quick] [--seed S]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
import tracemalloc

import numpy as np
from scipy.optimize import nnls

from multiscope.estimator.cone_qp import friction_cone_generators, solve_contact_wrench

MU = 0.5
N_FC = 8
SIGMA = np.array([0.05, 0.05, 0.05, 0.005, 0.005, 0.005])


def make_problems(n: int, rng: np.random.Generator):
    """CLPs ``(n, 3)`` (m), their cones ``(n, 8, 3)``, one wrench ``(6,)``, ``W`` ``(6, 6)``."""
    points_E = rng.uniform(-0.05, 0.05, size=(n, 3))
    normals = rng.normal(size=(n, 3))
    generators = friction_cone_generators(normals, MU, N_FC)
    true_point = np.array([0.02, 0.0, 0.04])
    true_cone = friction_cone_generators(np.array([[0.0, 0.3, -1.0]]), MU, N_FC)[0]
    f0 = 3.0 * rng.dirichlet(np.ones(N_FC)) @ true_cone
    wrench = np.concatenate([f0, np.cross(true_point, f0)]) + rng.normal(size=6) * SIGMA
    whitening = np.diag(1.0 / SIGMA)
    return points_E, generators, wrench, whitening


def time_best(fn, repeats: int) -> tuple[float, float]:
    """Best wall-clock seconds of ``repeats`` runs, and the least process CPU seconds.

    On a shared machine the wall clock counts other people's work; CPU time
    (all threads) does not, so problems per CPU-second is the steadier figure.
    """
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu


def whitened_systems(points_E, generators, wrench, whitening):
    """``(n, 6, n_fc)`` whitened ``W B`` and ``(6,)`` ``W Gamma``."""
    torques = np.cross(points_E[:, None, :], generators)
    B = np.concatenate([generators, torques], axis=2).transpose(0, 2, 1)
    return whitening @ B, whitening @ wrench


def nnls_loop(WB, Wg):
    loss = np.empty(WB.shape[0])
    for i in range(WB.shape[0]):
        _, rnorm = nnls(WB[i], Wg, maxiter=1000)
        loss[i] = 0.5 * rnorm * rnorm
    return loss


def cvxpy_loop(WB, Wg):
    import cvxpy as cp

    loss = np.empty(WB.shape[0])
    for i in range(WB.shape[0]):
        alpha = cp.Variable(WB.shape[2])
        problem = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(WB[i] @ alpha - Wg)), [alpha >= 0])
        problem.solve()
        loss[i] = problem.value
    return loss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run, ~5 s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)

    sizes = [20_000, 100_000] if args.quick else [100_000, 1_000_000]
    n_nnls = 2_000 if args.quick else 20_000
    n_cvxpy = 20 if args.quick else 100
    cpus = os.cpu_count() or 1
    print(f"n_fc = {N_FC}, mu = {MU}, float64, {cpus} CPU(s), numpy {np.__version__}")
    print(f"load average at start: {os.getloadavg()[0]:.2f} (other work on the machine slows every line)")

    try:
        import numba  # noqa: F401

        backends = ["numpy", "numba"]
    except ImportError:
        backends = ["numpy"]
        print("numba not installed: timing the numpy kernel only")
    rates, cpu_rates = {}, {}
    for n in sizes:
        problems = make_problems(n, rng)
        for backend in backends:
            solve_contact_wrench(*problems, backend=backend)  # warm up (numba: compile or load)
            for workers in sorted({1, cpus}) if backend == "numba" else [1]:  # the reference is serial
                dt, cpu = time_best(
                    lambda: solve_contact_wrench(*problems, workers=workers, backend=backend),
                    5 if n <= 200_000 else 3,
                )
                rates[(backend, n, workers)] = n / dt
                cpu_rates[(backend, n, workers)] = n / cpu
                print(
                    f"batched {backend:5s}  N = {n:>9,d}  workers = {workers}: "
                    f"{n / dt:12,.0f} problems/s ({dt * 1e3:7.1f} ms wall, best run; "
                    f"{n / cpu:11,.0f} problems per CPU-second)"
                )

    # Peak memory of one batched solve at the largest size.
    n = sizes[-1]
    problems = make_problems(n, rng)
    input_bytes = sum(np.asarray(a).nbytes for a in problems)
    for backend in backends:
        workers = cpus if backend == "numba" else 1
        tracemalloc.start()
        solve_contact_wrench(*problems, workers=workers, backend=backend)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(
            f"peak memory, batched {backend} N = {n:,d}, workers = {workers}: {peak / 2**20:.1f} MiB allocated "
            f"(of which outputs {n * (N_FC + 3 + 6 + 1) * 8 / 2**20:.1f} MiB; inputs, {input_bytes / 2**20:.1f} MiB, not counted)"
        )

    # Per-problem references on a sample, and the batched solver's error there.
    points_E, generators, wrench, whitening = make_problems(n_nnls, rng)
    WB, Wg = whitened_systems(points_E, generators, wrench, whitening)
    t0, c0 = time.perf_counter(), time.process_time()
    loss_nnls = nnls_loop(WB, Wg)
    dt_nnls, cpu_nnls = time.perf_counter() - t0, time.process_time() - c0
    rate_nnls = n_nnls / dt_nnls
    cpu_rate_nnls = n_nnls / cpu_nnls
    print(
        f"scipy nnls loop, {n_nnls:,d} problems: {rate_nnls:12,.0f} problems/s "
        f"({n_nnls / cpu_nnls:,.0f} per CPU-second)"
    )
    sol = solve_contact_wrench(points_E, generators, wrench, whitening, backend="numpy")
    sol_fast = solve_contact_wrench(points_E, generators, wrench, whitening)
    alpha_nnls = np.stack([nnls(WB[i], Wg, maxiter=1000)[0] for i in range(min(n_nnls, 5000))])
    B = np.linalg.solve(whitening, WB[: alpha_nnls.shape[0]])
    pred_nnls = np.einsum("nij,nj->ni", B, alpha_nnls)
    print(
        f"max |loss - loss_nnls| = {np.max(np.abs(sol.loss - loss_nnls)):.2e} "
        f"(losses up to {np.max(loss_nnls):.3g}; max relative {np.max(np.abs(sol.loss - loss_nnls) / np.maximum(loss_nnls, 1e-300)):.1e}); "
        f"max |B alpha - B alpha_nnls| = {np.max(np.abs(sol.predicted_wrench[: len(pred_nnls)] - pred_nnls)):.2e} N or N m "
        f"(numpy reference; default backend: max |loss - loss_nnls| = {np.max(np.abs(sol_fast.loss - loss_nnls)):.2e})"
    )

    try:
        import cvxpy  # noqa: F401
    except ImportError:
        rate_cvx = cpu_rate_cvx = None
        print("cvxpy not installed: skipping its loop (pip install '.[bench]')")
    else:
        t0, c0 = time.perf_counter(), time.process_time()
        loss_cvx = cvxpy_loop(WB[:n_cvxpy], Wg)
        rate_cvx = n_cvxpy / (time.perf_counter() - t0)
        cpu_rate_cvx = n_cvxpy / (time.process_time() - c0)
        print(
            f"cvxpy loop, {n_cvxpy} problems: {rate_cvx:12,.1f} problems/s "
            f"({n_cvxpy / (time.process_time() - c0):,.1f} per CPU-second) "
            f"(its max |loss - loss_nnls| = {np.max(np.abs(loss_cvx - loss_nnls[:n_cvxpy])):.1e}, solver tolerances)"
        )

    for backend in backends:
        best = max(v for (b, _, _), v in rates.items() if b == backend)
        best_cpu = max(v for (b, _, _), v in cpu_rates.items() if b == backend)
        print(
            f"speed-up, batched {backend} (best rate {best:,.0f}/s): x{best / rate_nnls:,.0f} vs the nnls loop"
            + (f", x{best / rate_cvx:,.0f} vs the cvxpy loop" if rate_cvx else "")
            + f"; per CPU-second x{best_cpu / cpu_rate_nnls:,.0f} vs nnls"
            + (f", x{best_cpu / cpu_rate_cvx:,.0f} vs cvxpy" if cpu_rate_cvx else "")
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process max RSS: {rss:.0f} MiB")


if __name__ == "__main__":
    main()
