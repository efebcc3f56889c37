"""GridSDF against trimesh's exact signed distance, on every built-in tool."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from multiscope.models import BUILTIN_TOOLS, load_model
from multiscope.models.sdf import ExactSDF, GridSDF, exact_signed_distance, query_grid


@pytest.fixture(autouse=True)
def _cache_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULTISCOPE_CACHE", str(tmp_path_factory.getbasetemp() / "model-cache"))


@pytest.mark.parametrize("name", BUILTIN_TOOLS)
def test_grid_matches_exact_near_surface(name):
    model = load_model(name)
    rng = np.random.default_rng(7)
    idx = rng.choice(len(model.surface_points), 1200, replace=False)
    # points within 5 mm of the surface along the normal, and uniform in the padded box
    near = model.surface_points[idx] + model.surface_normals[idx] * rng.uniform(-5e-3, 5e-3, (len(idx), 1))
    lo, hi = model.mesh.bounds
    box = rng.uniform(lo - 5e-3, hi + 5e-3, (800, 3))
    points = np.concatenate([near, box])
    grid_d, _ = model.sdf(points)
    exact_d, _ = ExactSDF(model.mesh)(points)
    err = np.abs(grid_d - exact_d)
    resolution = model.sdf.resolution
    assert err.max() < 0.5 * resolution, f"max error {err.max() * 1e3:.3f} mm"
    assert np.percentile(err, 95) < 0.2e-3
    clear = np.abs(exact_d) > 0.5 * resolution
    assert np.all(np.sign(grid_d[clear]) == np.sign(exact_d[clear]))


@pytest.mark.parametrize("name", BUILTIN_TOOLS)
def test_gradient_is_the_outward_normal_on_faces(name):
    model = load_model(name)
    points, normals = model.surface_points, model.surface_normals
    # samples at least 2.5 mm from any edge: every sample within 2.5 mm faces the same way
    tree = cKDTree(points)
    pairs = tree.query_pairs(2.5e-3, output_type="ndarray")
    differs = np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]) < 0.999
    on_edge = np.zeros(len(points), bool)
    on_edge[pairs[differs].ravel()] = True
    interior = ~on_edge
    assert interior.sum() > 0.3 * len(points)
    distance, gradient = model.sdf(points[interior])
    dots = np.einsum("ij,ij->i", gradient, normals[interior])
    assert np.abs(distance).max() < 0.3e-3
    assert dots.min() > np.cos(np.deg2rad(10.0)), f"worst angle {np.degrees(np.arccos(dots.min())):.1f} deg"
    assert np.allclose(np.linalg.norm(gradient, axis=1), 1.0, atol=1e-9)


def test_points_outside_the_grid_get_a_true_lower_bound():
    model = load_model("wrench")
    sdf = model.sdf
    rng = np.random.default_rng(3)
    directions = rng.normal(size=(300, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    far = directions * rng.uniform(0.2, 2.0, (300, 1))
    # just past each face of the grid box, where a wrapping lookup would read the far side
    centre = 0.5 * (sdf.box_min + sdf.box_max)
    edge = np.repeat(centre[None], 6, axis=0)
    for axis in range(3):
        edge[2 * axis, axis] = sdf.box_max[axis] + 1e-4
        edge[2 * axis + 1, axis] = sdf.box_min[axis] - 1e-4
    points = np.concatenate([far, edge])
    distance, gradient = sdf(points)
    exact, _ = ExactSDF(model.mesh)(points)
    to_box = np.linalg.norm(points - np.clip(points, sdf.box_min, sdf.box_max), axis=1)
    assert np.all(distance > 0)
    assert np.all(distance <= exact + 1e-6), "must not overestimate the distance"
    assert np.all(distance >= np.maximum(to_box, 0.0))
    assert np.all(distance >= exact / np.sqrt(2.0) - 1e-6)  # sqrt(a^2 + b^2) >= (a + b) / sqrt(2)
    assert np.all(distance[-6:] >= 0.0095)  # the padding is 1 cm: nothing wraps to the object
    # the gradient points away from the object
    assert np.all(np.einsum("ij,ij->i", gradient[:300], far) > 0)


def test_numba_kernel_matches_scipy_reference():
    model = load_model("gear")
    sdf = model.sdf
    rng = np.random.default_rng(0)
    points = rng.uniform(sdf.box_min - 0.02, sdf.box_max + 0.02, (20000, 3))
    d1, g1 = query_grid(sdf.table, sdf.origin, sdf.resolution, points, use_numba=True)
    d2, g2 = query_grid(sdf.table, sdf.origin, sdf.resolution, points, use_numba=False)
    assert np.allclose(d1, d2, atol=1e-8)
    assert np.allclose(g1, g2, atol=1e-6)


def test_grid_on_a_box_is_exact_at_nodes_and_trilinear_between():
    import trimesh

    mesh = trimesh.creation.box((0.04, 0.01, 0.06))
    grid = GridSDF.from_mesh(mesh, resolution=1e-3, padding=1e-2)
    assert grid.shape == (61, 31, 81)
    nodes = grid.origin + 1e-3 * np.array([[0, 0, 0], [30, 15, 40], [12, 3, 70], [60, 30, 80]])
    exact, _ = exact_signed_distance(mesh, nodes)
    got, _ = grid(nodes)
    assert np.allclose(got, exact, atol=1e-7)
    # centre of the box: 5 mm inside; 10 mm past the +x face: 10 mm outside
    d, g = grid(np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]]))
    assert np.allclose(d, [-0.005, 0.01], atol=1e-6)
    assert np.allclose(g[1], [1.0, 0.0, 0.0], atol=1e-6)


def test_concurrent_queries_from_threads_agree():
    from concurrent.futures import ThreadPoolExecutor

    model = load_model("pawl")
    rng = np.random.default_rng(1)
    batches = [rng.uniform(model.sdf.box_min, model.sdf.box_max, (250_000, 3)) for _ in range(4)]
    serial = [model.sdf(b)[0] for b in batches]
    with ThreadPoolExecutor(4) as pool:
        threaded = list(pool.map(lambda b: model.sdf(b)[0], batches))
    assert all(np.array_equal(a, b) for a, b in zip(serial, threaded))


@pytest.mark.parametrize("n", [5000, 250_000])  # serial, and split over the thread pool
def test_distance_alone_is_the_query_distance_to_the_bit(n, monkeypatch):
    """GridSDF.distance (no gradient) is query_grid's distance exactly, inside, on and outside the grid."""
    monkeypatch.setattr("multiscope.models.sdf.WORKERS", 2)  # the suite's processes run on one thread each
    sdf = load_model("wrench").sdf
    rng = np.random.default_rng(3)
    lo, hi = sdf.box_min - 0.02, sdf.box_max + 0.02  # some points beyond the grid's box
    points = lo + (hi - lo) * rng.random((n, 3))
    points[: n // 2] = sdf.box_min + (sdf.box_max - sdf.box_min) * rng.random((n // 2, 3))
    assert np.array_equal(sdf.distance(points), sdf(points)[0])


@pytest.mark.parametrize("n", [3, 400])  # one thread, and split over threads
def test_placed_summary_matches_the_placed_points_distances(n, monkeypatch):
    """The grasp check's compiled query (least distance and inside count of a point set at many placements)
    against the same points placed in numpy and queried one by one, on the wrench; and the fallback path
    (an SDF that is not a grid) gives the same."""
    from multiscope.models.sdf import placed_distance_summary

    monkeypatch.setattr("multiscope.models.sdf.WORKERS", 2)  # the suite's processes run on one thread each
    from multiscope.transforms import rot_y

    model = load_model("wrench")
    rng = np.random.default_rng(3)
    points = model.surface_points[rng.choice(len(model.surface_points), 300, replace=False)]
    points = points + rng.normal(scale=3e-3, size=points.shape)
    R = rot_y(rng.uniform(-0.4, 0.4, n))
    t = rng.uniform(-0.01, 0.01, (n, 3))
    placed = np.matmul(points, np.swapaxes(R, 1, 2)) + t[:, None]
    distance = model.sdf.distance(placed.reshape(-1, 3)).reshape(n, -1)
    least, inside = placed_distance_summary(model.sdf, R, t, points)
    np.testing.assert_allclose(least, distance.min(axis=1), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(inside, np.count_nonzero(distance < 0, axis=1))
    assert 0 < inside.sum() < n * len(points)  # some points inside, some out: the count is not trivial

    class NotAGrid:  # only the protocol's call: the numpy fallback
        def __call__(self, p):
            return model.sdf(p)

    least_np, inside_np = placed_distance_summary(NotAGrid(), R, t, points)
    np.testing.assert_allclose(least_np, least, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(inside_np, inside)


@pytest.mark.parametrize("n", [3, 400])
def test_the_inside_summary_reads_only_cells_with_a_corner_inside_and_gives_the_same(n, monkeypatch):
    """placed_inside_summary (the grasp rule's query) against placed_distance_summary: the least distance
    where a point is inside (else 0) and the inside count, for point sets placed inside, across and far
    outside the grid; and the cells it reads are those with a negative corner."""
    from multiscope.models.sdf import placed_distance_summary, placed_inside_summary
    from multiscope.transforms import rot_y

    monkeypatch.setattr("multiscope.models.sdf.WORKERS", 2)
    model = load_model("wrench")
    sdf = model.sdf
    cells = sdf.inside_cells
    neg = sdf.table[..., 0] < 0
    i, j, m = 10, 14, 90
    assert cells[i, j, m] == neg[i:i + 2, j:j + 2, m:m + 2].any()
    assert 0 < cells.mean() < 0.5
    rng = np.random.default_rng(4)
    points = model.surface_points[rng.choice(len(model.surface_points), 300, replace=False)]
    points = points + rng.normal(scale=3e-3, size=points.shape)
    R = rot_y(rng.uniform(-0.4, 0.4, n))
    t = rng.uniform(-0.01, 0.01, (n, 3))
    t[: n // 3] += [0.0, 0.0, 0.5]  # a third placed off the grid: none inside
    least, inside = placed_distance_summary(sdf, R, t, points)
    got_least, got_inside = placed_inside_summary(sdf, R, t, points)
    np.testing.assert_array_equal(got_inside, inside)
    np.testing.assert_allclose(got_least, np.minimum(least, 0.0), rtol=0, atol=1e-12)
    assert (least[: n // 3] > 0).all() and (inside[n // 3:] > 0).all()


def test_multiscope_threads_sets_the_split_and_a_bad_value_is_warned_about(monkeypatch):
    import os

    from multiscope.threads import threads_from_environment

    monkeypatch.setenv("MULTISCOPE_THREADS", "3")
    assert threads_from_environment() == 3
    monkeypatch.delenv("MULTISCOPE_THREADS")
    assert threads_from_environment(default_cap=4) == max(1, min(4, os.cpu_count() or 1))
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("MULTISCOPE_THREADS", bad)
        with pytest.warns(UserWarning, match=f"MULTISCOPE_THREADS='{bad}'"):
            assert threads_from_environment(default_cap=1) == 1
