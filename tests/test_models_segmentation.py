"""Alg. 1 segmentation: boxes, an L extrusion, the built-ins' faces, and CLP seeds."""

from __future__ import annotations

import numpy as np
import pytest
import shapely.geometry as sg
import trimesh

from multiscope.errors import ConfigError
from multiscope.models import BUILTIN_TOOLS, load_model, sample_face_seeds, sample_random_seeds
from multiscope.models.sampling import sample_surface
from multiscope.models.segmentation import auto_parameters, segment, segment_details, unique_normals
from multiscope.models.tools import WRENCH


@pytest.fixture(autouse=True)
def _cache_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULTISCOPE_CACHE", str(tmp_path_factory.getbasetemp() / "model-cache"))


def _planar_regions(mesh: trimesh.Trimesh) -> np.ndarray:
    """Label of the flat face (coplanar connected triangles) of every triangle."""
    labels = -np.ones(len(mesh.faces), int)
    for k, facet in enumerate(mesh.facets):
        labels[facet] = k
    lone = np.flatnonzero(labels < 0)
    labels[lone] = len(mesh.facets) + np.arange(len(lone))
    return labels


def _check_one_face_per_region(mesh, points, normals, face_index, faces, min_area=5e-6):
    """Every flat face of area >= min_area is exactly one segment, and no segment mixes faces."""
    regions = _planar_regions(mesh)
    area = np.bincount(regions, weights=mesh.area_faces)
    truth = regions[face_index]
    for f in faces:
        assert len(np.unique(truth[f])) == 1, "a segment spans two flat faces"
    big = np.flatnonzero(area >= min_area)
    owners = {r: [i for i, f in enumerate(faces) if truth[f[0]] == r] for r in big}
    assert all(len(v) == 1 for v in owners.values()), {r: len(v) for r, v in owners.items() if len(v) != 1}
    return len(big)


def test_box_gives_six_faces():
    mesh = trimesh.creation.box((0.06, 0.04, 0.03))
    points, normals, face_index = sample_surface(mesh, 1.5e-3, seed=0)
    faces = segment(points, normals, n_clusters=6, eps=4e-3, min_samples=4)
    assert len(faces) == 6
    assert sum(len(f) for f in faces) == len(points)
    _check_one_face_per_region(mesh, points, normals, face_index, faces)
    # the automatic parameters find the same
    auto = auto_parameters(points, normals)
    assert auto["n_clusters"] == 6
    assert len(segment(points, normals, **auto)) == 6


def test_l_extrusion_gives_eight_faces():
    outline = sg.Polygon([(0, 0), (0.06, 0), (0.06, 0.02), (0.02, 0.02), (0.02, 0.05), (0, 0.05)])
    mesh = trimesh.creation.extrude_polygon(outline, 0.01)
    points, normals, face_index = sample_surface(mesh, 1.5e-3, seed=2)
    # 6 side walls + top + bottom; the two +x walls and the two +y walls share normals
    assert len(unique_normals(normals)) == 6
    faces = segment(points, normals, n_clusters=6, eps=4e-3, min_samples=4)
    assert len(faces) == 8
    assert _check_one_face_per_region(mesh, points, normals, face_index, faces) == 8


def test_same_normal_faces_merge_when_eps_spans_the_gap():
    outline = sg.Polygon([(0, 0), (0.06, 0), (0.06, 0.02), (0.02, 0.02), (0.02, 0.05), (0, 0.05)])
    mesh = trimesh.creation.extrude_polygon(outline, 0.01)
    points, normals, _ = sample_surface(mesh, 1.5e-3, seed=2)
    # the two +x walls are 40 mm apart: an eps of 50 mm joins them (DBSCAN does the splitting)
    assert len(segment(points, normals, n_clusters=6, eps=0.05, min_samples=4)) == 6


EXPECTED_FACES = {"wrench": 23, "hex_key": 19, "pawl": 16, "gear": 49, "probe": 25}


@pytest.mark.parametrize("name", BUILTIN_TOOLS)
def test_builtin_defaults_give_every_flat_face_its_own_face(name):
    model = load_model(name)
    assert len(model.faces) == EXPECTED_FACES[name]
    # recover each sample's triangle to compare with the mesh's flat faces
    _, _, face_index = trimesh.proximity.closest_point(model.mesh, model.surface_points)
    n_big = _check_one_face_per_region(model.mesh, model.surface_points, model.surface_normals, face_index, model.faces)
    assert n_big == EXPECTED_FACES[name]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_wrench_segmentation_is_stable_across_seeds(seed):
    model = load_model("wrench", seed=seed)
    assert len(model.faces) == EXPECTED_FACES["wrench"]


