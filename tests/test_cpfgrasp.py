"""CPFGrasp: with the true pose and a noiseless wrench its best CLP is at the true contact."""

import numpy as np

from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.cpfgrasp import cpfgrasp, initial_clps
from multiscope.estimator.resampling import resample_rows
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.observations import default_whitening
from multiscope.transforms import pose2d_to_matrix, rotate_vectors, transform_points
from synthetic import box_model


def _wrench(point_E, force_E):
    return np.concatenate([force_E, np.cross(point_E, force_E)])


def _setup(pose, contact_O, normal_O, magnitude=3.0):
    model = box_model()
    config = EstimatorConfig()
    geo = ObjectGeometry.from_model(model, config.clp_motion_radius)
    E_T_O = pose2d_to_matrix(pose)
    contact_E = transform_points(E_T_O, contact_O[None])[0]
    force_E = -magnitude * rotate_vectors(E_T_O, normal_O[None])[0]
    return geo, config, E_T_O, contact_E, _wrench(contact_E, force_E)


def test_best_clp_is_within_2mm_of_the_true_contact():
    pose = np.array([0.006, -0.004, np.deg2rad(7.0)])
    for contact_O, normal_O in [
        (np.array([0.01, 0.0, 0.05]), np.array([1.0, 0.0, 0.0])),    # side face
        (np.array([0.002, 0.0, 0.09]), np.array([0.0, 0.0, 1.0])),   # end face (small)
        (np.array([-0.003, 0.005, 0.03]), np.array([0.0, 1.0, 0.0])),  # flat face
    ]:
        geo, config, E_T_O, contact_E, wrench = _setup(pose, contact_O, normal_O)
        rng = np.random.default_rng(0)
        idx = initial_clps(geo, 4, config, rng)
        state = cpfgrasp(geo, np.repeat(E_T_O[None], 4, 0), idx, wrench, default_whitening(config), config, rng, 10)
        best = np.argmax(state.scores, axis=1)
        best_points = state.points_E[np.arange(4), best]
        err = np.linalg.norm(best_points - contact_E, axis=1)
        assert np.all(err < 0.002), (contact_O, err)
        # The force found at the best CLP is the applied one (3 N along -normal), to 1%.
        f = state.forces_E[np.arange(4), best]
        assert np.allclose(np.linalg.norm(f, axis=1), 3.0, rtol=0.01)


def test_wrong_pose_explains_the_wrench_worse():
    pose = np.array([0.0, 0.0, 0.0])
    geo, config, E_T_O, contact_E, wrench = _setup(pose, np.array([0.01, 0.0, 0.05]), np.array([1.0, 0.0, 0.0]))
    # A flat face's contact is explained by any pose that keeps the face on the line of
    # action with its normal within the friction cone (mu = 0.5: 26.6 deg); these poses
    # do not: the line misses the box, the normal is outside the cone, or both.
    wrong = [pose, pose + [0.0, -0.045, 0.0], pose + [0.0, 0.0, np.deg2rad(40.0)], pose + [0.0, 0.0, np.deg2rad(-40.0)]]
    E_T_Os = pose2d_to_matrix(np.array(wrong))
    rng = np.random.default_rng(1)
    idx = initial_clps(geo, len(wrong), config, rng)
    state = cpfgrasp(geo, E_T_Os, idx, wrench, default_whitening(config), config, rng, 10)
    assert state.wrench_error[0] < 1.0
    assert np.all(state.wrench_error[1:] > 3 * state.wrench_error[0] + 1.0), state.wrench_error


def test_face_seeding_puts_clps_on_every_face():
    model = box_model()
    config = EstimatorConfig(n_face=2)
    geo = ObjectGeometry.from_model(model, config.clp_motion_radius)
    idx = initial_clps(geo, 5, config, np.random.default_rng(0))
    assert idx.shape == (5, 12)
    for f, face in enumerate(geo.faces):
        assert np.isin(idx[:, 2 * f:2 * f + 2], face).all()


def test_row_resampling_counts_follow_the_weights():
    rng = np.random.default_rng(3)
    w = rng.dirichlet(np.ones(10), size=200)
    cols = resample_rows(w, rng)
    counts = np.stack([np.bincount(r, minlength=10) for r in cols])
    assert np.all(counts >= np.floor(10 * w) - 1e-9) and np.all(counts <= np.ceil(10 * w) + 1e-9)
