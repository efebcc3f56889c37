"""The joint refinement (multiscope.estimator.refine) on a noiseless simulated wrench episode."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative

from multiscope.arms import ARMS
from multiscope.estimator.api import object_setup
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.observations import observations_from_episode
from multiscope.estimator.line_model import LineModel
from multiscope.estimator.refine import refine
from multiscope.models import load_model
from multiscope.prior import DEFAULT_PRIOR

TRUTH = {"tool": np.array([0.008, -0.006, np.deg2rad(6.0)]), "probe": np.array([0.003, 0.004, np.deg2rad(-4.0)])}


@pytest.fixture(scope="module")
def problem():
    """Five named pokes aimed at the true poses (noise 0), the estimator's objects and observations, and the truth."""
    pytest.importorskip("pybullet")
    from multiscope.experiments.simulated import simulate_episode

    models = {"tool": load_model("wrench"), "probe": load_model("probe")}
    episode, truth = simulate_episode(models["tool"], models["probe"], tool_offset=TRUTH["tool"],
                                      probe_offset=TRUTH["probe"], aim="truth", seed=0)
    assert [a["contact"] for a in truth.actions] == ["tool"] * 5 and not any(a["slipped"] for a in truth.actions)
    config = EstimatorConfig()
    objects = {arm: object_setup(models[arm], models[arm].grasp_width, config, DEFAULT_PRIOR[arm]) for arm in ARMS}
    observations = observations_from_episode(episode, config)
    assert len(observations) == 5
    return objects, observations, truth, config


def _errors(poses):
    """Per arm: (max |x|, |z| error in mm, |theta| error in deg)."""
    out = {}
    for arm in ARMS:
        d = np.abs(poses[arm] - TRUTH[arm])
        out[arm] = (1000 * d[:2].max(), np.rad2deg(d[2]))
    return out


@pytest.mark.parametrize("cone", ["samples", "smooth"])
def test_analytic_jacobian_matches_finite_differences_away_from_kinks(problem, cone):
    objects, observations, truth, config = problem
    config = dataclasses.replace(config, refine_cone=cone)
    p = LineModel(objects, observations, config)
    rng = np.random.default_rng(0)
    compared = 0
    for _ in range(6):
        poses = [TRUTH[arm] + rng.uniform(-1, 1, 3) * [0.002, 0.002, np.deg2rad(2.0)] for arm in ARMS]
        contacts = truth.contact_points_W + rng.uniform(-0.001, 0.001, truth.contact_points_W.shape)
        x = np.concatenate(poses + [contacts.ravel()])
        J = p.jacobian(x)
        assert J.shape == (8 * 5, 6 + 15)
        # Central differences at two steps: where they disagree the function has a kink or a jump
        # there (a grid cell's boundary, the nearest sample changing, the cone's edge) and nothing is compared.
        fd = approx_derivative(p.residuals, x, method="3-point", rel_step=1e-6)
        fd_fine = approx_derivative(p.residuals, x, method="3-point", rel_step=2.5e-7)
        smooth = np.abs(fd - fd_fine) <= 1e-3 * np.maximum(1.0, np.abs(fd))
        assert smooth.mean() > 0.97
        np.testing.assert_allclose(J[smooth], fd[smooth], rtol=1e-4, atol=1e-2)
        compared += int(smooth.sum())
        # Structure: a poke's residuals see its own contact only; each arm's rows see that arm's pose only;
        # the line rows are linear in the contact (rows of the line's basis over its sigma).
        rows = J.reshape(5, 8, -1)
        for i in range(5):
            others = np.delete(np.arange(6, 21), np.arange(3 * i, 3 * i + 3))
            assert not rows[i][:, others].any()
            assert not rows[i][[0, 1, 4, 6]][:, 3:6].any() and not rows[i][[2, 3, 5, 7]][:, 0:3].any()
            assert not rows[i, :4, :6].any()
            for k, arm in enumerate(ARMS):
                block = rows[i, 2 * k:2 * k + 2, 6 + 3 * i:9 + 3 * i]
                np.testing.assert_allclose(block @ block.T, np.eye(2) / p.line_sigma[arm][i] ** 2, rtol=1e-9, atol=1e-3)
    assert compared > 0.97 * 6 * J.size