def test_wrench_jaw_faces_are_two_separate_faces():
    model = load_model("wrench")
    p, n = model.surface_points, model.surface_normals
    half = 0.5 * WRENCH["jaw_opening"] * 1e-3
    z_end = (WRENCH["handle_top"] + WRENCH["head_length"]) * 1e-3
    slot = p[:, 2] > z_end - WRENCH["jaw_depth"] * 1e-3
    left = slot & (np.abs(p[:, 0] + half) < 1e-6) & (n[:, 0] > 0.999)  # x = -6.35 mm, facing +x
    right = slot & (np.abs(p[:, 0] - half) < 1e-6) & (n[:, 0] < -0.999)  # x = +6.35 mm, facing -x
    assert left.sum() > 25 and right.sum() > 25  # well sampled (13 x 8 mm each)
    face_of = np.full(len(p), -1)
    for i, f in enumerate(model.faces):
        face_of[f] = i
    left_faces, right_faces = np.unique(face_of[left]), np.unique(face_of[right])
    assert len(left_faces) == 1 and len(right_faces) == 1 and left_faces[0] != right_faces[0]
    for face_id, mask in ((left_faces[0], left), (right_faces[0], right)):
        assert np.array_equal(np.sort(model.faces[face_id]), np.flatnonzero(mask))
    # the jaw faces are 12.7 mm apart
    assert np.isclose(p[right, 0].mean() - p[left, 0].mean(), 12.7e-3, atol=1e-9)


def test_segment_details_and_bad_parameters():
    mesh = trimesh.creation.box((0.03, 0.03, 0.03))
    points, normals, _ = sample_surface(mesh, 2e-3, seed=0)
    seg = segment_details(points, normals, 6, 5e-3, 4, seed=0)
    assert seg.unique_normals.shape == (6, 3)
    assert sorted(np.bincount(seg.normal_labels)) == [1] * 6
    assert np.all(seg.face_labels >= 0)
    with pytest.raises(ConfigError):
        segment(points, normals, 0, 5e-3, 4)
    with pytest.raises(ConfigError):
        segment(points, normals[:10], 6, 5e-3, 4)


def test_face_seeds_cover_every_face():
    model = load_model("wrench")
    rng = np.random.default_rng(5)
    seeds = sample_face_seeds(model, 10, rng)
    assert seeds.shape == (10 * len(model.faces),)
    for i, face in enumerate(model.faces):
        block = seeds[10 * i : 10 * (i + 1)]
        assert np.isin(block, face).all()
        if len(face) >= 10:
            assert len(np.unique(block)) == 10
    # a face smaller than N_face gives all of its samples, then repeats
    small = min(model.faces, key=len)
    many = sample_face_seeds(model, len(small) + 5, np.random.default_rng(0))
    i = [j for j, f in enumerate(model.faces) if f is small][0]
    block = many[(len(small) + 5) * i : (len(small) + 5) * (i + 1)]
    assert set(block.tolist()) == set(small.tolist())


def test_random_seeds_fraction_and_count():
    model = load_model("pawl")
    m = len(model.surface_points)
    rng = np.random.default_rng(0)
    a = sample_random_seeds(model, 0.25, rng)
    assert len(a) == round(0.25 * m) and len(np.unique(a)) == len(a)
    b = sample_random_seeds(model, 100, rng)
    assert len(b) == 100 and b.max() < m
    with pytest.raises(ConfigError):
        sample_random_seeds(model, 1.5, rng)
    # deterministic for a seed
    assert np.array_equal(sample_random_seeds(model, 50, np.random.default_rng(9)),
                          sample_random_seeds(model, 50, np.random.default_rng(9)))


def test_auto_parameters_on_a_faceted_cylinder():
    mesh = trimesh.creation.cylinder(radius=0.01, height=0.08, sections=64)
    points, normals, face_index = sample_surface(mesh, 1.5e-3, seed=0)
    auto = auto_parameters(points, normals)
    assert 15 <= auto["n_clusters"] <= 30  # 64 facets + 2 caps grouped at ~20 deg
    assert 1.5e-3 * 2.5 <= auto["eps"] <= 1.5e-3 * 3.5
    faces = segment(points, normals, **auto)
    caps = [f for f in faces if abs(normals[f[0], 2]) > 0.99]
    assert len(caps) == 2 and all(len(f) == np.sum(np.abs(normals[:, 2] - normals[f[0], 2]) < 1e-9) for f in caps)
    assert 20 <= len(faces) <= 40
