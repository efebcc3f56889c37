"""Choosing the next poke by the belief's expected spread reduction (multiscope.planning.active)."""

from types import SimpleNamespace

import numpy as np
import pytest

from multiscope.arms import ARMS
from multiscope.estimator.api import object_setup
from multiscope.estimator.config import EstimatorConfig
from multiscope.models import load_model
from multiscope.planning import PlanningScene, PoseBelief
from multiscope.planning.active import (MISS_WEIGHT, PAST_TRAVEL_SIGMA, InformationChooser,
                                        expected_spread_reduction, hypothesis_outcomes)
from multiscope.planning.plan import _Candidate
from multiscope.planning.targets import PokeTarget
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.config import load_robot_config


@pytest.fixture(scope="module")
def setup():
    robot = load_robot_config()
    models = {"tool": load_model("wrench"), "probe": load_model("probe")}
    scene = PlanningScene(robot, models["tool"], models["probe"], robot.arm("tool").home.copy(),
                          {arm: models[arm].grasp_width for arm in ARMS})
    config = EstimatorConfig()
    objects = {arm: object_setup(models[arm], models[arm].grasp_width, config, DEFAULT_PRIOR[arm]) for arm in ARMS}
    return scene, objects, config


SIDE = PokeTarget("side", np.array([-0.008, 0.0, 0.08]), np.array([1.0, 0.0, 0.0]))  # the handle's -x face, pushed +x
SLOT = PokeTarget("slot", np.array([0.0, 0.0, 0.137]), np.array([0.0, 0.0, -1.0]))  # the jaw slot's bottom, along the handle


def _nominal():
    return {arm: PoseBelief(np.zeros(3), np.zeros((1, 3)), np.diag([1e-6, 1e-6, 1e-4])) for arm in ARMS}


def test_the_travel_under_a_hypothesis_is_where_its_tool_face_and_probe_tip_sit(setup):
    scene, _, _ = setup
    W_T_Et = scene.robot.arm("tool").fk(scene.q_tool)
    beliefs = _nominal()
    cand = _Candidate(scene, SIDE, beliefs, W_T_Et, 1, SIDE.tilt)
    # The tool moved along its x (into the push) by 0, 1 and 2 mm; the probe's tip along its own axis by 1.5 mm.
    tool = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [0.002, 0.0, 0.0], [0.0, 0.0, 0.0]])
    probe = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0015, 0.0]])
    hit, travel, lateral = hypothesis_outcomes(scene, SIDE, beliefs, tool, probe, W_T_Et)
    assert hit.all()
    # The handle face is flat: the travel follows the face exactly, as the push sees it.
    along_x = W_T_Et[:3, 0] @ cand.push_W
    np.testing.assert_allclose(travel[1:3] - travel[0], [0.001 * along_x, 0.002 * along_x], atol=1e-9)
    assert abs(travel[0]) < 1e-6  # planned from the hypothesis itself: it meets the face at zero stand-off
    # The probe is posed with its axis along the push: its tip 1.5 mm further along meets the face that much sooner.
    axis_W = cand.W_T_Ep0[:3, 2]
    np.testing.assert_allclose(travel[3] - travel[0], -0.0015 * (axis_W @ cand.push_W), atol=1e-9)
    # Across the push nothing moved but along it: the line of action is the same for all four.
    np.testing.assert_allclose(lateral - lateral[0], 0.0, atol=1e-9)


def test_a_hypothesis_whose_tool_is_out_of_the_way_misses(setup):
    scene, _, _ = setup
    W_T_Et = scene.robot.arm("tool").fk(scene.q_tool)
    # Far above the jaw end: touches only if the tool were 5 cm longer.
    above = PokeTarget("above", np.array([-0.02, 0.0, 0.20]), np.array([1.0, 0.0, 0.0]))
    hit, _, _ = hypothesis_outcomes(scene, above, _nominal(), np.zeros((2, 3)), np.zeros((2, 3)), W_T_Et)
    assert not hit.any()


