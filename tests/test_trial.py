"""A simulated trial end to end (simulator + estimator + evaluation), and its command line."""

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from multiscope.cli import main
from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.evaluate import pose_errors
from multiscope.experiments.trial import TrialSpec, run_trial


def test_wrench_trial_ends_much_closer_than_the_prior_spread():
    spec = TrialSpec(tool="wrench", seed=7, random_offset=True)
    record = run_trial(spec, EstimatorConfig(seed=7))
    assert len(record["steps"]) == 5
    for arm in ("tool", "probe"):
        truth = np.array(record["truth"][arm])
        prior_err = np.mean([pose_errors(p, truth)[0] for p in record["initial"][arm]])
        prior_rot = np.mean([abs(pose_errors(p, truth)[1]) for p in record["initial"][arm]])
        final = record["final"][arm]
        # The record's errors are the estimate's, recomputed here from the numbers it holds.
        assert final["trans_err_cm"] == pytest.approx(pose_errors(np.array(final["estimate"]), truth)[0])
        assert final["trans_err_cm"] < 0.3 * prior_err, (arm, final, prior_err)
        assert abs(final["rot_err_deg"]) < 0.3 * prior_rot, (arm, final, prior_rot)
    # The bolt task, redone here from the record's final estimate and truth, gives the recorded outcome.
    from multiscope.models import load_model
    from multiscope.task import task_for_trial

    outcome = task_for_trial(load_model("wrench"), np.array(record["final"]["tool"]["estimate"]),
                             np.array(record["truth"]["tool"]))
    assert isinstance(record["task_success"], bool) and record["task_success"] == outcome.success
    assert record["task"]["reason"] == outcome.reason
    # Scoring only: refined from the truth, the same pokes end within a millimetre of it, and they
    # do not prefer it to this (good) estimate.
    search = record["search"]
    assert search["truth_start"]["tool"]["trans_err_cm"] < 0.1 and search["truth_start"]["probe"]["trans_err_cm"] < 0.2
    assert not search["truth_preferred"] and search["estimate_cost"] < search["truth_start_cost"] + 1.0


def test_the_search_gap_names_an_estimate_that_the_pokes_rule_out():
    """An estimate 1 cm off: the refinement from it stays worse than the one from the truth."""
    from multiscope.arms import ARMS
    from multiscope.estimator.api import object_setup
    from multiscope.estimator.observations import observations_from_episode
    from multiscope.experiments.trial import search_gap
    from multiscope.models import load_model
    from multiscope.prior import DEFAULT_PRIOR
    from multiscope.sim.simulate import simulate_episode

    truth_poses = {"tool": np.array([0.008, -0.006, np.deg2rad(6.0)]), "probe": np.array([0.003, 0.004, np.deg2rad(-4.0)])}
    models = {"tool": load_model("wrench"), "probe": load_model("probe")}
    episode, _ = simulate_episode(models["tool"], models["probe"], tool_offset=truth_poses["tool"],
                                  probe_offset=truth_poses["probe"], aim="truth", seed=0)
    config = EstimatorConfig()
    objects = {arm: object_setup(models[arm], models[arm].grasp_width, config, DEFAULT_PRIOR[arm]) for arm in ARMS}
    observations = observations_from_episode(episode, config)
    wrong = {"tool": truth_poses["tool"] + np.array([0.0, 0.010, 0.0]), "probe": truth_poses["probe"]}
    gap = search_gap(objects, observations, truth_poses, wrong, config)
    assert gap["truth_preferred"] and gap["estimate_cost"] > gap["truth_start_cost"] + 10
    assert gap["truth_start"]["tool"]["trans_err_cm"] < 0.1
    assert not search_gap(objects, observations, truth_poses, truth_poses, config)["truth_preferred"]
    assert search_gap(objects, [], truth_poses, wrong, config) is None


def test_the_search_summary_counts_misses_the_truth_would_have_avoided():
    from multiscope.experiments.runner import _search_summary

    def record(tool_cm, preferred, start_cm):
        final = {arm: {"trans_err_cm": tool_cm} for arm in ("tool", "probe")}
        start = {arm: {"trans_err_cm": start_cm, "rot_err_deg": 0.0} for arm in ("tool", "probe")}
        return {"final": final, "search": {"truth_preferred": preferred, "truth_start": start}}

    rows = [record(1.2, True, 0.05), record(0.9, False, 0.15), record(0.1, False, 0.1), {"final": {}, "search": None}]
    summary = _search_summary(rows)
    assert (summary["n"], summary["misses"], summary["misses_truth_preferred"], summary["truth_preferred"]) == (3, 2, 1, 1)
    assert summary["truth_start_trans_cm"]["tool"] == pytest.approx(0.1)
    assert _search_summary([{"final": {}}]) is None
