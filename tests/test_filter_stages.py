"""Each stage of MultiScope.update alone, on inputs built by hand: propose, weigh, the consistency
check (memory dropout), resample, estimate, carry."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from multiscope.arms import ARMS
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.multiscope import (FilterState, MultiScope, ObjectSetup, PairEvaluation, carry,
                                             consistency_check)
from multiscope.estimator.resampling import elite_resample, systematic_resample, weights_from_scores
from multiscope.prior import DEFAULT_PRIOR
from multiscope.transforms import pose2d_to_matrix, transform_points
from synthetic import any_grasp, box_model, probe_model, synthetic_observations

CONFIG = EstimatorConfig(seed=7, n_opp=8, n_opp_search=20, n_pairs_scored=30, scope_steps=2, refine=False)
TRUTH = {"tool": np.array([0.006, -0.004, 0.08]), "probe": np.array([-0.002, 0.003, -0.05])}
CONTACTS = [((0.012, 0.0, 0.08), (1, 0, 0))]


@pytest.fixture(scope="module")
def setup():
    tool = box_model(lo=(-0.01, -0.004, -0.01), hi=(0.012, 0.004, 0.12))
    probe = probe_model()
    observations, _ = synthetic_observations(tool, probe, TRUTH["tool"], TRUTH["probe"], CONTACTS, seed=1)
    objects = {arm: ObjectSetup(ObjectGeometry.from_model(m, CONFIG.clp_motion_radius), DEFAULT_PRIOR[arm],
                                any_grasp(m))
               for arm, m in (("tool", tool), ("probe", probe))}
    return objects, observations[0]


def evaluation(pair_t, pair_p, score_c, contact_E, score_opp=None, idx=None):
    """A :class:`PairEvaluation` built by hand (CPFGrasp's per-pose CLPs only as ``idx``)."""
    states = None if idx is None else {arm: SimpleNamespace(idx=idx[arm]) for arm in ARMS}
    score_c = np.asarray(score_c, float)
    return PairEvaluation(states, np.asarray(pair_t), np.asarray(pair_p), score_c,
                       score_c if score_opp is None else np.asarray(score_opp, float), contact_E)


# ---------------------------------------------------------------- consistency check, memory dropout


def _carried_in():
    """Five scored pairs; the carried ones are the aligned (k, k) with k < 3, at positions 2, 3, 0."""
    pair_t = np.array([2, 0, 0, 1, 3])
    pair_p = np.array([2, 1, 0, 1, 3])
    score_c = np.array([3.0, 0.1, 1.0, 2.0, 0.2])  # the non-carried pairs score best: they must not count
    contacts = {"tool": np.arange(9.0).reshape(3, 3), "probe": -np.arange(9.0).reshape(3, 3)}
    return score_c, pair_t, pair_p, contacts


def test_consistency_check_weighs_the_carried_contacts_into_the_cloud():
    score_c, pair_t, pair_p, contacts = _carried_in()
    check = consistency_check(score_c, pair_t, pair_p, 3, contacts, None, 4.0)
    # Carried pairs in the order they were scored: 2, 0, 1 with S_C 3, 1, 2; mean S_C0 = 2.
    assert check.score_c0 == pytest.approx(2.0, abs=1e-15)
    w = np.exp(-np.array([2.0, 0.0, 1.0]))
    for arm in ARMS:
        np.testing.assert_array_equal(check.cloud[arm][0], contacts[arm][[2, 0, 1]])
        np.testing.assert_allclose(check.cloud[arm][1], w / w.sum(), rtol=1e-15)
    assert not check.dropout  # no previous score: nothing to compare with


@pytest.mark.parametrize("score_c_last, delta_c, fires", [
    (1.5, 1.2, True),  # 2 > 1.2 * 1.5 = 1.8
    (2.0, 1.2, False),  # 2 < 2.4
    (1.0, 2.0, False),  # 2 == 2 * 1: not beyond
    (0.5, 1.5, True),  # the last score is floored at 1: 2 > 1.5
    (0.5, 2.5, False),  # 2 < 2.5 * max(0.5, 1)
])
def test_memory_dropout_fires_only_beyond_delta_c_times_the_last_score(score_c_last, delta_c, fires):
    score_c, pair_t, pair_p, contacts = _carried_in()
    assert consistency_check(score_c, pair_t, pair_p, 3, contacts, score_c_last, delta_c).dropout is fires


def test_infinite_carried_scores_leave_the_mean_and_all_infinite_drops():
    score_c, pair_t, pair_p, contacts = _carried_in()
    score_c[0] = np.inf  # pair (2, 2) is now an invalid grasp
    check = consistency_check(score_c, pair_t, pair_p, 3, contacts, 1.0, 1.4)
    assert check.score_c0 == pytest.approx(1.5, abs=1e-15) and check.dropout  # mean of 1 and 2; 1.5 > 1.4
    assert check.cloud["tool"][1][0] == 0.0
    score_c[[2, 3]] = np.inf
    check = consistency_check(score_c, pair_t, pair_p, 3, contacts, 1e6, 4.0)
    assert check.score_c0 == np.inf and check.dropout
    np.testing.assert_allclose(check.cloud["probe"][1], np.full(3, 1 / 3), rtol=1e-15)


# ---------------------------------------------------------------- resampling


def test_elite_resample_keeps_the_elites_first_then_draws_by_weight():
    score = np.array([5.0, 0.5, np.inf, 0.5, 3.0, 0.0, np.inf, 9.0, 2.0, 1.0])
    chosen = elite_resample(score, 7, 3, np.random.default_rng(3))
    assert chosen.shape == (7,)
    np.testing.assert_array_equal(chosen[:3], [5, 1, 3])  # lowest scores, ties in stable order
    # The rest: the same systematic resample and permutation, drawn independently here.
    rng = np.random.default_rng(3)
    drawn = systematic_resample(weights_from_scores(score), rng)
    np.testing.assert_array_equal(chosen[3:], drawn[rng.permutation(10)][:4])
    assert np.all(np.isfinite(score[chosen]))  # an infinite score is never drawn


def test_elite_resample_repeats_when_fewer_pairs_than_wanted():
    score = np.zeros(3)
    chosen = elite_resample(score, 8, 1, np.random.default_rng(0))
    assert chosen.shape == (8,) and chosen[0] == 0
    # Equal weights: the systematic resample keeps each pair once, so the draws cycle through all three.
    assert sorted(chosen[1:4]) == [0, 1, 2]
    np.testing.assert_array_equal(chosen[4:], chosen[1:5][:4])


def test_weights_from_scores_are_exp_minus_score_normalised():
    np.testing.assert_allclose(weights_from_scores(np.array([1000.0, 1001.0, np.inf])),
                               np.array([1.0, np.exp(-1.0), 0.0]) / (1 + np.exp(-1.0)), rtol=1e-15)
    np.testing.assert_array_equal(weights_from_scores(np.full(4, np.inf)), np.full(4, 0.25))


def _scored(n_pairs, rng):
    pair_t = rng.integers(0, 6, n_pairs)
    pair_p = rng.integers(0, 6, n_pairs)
    score = rng.uniform(0, 3, n_pairs)
    contact_E = {arm: rng.normal(0, 0.02, (6, 3)) for arm in ARMS}
    idx = {arm: rng.integers(0, 100, (6, 4)) for arm in ARMS}
    poses = {arm: DEFAULT_PRIOR[arm].sample(rng, 6) * 0.5 for arm in ARMS}
    return evaluation(pair_t, pair_p, score, contact_E, idx=idx), score, poses


def test_resample_returns_n_pairs_with_their_parents_poses_and_clps(setup):
    objects, _ = setup
    ms = MultiScope(objects, CONFIG)
    ev, score, poses = _scored(15, np.random.default_rng(4))
    n, n_elite = 8, 2
    new_poses, new_idx = ms.resample(ev, score, poses, n, n_elite, action=0, step=0, gain=0.0,  # no noise
                                     rng=np.random.default_rng(11))
    chosen = elite_resample(score, n, n_elite, np.random.default_rng(11))
    np.testing.assert_array_equal(chosen[:n_elite], np.argsort(score, kind="stable")[:n_elite])
    for arm, parents in (("tool", ev.pair_t[chosen]), ("probe", ev.pair_p[chosen])):
        assert new_poses[arm].shape == (n, 3)
        np.testing.assert_array_equal(new_poses[arm], poses[arm][parents])
        np.testing.assert_array_equal(new_idx[arm], ev.states[arm].idx[parents])


def test_a_tempered_resample_draws_from_exp_minus_score_over_t(setup):
    """resample_temperature T: the draws are the untempered kernel's on score / T, so a pair 10 above the
    best keeps its share at T = 10 and all but vanishes at T = 1."""
    import dataclasses

    objects, _ = setup
    ev, _, poses = _scored(40, np.random.default_rng(6))
    score = np.where(np.arange(40) < 20, 0.0, 10.0)  # half the pairs 10 worse than the others
    drawn = {}
    for temperature in (1.0, 10.0):
        ms = MultiScope(objects, dataclasses.replace(CONFIG, resample_temperature=temperature))
        new_poses, _ = ms.resample(ev, score, poses, 400, 1, action=0, step=0, gain=0.0,  # no noise
                                   rng=np.random.default_rng(12))
        chosen = elite_resample(score / temperature, 400, 1, np.random.default_rng(12))
        np.testing.assert_array_equal(new_poses["tool"], poses["tool"][ev.pair_t[chosen]])
        drawn[temperature] = np.mean(chosen[1:] >= 20)  # the share of the worse half among the draws
    # exp(-10) ~ 5e-5 of the weight at T = 1; exp(-1) / (1 + exp(-1)) = 0.27 at T = 10.
    assert drawn[1.0] < 0.01 and abs(drawn[10.0] - np.exp(-1) / (1 + np.exp(-1))) < 0.05


def test_resample_perturbs_all_but_the_elites_inside_the_prior(setup):
    objects, _ = setup
    ms = MultiScope(objects, CONFIG)
    ev, score, poses = _scored(15, np.random.default_rng(5))
    new_poses, _ = ms.resample(ev, score, poses, 8, 2, action=0, step=0, gain=1.0, rng=np.random.default_rng(13))
    elite = np.argsort(score, kind="stable")[:2]
    for arm, pairs in (("tool", ev.pair_t), ("probe", ev.pair_p)):
        np.testing.assert_array_equal(new_poses[arm][:2], poses[arm][pairs[elite]])
        assert np.all(np.abs(new_poses[arm]) <= objects[arm].prior.half_widths)
    # The noise is Gaussian with the configured first step's sigma: every perturbed pose moved.
    moved = np.abs(new_poses["tool"][2:, None, :] - poses["tool"][None, :, :]).min(axis=1)
    assert np.all(moved.max(axis=1) > 0)


# ---------------------------------------------------------------- estimate and carry


def test_estimate_is_the_weighted_mean_of_the_pairs(setup):
    objects, _ = setup
    ms = MultiScope(objects, CONFIG)
    poses = {"tool": np.array([[0.001, 0.002, 0.1], [0.003, -0.001, -0.05], [0.009, 0.009, 0.2]]),
             "probe": np.array([[0.0, 0.001, 0.02], [-0.002, 0.0, 0.0], [0.005, 0.005, 0.1]])}
    contact_E = {"tool": np.array([[0.0, 0.0, 0.05], [0.01, 0.0, 0.06], [0.5, 0.5, 0.5]]),
                 "probe": np.array([[0.0, 0.0, 0.08], [0.0, 0.001, 0.08], [0.5, 0.5, 0.5]])}
    # Pairs (0, 1), (1, 0), (2, 2); the last scores 30 above the best: weight e^-30 < 1e-6, dropped.
    score = np.array([0.3, 0.0, 30.3])
    ev = evaluation([0, 1, 2], [1, 0, 2], score, contact_E)
    est = ms.estimate(ev, score, poses, runtime=0.25, dropped=True)
    w = np.array([np.exp(-0.3), 1.0]) / (1 + np.exp(-0.3))
    np.testing.assert_allclose(est.weights, w, rtol=1e-15)
    tool_pairs, probe_pairs = poses["tool"][[0, 1]], poses["probe"][[1, 0]]
    np.testing.assert_array_equal(est.particles["tool"], tool_pairs)
    np.testing.assert_array_equal(est.particles["probe"], probe_pairs)
    for arm, pairs, contacts in (("tool", tool_pairs, contact_E["tool"][[0, 1]]),
                                 ("probe", probe_pairs, contact_E["probe"][[1, 0]])):
        mean = w[0] * pairs[0] + w[1] * pairs[1]
        np.testing.assert_allclose(est.poses[arm], mean, rtol=1e-14)
        np.testing.assert_allclose(est.spread[arm], np.sqrt(w[0] * w[1]) * np.abs(pairs[0] - pairs[1]), rtol=1e-12)
        np.testing.assert_allclose(est.contact_E[arm], w[0] * contacts[0] + w[1] * contacts[1], rtol=1e-14)
    assert est.score == 0.0 and est.dropped and est.runtime_s == 0.25
    best = MultiScope(objects, dataclasses.replace(CONFIG, estimate="best")).estimate(ev, score, poses, 0.0, False)
    np.testing.assert_array_equal(best.poses["tool"], poses["tool"][1])
    np.testing.assert_array_equal(best.poses["probe"], poses["probe"][0])


def test_carry_keeps_the_top_pairs_in_score_order():
    rng = np.random.default_rng(6)
    poses = {arm: rng.normal(size=(4, 3)) for arm in ARMS}
    contact_E = {arm: rng.normal(size=(4, 3)) for arm in ARMS}
    pair_t, pair_p = np.array([0, 1, 2, 3, 3]), np.array([3, 2, 1, 0, 3])
    score_c = np.array([1.0, np.inf, 4.0, 2.0, 8.0])
    score = np.array([0.5, 0.2, 0.9, 0.2, 7.0])  # S_OPP: ranks pairs 1, 3, 0, 2, 4
    ev = evaluation(pair_t, pair_p, score_c, contact_E, score_opp=score)
    kept = carry(ev, score, poses, 3)
    order = [1, 3, 0]
    for arm, pairs in (("tool", pair_t), ("probe", pair_p)):
        np.testing.assert_array_equal(kept.poses[arm], poses[arm][pairs[order]])
        np.testing.assert_array_equal(kept.contacts[arm], contact_E[arm][pairs[order]])
    assert kept.score_c_last == pytest.approx(1.5, abs=1e-15)  # S_C of pairs 3 and 0; pair 1's is infinite
    more = carry(ev, score, poses, 7)  # more wanted than scored: the ranking repeats
    np.testing.assert_array_equal(more.poses["tool"], poses["tool"][pair_t[[1, 3, 0, 2, 4, 1, 3]]])
    assert carry(evaluation([0], [0], [np.inf], contact_E), np.array([np.inf]), poses, 2).score_c_last is None


# ---------------------------------------------------------------- propose and weigh


def test_propose_draws_the_prior_first_then_adds_fresh_draws_to_the_carried(setup):
    objects, _ = setup
    ms = MultiScope(objects, CONFIG)
    rng = np.random.default_rng(CONFIG.seed)
    first = ms.propose(ms.init_state(), rng)
    assert first.n_carried == 0
    for arm in ARMS:
        assert first.poses[arm].shape == (CONFIG.n_opp_search - CONFIG.n_opp, 3)
        assert np.all(np.abs(first.poses[arm]) <= objects[arm].prior.half_widths)
        np.testing.assert_array_equal(first.initial[arm], first.poses[arm])
        assert first.clp_idx[arm].shape[0] == len(first.poses[arm])
    carried = {arm: np.tile(TRUTH[arm], (CONFIG.n_opp, 1)) for arm in ARMS}
    state = FilterState(poses=carried, memory=[], carried_contacts=None, score_c_last=None, n_actions=1,
                        rng_state=rng.bit_generator.state, initial_poses=first.initial)
    later = ms.propose(state, rng)
    assert later.n_carried == CONFIG.n_opp and later.initial is first.initial
    for arm in ARMS:
        assert later.poses[arm].shape == (CONFIG.n_opp_search, 3)
        np.testing.assert_array_equal(later.poses[arm][:CONFIG.n_opp], carried[arm])
        assert not np.any(np.all(later.poses[arm][CONFIG.n_opp:] == TRUTH[arm], axis=1))


def test_weigh_scores_the_true_pair_above_a_wrong_one_and_every_aligned_pair(setup):
    objects, obs = setup
    ms = MultiScope(objects, CONFIG)
    wrong = {"tool": TRUTH["tool"] + [0.015, 0.0, 0.0], "probe": TRUTH["probe"] + [0.0, 0.008, 0.0]}
    poses = {arm: np.stack([TRUTH[arm], wrong[arm]]) for arm in ARMS}
    # Every CLP of a pose on the true contact point's nearest sample: CPFGrasp starts where the truth is.
    clp_idx = {}
    for arm, point_O in (("tool", np.array(CONTACTS[0][0])), ("probe", objects["probe"].geometry.points_O[
            np.argmax(objects["probe"].geometry.points_O[:, 2])])):
        nearest = int(np.argmin(np.linalg.norm(objects[arm].geometry.points_O - point_O, axis=1)))
        clp_idx[arm] = np.full((2, 12), nearest)
    error_min = {arm: np.inf for arm in ARMS}
    stage_s = {}
    ev = ms.weigh(obs, poses, clp_idx, CONFIG.cpf_steps_first, [], error_min, np.random.default_rng(CONFIG.seed), stage_s)
    pairs = list(zip(ev.pair_t.tolist(), ev.pair_p.tolist()))
    assert (0, 0) in pairs and (1, 1) in pairs  # the aligned (carried) pairs are always scored
    np.testing.assert_array_equal(ev.score_opp, ev.score_c)  # no memory yet
    s = dict(zip(pairs, ev.score_c))
    assert s[(0, 0)] < s[(1, 1)] and s[(0, 0)] < 1.0
    # The true pose's contact estimate is the true contact point, in the tool's E (within 2 mm).
    true_contact_E = transform_points(pose2d_to_matrix(TRUTH["tool"]), np.array([CONTACTS[0][0]]))[0]
    np.testing.assert_allclose(ev.contact_E["tool"][0], true_contact_E, atol=2e-3)
    assert all(np.isfinite(error_min[arm]) for arm in ARMS)
    assert set(stage_s) == {"cpfgrasp", "pair_losses"}