def test_the_spread_reduction_is_the_variance_the_outcome_separates():
    X = np.array([[0.0], [0.002], [0.010], [0.012]])
    hit = np.ones(4, dtype=bool)
    lateral = np.zeros(4)
    now = float(np.var(X))
    # Every hypothesis predicts the same: nothing is learnt.
    assert expected_spread_reduction(hit, np.zeros(4), lateral, 0.001, 0.001, X) == pytest.approx(0.0, abs=1e-15)
    # Two groups 20 sigma apart: what is left is each group's own variance (1 mm^2), the rest is learnt.
    travel = np.array([0.0, 0.0, 0.02, 0.02])
    got = expected_spread_reduction(hit, travel, lateral, 0.001, 0.001, X)
    assert got == pytest.approx(now - 0.001**2, rel=1e-9)
    # Each its own outcome: all of it.
    travel = np.array([0.0, 0.02, 0.04, 0.06])
    assert expected_spread_reduction(hit, travel, lateral, 0.001, 0.001, X) == pytest.approx(now, rel=1e-9)
    # A poke that misses under every hypothesis measures nothing.
    assert expected_spread_reduction(np.zeros(4, dtype=bool), travel, lateral, 0.001, 0.001, X) == 0.0
    # Misses under half: those learn nothing; the other half sees the two that hit weighed against the misses.
    half = np.array([True, True, False, False])
    w = np.array([1.0, 1.0, MISS_WEIGHT, MISS_WEIGHT]) / (2 + 2 * MISS_WEIGHT)
    left = float(w @ (X[:, 0] - w @ X[:, 0]) ** 2)
    expected = now - 0.5 * (left + now)
    got = expected_spread_reduction(half, np.zeros(4), lateral, 0.001, 0.001, X)
    assert got == pytest.approx(expected, rel=1e-9)
    assert got > 0.45 * now  # the miss itself rules the far group out: about half the spread is learnt


def test_a_poke_along_the_uncertain_direction_gains_more_than_one_across_the_known_one(setup):
    scene, objects, config = setup
    chooser = InformationChooser(scene, objects, config, np.random.default_rng(0), noise=0.05)
    # The tool's x (across the handle) is known to 0.2 mm, its z (along it) only to 1 cm.
    beliefs = {"tool": PoseBelief(np.zeros(3), np.zeros((1, 3)), np.diag([0.0002**2, 0.01**2, np.deg2rad(1.0) ** 2])),
               "probe": PoseBelief(np.zeros(3), np.zeros((1, 3)), np.diag([0.001**2, 0.001**2, np.deg2rad(1.0) ** 2]))}
    hyp = chooser.hypotheses(beliefs, 48)
    across = chooser.gain(SIDE, beliefs, hyp)  # tells x, which is known
    along = chooser.gain(SLOT, beliefs, hyp)  # tells z
    spread_z = np.var(hyp["tool"][:, 1])
    assert along > 0.5 * spread_z, (along, spread_z)  # most of the z spread is learnt
    assert along > 5.0 * across, (along, across)


def test_the_pokes_made_so_far_weigh_the_hypotheses_by_where_the_move_stopped(setup):
    scene, objects, config = setup
    chooser = InformationChooser(scene, objects, config, np.random.default_rng(1))
    beliefs = {arm: PoseBelief(np.zeros(3), np.zeros((1, 3)), np.diag([0.004**2, 0.004**2, np.deg2rad(3.0) ** 2]))
               for arm in ARMS}
    hyp = chooser.hypotheses(beliefs, 200)
    W_T_Et = scene.robot.arm("tool").fk(scene.q_tool)
    cand = _Candidate(scene, SIDE, beliefs, W_T_Et, 1, SIDE.tilt)
    hit, travel, _ = hypothesis_outcomes(scene, SIDE, beliefs, hyp["tool"], hyp["probe"], W_T_Et)
    k = int(np.flatnonzero(hit)[7])
    plan = SimpleNamespace(W_T_E_start=cand.W_T_Ep0, push_W=cand.push_W, target=SIDE)
    w = chooser.past_weights(hyp, beliefs, [SimpleNamespace(plan=plan, travel=travel[k], measured=True)])
    assert w.sum() == pytest.approx(1.0)
    assert w[k] == pytest.approx(w.max())
    far = hit & (np.abs(travel - travel[k]) > 3 * PAST_TRAVEL_SIGMA)
    near = hit & (np.abs(travel - travel[k]) < 0.5 * PAST_TRAVEL_SIGMA)
    assert far.sum() > 20 and near.sum() >= 1
    assert w[far].max() < np.exp(-4.5) * w[k] * 1.0001
    assert w[near].min() > np.exp(-0.125) * w[k] * 0.9999
    # A measured poke that no hypothesis would have touched weighs each by MISS_WEIGHT alike: no change.
    above = PokeTarget("above", np.array([-0.02, 0.0, 0.20]), np.array([1.0, 0.0, 0.0]))
    plan_above = SimpleNamespace(W_T_E_start=_Candidate(scene, above, beliefs, W_T_Et, 1, 0.0).W_T_Ep0,
                                 push_W=cand.push_W, target=above)
    both = chooser.past_weights(hyp, beliefs, [SimpleNamespace(plan=plan, travel=travel[k], measured=True),
                                               SimpleNamespace(plan=plan_above, travel=0.0, measured=True)])
    np.testing.assert_allclose(both, w, rtol=1e-9)
    # A poke that measured nothing (a miss, a blocked start) says nothing.
    w = chooser.past_weights(hyp, beliefs, [SimpleNamespace(plan=plan, travel=travel[k], measured=False)])
    np.testing.assert_allclose(w, 1.0 / len(w))


