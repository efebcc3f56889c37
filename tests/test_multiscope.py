"""MultiSCOPE end to end on analytic observations (no simulator): accuracy and determinism."""

import numpy as np
import pytest

from multiscope.estimator.config import EstimatorConfig, Losses
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.multiscope import MultiScope, ObjectSetup
from multiscope.experiments.evaluate import pose_errors
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.hand import GraspRule
from synthetic import box_model, probe_model, synthetic_observations

CONTACTS = [((0.012, 0.0, 0.08), (1, 0, 0)), ((0.0, 0.004, 0.05), (0, 1, 0)), ((0.003, 0.0, 0.12), (0, 0, 1)),
            ((-0.01, 0.0, 0.10), (-1, 0, 0)), ((0.005, -0.004, 0.03), (0, -1, 0))]


def _run(seed, n_actions, config):
    tool = box_model(lo=(-0.01, -0.004, -0.01), hi=(0.012, 0.004, 0.12))
    probe = probe_model()
    rng = np.random.default_rng(100 + seed)
    truth = {"tool": DEFAULT_PRIOR["tool"].sample(rng), "probe": DEFAULT_PRIOR["probe"].sample(rng)}
    obs, _ = synthetic_observations(tool, probe, truth["tool"], truth["probe"], CONTACTS[:n_actions], seed=seed)
    # The synthetic box and probe are not held by a Panda hand: every pose in the prior is a grasp.
    anything = {arm: GraspRule(m.sdf, m.grasp_width, tolerance=np.inf, min_pad_coverage=0.0)
                for arm, m in (("tool", tool), ("probe", probe))}
    setups = {arm: ObjectSetup(ObjectGeometry.from_model(m, config.clp_motion_radius), DEFAULT_PRIOR[arm], anything[arm])
              for arm, m in (("tool", tool), ("probe", probe))}
    estimator = MultiScope(setups, config)
    return estimator.run(obs), truth, estimator


@pytest.mark.parametrize("seed", [0, 1])
def test_short_trial_ends_much_closer_than_the_prior(seed):
    config = EstimatorConfig(seed=seed, n_opp=24, scope_steps=10)
    estimates, truth, estimator = _run(seed, 3, config)
    for arm in ("tool", "probe"):
        prior_err = np.mean([pose_errors(p, truth[arm])[0] for p in estimator.initial_poses[arm]])
        trans, rot = pose_errors(estimates[-1].poses[arm], truth[arm])
        assert prior_err > 0.5
        assert trans < min(0.8, 0.5 * prior_err), (arm, trans, prior_err)
        assert abs(rot) < 3.0, (arm, rot)


def test_same_seed_same_estimate_and_another_seed_differs():
    config = EstimatorConfig(seed=3, n_opp=16, scope_steps=4)
    a, _, _ = _run(0, 2, config)
    b, _, _ = _run(0, 2, config)
    c, _, _ = _run(0, 2, EstimatorConfig(seed=4, n_opp=16, scope_steps=4))
    for arm in ("tool", "probe"):
        assert np.array_equal(a[-1].poses[arm], b[-1].poses[arm])
        assert np.array_equal(a[-1].particles[arm], b[-1].particles[arm])
    assert not np.array_equal(a[-1].poses["tool"], c[-1].poses["tool"])


def test_losses_from_letters():
    assert Losses.from_letters("P+C+F") == Losses(True, True, True, False, False)
    assert Losses.from_letters("full") == Losses()
    assert Losses.from_letters("W").letters() == "W"
    with pytest.raises(Exception, match="letters"):
        Losses.from_letters("P+X")


def test_configuration_file_round_trip_and_errors(tmp_path, capsys):
    from multiscope.cli import main
    from multiscope.estimator.config import load_config

    out = tmp_path / "c.yaml"
    assert main(["config", "--out", str(out)]) == 0
    assert load_config(out) == EstimatorConfig()
    out.write_text(out.read_text().replace("n_opp: 60", "n_opp: 12"))
    assert load_config(out).n_opp == 12
    (tmp_path / "bad.yaml").write_text("n_opp: 12\nparticle_count: 3\n")
    assert main(["config", "--config", str(tmp_path / "bad.yaml")]) == 2
    err = capsys.readouterr().err
    assert "particle_count" in err and "bad.yaml" in err and err.count("\n") == 1
