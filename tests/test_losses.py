"""Each pair loss is zero (or minimal) at the truth and larger at a perturbed pose: hand-built cases."""

import numpy as np
import pytest

from multiscope.estimator import losses as L
from multiscope.transforms import invert, pose2d_to_matrix, transform_points
from synthetic import BoxSDF as SyntheticBoxSDF


def BoxSDF(half):
    """Exact box SDF centred at the origin (from the shared synthetic models)."""
    half = np.asarray(half, float)
    return SyntheticBoxSDF(-half, half)


def test_contact_loss_is_zero_when_clps_coincide_and_grows_with_distance():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1, 4, 3))
    s = np.full((1, 4), 0.25)
    same = L.pairwise_contact_loss(pts[:, :1].repeat(4, 1), s, pts[:, :1].repeat(4, 1), s)
    assert same.shape == (1, 1) and same[0, 0] == pytest.approx(0.0, abs=1e-12)
    shifted = pts[:, :1].repeat(4, 1) + np.array([0.003, 0.0, 0.004])
    assert L.pairwise_contact_loss(pts[:, :1].repeat(4, 1), s, shifted, s)[0, 0] == pytest.approx(0.005)


def test_contact_loss_matches_a_direct_double_sum():
    rng = np.random.default_rng(1)
    pt, pp = rng.normal(size=(3, 5, 3)), rng.normal(size=(2, 5, 3))
    st, sp = rng.dirichlet(np.ones(5), 3), rng.dirichlet(np.ones(5), 2)
    got = L.pairwise_contact_loss(pt, st, pp, sp)
    for i in range(3):
        for j in range(2):
            ref = sum(st[i, a] * sp[j, b] * np.linalg.norm(pt[i, a] - pp[j, b]) for a in range(5) for b in range(5))
            assert got[i, j] == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("workers", [1, 2])
def test_compiled_pair_sums_match_the_numpy_losses(monkeypatch, workers):
    """The compiled L_C and L_F (what the filter computes) against the numpy reference, 1 and 2 threads."""
    from multiscope.estimator.pair_kernel import pair_sums
    from multiscope.models import sdf as sdf_module

    monkeypatch.setattr(sdf_module, "WORKERS", workers)
    rng = np.random.default_rng(7)
    n_t, n_p, k_t, k_p = 97, 70, 6, 5  # uneven, so each thread's slice and the two K's count
    pt, pp = rng.normal(size=(n_t, k_t, 3)) * 0.05, rng.normal(size=(n_p, k_p, 3)) * 0.05
    ft, fp = rng.normal(size=(n_t, k_t, 3)) * 3.0, rng.normal(size=(n_p, k_p, 3)) * 3.0
    st, sp = rng.dirichlet(np.ones(k_t), n_t), rng.dirichlet(np.ones(k_p), n_p)
    contact, force = pair_sums(pt, ft, st, pp, fp, sp)
    np.testing.assert_allclose(contact, L.pairwise_contact_loss(pt, st, pp, sp), rtol=1e-12, atol=0)
    np.testing.assert_allclose(force, L.pairwise_force_loss(ft, st, fp, sp), rtol=1e-12, atol=0)
    assert contact.min() > 0.01 and force.min() > 0.1  # not a sum of nothing


