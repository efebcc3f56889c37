"""The one grasp rule: the simulator's verdict, the estimator's and an exact-distance recomputation agree."""

import numpy as np
import pytest

from multiscope.estimator.api import object_setup
from multiscope.estimator.config import EstimatorConfig
from multiscope.models import load_model
from multiscope.models.sdf import exact_signed_distance
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.hand import FINGER_TOLERANCE, MIN_PAD_COVERAGE, contact_points_E, grasp_rule, pad_points_E
from multiscope.transforms import invert, pose2d_to_matrix, transform_points

OBJECTS = (("wrench", "tool"), ("hex_key", "tool"), ("pawl", "tool"), ("gear", "tool"), ("probe", "probe"))


@pytest.fixture(scope="module")
def models():
    return {name: load_model(name) for name, _ in OBJECTS}


def _poses(arm, rng, n=150):
    """Poses inside the prior box and well beyond it (the probe's block holds over 3x its small box)."""
    reach = 1.6 if arm == "tool" else 3.0
    return rng.uniform(-reach, reach, size=(n, 3)) * DEFAULT_PRIOR[arm].half_widths


def _exact_verdict(model, poses):
    """Pad coverage and finger depth from libigl's exact signed distance (not the grid the rule reads)."""
    E_T_O = pose2d_to_matrix(poses)
    inv = invert(E_T_O)
    fingers, pads = contact_points_E(model.grasp_width), pad_points_E()
    depth, coverage = [], []
    for T in inv:
        d_f, _ = exact_signed_distance(model.mesh, transform_points(T, fingers))
        d_p, _ = exact_signed_distance(model.mesh, transform_points(T, pads))
        depth.append(max(-d_f.min(), 0.0))
        coverage.append((d_p < 0).mean())
    return np.array(coverage), np.array(depth)


def test_the_rule_matches_an_exact_distance_recomputation(models):
    rng = np.random.default_rng(0)
    for name, arm in OBJECTS[:2] + OBJECTS[-1:]:
        model = models[name]
        poses = _poses(arm, rng, n=40)
        verdict = grasp_rule(model).verdict(poses)
        coverage, depth = _exact_verdict(model, poses)
        # The grid SDF is within a fraction of a millimetre of the exact distance: a pad point
        # that close to the outline may flip, a few percent of the pad at most.
        assert np.max(np.abs(verdict.pad_coverage - coverage)) <= 0.06, name
        np.testing.assert_allclose(verdict.finger_depth, depth, atol=4e-4)
        clear = (np.abs(coverage - MIN_PAD_COVERAGE) > 0.06) & (np.abs(depth - FINGER_TOLERANCE) > 4e-4)
        expected = (coverage >= MIN_PAD_COVERAGE) & (depth <= FINGER_TOLERANCE)
        np.testing.assert_array_equal(verdict.valid[clear], expected[clear])
        assert expected.any() and not expected.all(), name  # the sample spans both verdicts


def test_simulator_and_estimator_apply_the_same_rule(models):
    pytest.importorskip("pybullet")
    from multiscope.sim.world import grasp_problem

    config = EstimatorConfig()
    rng = np.random.default_rng(1)
    for name, arm in OBJECTS:
        model = models[name]
        estimator_rule = object_setup(model, model.grasp_width, config, DEFAULT_PRIOR[arm]).grasp
        poses = _poses(arm, rng)
        valid = estimator_rule.valid(poses)
        sim = np.array([grasp_problem(model, pose) for pose in poses], dtype=object)
        np.testing.assert_array_equal(valid, sim == None)  # noqa: E711
        assert valid.any() and not valid.all(), name
        # The reason names the failing test of the rule.
        for pose, problem in zip(poses, sim):
            if problem is not None:
                assert "finger pad" in problem or "inside the object" in problem


def test_drawn_true_offsets_are_valid_grasps_for_the_estimator(models):
    pytest.importorskip("pybullet")
    from multiscope.sim.executor import draw_offset

    config = EstimatorConfig()
    rng = np.random.default_rng(2)
    for name, arm in OBJECTS:
        model = models[name]
        rule = object_setup(model, model.grasp_width, config, DEFAULT_PRIOR[arm]).grasp
        draws = np.array([draw_offset(model, arm, rng) for _ in range(40)])
        assert rule.valid(draws).all(), name
        assert DEFAULT_PRIOR[arm].contains(draws).all()
        # Drawn over the whole box, not a shrunken one: the draws reach well out in every coordinate.
        reach = np.abs(draws).max(axis=0) / DEFAULT_PRIOR[arm].half_widths
        assert reach.min() > 0.7, (name, reach)


def test_a_pose_far_off_the_pads_is_refused_with_the_coverage_named(models):
    pytest.importorskip("pybullet")
    from multiscope.sim.world import grasp_problem

    wrench = models["wrench"]
    assert grasp_problem(wrench, np.zeros(3)) is None
    far = grasp_problem(wrench, np.array([0.05, 0.0, 0.0]))  # the tab is 28 mm wide: the pads are off it
    assert far is not None and "finger pad" in far
    deep = grasp_problem(wrench, np.array([0.0, -0.04, 0.0]))  # 4 cm down: the tab reaches into the palm
    assert deep is not None and "inside the object" in deep


def test_remembered_answers_are_the_answers(models, monkeypatch):
    """The rule remembers each pose's answer: a batch of remembered and new poses, and a store that starts
    again when full, give a fresh rule's verdict entry for entry."""
    model = models["wrench"]
    rng = np.random.default_rng(5)
    poses = _poses("tool", rng, n=120)
    fresh = grasp_rule(model).verdict(poses)
    assert 0 < fresh.valid.sum() < len(poses)  # both answers occur
    rule = grasp_rule(model)
    monkeypatch.setattr(type(rule), "REMEMBERED", 100)
    rule.verdict(poses[:70])
    assert len(rule._answers) == 70
    mixed = np.concatenate([poses[50:120], poses[:50]])  # 20 remembered first, then 50 new: the store restarts
    again = rule.verdict(mixed)
    order = np.r_[50:120, 0:50]
    np.testing.assert_array_equal(again.valid, fresh.valid[order])
    np.testing.assert_array_equal(again.pad_coverage, fresh.pad_coverage[order])
    np.testing.assert_array_equal(again.finger_depth, fresh.finger_depth[order])
    assert len(rule._answers) <= 100
    np.testing.assert_array_equal(rule.verdict(poses).valid, fresh.valid)
