"""The stepped filter (MultiScope.init_state / update / run) and which actions become observations."""

import copy
import dataclasses

import numpy as np
import pytest

from multiscope.arms import ARMS
from multiscope.episode import Episode, ObjectRef
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.multiscope import FilterState, MultiScope, ObjectSetup
from multiscope.estimator.observations import CONTACT_SIGMAS, contact_problem, observations_from_episode
from multiscope.estimator.posterior import Posterior
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.config import load_robot_config
from synthetic import any_grasp, box_model, probe_model, synthetic_observations

CONTACTS = [((0.012, 0.0, 0.08), (1, 0, 0)), ((-0.01, 0.0, 0.10), (-1, 0, 0)), ((0.003, 0.0, 0.12), (0, 0, 1))]
CONFIG = EstimatorConfig(seed=5, n_opp=12, n_opp_search=24, n_pairs_scored=48, scope_steps=3, refine_modes=1,
                         refine_restarts=2)


@pytest.fixture(scope="module")
def setup():
    tool = box_model(lo=(-0.01, -0.004, -0.01), hi=(0.012, 0.004, 0.12))
    probe = probe_model()
    truth = {"tool": np.array([0.006, -0.004, 0.08]), "probe": np.array([-0.002, 0.003, -0.05])}
    observations, _ = synthetic_observations(tool, probe, truth["tool"], truth["probe"], CONTACTS, seed=1)
    anything = {arm: any_grasp(m) for arm, m in (("tool", tool), ("probe", probe))}
    objects = {arm: ObjectSetup(ObjectGeometry.from_model(m, CONFIG.clp_motion_radius), DEFAULT_PRIOR[arm], anything[arm])
               for arm, m in (("tool", tool), ("probe", probe))}
    return objects, observations


def _snapshot(state: FilterState):
    """Every array and number the state holds, deep-copied."""
    return copy.deepcopy(dataclasses.asdict(state))