def test_force_loss_zero_for_equal_and_opposite_forces():
    f = np.array([[[0.0, 0.0, 3.0]]])
    s = np.ones((1, 1))
    assert L.pairwise_force_loss(f, s, -f, s)[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert L.pairwise_force_loss(f, s, f, s)[0, 0] == pytest.approx(6.0)
    tilted = np.array([[[0.0, 3.0 * np.sin(0.1), -3.0 * np.cos(0.1)]]])
    assert L.pairwise_force_loss(f, s, tilted, s)[0, 0] == pytest.approx(2 * 3.0 * np.sin(0.05))


def test_penetration_counts_points_inside_the_other_object_only():
    sdf = BoxSDF([0.01, 0.01, 0.01])
    # A probe tip touching the box top face from above: no point inside.
    probe_pts = np.array([[0.0, 0.0, 0.0105], [0.0, 0.0, 0.015], [0.0, 0.0, 0.019]])[None]
    identity = np.eye(4)[None]
    assert L.penetration_counts(probe_pts, identity, sdf, 0.001)[0] == 0
    # The same probe pushed 5.5 mm into the box: only its tip is more than 1 mm deep.
    pushed = pose2d_to_matrix(np.array([0.0, -0.0055, 0.0]))[None]
    assert L.penetration_counts(probe_pts, pushed, sdf, 0.001)[0] == 1
    deep = pose2d_to_matrix(np.array([0.0, -0.017, 0.0]))[None]
    assert L.penetration_counts(probe_pts, deep, sdf, 0.001)[0] == 3
    assert L.penetration_loss(np.array([0, 2, 5]), 2).tolist() == [0.0, 0.0, 3.0]


def test_memory_loss_zero_at_truth_and_grows_with_offset():
    sdf = BoxSDF([0.05, 0.005, 0.01])
    true_pose = np.array([0.004, -0.003, np.deg2rad(5.0)])
    # Contact points on the box surface (in O), seen in E through the true pose.
    surface_O = np.array([[0.05, 0.0, 0.0], [0.0, 0.0, 0.01], [-0.02, 0.0, -0.01]])
    cloud_E = transform_points(pose2d_to_matrix(true_pose), surface_O)
    w = np.full(3, 1 / 3)
    poses = np.array([true_pose, true_pose + [0.002, 0, 0], true_pose + [0, 0.004, 0], true_pose + [0, 0, 0.1]])
    got = L.memory_loss(cloud_E, w, pose2d_to_matrix(poses), sdf)
    assert got[0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(got[1:] > 5e-4)
    assert L.memory_loss(np.zeros((0, 3)), np.zeros(0), pose2d_to_matrix(poses), sdf).tolist() == [0.0] * 4


def test_wrench_loss_is_relative_to_the_best_error():
    eps = np.array([0.5, 0.2, 1.0])
    assert L.wrench_loss(eps, eps.min()).tolist() == pytest.approx([0.3, 0.0, 0.8])


def test_invert_is_consistent_with_transform_points():
    T = pose2d_to_matrix(np.array([0.01, -0.02, 0.3]))
    p = np.random.default_rng(2).normal(size=(5, 3))
    assert np.allclose(transform_points(invert(T), transform_points(T, p)), p, atol=1e-14)


def test_line_of_action_recovers_the_contact_line():
    r = np.array([0.03, -0.01, 0.08])
    f = np.array([-1.0, 2.0, 0.5])
    r0, d = L.line_of_action(np.concatenate([f, np.cross(r, f)]))
    assert np.allclose(d, f / np.linalg.norm(f))
    assert np.allclose(np.cross(r - r0, d), 0.0, atol=1e-14)  # r lies on the line
    assert abs(r0 @ d) < 1e-14  # r0 is the closest point to the origin


def test_line_entry_point_is_the_first_surface_crossing_along_the_force():
    sdf = BoxSDF([0.01, 0.005, 0.05])
    # A force pushing along -x into the +x face at z = 0.02, seen through two poses.
    contact_O, d_O = np.array([0.01, 0.0, 0.02]), np.array([-1.0, 0.0, 0.0])
    true_pose = np.array([0.003, 0.004, 0.1])
    T = pose2d_to_matrix(true_pose)
    r0, d = L.line_of_action(np.concatenate([T[:3, :3] @ d_O, np.cross(transform_points(T, contact_O[None])[0], T[:3, :3] @ d_O)]))
    poses = pose2d_to_matrix(np.array([true_pose, true_pose + [0.0, 0.0, 0.2], true_pose + [0.0, 0.08, 0.0]]))
    entry, angle, hit = L.line_entry_points(r0, d, poses, sdf, np.zeros(3), radius=0.06)
    assert hit.tolist() == [True, True, False]
    assert np.allclose(entry[0], transform_points(T, contact_O[None])[0], atol=2e-4)
    assert angle[0] == pytest.approx(0.0, abs=1e-6)
    assert angle[1] == pytest.approx(0.2, abs=1e-6)  # the face is turned by 0.2 rad against the force


def test_inflated_entry_lands_on_the_surface_for_a_line_that_passes_beside_a_thin_tip():
    sdf = BoxSDF([0.001, 0.001, 0.05])  # a 2 mm square rod: its end face is the tip at z = 0.05
    # A force along -z whose measured line passes 2.5 mm beside the rod's axis.
    r0, d = np.array([0.0025, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])
    pose = pose2d_to_matrix(np.zeros((1, 3)))
    _, _, hit = L.line_entry_points(r0, d, pose, sdf, np.zeros(3), radius=0.06)
    assert not hit[0]  # the bare line misses the rod
    entry, _, hit = L.line_entry_points(r0, d, pose, sdf, np.zeros(3), radius=0.06, inflate=0.004)
    assert hit[0]
    assert abs(sdf(entry)[0][0]) < 2e-4  # projected back onto the real surface
    assert entry[0, 2] > 0.045  # at the tip end, not down the side


def test_noise_widens_the_scales_by_what_it_does_to_the_line_of_action():
    from multiscope.estimator.config import EstimatorConfig
    from multiscope.estimator.multiscope import action_scales
    from multiscope.estimator.observations import ActionObservation

    config = EstimatorConfig()
    wrench = np.array([0.0, 0.0, -3.0, 0.0, 0.0, 0.0])
    eye = {"tool": np.eye(4), "probe": np.eye(4)}
    quiet = ActionObservation(eye, {"tool": wrench, "probe": -wrench}, {"tool": np.eye(6), "probe": np.eye(6)})
    noisy = ActionObservation(eye, quiet.wrench, quiet.whitening, sensor_sigma={"tool": (0.15, 0.0015), "probe": (0.15, 0.0015)})
    reach = {"tool": 0.1, "probe": 0.1}
    s0, s1 = action_scales(quiet, config, reach), action_scales(noisy, config, reach)
    assert s0.contact == config.scale_contact and s0.force == config.scale_force
    # sqrt(0.0015^2 + (0.1 * 0.15)^2) / 3 = 5.02 mm per arm, in quadrature with the 2 mm base.
    expected = np.sqrt(config.scale_contact**2 + 2 * (0.0015**2 + 0.015**2) / 9.0)
    assert s1.contact == pytest.approx(expected, rel=1e-9)
    assert s1.friction["tool"] is None  # the flat cone (no friction-angle prior) stays flat
    with_prior = action_scales(noisy, EstimatorConfig(friction_angle_sigma_deg=6.0), reach)
    assert with_prior.friction["tool"] == pytest.approx(np.hypot(np.deg2rad(6.0), 0.05))


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("inflate", [0.0, 0.003])
def test_compiled_line_entry_matches_the_numpy_walk_on_a_grid_sdf(monkeypatch, workers, inflate):
    """The compiled walk (estimator/entry_kernel.py, what the line memory takes) against the numpy walk it
    replaces, on the wrench's grid SDF: lines through the tool from poses over its prior box, most of
    them entering, some missing."""
    from multiscope.estimator import fast_paths
    from multiscope.models import load_model
    from multiscope.models import sdf as sdf_module

    monkeypatch.setattr(sdf_module, "WORKERS", workers)
    model = load_model("wrench")
    sdf = model.sdf
    rng = np.random.default_rng(3)
    poses = pose2d_to_matrix(np.column_stack([rng.uniform(-0.1, 0.1, 300), rng.uniform(-0.1, 0.1, 300),
                                              rng.uniform(-1.5, 1.5, 300)]))
    center = 0.5 * (sdf.box_min + sdf.box_max)
    radius = float(np.linalg.norm(sdf.box_max - sdf.box_min)) / 2
    r0, d = np.array([0.004, 0.0, 0.02]), np.array([-0.8, 0.0, -0.6])
    monkeypatch.setattr(fast_paths, "ENABLED", True)
    entry, angle, hit = L.line_entry_points(r0, d, poses, sdf, center, radius, inflate=inflate)
    monkeypatch.setattr(fast_paths, "ENABLED", False)
    want_entry, want_angle, want_hit = L.line_entry_points(r0, d, poses, sdf, center, radius, inflate=inflate)
    assert 50 < np.count_nonzero(want_hit) < 290  # both kinds of line
    assert np.count_nonzero(hit != want_hit) <= 1  # a line grazing the surface may go either way in the last bit
    both = hit & want_hit
    np.testing.assert_allclose(entry[both], want_entry[both], rtol=0, atol=1e-12)
    np.testing.assert_allclose(angle[both], want_angle[both], rtol=0, atol=1e-9)


@pytest.mark.parametrize("workers", [1, 2])
def test_compiled_penetration_counts_match_numpys_on_a_grid_sdf(monkeypatch, workers):
    """L_P's counts, compiled (reading only grid cells with a corner inside), against the numpy count, on the
    wrench's grid SDF: the probe's points placed over poses that overlap the wrench by various depths."""
    from multiscope.estimator import fast_paths
    from multiscope.models import load_model
    from multiscope.models import sdf as sdf_module

    monkeypatch.setattr(sdf_module, "WORKERS", workers)
    tool, probe = load_model("wrench"), load_model("probe")
    rng = np.random.default_rng(5)
    n = 400
    idx = rng.integers(0, len(probe.surface_points), (n, 30))
    points = probe.surface_points[idx]  # each placement its own 30 points
    poses = pose2d_to_matrix(np.column_stack([rng.uniform(-0.04, 0.04, n), rng.uniform(-0.1, 0.1, n),
                                              rng.uniform(-np.pi, np.pi, n)]))
    monkeypatch.setattr(fast_paths, "ENABLED", True)
    counts = L.penetration_counts(points, poses, tool.sdf, 0.001)
    monkeypatch.setattr(fast_paths, "ENABLED", False)
    want = L.penetration_counts(points, poses, tool.sdf, 0.001)
    assert np.count_nonzero(want) > 40 and want.max() > 5  # many placements overlap, some deeply
    # A point within rounding of the depth may count either way: at most two placements, by one point.
    assert np.count_nonzero(counts != want) <= 2 and np.all(np.abs(counts - want) <= 1)
