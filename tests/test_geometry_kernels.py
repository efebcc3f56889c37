"""Numerical kernels of the refinement: the grid SDF's derivative, sharp-edge samples and the friction-cone test."""

import numpy as np
import pytest
import trimesh

from multiscope.estimator.geometry import NORMAL_RADIUS, ObjectGeometry
from multiscope.models import load_model
from multiscope.models.sampling import sharp_edge_samples
from multiscope.models.sdf import GridSDF
from synthetic import box_model

HALF = np.array([0.02, 0.005, 0.04])  # the test box's half extents (m)


@pytest.fixture(scope="module")
def box_sdf():
    return GridSDF.from_mesh(trimesh.creation.box(extents=2 * HALF), resolution=1e-3, padding=0.01)


def _inside_cells(sdf, rng, n, lo=0.1, hi=0.9):
    """Random points inside grid cells, at least 0.1 cell from every cell face (no kink within a small step)."""
    shape = np.array(sdf.shape)
    cells = rng.integers(0, shape - 1, size=(n, 3))
    return sdf.origin + sdf.resolution * (cells + rng.uniform(lo, hi, size=(n, 3)))


def test_distance_and_derivative_value_is_the_grids_distance(box_sdf):
    rng = np.random.default_rng(0)
    points = np.concatenate([_inside_cells(box_sdf, rng, 500, 0.0, 1.0),
                             rng.uniform(-1.1, 1.1, size=(500, 3)) * (HALF + 0.005)])
    value, _ = box_sdf.distance_and_derivative(points)
    distance, _ = box_sdf(points)
    np.testing.assert_allclose(value, distance, rtol=0, atol=1e-9)


def test_derivative_is_the_exact_derivative_of_the_interpolated_distance(box_sdf):
    """Trilinear interpolation is linear along each axis inside a cell: central differences are exact there."""
    rng = np.random.default_rng(1)
    points = _inside_cells(box_sdf, rng, 400)
    _, derivative = box_sdf.distance_and_derivative(points)
    h = 1e-5  # 1 % of a cell: stays inside it
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        up, _ = box_sdf.distance_and_derivative(points + step)
        down, _ = box_sdf.distance_and_derivative(points - step)
        np.testing.assert_allclose(derivative[:, axis], (up - down) / (2 * h), rtol=1e-6, atol=1e-6)


def test_derivative_near_a_face_is_its_normal_and_not_the_interpolated_gradient_at_an_edge(box_sdf):
    # Half a millimetre outside the +x face, away from its edges: the distance grows at unit rate along +x.
    rng = np.random.default_rng(2)
    face = np.column_stack([np.full(50, HALF[0] + 0.0005), rng.uniform(-0.6, 0.6, 50) * HALF[1],
                            rng.uniform(-0.8, 0.8, 50) * HALF[2]])
    value, derivative = box_sdf.distance_and_derivative(face)
    np.testing.assert_allclose(value, 0.0005, atol=1e-6)
    np.testing.assert_allclose(derivative, np.tile([1.0, 0.0, 0.0], (50, 1)), atol=1e-4)
    # Diagonally off the x-z edge the distance is sqrt(dx^2 + dz^2); its derivative follows that, while the
    # interpolated node gradients (__call__) are a blend: both point outward between the two faces' normals.
    p = np.array([[HALF[0] + 0.0023, 0.0, HALF[2] + 0.0017]])
    value, derivative = box_sdf.distance_and_derivative(p)
    exact = np.hypot(0.0023, 0.0017)
    assert value[0] == pytest.approx(exact, abs=2e-4)
    assert derivative[0, 0] > 0 and derivative[0, 2] > 0 and abs(derivative[0, 1]) < 1e-6
    assert np.linalg.norm(derivative[0]) == pytest.approx(1.0, abs=0.1)


def test_derivative_of_a_built_in_tool_matches_finite_differences_inside_cells():
    wrench = load_model("wrench")
    sdf = wrench.sdf
    rng = np.random.default_rng(3)
    surface = wrench.surface_points[rng.choice(len(wrench.surface_points), 300, replace=False)]
    # Near the surface, each point moved into the middle part of its own cell.
    cell = np.floor((surface - sdf.origin) / sdf.resolution)
    points = sdf.origin + sdf.resolution * (cell + rng.uniform(0.1, 0.9, surface.shape))
    _, derivative = sdf.distance_and_derivative(points)
    h = 1e-5
    fd = np.empty_like(derivative)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        fd[:, axis] = (sdf.distance_and_derivative(points + step)[0] - sdf.distance_and_derivative(points - step)[0]) / (2 * h)
    np.testing.assert_allclose(derivative, fd, rtol=1e-6, atol=1e-6)
    # Where the surface is flat over the cell the derivative is a unit vector, as a distance's gradient is.
    norms = np.linalg.norm(derivative, axis=1)
    assert np.median(norms) == pytest.approx(1.0, abs=0.02)


