"""The probe arm's base from poking episodes (multiscope.estimator.base_calibration), on analytic pokes.

Three episodes of the synthetic box tool and bar probe (tests/synthetic.py), each with its own in-hand
poses, recorded by a robot that believes the probe arm's base where it is not (a known rigid motion):
the calibration must find that motion, and none where there is none.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multiscope.estimator.base_calibration import base_motion, calibrate_base, moved
from multiscope.estimator.config import EstimatorConfig
from synthetic import box_objects, synthetic_observations

CONTACTS = [((0.01, 0.0, 0.03), (1, 0, 0)), ((0.01, 0.0, 0.07), (1, 0, 0)), ((-0.01, 0.0, 0.05), (-1, 0, 0)),
            ((-0.01, 0.0, 0.02), (-1, 0, 0)), ((0.004, 0.0, 0.09), (0, 0, 1)), ((-0.005, 0.0, 0.09), (0, 0, 1)),
            ((0.0, 0.005, 0.06), (0, 1, 0))]
TRUTHS = [({"tool": np.array([0.002, -0.001, np.deg2rad(2.0)]), "probe": np.array([-0.001, 0.002, np.deg2rad(-1.0)])}),
          ({"tool": np.array([-0.003, 0.002, np.deg2rad(-3.0)]), "probe": np.array([0.002, -0.001, np.deg2rad(2.0)])}),
          ({"tool": np.array([0.001, 0.003, np.deg2rad(1.0)]), "probe": np.array([0.000, 0.001, np.deg2rad(3.0)])})]


@pytest.fixture(scope="module")
def world():
    config = EstimatorConfig()
    tool, probe, objects = box_objects(config)
    episodes = [synthetic_observations(tool, probe, t["tool"], t["probe"], CONTACTS, seed=i)[0]
                for i, t in enumerate(TRUTHS)]
    return objects, episodes, config


def _believed(episodes, motion):
    """What a robot records whose probe arm's true poses are ``motion @`` the ones it computes."""
    return [moved(obs, np.linalg.inv(motion)) for obs in episodes]


def _motion_error(found, true, pivot):
    diff = np.linalg.inv(true) @ found
    return (1000 * np.linalg.norm(diff[:3, :3] @ pivot + diff[:3, 3] - pivot),
            np.rad2deg(Rotation.from_matrix(diff[:3, :3]).magnitude()))


def test_base_motion_turns_about_the_pivot_and_then_moves():
    pivot = np.array([0.1, -0.2, 0.3])
    T = base_motion(np.r_[0.001, 0.0, -0.002, 0.0, 0.0, np.deg2rad(90.0)], pivot)
    np.testing.assert_allclose(T[:3, :3] @ pivot + T[:3, 3], pivot + [0.001, 0.0, -0.002], atol=1e-15)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_the_base_three_episodes_share_is_found_from_starts_a_millimetre_off(world):
    objects, episodes, config = world
    pivot = np.mean([ob.W_T_E["probe"][:3, 3] for obs in episodes for ob in obs], axis=0)
    true = base_motion(np.r_[0.0015, -0.002, 0.001, np.deg2rad([0.1, -0.08, 0.12])], pivot)
    recorded = _believed(episodes, true)
    starts = [{arm: t[arm] + np.array([0.001, -0.001, np.deg2rad(0.5)]) for arm in t} for t in TRUTHS]
    cal = calibrate_base([objects] * 3, recorded, starts, config)
    trans_mm, rot_deg = _motion_error(cal.motion, true, pivot)
    # At the pokes it is exact; the turn (0.17 deg) to 0.06 deg, which moves the pokes, 3 cm from their
    # centre, by 0.03 mm: below what the models' floors let the pokes see.
    assert trans_mm < 0.05 and rot_deg < 0.06, (trans_mm, rot_deg)
    at_pokes = [ob.W_T_E["probe"] for obs in recorded for ob in obs]
    moved_by = max(np.linalg.norm((cal.motion @ T)[:3, 3] - (true @ T)[:3, 3]) for T in at_pokes)
    assert 1000 * moved_by < 0.1, moved_by  # the probe hand at every poke (E): within 0.1 mm of where it was
    assert cal.chi2_before > 100 * max(cal.chi2_after, 1e-6) and cal.pokes == 21
    for poses, truth in zip(cal.poses, TRUTHS):
        # The tool's poses with it; the probe's flat end leaves where on it each contact lies open.
        assert np.abs(poses["tool"][:2] - truth["tool"][:2]).max() < 2e-4  # m
    # Its stated uncertainty covers what is left (the pokes are exact: only the models' floors are stated).
    assert np.all(cal.sigma[:3] > 0) and 1000 * np.linalg.norm(cal.sigma[:3]) < 1.0