def test_compiled_terms_match_the_numpy_terms(problem):
    """The compiled rows (the default path) against the numpy reference: near the truth, and with contacts far
    off either surface (no sample within the cone's radius), residuals and Jacobian to rounding."""
    objects, observations, truth, config = problem
    p = LineModel(objects, observations, config)
    assert p._compiled_args() is not None
    rng = np.random.default_rng(3)
    active = 0
    for spread in (0.0005, 0.001, 0.01):
        for _ in range(20):
            poses = [TRUTH[arm] + rng.uniform(-1, 1, 3) * [0.003, 0.003, np.deg2rad(3.0)] for arm in ARMS]
            contacts = truth.contact_points_W + rng.uniform(-spread, spread, truth.contact_points_W.shape)
            x = np.concatenate(poses + [contacts.ravel()])
            res, jac = p.terms(x, True)
            ref_res, ref_jac = p.terms_numpy(x, True)
            np.testing.assert_allclose(res, ref_res, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(jac, ref_jac, rtol=1e-9, atol=1e-9 * np.abs(ref_jac).max())
            np.testing.assert_allclose(p.terms(x, False)[0], res, rtol=0, atol=1e-12)
            assert p.terms(x, False)[1] is None
            active += int(np.count_nonzero(res[:, 6:]))
    assert active > 20  # forces outside a cone, so the cone rows and their derivative are compared too


def test_the_compiled_seating_cost_is_the_numpy_rows_without_the_cones(problem):
    """The seating's cost of every candidate contact (compiled) against point_residuals' squared rows."""
    objects, observations, truth, config = problem
    p = LineModel(objects, observations, config)
    rng = np.random.default_rng(8)
    poses = {arm: TRUTH[arm] + rng.uniform(-1, 1, 3) * [0.003, 0.003, np.deg2rad(3.0)] for arm in ARMS}
    poke = rng.integers(0, 5, 4000)
    points = truth.contact_points_W[poke] + rng.normal(size=(4000, 3)) * 0.004
    got = p._partial_cost(poses, points, poke)
    ref = np.sum(p.point_residuals(poses, points, poke, cones=False) ** 2, axis=1)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=0)
    assert ref.min() < 10 < ref.max()


def test_the_residual_memo_answers_for_the_point_asked_even_when_the_caller_reuses_its_array(problem):
    """The residuals and Jacobian share one evaluation per point: asking at another point, or at the same
    array changed in place (a solver's work buffer), must evaluate there, never return the last point's."""
    objects, observations, truth, config = problem
    p = LineModel(objects, observations, config)
    x1 = np.concatenate([TRUTH["tool"], TRUTH["probe"], truth.contact_points_W.ravel()])
    x2 = x1 + np.concatenate([[0.002, -0.001, 0.02, -0.001, 0.002, -0.03], np.full(15, 0.0005)])
    fresh = {k: LineModel(objects, observations, config).terms(x, True) for k, x in (("1", x1), ("2", x2))}
    assert np.abs(fresh["1"][0] - fresh["2"][0]).max() > 1.0  # the two points differ by whole sigmas
    np.testing.assert_array_equal(p.jacobian(x1), fresh["1"][1].reshape(40, -1))
    np.testing.assert_array_equal(p.residuals(x2), fresh["2"][0].ravel())
    np.testing.assert_array_equal(p.jacobian(x1), fresh["1"][1].reshape(40, -1))
    buffer = x1.copy()
    np.testing.assert_array_equal(p.residuals(buffer), fresh["1"][0].ravel())
    buffer[:] = x2  # the same array, new values
    np.testing.assert_array_equal(p.jacobian(buffer), fresh["2"][1].reshape(40, -1))
    np.testing.assert_array_equal(p.residuals(buffer), fresh["2"][0].ravel())