def test_sharp_edge_samples_of_a_box_lie_on_its_twelve_edges_with_bisector_normals():
    extents = np.array([0.03, 0.012, 0.05])
    mesh = trimesh.creation.box(extents=extents)
    spacing = 0.002
    points, normals, half = sharp_edge_samples(mesh, spacing=spacing)
    h = extents / 2
    at_limit = np.isclose(np.abs(points), h, rtol=0, atol=1e-12)
    assert np.all(at_limit.sum(axis=1) == 2)  # on an edge: two coordinates at the box's faces, one between
    free = ~at_limit
    assert np.all(np.abs(points[free]) < h[np.nonzero(free)[1]])  # strictly inside the edge (corners excluded)
    expected = np.where(at_limit, np.sign(points), 0.0) / np.sqrt(2.0)
    np.testing.assert_allclose(normals, expected, atol=1e-12)
    np.testing.assert_allclose(half, np.pi / 4, atol=1e-12)
    # Each edge gets floor(length / spacing) evenly spaced samples (the 4 edges along each axis alike).
    edges = {tuple(np.sign(p) * at) for p, at in zip(points, at_limit)}
    assert len(edges) == 12
    for axis in range(3):
        along = free[:, axis]
        assert along.sum() == 4 * int(np.floor(extents[axis] / spacing))
    # No sharp edge across a face's triangulation diagonal: a flat face gives none.
    assert not np.any(np.all(np.abs(points) < h - 1e-9, axis=1))


def test_sharp_edge_samples_skip_gentle_and_concave_edges():
    # A 16-sided prism: its side edges turn by 22.5 deg (sharp at the default 20 deg, not at 30 deg).
    prism = trimesh.creation.cylinder(radius=0.01, height=0.02, sections=16)
    _, _, half_20 = sharp_edge_samples(prism, min_angle_deg=20.0)
    pts_30, _, half_30 = sharp_edge_samples(prism, min_angle_deg=30.0)
    assert np.any(np.isclose(half_20, np.deg2rad(22.5) / 2))
    assert not np.any(np.isclose(half_30, np.deg2rad(22.5) / 2))
    assert np.allclose(half_30, np.pi / 4)  # the 90 deg rim edges remain
    # An L-shaped union has one concave edge (the inner corner): no sample on it.
    a = trimesh.creation.box(bounds=[[0, -0.005, 0], [0.04, 0.005, 0.01]])
    b = trimesh.creation.box(bounds=[[0, -0.005, 0], [0.01, 0.005, 0.04]])
    ell = trimesh.boolean.union([a, b], engine="manifold")
    points, _, _ = sharp_edge_samples(ell)
    inner = np.isclose(points[:, 0], 0.01) & np.isclose(points[:, 2], 0.01)
    assert not inner.any()
    outer = np.isclose(points[:, 0], 0.04) & np.isclose(points[:, 2], 0.01)
    assert outer.any()


@pytest.fixture(scope="module")
def box_geometry():
    model = box_model(lo=(-0.01, -0.005, -0.01), hi=(0.01, 0.005, 0.09), spacing=0.001)
    return ObjectGeometry.from_model(model, motion_radius=0.004)


def _inward(angle, normal, tangent):
    """A force direction into the surface at ``angle`` from -normal, towards ``tangent``."""
    return -np.cos(angle) * np.asarray(normal, float) + np.sin(angle) * np.asarray(tangent, float)


def test_cone_violation_is_zero_inside_and_the_excess_angle_outside_on_a_face(box_geometry):
    half_angle = np.arctan(0.5)
    point = np.array([[0.01, 0.0, 0.04]])  # the +x face's middle
    n, t = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    for angle in np.linspace(0.0, half_angle - 1e-6, 5):
        beyond, normal = box_geometry.cone_violation(point, _inward(angle, n, t)[None], half_angle)
        assert beyond[0] == 0.0
        np.testing.assert_allclose(normal[0], n, atol=1e-12)
    for angle in (half_angle + 0.05, 0.9, 1.4, 2.5):
        beyond, _ = box_geometry.cone_violation(point, _inward(angle, n, t)[None], half_angle)
        assert beyond[0] == pytest.approx(angle - half_angle, abs=1e-9)