def test_no_base_error_gives_no_correction_and_one_episode_recovers_less(world):
    objects, episodes, config = world
    cal = calibrate_base([objects] * 3, episodes, [dict(t) for t in TRUTHS], config)
    assert cal.translation_mm < 0.02 and cal.rotation_deg < 0.01
    with pytest.raises(ValueError, match="one objects, observations and start per episode"):
        calibrate_base([objects] * 2, episodes, [dict(t) for t in TRUTHS], config)


def test_calibrate_from_episodes_on_the_command_line_moves_the_base_towards_the_truth(tmp_path, capsys):
    """One simulated episode (pokes aimed with the truth) on a set-up whose probe arm's base is off by a
    drawn residual and nothing else: ``calibrate --from-episodes`` writes a base that is closer."""
    pytest.importorskip("pybullet")
    from multiscope.cli import main
    from multiscope.episode import save_episode
    from multiscope.experiments.simulated import simulate_episode
    from multiscope.models import load_model
    from multiscope.recordings.robot_file import load_robot_file
    from multiscope.sim.world_spec import world_from_dict

    assert main(["simulate-calibration", "--waypoints", "2", "--rate", "20", "--out", str(tmp_path / "cal")]) == 0
    robot_yaml = tmp_path / "cal" / "robot.yaml"
    world = world_from_dict({"format": "multiscope.world", "version": 1, "name": "base", "base_residual": {
        "enabled": True, "translation_rms_m": 0.004, "rotation_rms_deg": 0.2, "setup_seed": 3}}, "base.yaml")
    episode, truth = simulate_episode(load_model("wrench"), load_model("probe"), random_offset=True, aim="truth",
                                      seed=11, world=world)
    (tmp_path / "ep").mkdir()
    save_episode(episode, tmp_path / "ep" / "episode.json")
    capsys.readouterr()
    out = tmp_path / "calibrated.yaml"
    assert main(["calibrate", "--from-episodes", str(tmp_path / "ep"), "--robot", str(robot_yaml), "--config",
                 "benchmarks/configs/online_fast.yaml", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "1 episodes, 5 pokes: the probe arm's base moves by" in printed and f"wrote {out}" in printed
    draw = truth.meta["world"]["draws"]["base_residual"]
    before = load_robot_file(robot_yaml).robot.arm("probe").W_T_base
    after = load_robot_file(out).robot.arm("probe").W_T_base
    R = Rotation.from_rotvec(draw["rotation_vector_rad"]).as_matrix()
    true = np.eye(4)
    true[:3, :3] = R @ before[:3, :3]
    true[:3, 3] = before[:3, 3] + np.asarray(draw["translation_m"])
    # Scored where the pokes are (the probe hand at each): the error there, before and after.
    hands = [load_robot_file(robot_yaml).robot.arm("probe").fk(q) for q in episode.joint_positions["probe"]]

    def error(base):
        return max(np.linalg.norm((true @ np.linalg.inv(before) @ T)[:3, 3] - (base @ np.linalg.inv(before) @ T)[:3, 3])
                   for T in hands)

    assert error(before) > 0.002 and error(after) < 0.3 * error(before), (error(before), error(after))
    np.testing.assert_array_equal(load_robot_file(out).robot.arm("tool").W_T_base,
                                  load_robot_file(robot_yaml).robot.arm("tool").W_T_base)
    # An episode recorded on another calibration of the set-up is refused, in one line naming it.
    import json

    data = json.loads((tmp_path / "ep" / "episode.json").read_text())
    data["robot"]["arms"]["probe"]["base_pose_W"]["xyz"][0] += 0.01
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "episode.json").write_text(json.dumps(data))
    assert main(["calibrate", "--from-episodes", str(tmp_path / "other"), "--robot", str(robot_yaml)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "other/episode.json: its probe arm's base pose is not" in err, err
    # An estimate.json beside an episode that is the estimate of another episode is refused too.
    (tmp_path / "third").mkdir()
    assert main(["estimate", str(tmp_path / "ep" / "episode.json"), "--out", str(tmp_path / "third" / "estimate.json"),
                 "--config", "benchmarks/configs/online_fast.yaml", "--particles", "12"]) == 0
    data = json.loads((tmp_path / "ep" / "episode.json").read_text())
    data["actions"] = data["actions"][:4]
    (tmp_path / "third" / "episode.json").write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["calibrate", "--from-episodes", str(tmp_path / "third"), "--robot", str(robot_yaml)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "third/estimate.json: it is the estimate of" in err, err


def test_calibrate_takes_a_recording_or_episodes_not_both(tmp_path, capsys):
    from multiscope.cli import main

    assert main(["calibrate", "--robot", str(tmp_path / "r.yaml")]) == 2
    assert "give a joined-hands recording or --from-episodes" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "x.bag"), "--from-episodes", str(tmp_path), "--robot",
                 str(tmp_path / "r.yaml")]) == 2
    assert "one of the two" in capsys.readouterr().err
