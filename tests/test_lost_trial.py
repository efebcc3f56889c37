"""A synthetic lost trial: after two pokes the filter's belief is replaced by a wrong one (every carried pair and
the last refinement 2 cm and 16 deg off for the tool, 1.3 cm and 12 deg for the probe), as a lost estimate is.

With the estimator's recovery (the joint search over every poke, the starts from the prior, the restarts) the
next three pokes bring it back; with the recovery off it stays lost, and the fit test says so at every step
(estimator/consistency.py). Wrench, five named pokes at the nominal aim, 5 % noise, one seed.
"""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet")

from multiscope.arms import ARMS  # noqa: E402
from multiscope.estimator.api import make_estimator  # noqa: E402
from multiscope.estimator.config import EstimatorConfig  # noqa: E402
from multiscope.estimator.driver import Driver  # noqa: E402
from multiscope.models import load_model  # noqa: E402
from multiscope.prior import DEFAULT_PRIOR  # noqa: E402

TRUTH = {"tool": np.array([0.008, -0.006, np.deg2rad(6.0)]), "probe": np.array([0.003, 0.004, np.deg2rad(-4.0)])}
WRONG = {"tool": np.array([-0.012, 0.008, np.deg2rad(-10.0)]), "probe": np.array([-0.006, -0.007, np.deg2rad(8.0)])}
MODELS = {"tool": load_model("wrench"), "probe": load_model("probe")}


@pytest.fixture(scope="module")
def episode():
    from multiscope.experiments.simulated import simulate_episode

    return simulate_episode(MODELS["tool"], MODELS["probe"], tool_offset=TRUTH["tool"], probe_offset=TRUTH["probe"],
                            aim="nominal", noise=0.05, seed=3)


def _lost_then_fed(episode, config):
    """Two pokes, the belief replaced by WRONG, then the last three: the estimates after each of those."""
    ep, _ = episode
    estimator = make_estimator(MODELS, {arm: MODELS[arm].grasp_width for arm in ARMS}, ep.robot_config(), config,
                               DEFAULT_PRIOR)
    driver = Driver(estimator, config)
    driver.feed(ep, [0, 1])
    lost = {arm: np.repeat(WRONG[arm][None], len(driver.state.poses[arm]), axis=0) for arm in ARMS}
    driver.state = dataclasses.replace(driver.state, poses=lost, refined={arm: WRONG[arm].copy() for arm in ARMS})
    return driver.feed(ep, [2, 3, 4])


def _error_mm(estimate, truth) -> dict:
    return {arm: 1000 * float(np.linalg.norm(estimate.poses[arm][:2] - truth.poses[arm][:2])) for arm in ARMS}


def test_a_lost_belief_recovers_with_the_search_and_stays_lost_without_it_while_the_fit_test_says_so(episode):
    _, truth = episode
    recovered = _lost_then_fed(episode, EstimatorConfig(seed=3))
    final = _error_mm(recovered[-1], truth)
    assert final["tool"] < 3.0 and final["probe"] < 4.0, final  # measured 0.5 and 1.7 mm
    assert recovered[-1].fit.consistent

    off = EstimatorConfig(seed=3, joint_search=False, refine_prior_starts=0, refine_restarts=0)
    stuck = _lost_then_fed(episode, off)
    final = _error_mm(stuck[-1], truth)
    assert max(final.values()) > 6.0, final  # measured 12.8 mm (tool and probe)
    # The lost estimate is not a confident one: the pokes fit no pose near it, at every step.
    assert not any(estimate.fit.consistent for estimate in stuck)
    assert all(estimate.fit.chi2 > 3 * estimate.fit.dof for estimate in stuck)