def test_residuals_at_the_truth_are_small_and_refine_stays_there_with_a_bounded_covariance(problem):
    objects, observations, truth, config = problem
    p = LineModel(objects, observations, config)
    x_true = np.concatenate([TRUTH["tool"], TRUTH["probe"], truth.contact_points_W.ravel()])
    r = p.residuals(x_true).reshape(5, 8)
    # Lines and the tool's surface: within a sigma; the probe's 1 mm tip is finer than its 1 mm SDF grid.
    assert np.abs(r[:, :5]).max() < 1.0 and np.abs(r[:, 5]).max() < 2.0
    np.testing.assert_array_equal(r[:, 6:], 0.0)  # every true force is inside both true cones (no slip)
    result = refine(objects, observations, {arm: TRUTH[arm].copy() for arm in ARMS}, config)
    assert result.success
    errors = _errors(result.poses)
    for arm in ARMS:
        assert errors[arm][0] < 1.0 and errors[arm][1] < 0.3, (arm, errors)
    assert result.cost < 0.5 and result.max_residual < 1.0
    np.testing.assert_allclose(result.contacts_W, truth.contact_points_W, atol=1.5e-3)
    cov = result.covariance
    np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-15)
    assert np.linalg.eigvalsh(cov).min() > 0
    prior_var = np.concatenate([objects[arm].prior.half_widths ** 2 / 3.0 for arm in ARMS])
    assert np.all(np.diag(cov) <= prior_var)
    # Stronger: the data only add information, so prior - covariance is positive semi-definite.
    assert np.linalg.eigvalsh(np.diag(prior_var) - cov).min() > -1e-5 * prior_var.max()  # (round-off of the inverse)
    for arm in ARMS:
        np.testing.assert_array_equal(result.covariance_of(arm), cov[:3, :3] if arm == "tool" else cov[3:, 3:])
    # In the prior's units (1: nothing learnt), the pokes pin down most directions of the six: each tip poke
    # fixes one combination along its push (the contact's place along the line is free), the flank one more.
    # (1e-3: the prior's residuals sit inside the robust loss, which weighs them a little below 1 even here;
    # see the xfail test below for starts further out.)
    whitened = np.linalg.eigvalsh(cov / np.sqrt(np.outer(prior_var, prior_var)))
    assert whitened.max() <= 1.0 + 1e-3
    assert np.sum(whitened < 0.02) >= 4, whitened


def test_refine_is_bounded_to_the_prior_box_and_gives_none_without_observations(problem):
    objects, observations, _, config = problem
    far = {"tool": np.array([0.5, -0.5, 2.0]), "probe": np.array([-0.5, 0.5, -2.0])}
    result = refine(objects, observations[:2], far, config)
    for arm in ARMS:
        assert np.all(np.abs(result.poses[arm]) <= objects[arm].prior.half_widths + 1e-12)
    assert refine(objects, [], far, config) is None


def _from_starts_a_millimetre_and_a_degree_off(objects, observations, config) -> list:
    """Eight refinements, each started up to 1 mm and 1 deg off the truth in every coordinate of both poses."""
    rng = np.random.default_rng(0)
    results = []
    for _ in range(8):
        offset = rng.uniform(-1, 1, 6) * np.tile([0.001, 0.001, np.deg2rad(1.0)], 2)
        start = {"tool": TRUTH["tool"] + offset[:3], "probe": TRUTH["probe"] + offset[3:]}
        results.append(refine(objects, observations, start, config))
    return results


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "known limitation of refine_cone: samples (the default): the friction-cone residual takes the nearest "
    "samples' normals, so it is piecewise constant in the contacts and has no slope along the surface; a "
    "contact that lands on the wrong facet is re-seated once, but from 2 of these 8 starts 1 mm / 1 deg off "
    "the truth a single refinement still stops at whitened costs of 2-9 (refine_cone: smooth, tested below, "
    "converges from all 8)"))
def test_refine_from_starts_a_millimetre_and_a_degree_off_converges_to_the_truth(problem):
    objects, observations, _, config = problem
    failures = []
    for k, result in enumerate(_from_starts_a_millimetre_and_a_degree_off(objects, observations, config)):
        errors = _errors(result.poses)
        if not (result.cost < 0.5 and all(errors[arm][0] < 1.0 and errors[arm][1] < 0.3 for arm in ARMS)):
            failures.append((k, round(result.cost, 2), errors))
    assert not failures, failures