def test_the_choice_is_ordered_by_gain_and_repeats_with_its_seed(setup):
    scene, objects, config = setup
    prior = {arm: objects[arm].prior for arm in ARMS}
    picks = []
    for _ in range(2):
        rng = np.random.default_rng(3)
        beliefs = {arm: PoseBelief.nominal(prior[arm], rng) for arm in ARMS}
        chooser = InformationChooser(scene, objects, config, rng)
        picks.append(([t.name for t in chooser.candidates(beliefs, [])], chooser.last_gains))
    assert picks[0] == picks[1]
    gains = [g for _, g in picks[0][1]]
    assert len(gains) == 16 and gains == sorted(gains, reverse=True)
    assert gains[0] > 0.0
    assert picks[0][0] == [name for name, _ in picks[0][1][:6]]


def test_the_measured_lines_of_action_weigh_the_hypotheses_by_where_they_put_the_contact(setup):
    """A hypothesis whose probe sits 5 mm across the push from the one the wrenches say touched keeps its
    travel (a flat face) but puts the contact 5 mm off both measured lines: e^(-2 * 0.5 * (5 / 2)^2) as likely."""
    from multiscope.estimator.observations import ActionObservation
    from multiscope.planning.active import PAST_LINE_SIGMA, _paths

    scene, objects, config = setup
    W_T_Et = scene.robot.arm("tool").fk(scene.q_tool)
    beliefs = _nominal()
    cand = _Candidate(scene, SIDE, beliefs, W_T_Et, 1, SIDE.tilt)
    hyp = {"tool": np.zeros((2, 3)), "probe": np.array([[0.0, 0.0, 0.0], [0.005, 0.0, 0.0]])}
    hit, travel, start = _paths(scene, cand.W_T_Ep0, cand.feature_O, cand.push_W, hyp["tool"], hyp["probe"], W_T_Et)
    assert hit.all() and abs(travel[1] - travel[0]) < 1e-9
    # What the wrists measure when hypothesis 0 is the truth: 3 N along the push at its contact.
    c = start[0] + travel[0] * cand.push_W
    f = 3.0 * cand.push_W
    W_T_Ep = cand.W_T_Ep0.copy()
    W_T_Ep[:3, 3] += travel[0] * cand.push_W
    W_T_E = {"tool": W_T_Et, "probe": W_T_Ep}
    wrench = {arm: np.concatenate([T[:3, :3].T @ force, T[:3, :3].T @ np.cross(c - T[:3, 3], force)])
              for arm, T, force in (("tool", W_T_Et, f), ("probe", W_T_Ep, -f))}
    ob = ActionObservation(W_T_E=W_T_E, wrench=wrench, whitening={arm: np.eye(6) for arm in ARMS}, action=0)
    done = [SimpleNamespace(plan=SimpleNamespace(W_T_E_start=cand.W_T_Ep0, push_W=cand.push_W, target=SIDE),
                            travel=travel[0], measured=True)]
    joints = InformationChooser(scene, objects, config, np.random.default_rng(0)).past_weights(hyp, beliefs, done)
    np.testing.assert_allclose(joints, [0.5, 0.5], rtol=1e-9)  # the travel alone cannot tell them apart
    both = InformationChooser(scene, objects, config, np.random.default_rng(0),
                              observations=lambda: {0: ob}).past_weights(hyp, beliefs, done)
    assert both[1] / both[0] == pytest.approx(np.exp(-2 * 0.5 * (0.005 / PAST_LINE_SIGMA) ** 2), rel=1e-3)