def _assert_same_tree(a, b, path="state"):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _assert_same_tree(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_tree(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=path)
    else:
        assert a == b or (a != a and b != b), path  # (NaN equals NaN here)


def _same_estimates(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for arm in ARMS:
            np.testing.assert_array_equal(x.poses[arm], y.poses[arm])
            np.testing.assert_array_equal(x.particles[arm], y.particles[arm])
            np.testing.assert_array_equal(x.contact_E[arm], y.contact_E[arm])
        np.testing.assert_array_equal(x.weights, y.weights)
        assert x.score == y.score and x.dropped == y.dropped and x.refined == y.refined


def test_run_twice_gives_the_same_estimates_and_another_seed_does_not(setup):
    objects, observations = setup
    estimator = MultiScope(objects, CONFIG)
    first = estimator.run(observations[:2])
    second = estimator.run(observations[:2])
    _same_estimates(first, second)
    assert len(first) == 2 and all(e.refined for e in first)
    other = MultiScope(objects, dataclasses.replace(CONFIG, seed=6)).run(observations[:1])
    assert not np.array_equal(other[0].particles["tool"], first[0].particles["tool"])


def test_update_leaves_its_state_alone_and_repeats_exactly(setup):
    objects, observations = setup
    estimator = MultiScope(objects, CONFIG)
    state0 = estimator.init_state()
    state1, _ = estimator.update(state0, observations[0])
    before = _snapshot(state1)
    state2, est_a = estimator.update(state1, observations[1])
    _assert_same_tree(before, _snapshot(state1))  # not one array of the input state changed
    again, est_b = estimator.update(state1, observations[1])  # the same state and observation
    _same_estimates([est_a], [est_b])
    _assert_same_tree(_snapshot(state2), _snapshot(again))
    assert state1.n_actions == 1 and state2.n_actions == 2 and len(state2.memory) == 2 and len(state1.memory) == 1
    assert state1.memory[0].cloud is None  # filled on the copy the next action made, not on the original
    assert state2.memory[0].cloud is not None


def test_update_changes_nothing_it_is_given_the_estimator_included(setup):
    """update(state, observation) returns new values: the estimator's attributes, the observation and the
    estimate the refinement starts from are the same objects with the same contents afterwards; the random
    stream moves on in the returned state and the stage timings come back in the estimate."""
    objects, observations = setup
    estimator = MultiScope(objects, CONFIG)
    seen = []

    class Watched(Posterior):
        def refine_estimate(self, estimate, carried_poses, *args):
            before = copy.deepcopy((dataclasses.asdict(estimate), carried_poses))
            out = super().refine_estimate(estimate, carried_poses, *args)
            seen.append((before, (dataclasses.asdict(estimate), carried_poses), estimate, out))
            return out

    estimator.posterior = Watched(objects, estimator.config)
    attributes = dict(vars(estimator))
    reach = copy.deepcopy(estimator.reach)
    state1, _ = estimator.update(estimator.init_state(), observations[0])
    obs_before = copy.deepcopy(dataclasses.asdict(observations[1]))
    state2, estimate = estimator.update(state1, observations[1])
    assert vars(estimator).keys() == attributes.keys()
    assert all(vars(estimator)[k] is v for k, v in attributes.items())
    assert estimator.reach == reach
    _assert_same_tree(obs_before, dataclasses.asdict(observations[1]), "observation")
    assert state2.rng_state != state1.rng_state
    assert {"cpfgrasp", "pair_losses", "resample_noise", "refine"} <= set(estimate.stage_s)
    assert len(seen) == 2
    for before, after, given, (refined, _) in seen:
        _assert_same_tree(before, after, "refine_estimate's input")
        assert refined is not given and refined.refined and not given.refined
    assert seen[-1][3][0] is estimate


def test_stepping_update_equals_run(setup):
    objects, observations = setup
    estimator = MultiScope(objects, CONFIG)
    ran = estimator.run(observations)
    stepper = MultiScope(objects, CONFIG)
    state = stepper.init_state()
    stepped, saved = [], None
    for obs in observations:
        if len(stepped) == 2:
            saved = copy.deepcopy(state)
        state, estimate = stepper.update(state, obs)
        stepped.append(estimate)
    _same_estimates(ran, stepped)
    _assert_same_tree(_snapshot(estimator.state), _snapshot(state))
    # A state can be saved and resumed: the last step from a deep copy of the state, by a new estimator,
    # gives the same estimate.
    _, resumed = MultiScope(objects, CONFIG).update(saved, observations[2])
    _same_estimates([ran[2]], [resumed])


def test_init_state_is_empty_and_seeded(setup):
    objects, _ = setup
    a = MultiScope(objects, CONFIG).init_state()
    b = MultiScope(objects, CONFIG).init_state()
    assert a.n_actions == 0 and a.memory == [] and a.carried_contacts is None and a.refined is None
    assert all(a.poses[arm].shape == (0, 3) for arm in ARMS)
    assert a.rng_state == b.rng_state == np.random.default_rng(CONFIG.seed).bit_generator.state


# -------------------------------------------------------------------------------- observations


def _episode(wrenches, covariance=None):
    robot = load_robot_config()
    n = len(wrenches)
    return Episode(
        robot=robot.to_dict(),
        objects={"tool": ObjectRef(name="wrench"), "probe": ObjectRef(name="probe")},
        joint_positions={arm: np.tile(robot.arm(arm).home, (n, 1)) for arm in ARMS},
        gripper_widths={"tool": np.full(n, 0.008), "probe": np.full(n, 0.02)},
        wrenches={arm: np.array([w[arm] for w in wrenches], dtype=float) for arm in ARMS},
        sensor_covariance={} if covariance is None else {arm: np.array(covariance) for arm in ARMS},
    )


def _contact(force):
    f = np.array(force, dtype=float)
    r = np.array([0.01, 0.0, 0.1])
    return {"tool": np.concatenate([f, np.cross(r, f)]), "probe": np.concatenate([-f, np.cross(r, -f)])}


def test_misses_and_noise_level_wrenches_are_skipped_by_name_and_threshold():
    config = EstimatorConfig()
    zero = {arm: np.zeros(6) for arm in ARMS}
    faint = _contact([0.3, 0.0, 0.0])  # below min_contact_force (0.5 N)
    one_sided = {"tool": _contact([3.0, 0, 0])["tool"], "probe": np.zeros(6)}  # only one arm feels it
    episode = _episode([_contact([0.0, 0.0, -3.0]), zero, faint, one_sided, _contact([2.0, 0.0, 1.0])])
    skipped = []
    observations = observations_from_episode(episode, config, skipped=skipped)
    assert [ob.action for ob in observations] == [0, 4]
    assert [a for a, _ in skipped] == [1, 2, 3]
    threshold = max(config.min_contact_force, CONTACT_SIGMAS * config.sigma_force)
    assert f"{threshold:.3g} N" in skipped[0][1] and "tool" in skipped[0][1] and "0 N" in skipped[0][1]
    assert "0.3 N" in skipped[1][1]
    assert "probe" in skipped[2][1]  # names the arm that felt nothing
    for ob, a in zip(observations, (0, 4)):
        for arm in ARMS:
            np.testing.assert_array_equal(ob.wrench[arm], episode.wrenches[arm][a])
    assert contact_problem(episode, 0, config) is None
    # Without a list to fill, the same actions are left out silently.
    assert [ob.action for ob in observations_from_episode(episode, config)] == [0, 4]


def test_the_threshold_follows_the_stated_sensor_noise():
    config = EstimatorConfig()
    sigma_f = 0.4  # N: five sigma is 2 N, above min_contact_force
    cov = np.diag([sigma_f**2] * 3 + [0.01**2] * 3)
    episode = _episode([_contact([0.0, 0.0, -3.0]), _contact([0.0, 0.0, -1.5]), _contact([0.0, 0.0, -2.1])],
                       covariance=[cov] * 3)
    skipped = []
    observations = observations_from_episode(episode, config, skipped=skipped)
    assert [ob.action for ob in observations] == [0, 2]
    assert skipped[0][0] == 1
    assert f"{CONTACT_SIGMAS * sigma_f:.3g} N" in skipped[0][1] and "1.5 N" in skipped[0][1]
    # The kept actions carry the stated noise (sigma_F, sigma_T) for the losses.
    assert observations[0].sensor_sigma["tool"] == pytest.approx((sigma_f, 0.01))
