"""Surface samples: on the surface, outward normals, even spacing, deterministic."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from multiscope.models import BUILTIN_TOOLS, load_model
from multiscope.models.sampling import poisson_disk_mask, sample_surface
from multiscope.models.sdf import exact_signed_distance
from multiscope.models.tools import BUILTIN_SPECS


@pytest.fixture(autouse=True)
def _cache_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULTISCOPE_CACHE", str(tmp_path_factory.getbasetemp() / "model-cache"))


@pytest.mark.parametrize("name", BUILTIN_TOOLS)
def test_samples_lie_on_the_surface_with_outward_normals(name):
    model = load_model(name)
    points, normals = model.surface_points, model.surface_normals
    exact, _ = exact_signed_distance(model.mesh, points)
    assert np.abs(exact).max() < 1e-7
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    step = 0.2e-3  # thinner than any wall, the probe's tip included
    outside, _ = exact_signed_distance(model.mesh, points + step * normals)
    inside, _ = exact_signed_distance(model.mesh, points - step * normals)
    assert np.mean(outside > 0) > 0.995
    assert np.mean(inside < 0) > 0.995
    # and the grid SDF agrees the samples are on its zero level set
    grid_d, _ = model.sdf(points)
    assert np.abs(grid_d).max() < 0.5 * model.sdf.resolution


def test_spacing_is_even_and_samples_cover_the_surface():
    mesh = trimesh.creation.box((0.05, 0.03, 0.02))
    spacing = 2e-3
    points, normals, _ = sample_surface(mesh, spacing, seed=4)
    tree = cKDTree(points)
    # like-facing samples are never closer than the spacing
    pairs = tree.query_pairs(spacing * 0.999, output_type="ndarray")
    like = np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]) > np.cos(np.deg2rad(30))
    assert not like.any()
    # maximal: a dense check set has a sample of its own face within ~2 spacings everywhere
    check, check_faces = trimesh.sample.sample_surface(mesh, 5000, seed=1)
    check_normals = mesh.face_normals[check_faces]
    for n in np.unique(np.round(normals, 6), axis=0):
        on_face = np.abs(check_normals - n).sum(axis=1) < 1e-6
        d, _ = cKDTree(points[np.abs(normals - n).sum(axis=1) < 1e-6]).query(check[on_face])
        assert d.max() < 2.0 * spacing
    # density of a saturated Poisson-disk set: ~0.6-0.8 samples per spacing^2
    density = len(points) / (mesh.area / spacing**2)
    assert 0.55 < density < 0.85


def test_sampling_is_deterministic_per_seed():
    mesh = BUILTIN_SPECS["wrench"].build()
    a = sample_surface(mesh, seed=11)
    b = sample_surface(mesh, seed=11)
    c = sample_surface(mesh, seed=12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0][:100], c[0][:100])


def test_poisson_disk_mask_is_an_independent_maximal_set():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 1, (3000, 3))
    keep = poisson_disk_mask(points, 0.08, rng)
    kept = points[keep]
    assert len(cKDTree(kept).query_pairs(0.08)) == 0
    d, _ = cKDTree(kept).query(points[~keep])
    assert d.max() < 0.08  # every dropped point has a kept one within the radius
