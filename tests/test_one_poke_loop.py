"""The one poke loop (multiscope.session): the simulator is an executor, the session plans and estimates.

Held to the bit: the episodes a closed-loop simulation records, and every estimate on them, are the
ones the code gave before the loop moved into the session (tests/data/unchanged.json, recorded by that
code at 0 %, 5 % and 8 % noise). Bit-for-bit holds only in the numeric environment they were recorded
in (tests/fingerprint.py): elsewhere that test is skipped, saying why, and the checks below that compare
two runs in this process stand in for it.
"""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from fingerprint import fingerprint  # noqa: E402

from multiscope.arms import ARMS  # noqa: E402
from multiscope.episode import episode_from_dict, episode_to_dict  # noqa: E402
from multiscope.estimator.api import estimate_episode  # noqa: E402
from multiscope.estimator import fast_paths  # noqa: E402
from multiscope.estimator.config import EstimatorConfig  # noqa: E402
from multiscope.estimator.online import OnlineEstimate  # noqa: E402
from multiscope.experiments.simulated import simulate_episode  # noqa: E402
from multiscope.measurement import Measurement  # noqa: E402
from multiscope.models import load_model  # noqa: E402
from multiscope.robot.config import load_robot_config  # noqa: E402
from multiscope.session import PokeSession, drive  # noqa: E402
from multiscope.sim.executor import SimExecutor, true_offsets  # noqa: E402

UNCHANGED = json.loads((Path(__file__).parent / "data" / "unchanged.json").read_text())
MODELS = {"tool": load_model("wrench"), "probe": load_model("probe")}


def _config(seed: int) -> EstimatorConfig:
    # Recorded before the fit test (estimator/consistency.py), which widens an inconsistent belief and so
    # changes later plans: with it off, the loop must give what it gave then.
    # Misses as evidence (estimator/free_space.py) came after too.
    return EstimatorConfig(seed=seed, consistency_alpha=0.0, free_space=False, **UNCHANGED["config"])


def _poses(estimate) -> list[float]:
    return estimate.poses["tool"].tolist() + estimate.poses["probe"].tolist()


@pytest.mark.parametrize("case", UNCHANGED["cases"], ids=lambda c: f"noise{c['noise']:g}")
def test_closed_loop_episodes_and_estimates_are_unchanged_to_the_bit(case, monkeypatch):
    # The numpy references (multiscope/estimator/fast_paths.py): the arithmetic these were recorded with; the
    # compiled paths are held to them by their own tests, to rounding.
    monkeypatch.setattr(fast_paths, "ENABLED", False)
    recorded = UNCHANGED["fingerprint"]
    if fingerprint() != recorded:
        pytest.skip("recorded in another numeric environment (tests/fingerprint.py): bit-for-bit holds only in one")
    seed, noise = case["seed"], case["noise"]
    episode, _ = simulate_episode(MODELS["tool"], MODELS["probe"], random_offset=True, seed=seed, aim="estimate",
                                  noise=noise, config=_config(seed), max_pokes=UNCHANGED["max_pokes"])
    assert episode_to_dict(episode) == case["episode"]
    estimates, _ = estimate_episode(episode_from_dict(case["episode"]), MODELS, _config(seed))
    assert [_poses(e) for e in estimates] == case["estimates"]


def _session_against_sim(seed: int, noise: float):
    robot = load_robot_config()
    poses = true_offsets(MODELS, robot, {}, True, seed)
    with SimExecutor(MODELS, poses, robot=robot, noise=noise, seed=seed) as sim:
        session = PokeSession(robot, MODELS, q_tool=sim.q_tool, widths=sim.widths, config=_config(seed), seed=seed,
                              max_pokes=3)
        seen = []
        episode = drive(session, sim, on_poke=lambda i, step: seen.append((i, step.action)))
        return session, episode, sim.truth(), seen


def test_the_session_estimates_what_the_batch_and_the_online_estimate_give_on_its_record():
    """One estimator set-up: the session's estimate after each poke equals, to the bit, the batch
    estimate and the online (--follow) one on the episode it recorded, in this process."""
    session, episode, truth, seen = _session_against_sim(1, 0.05)
    assert seen == [(0, 0), (1, 1), (2, 2)] and episode.n_actions == 3 and len(truth.actions) == 3
    ours = [_poses(s.estimate) for s in session.steps if s.estimate is not None]
    batch, _ = estimate_episode(episode, MODELS, _config(1))
    online = OnlineEstimate(episode, MODELS, _config(1))
    assert ours == [_poses(e) for e in batch] == [_poses(e) for e in online.add(episode)]
    assert len(ours) >= 2


def test_the_session_never_sees_the_truth_only_what_the_executor_measured():
    """Two worlds whose objects sit at different true poses, but whose measurements are replayed
    identically, give the session the same plans and estimates: it reads nothing else."""
    session, episode, _, _ = _session_against_sim(2, 0.0)

    class Replay:  # an executor that returns the first run's measurements, whatever it is asked
        def __init__(self, measured):
            self.measured = iter(measured)

        def execute(self, poke):
            return next(self.measured)

    robot = load_robot_config()
    q_tool = episode.joint_positions["tool"][0]
    widths = {arm: float(episode.gripper_widths[arm][0]) for arm in ARMS}
    again = PokeSession(robot, MODELS, q_tool=q_tool, widths=widths, config=_config(2), seed=2, max_pokes=3)
    drive(again, Replay(session.measurements))
    assert [o.plan.to_dict() for o in again.outcomes] == [o.plan.to_dict() for o in session.outcomes]
    assert [_poses(s.estimate) for s in again.steps if s.estimate] == [_poses(s.estimate) for s in session.steps
                                                                      if s.estimate]
    # A different measurement (the probe's first joint read 0.01 rad off) changes the estimate.
    shifted = [Measurement({"tool": m.q["tool"], "probe": m.q["probe"] + np.r_[0.01, np.zeros(6)]}, m.widths,
                           m.wrench, m.covariance, m.travel, m.contact_detected) for m in session.measurements]
    other = PokeSession(robot, MODELS, q_tool=q_tool, widths=widths, config=_config(2), seed=2, max_pokes=3)
    drive(other, Replay(shifted))
    assert not np.allclose(_poses(other.last), _poses(session.last))


def test_a_session_stops_when_its_budget_is_spent_and_says_no_more():
    session, episode, _, _ = _session_against_sim(3, 0.0)
    assert session.attempts == 3 and session.next_poke() is None and episode.n_actions == 3
    assert episode.meta == {} and episode.source == "simulation"  # provenance is the caller's to add
