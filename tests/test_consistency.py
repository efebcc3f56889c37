"""The fit test (multiscope.estimator.consistency) and the widening it asks for.

The p-values are checked against scipy's chi-square quantiles; the belief's widening on
the belief mixture (posterior.mixture_covariance); the whole path on the synthetic box
world (tests/synthetic.py): pokes that a biased sensor measured fail the test, and their
belief is wider than the same pokes' unbiased belief.
"""

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from multiscope.estimator.consistency import fit_test
from multiscope.estimator.credible import Tolerance, more_pokes_needed


@pytest.mark.parametrize("dof", [1.0, 4.5, 9.0, 30.0])
def test_the_test_rejects_exactly_beyond_the_chi_square_quantile(dof):
    at = chi2.ppf(0.99, dof)
    inside, beyond = fit_test(0.98 * at, dof, 0.01), fit_test(1.02 * at, dof, 0.01)
    assert inside.consistent and inside.inflation == 1.0
    assert not beyond.consistent
    assert beyond.p_value == pytest.approx(chi2.sf(1.02 * at, dof), rel=1e-9)
    assert beyond.inflation == pytest.approx(max(1.0, 1.02 * at / dof), rel=1e-12)


def test_without_degrees_of_freedom_or_with_alpha_zero_nothing_is_tested():
    for test in (fit_test(1e6, 0.0, 0.01), fit_test(1e6, -3.0, 0.01), fit_test(1e6, 5.0, 0.0)):
        assert test.consistent and test.inflation == 1.0 and test.p_value == 1.0


def test_an_inconsistent_fit_makes_more_pokes_needed_whatever_the_region():
    narrow = {arm: np.diag([1e-8, 1e-8, 1e-6]) for arm in ("tool", "probe")}
    tol = Tolerance(0.002, np.deg2rad(1.0))
    assert not more_pokes_needed(narrow, tol)
    assert more_pokes_needed(narrow, tol, consistent=False)


def test_inflation_scales_each_mode_and_tempers_the_weights():
    from multiscope.estimator.posterior import mixture_covariance
    from multiscope.estimator.refine import Refinement

    def mode(x, cost, var):
        return Refinement({"tool": np.array([x, 0.0, 0.0]), "probe": np.zeros(3)}, np.diag([var] * 6),
                          np.zeros((1, 3)), cost, 0.0, 0.0, True)

    floor = (0.0005, 0.0005, np.deg2rad(0.5))
    # A sharp mode and one 1 cm away, e^-20 as likely: untempered it is invisible.
    results = [mode(0.0, 0.0, 1e-8), mode(0.01, 20.0, 1e-8)]
    plain = mixture_covariance(results, "tool", np.zeros(3), floor)
    wide = mixture_covariance(results, "tool", np.zeros(3), floor, inflation=10.0)
    w = np.array([1.0, np.exp(-2.0)]) / (1.0 + np.exp(-2.0))
    assert plain[0, 0] == pytest.approx(floor[0] ** 2 + 1e-8, rel=1e-6)
    assert wide[0, 0] == pytest.approx(floor[0] ** 2 + 10 * 1e-8 + w[1] * 0.01**2, rel=1e-12)
    assert wide[1, 1] == pytest.approx(floor[1] ** 2 + 10 * 1e-8, rel=1e-12)
    # 1 cm at e^-2: the widened belief's 1-sigma reaches beyond 3 mm; the plain one stays below 0.6 mm.
    assert np.sqrt(wide[0, 0]) > 0.003 and np.sqrt(plain[0, 0]) < 0.0006


@pytest.fixture(scope="module")
def box_world():
    """The synthetic box tool and bar probe, six pokes on three faces, the estimator's objects."""
    from multiscope.estimator.config import EstimatorConfig
    from synthetic import box_objects, synthetic_observations

    config = EstimatorConfig()
    tool, probe, objects = box_objects(config)
    truth = {"tool": np.array([0.002, -0.001, np.deg2rad(2.0)]), "probe": np.array([-0.001, 0.002, np.deg2rad(-1.0)])}
    contacts = [((0.01, 0.0, 0.03), (1, 0, 0)), ((0.01, 0.0, 0.07), (1, 0, 0)), ((-0.01, 0.0, 0.05), (-1, 0, 0)),
                ((-0.01, 0.0, 0.02), (-1, 0, 0)), ((0.004, 0.0, 0.09), (0, 0, 1)), ((-0.005, 0.0, 0.09), (0, 0, 1))]
    observations, _ = synthetic_observations(tool, probe, truth["tool"], truth["probe"], contacts, seed=3)
    return objects, observations, truth, config


