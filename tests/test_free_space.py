"""A poke that touched nothing as evidence (multiscope.estimator.free_space): the swept path was free space.

The planted misses are found, not hand-placed: random straight sweeps of the probe near the
first poke's, kept when the probe would cross the tool under the belief's estimate (at least
2.5 mm deep: the wrench is 8 mm thick) and pass it under the truth by 2 mm or more. The
truth is used to plant the miss and to score, never given to the estimator.
"""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet")

from multiscope.arms import ARMS  # noqa: E402
from multiscope.estimator.api import make_estimator  # noqa: E402
from multiscope.estimator.config import EstimatorConfig  # noqa: E402
from multiscope.estimator.credible import CHI2_3_90  # noqa: E402
from multiscope.estimator.driver import Driver  # noqa: E402
from multiscope.estimator.free_space import FreeSpace, FreeSweep, sweep_from_episode  # noqa: E402
from multiscope.estimator.state_io import load_state, save_state  # noqa: E402
from multiscope.models import load_model  # noqa: E402
from multiscope.prior import DEFAULT_PRIOR  # noqa: E402
from multiscope.transforms import pose2d_to_matrix  # noqa: E402

TRUTH = {"tool": np.array([0.008, -0.006, np.deg2rad(6.0)]), "probe": np.array([0.003, 0.004, np.deg2rad(-4.0)])}
MODELS = {"tool": load_model("wrench"), "probe": load_model("probe")}


def _estimator(config):
    robot = _one_poke()[0].robot_config()
    return make_estimator(MODELS, {arm: MODELS[arm].grasp_width for arm in ARMS}, robot, config, DEFAULT_PRIOR)


_CACHE = {}


def _one_poke():
    if "episode" not in _CACHE:
        from multiscope.experiments.simulated import simulate_episode

        _CACHE["episode"] = simulate_episode(MODELS["tool"], MODELS["probe"], tool_offset=TRUTH["tool"],
                                             probe_offset=TRUTH["probe"], aim="nominal", noise=0.0, seed=3,
                                             max_pokes=2)
    return _CACHE["episode"]


@pytest.fixture(scope="module")
def after_one_poke():
    episode, truth = _one_poke()
    config = EstimatorConfig(seed=3)
    estimator = _estimator(config)
    driver = Driver(estimator, config)
    (estimate,) = driver.feed(episode, [0])
    return episode, truth, config, estimator, driver, estimate


def _planted(estimator, config, episode, estimate, truth, want: int = 2):
    """Sweeps through the estimate's tool that pass the true one."""
    robot = episode.robot_config()
    W_T_Et = robot.arm("tool").fk(np.asarray(episode.joint_positions["tool"][0]))
    W_T_Ep = robot.arm("probe").fk(np.asarray(episode.joint_positions["probe"][0]))
    pairs = {arm: np.stack([estimate.poses[arm], truth.poses[arm]]) for arm in ARMS}
    rng = np.random.default_rng(0)
    found = []
    for _ in range(3000):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        start = W_T_Ep.copy()
        start[:3, 3] += rng.normal(size=3) * 0.015 - 0.02 * u
        stop = start.copy()
        stop[:3, 3] += 0.04 * u
        sweep = FreeSweep(1, W_T_Et, start, stop)
        depth = FreeSpace(estimator.objects, [sweep], config).depth(pairs)[:, 0]
        if depth[0] > 0.0025 and depth[1] < -0.002:
            found.append(sweep)
            if len(found) == want:
                return found
    raise AssertionError(f"only {len(found)} planted sweeps found")


def _depth(estimator, config, sweep, poses) -> float:
    return float(FreeSpace(estimator.objects, [sweep], config).depth({arm: poses[arm][None] for arm in ARMS})[0, 0])


def _nees(estimate, poses, arm) -> float:
    d = poses[arm] - estimate.poses[arm]
    return float(d @ np.linalg.solve(estimate.covariance[arm], d))