def test_cone_violation_at_a_box_edge_allows_any_force_between_the_faces(box_geometry):
    half_angle = np.arctan(0.1)
    edge = np.array([[0.01, 0.0, 0.09]])  # the edge between the +x side and the +z end
    n_x, n_z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    # Any push between the two faces' inward normals fits (the edge's cone spans both faces' normals).
    for a in np.linspace(0.0, np.pi / 2, 9):
        inward = -(np.cos(a) * n_x + np.sin(a) * n_z)
        beyond, _ = box_geometry.cone_violation(edge, inward[None], half_angle)
        assert beyond[0] == pytest.approx(0.0, abs=1e-9), a
    # Past the +x face's normal (tilted away from the end) by 0.3 rad: outside by 0.3 - half_angle.
    inward = -(np.cos(-0.3) * n_x + np.sin(-0.3) * n_z)
    beyond, _ = box_geometry.cone_violation(edge, inward[None], half_angle)
    assert beyond[0] == pytest.approx(0.3 - half_angle, abs=1e-6)
    # Far from any edge (more than NORMAL_RADIUS away), the same diagonal force leaves the face's cone.
    middle = np.array([[0.01, 0.0, 0.09 - 10 * NORMAL_RADIUS]])
    diagonal = -(n_x + n_z) / np.sqrt(2)
    beyond, _ = box_geometry.cone_violation(middle, diagonal[None], half_angle)
    assert beyond[0] == pytest.approx(np.pi / 4 - half_angle, abs=1e-9)


def test_cone_violation_vectorised_matches_one_at_a_time(box_geometry):
    rng = np.random.default_rng(4)
    idx = rng.choice(len(box_geometry.points_O), 40, replace=False)
    points = box_geometry.points_O[idx]
    forces = rng.normal(size=(40, 3))
    forces /= np.linalg.norm(forces, axis=1, keepdims=True)
    beyond, normals = box_geometry.cone_violation(points, forces, 0.3)
    for i in range(40):
        b, nrm = box_geometry.cone_violation(points[i:i + 1], forces[i:i + 1], 0.3)
        assert b[0] == beyond[i]
        np.testing.assert_array_equal(nrm[0], normals[i])
    # Each is at most the violation about the nearest sample's own normal (the smallest over nearby samples).
    own = np.maximum(np.arccos(np.clip(-np.einsum("ij,ij->i", box_geometry.normals_O[idx], forces), -1, 1))
                     - 0.3 - box_geometry.cone_extra[idx], 0.0)
    assert np.all(beyond <= own + 1e-12)


def test_smooth_cone_violation_is_the_face_excess_away_from_edges_and_slopes_towards_an_edge(box_geometry):
    half_angle = np.arctan(0.5)
    n, t = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    point = np.array([[0.01, 0.0, 0.04]])  # the +x face's middle, far from every edge
    for angle in (0.1, half_angle - 0.01):
        B, _, _ = box_geometry.smooth_cone_violation(point, _inward(angle, n, t)[None], half_angle)
        assert B[0] == pytest.approx(0.0, abs=1e-12)
    for angle in (half_angle + 0.1, 0.9):
        B, d_point, _ = box_geometry.smooth_cone_violation(point, _inward(angle, n, t)[None], half_angle)
        assert B[0] == pytest.approx(angle - half_angle, abs=1e-6)  # every nearby sample shares the face's normal
        assert np.abs(d_point).max() < 1e-3  # and no slope: nothing nearby does better
    # A diagonal push between the +x side and the +z end fits only at their edge: 2 mm below it the
    # smooth violation is below the face's own excess, and its slope points up, towards the edge
    # (the step-wise cone_violation gives the face's excess and no slope at all).
    diagonal = -(n + t) / np.sqrt(2)
    near = np.array([[0.01, 0.0, 0.088]])
    B, d_point, _ = box_geometry.smooth_cone_violation(near, diagonal[None], half_angle)
    step, _ = box_geometry.cone_violation(near, diagonal[None], half_angle)
    assert step[0] == pytest.approx(np.pi / 4 - half_angle, abs=1e-9)
    assert B[0] < step[0] and d_point[0, 2] < 0
    at_edge, _, _ = box_geometry.smooth_cone_violation(np.array([[0.01, 0.0, 0.09]]), diagonal[None], half_angle)
    assert at_edge[0] < 0.5 * B[0] and at_edge[0] < np.deg2rad(2.0)  # the edge takes it, to the softness