def _biased(observations, newtons):
    """The same pokes with a constant force bias on the tool wrist (in its E), the torque it implies unchanged."""
    out = []
    for ob in observations:
        wrench = dict(ob.wrench)
        wrench["tool"] = wrench["tool"] + np.array([newtons, 0.0, newtons, 0.0, 0.0, 0.0])
        out.append(dataclasses.replace(ob, wrench=wrench))
    return out


def test_pokes_a_biased_sensor_measured_fail_the_test_and_are_believed_less(box_world):
    from multiscope.estimator.refine import refine

    objects, observations, truth, config = box_world
    start = {arm: truth[arm].copy() for arm in truth}
    clean = refine(objects, observations, start, config)
    test_clean = fit_test(clean.chi2, clean.dof, config.consistency_alpha)
    # Noiseless pokes of an exact model: the residuals sit far inside the stated noise.
    assert test_clean.consistent and clean.dof > 0
    biased = refine(objects, _biased(observations, 0.6), start, config)
    test_biased = fit_test(biased.chi2, biased.dof, config.consistency_alpha)
    assert not test_biased.consistent and test_biased.inflation > 4.0
    assert biased.chi2 > chi2.ppf(0.99, biased.dof)


def test_the_estimators_belief_is_widened_when_its_pokes_fail_the_test_and_kept_when_they_pass():
    """The whole update (MultiScope) on analytic pokes: a 0.3 N bias on the tool wrist fails the test,
    and the reported covariance is wider than the one the same pokes give untested, the estimate the same;
    unbiased pokes pass, unwidened."""
    from multiscope.estimator.config import EstimatorConfig
    from multiscope.estimator.geometry import ObjectGeometry
    from multiscope.estimator.multiscope import MultiScope, ObjectSetup
    from multiscope.prior import DEFAULT_PRIOR
    from synthetic import any_grasp, box_model, probe_model, synthetic_observations

    tool = box_model(lo=(-0.01, -0.004, -0.01), hi=(0.012, 0.004, 0.12))
    probe = probe_model()
    truth = {"tool": np.array([0.004, -0.003, np.deg2rad(3.0)]), "probe": np.array([0.002, 0.001, np.deg2rad(-2.0)])}
    contacts = [((0.012, 0.0, 0.08), (1, 0, 0)), ((0.0, 0.004, 0.05), (0, 1, 0)), ((0.003, 0.0, 0.12), (0, 0, 1)),
                ((-0.01, 0.0, 0.10), (-1, 0, 0)), ((0.005, -0.004, 0.03), (0, -1, 0))]
    clean, _ = synthetic_observations(tool, probe, truth["tool"], truth["probe"], contacts, seed=0)
    anything = {arm: any_grasp(m) for arm, m in (("tool", tool), ("probe", probe))}

    def final(observations, alpha):
        config = EstimatorConfig(seed=0, n_opp=16, scope_steps=4, joint_search=False, refine_modes=1,
                                 refine_restarts=0, refine_prior_starts=1, consistency_alpha=alpha)
        setups = {arm: ObjectSetup(ObjectGeometry.from_model(m, config.clp_motion_radius), DEFAULT_PRIOR[arm],
                                   anything[arm]) for arm, m in (("tool", tool), ("probe", probe))}
        return MultiScope(setups, config).run(observations)[-1]

    tested = final(clean, 0.01)
    # Passed: no widening (a factor of 1 leaves the mixture as it was: test_inflation_scales_... above).
    assert tested.fit.consistent and tested.fit.dof > 0 and tested.fit.inflation == 1.0
    biased = _biased(clean, 0.3)
    tested, untested = final(biased, 0.01), final(biased, 0.0)
    assert not tested.fit.consistent and tested.fit.inflation > 4.0
    for arm in ("tool", "probe"):
        np.testing.assert_array_equal(tested.poses[arm], untested.poses[arm])  # the estimate does not move
        ratio = np.trace(tested.covariance[arm]) / np.trace(untested.covariance[arm])
        assert ratio > 2.0, (arm, ratio)


def test_a_trial_says_at_which_poke_the_fit_test_failed_and_how_much_it_widened(capsys):
    from multiscope.cli.estimate_cmd import _print_step

    arm = {"trans_err_cm": 0.4, "rot_err_deg": 1.0}
    step = {"action": 2, "name": "jaw_end", "runtime_s": 1.0, "tool": arm, "probe": arm,
            "fit": fit_test(60.0, 10.0, 0.01).to_dict()}
    _print_step(step, 5)
    assert "fit test failed, chi2 60 on 10.0: belief widened x2.4" in capsys.readouterr().out
    _print_step({**step, "fit": fit_test(9.0, 10.0, 0.01).to_dict()}, 5)
    assert "fit test" not in capsys.readouterr().out