def test_depth_is_the_probes_deepest_point_inside_the_tool_along_the_sweep(after_one_poke):
    """Against the probe's points placed by 4 x 4 transforms and queried one position at a time."""
    episode, truth, config, estimator, _, estimate = after_one_poke
    (sweep,) = _planted(estimator, config, episode, estimate, truth, want=1)
    free = FreeSpace(estimator.objects, [sweep], config)
    sdf = estimator.objects["tool"].geometry.sdf
    for poses in (estimate.poses, truth.poses):
        E_T_Op, E_T_Ot = pose2d_to_matrix(poses["probe"]), pose2d_to_matrix(poses["tool"])
        deepest = -np.inf
        n = int(np.ceil(sweep.travel / config.free_space_step) + 1)
        for s in np.linspace(0, 1, n):
            W_T_Ep = sweep.W_T_Ep_start.copy()
            W_T_Ep[:3, 3] += s * (sweep.W_T_Ep_stop[:3, 3] - sweep.W_T_Ep_start[:3, 3])
            T = np.linalg.inv(sweep.W_T_Et @ E_T_Ot) @ W_T_Ep @ E_T_Op
            points = free.points @ T[:3, :3].T + T[:3, 3]
            deepest = max(deepest, -float(sdf(points)[0].min()))
        assert _depth(estimator, config, sweep, poses) == pytest.approx(deepest, abs=1e-9)
    assert 0.0025 < _depth(estimator, config, sweep, estimate.poses) < 0.0045  # the wrench is 8 mm thick


def test_a_planted_miss_through_the_estimate_moves_it_out_and_keeps_the_truth_inside(after_one_poke):
    episode, truth, config, estimator, driver, estimate = after_one_poke
    for sweep in _planted(estimator, config, episode, estimate, truth):
        state, moved = estimator.note_miss(driver.state, sweep, estimate)
        assert moved is not None and moved.from_miss and moved.action == estimate.action
        assert state.free_sweeps == driver.state.free_sweeps + (sweep,)
        # The new estimate is not where the probe swept; the old one was 2.5 mm or more inside the tool.
        assert _depth(estimator, config, sweep, moved.poses) <= config.free_space_tolerance
        # It moved by more than the models' floor, and the truth stays inside the 90 % region of both objects.
        assert max(np.linalg.norm(moved.poses[arm][:2] - estimate.poses[arm][:2]) for arm in ARMS) > 0.002
        for arm in ARMS:
            assert _nees(moved, truth.poses, arm) < CHI2_3_90
        # Without the evidence, the miss leaves the belief where it was.
        off = dataclasses.replace(config, free_space=False)
        assert _estimator(off).note_miss(driver.state, sweep, estimate)[1] is None


def test_a_miss_far_from_the_belief_changes_nothing_it_should_not(after_one_poke):
    """A sweep 30 cm above the tool: no pair of the belief comes near it, so the estimate stays."""
    episode, truth, config, estimator, driver, estimate = after_one_poke
    robot = episode.robot_config()
    W_T_Et = robot.arm("tool").fk(np.asarray(episode.joint_positions["tool"][0]))
    start = robot.arm("probe").fk(np.asarray(episode.joint_positions["probe"][0]))
    start[:3, 3] += [0.0, 0.0, 0.30]
    stop = start.copy()
    stop[:3, 3] += [0.04, 0.0, 0.0]
    sweep = FreeSweep(1, W_T_Et, start, stop)
    _, moved = estimator.note_miss(driver.state, sweep, estimate)
    for arm in ARMS:
        assert np.linalg.norm(moved.poses[arm][:2] - estimate.poses[arm][:2]) < 1e-4


def test_the_driver_feeds_a_recorded_miss_and_the_state_keeps_it(after_one_poke, tmp_path):
    """An episode whose second action touched nothing (wrenches zeroed) and that records its stand-off: the
    driver notes the miss, re-weighs the belief before it, and a saved state keeps its sweep."""
    episode, truth, config, estimator, _, _ = after_one_poke
    assert episode.commanded and "start_q" in episode.commanded[1]
    wrenches = {arm: np.array(episode.wrenches[arm], dtype=float) for arm in ARMS}
    for arm in ARMS:
        wrenches[arm][1] = 0.0
    missed = dataclasses.replace(episode, wrenches=wrenches)
    driver = Driver(estimator, config)
    estimates = driver.feed(missed)
    assert [a for a, _ in driver.skipped] == [1]
    assert len(driver.state.free_sweeps) == 1 and driver.state.free_sweeps[0].action == 1
    # The first action's belief, re-weighed on the miss, stands in for its estimate (one estimate an action).
    assert len(estimates) == 1 and estimates[0].from_miss and estimates[0].action == 0
    assert driver.estimates == estimates
    sweep = sweep_from_episode(missed, 1)
    np.testing.assert_allclose(driver.state.free_sweeps[0].W_T_Ep_start, sweep.W_T_Ep_start)
    path = save_state(driver.state, tmp_path / "state.npz")
    loaded = load_state(path, estimator)
    assert len(loaded.free_sweeps) == 1 and loaded.free_sweeps[0].action == 1
    for name in ("W_T_Et", "W_T_Ep_start", "W_T_Ep_stop"):
        np.testing.assert_array_equal(getattr(loaded.free_sweeps[0], name), getattr(sweep, name))