def test_the_smooth_cone_refines_every_start_a_millimetre_and_a_degree_off_to_one_minimum(problem):
    objects, observations, _, config = problem
    results = _from_starts_a_millimetre_and_a_degree_off(objects, observations,
                                                         dataclasses.replace(config, refine_cone="smooth"))
    costs = []
    for k, result in enumerate(results):
        errors = _errors(result.poses)
        assert all(errors[arm][0] < 1.0 and errors[arm][1] < 0.5 for arm in ARMS), (k, errors)
        costs.append(result.cost)
    # The same minimum from every start (the softness leaves a small floor at the probe's tip).
    assert max(costs) < 1.0 and max(costs) - min(costs) < 0.1, costs


def test_refined_variances_never_exceed_the_priors_from_any_start_in_the_box(problem):
    objects, observations, _, config = problem
    prior_var = np.concatenate([objects[arm].prior.half_widths ** 2 / 3.0 for arm in ARMS])
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(6):
        start = rng.uniform(-1, 1, 6) * np.sqrt(3.0 * prior_var)
        result = refine(objects, observations, {"tool": start[:3], "probe": start[3:]}, config)
        worst = max(worst, float(np.max(np.diag(result.covariance) / prior_var)))
    assert worst <= 1.0, worst


def test_seated_contacts_at_the_truth_land_on_the_true_contacts_and_explain_them(problem):
    objects, observations, truth, config = problem
    p = LineModel(objects, observations, config)
    seated = p.seated_contacts(TRUTH)
    # Within two sample spacings of the true contact, and each within the models' floors of both lines and surfaces.
    assert np.linalg.norm(seated - truth.contact_points_W, axis=1).max() < 0.003
    rows = p.point_residuals(TRUTH, seated, np.arange(len(observations)))
    assert np.abs(rows[:, 4:6]).max() < 3.0  # on both surfaces (0.3 mm units)
    # Only the pokes asked for move; the others keep what they were given.
    given = truth.contact_points_W + 0.01
    some = np.array([True, False, True, False, False])
    partly = p.seated_contacts(TRUTH, some, given)
    np.testing.assert_array_equal(partly[~some], given[~some])
    np.testing.assert_array_equal(partly[some], seated[some])


def test_the_belief_mixture_is_the_modes_second_moment_about_the_centre_plus_the_models_floor():
    from multiscope.estimator.multiscope import mixture_covariance
    from multiscope.estimator.refine import Refinement

    def mode(x, cost, var):
        poses = {"tool": np.array([x, 0.0, 0.0]), "probe": np.zeros(3)}
        return Refinement(poses, np.diag([var] * 6), np.zeros((1, 3)), cost, 0.0, 0.0, True)

    floor = (0.0005, 0.0005, np.deg2rad(0.5))
    # Two modes 4 mm apart, the second e^-1 as likely; about the first.
    results = [mode(0.0, 2.0, 1e-8), mode(0.004, 3.0, 4e-8)]
    w = np.array([1.0, np.exp(-1.0)]) / (1.0 + np.exp(-1.0))
    got = mixture_covariance(results, "tool", np.zeros(3), floor)
    expected_xx = floor[0] ** 2 + w[0] * 1e-8 + w[1] * (4e-8 + 0.004**2)
    assert got[0, 0] == pytest.approx(expected_xx, rel=1e-12)
    assert got[1, 1] == pytest.approx(floor[1] ** 2 + w @ [1e-8, 4e-8], rel=1e-12)
    assert got[2, 2] == pytest.approx(floor[2] ** 2 + w @ [1e-8, 4e-8], rel=1e-12)
    # One sharp mode: the floor is all that is left, and the floor is the configured one.
    sharp = mixture_covariance([mode(0.0, 0.0, 0.0)], "tool", np.zeros(3), (0.001, 0.002, 0.01))
    np.testing.assert_allclose(sharp, np.diag([0.001**2, 0.002**2, 0.01**2]), rtol=1e-12)