def test_smooth_cone_violation_derivatives_match_finite_differences(box_geometry):
    rng = np.random.default_rng(5)
    idx = rng.choice(len(box_geometry.points_O), 60, replace=False)
    points = box_geometry.points_O[idx] + rng.normal(0.0, 0.0005, (60, 3))
    forces = -box_geometry.normals_O[idx] + rng.normal(0.0, 0.6, (60, 3))
    forces /= np.linalg.norm(forces, axis=1, keepdims=True)
    B, d_point, d_inward = box_geometry.smooth_cone_violation(points, forces, 0.3)
    assert np.all(B >= 0) and (B > 0).mean() > 0.3
    value_only = box_geometry.smooth_cone_violation(points, forces, 0.3, derivatives=False)
    np.testing.assert_array_equal(value_only[0], B)
    assert value_only[1] is None and value_only[2] is None
    def central(f, x, step):
        return np.stack([(f(x + step * np.eye(3)[j]) - f(x - step * np.eye(3)[j])) / (2 * step) for j in range(3)], axis=1)

    for x, analytic, f in ((points, d_point, lambda p: box_geometry.smooth_cone_violation(p, forces, 0.3)[0]),
                           (forces, d_inward, lambda u: box_geometry.smooth_cone_violation(points, u, 0.3)[0])):
        fd, fd_fine = central(f, x, 1e-7), central(f, x, 2.5e-8)
        # Where the two steps disagree a sample's cone edge (or the k nearest set) lies within the step.
        smooth = np.all(np.abs(fd - fd_fine) <= 1e-4 * np.maximum(1.0, np.abs(fd)), axis=1)
        assert smooth.mean() > 0.9
        np.testing.assert_allclose(analytic[smooth], fd[smooth], rtol=1e-4, atol=1e-4)


def _cone_violation_k_nearest(geo, points_O, inward_O, half_angle, radius=NORMAL_RADIUS, k=12):
    """cone_violation as one query for the k nearest samples (the form the pruned query replaces)."""
    dist, idx = geo.tree.query(points_O, k=min(k, len(geo.points_O)))
    normals = geo.normals_O[idx]
    cos = np.clip(-np.einsum("nkj,nj->nk", normals, inward_O), -1.0, 1.0)
    beyond = np.maximum(np.arccos(cos) - half_angle - geo.cone_extra[idx], 0.0)
    within = dist <= radius
    within[:, 0] = True
    beyond = np.where(within, beyond, np.inf)
    best = np.argmin(beyond, axis=1)
    rows = np.arange(len(idx))
    return beyond[rows, best], normals[rows, best]


@pytest.mark.parametrize("k", [12, 3])
@pytest.mark.parametrize("name", ["wrench", "probe"])
def test_cone_violation_compiled_and_by_tree_equal_the_k_nearest_form(name, k):
    """Near the surface (some samples within radius, some none) and on it: the compiled test (the default path)
    and the kd-tree path give the one-query form's excess to rounding, and its sample but where two tie."""
    geo = ObjectGeometry.from_model(load_model(name), motion_radius=0.005)
    rng = np.random.default_rng(5)
    idx = rng.integers(0, len(geo.points_O), 3000)
    points = geo.points_O[idx] + rng.normal(size=(3000, 3)) * np.repeat([0.0, 5e-4, 2e-3], 1000)[:, None]
    forces = rng.normal(size=(3000, 3))
    forces /= np.linalg.norm(forces, axis=1, keepdims=True)
    ref_beyond, ref_normals = _cone_violation_k_nearest(geo, points, forces, 0.4, k=k)
    dist, _ = geo.tree.query(points, k=k + 1)
    assert (dist[:, 0] > NORMAL_RADIUS).sum() > 100  # contacts with no sample within radius: the tree's part
    if k == 3:
        assert (dist[:, k] <= NORMAL_RADIUS).sum() > 100  # and with more than k: the nearest k count
    assert (ref_beyond > 0).mean() > 0.3  # forces outside some cones
    # Where the k-th and the next sample lie equally far (a contact exactly on a regular grid of samples),
    # either is one of "the nearest k": those few are left out.
    tie = np.isclose(dist[:, k - 1], dist[:, k], rtol=0, atol=1e-12) & (dist[:, k - 1] <= NORMAL_RADIUS)
    assert tie.mean() < 0.02
    for beyond, normals in (geo.cone_violation(points, forces, 0.4, k=k),
                            geo.cone_violation_by_tree(points, forces, 0.4, k=k)):
        np.testing.assert_allclose(beyond[~tie], ref_beyond[~tie], rtol=0, atol=1e-12)
        assert np.any(normals != ref_normals, axis=1).mean() < 0.005
    # Far off the surface (beyond the grid's rings of cells: the kd-tree's nearest sample).
    far = geo.points_O[idx[:200]] + rng.normal(size=(200, 3)) * 0.03
    np.testing.assert_allclose(geo.cone_violation(far, forces[:200], 0.4, k=k)[0],
                               _cone_violation_k_nearest(geo, far, forces[:200], 0.4, k=k)[0], rtol=0, atol=1e-12)
