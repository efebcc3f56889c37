"""MultiSCOPE end to end on analytic observations (no simulator): accuracy and determinism."""

import numpy as np
import pytest

from multiscope.estimator.config import EstimatorConfig, Losses
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.multiscope import MultiScope, ObjectSetup
from multiscope.experiments.evaluate import pose_errors
from multiscope.prior import DEFAULT_PRIOR
from synthetic import any_grasp, box_model, probe_model, synthetic_observations

PROBE_TIP = probe_model().tip  # the centre of the bar's flat end (O)

CONTACTS = [((0.012, 0.0, 0.08), (1, 0, 0)), ((0.0, 0.004, 0.05), (0, 1, 0)), ((0.003, 0.0, 0.12), (0, 0, 1)),
            ((-0.01, 0.0, 0.10), (-1, 0, 0)), ((0.005, -0.004, 0.03), (0, -1, 0))]


def _run(seed, n_actions, config):
    tool = box_model(lo=(-0.01, -0.004, -0.01), hi=(0.012, 0.004, 0.12))
    probe = probe_model()
    rng = np.random.default_rng(100 + seed)
    truth = {"tool": DEFAULT_PRIOR["tool"].sample(rng), "probe": DEFAULT_PRIOR["probe"].sample(rng)}
    obs, _ = synthetic_observations(tool, probe, truth["tool"], truth["probe"], CONTACTS[:n_actions], seed=seed)
    # The synthetic box and probe are not held by a Panda hand: every pose in the prior is a grasp.
    anything = {arm: any_grasp(m) for arm, m in (("tool", tool), ("probe", probe))}
    setups = {arm: ObjectSetup(ObjectGeometry.from_model(m, config.clp_motion_radius), DEFAULT_PRIOR[arm], anything[arm])
              for arm, m in (("tool", tool), ("probe", probe))}
    estimator = MultiScope(setups, config)
    return estimator.run(obs), truth, estimator


def test_five_noiseless_pokes_end_much_closer_than_the_prior():
    """Five analytic noiseless pokes, over four seeds (a particle filter is checked on several streams).

    Measured on seeds 0-7: the tool ends at the truth (< 0.002 cm) in half, at most 0.76 cm off
    (0.45 of its prior error); the probe's flat 6 mm end leaves where on it the contact lies open,
    so its tip (the point the pokes pin) ends 0.03-0.31 cm off, within the end's half-diagonal
    (0.42 cm), and how it is turned about the tip is left loose (up to 5 deg). The joint search is
    off: here it changes no estimate (measured) and has its own tests.
    """
    from multiscope.transforms import pose2d_to_matrix

    rows = []
    for seed in range(4):
        config = EstimatorConfig(seed=seed, n_opp=24, scope_steps=10, joint_search=False)
        estimates, truth, estimator = _run(seed, 5, config)
        row = {}
        for arm in ("tool", "probe"):
            prior_err = np.mean([pose_errors(p, truth[arm])[0] for p in estimator.initial_poses[arm]])
            trans, rot = pose_errors(estimates[-1].poses[arm], truth[arm])
            row[arm] = (trans, abs(rot), prior_err)
        tip = [(pose2d_to_matrix(p) @ np.append(PROBE_TIP, 1.0))[:3] for p in (estimates[-1].poses["probe"], truth["probe"])]
        row["tip_cm"] = 100 * float(np.linalg.norm(tip[0] - tip[1]))
        rows.append(row)
    tool = np.array([r["tool"] for r in rows])
    probe = np.array([r["probe"] for r in rows])
    tips = np.array([r["tip_cm"] for r in rows])
    assert np.all(tool[:, 2] > 0.5) and np.all(probe[:, 2] > 0.5), rows  # the prior is far off
    assert np.all(tool[:, 0] < tool[:, 2]), rows  # no trial ends further than its prior
    assert np.median(tool[:, 0]) < 0.3 * np.median(tool[:, 2]) and np.median(tool[:, 1]) < 2.0, rows
    assert np.median(probe[:, 0]) < 0.5 * np.median(probe[:, 2]), rows
    assert np.all(tips < 0.6), rows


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
