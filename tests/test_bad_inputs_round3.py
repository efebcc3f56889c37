"""Bad input, third round (issue 21): no input ever destroyed, physics checked where data enter,
nothing unbounded, nothing the user wrote silently ignored, messages that name the right thing.

One section per principle; each test gives a command (or a loader) what a careless or hostile user
could, and checks the one-line error (exit code 2) and that nothing was damaged.
"""

import json
import os
import threading

import numpy as np
import pytest

from multiscope import files
from multiscope.cli import main
from multiscope.episode import MAX_EPISODE_ACTIONS, episode_from_dict, load_episode, truth_from_dict
from multiscope.errors import ConfigError, EpisodeError
from multiscope.robot.config import DEFAULT_CONFIG_PATH, RobotConfig
from test_bad_inputs import assert_user_error, run, snapshot, write_episode
from test_filter_state import setup  # noqa: F401

pytest.importorskip("pybullet")
pytest.importorskip("rosbags")


@pytest.fixture(scope="module")
def episode_dir(tmp_path_factory):
    """A simulated hex-key episode of 2 random pokes (episode.json, truth.json)."""
    out = tmp_path_factory.mktemp("episode")
    assert main(["simulate", "--tool", "hex_key", "--actions", "2", "--random-offset", "--seed", "5",
                 "--out", str(out)]) == 0
    return out


@pytest.fixture
def episode_data(episode_dir):
    return json.loads((episode_dir / "episode.json").read_text())


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A simulated recording: recording.bag (ROS 1) and robot.yaml beside episode.json and truth.json."""
    out = tmp_path_factory.mktemp("recording")
    assert main(["simulate", "--tool", "hex_key", "--actions", "1", "--seed", "3", "--aim", "nominal",
                 "--bag", "ros1", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal")
    assert main(["simulate-calibration", "--base-error", "0.01,0,0,0,0,1deg", "--waypoints", "5", "--rate", "50",
                 "--seed", "2", "--out", str(out)]) == 0
    return out


def result_record(steps):
    return {"format": "multiscope.estimate", "version": 2,
            "steps": [{"action": a, "tool": {"estimate": [0.0, 0.0, 0.0]}, "probe": {"estimate": [0.0, 0.0, 0.0]}}
                      for a in steps]}


# ---------------------------------------------------------------------------------------------
# Principle 1: an output that is also an input is refused


def test_ft_calibrate_json_never_overwrites_the_bag_or_the_robot_file(recording, capsys):
    before = snapshot(recording)
    bag, robot = recording / "recording.bag", recording / "robot.yaml"
    assert_user_error(run(capsys, "ft-calibrate", bag, "--json", bag), "--json", "the bag it reads", str(bag))
    assert_user_error(run(capsys, "ft-calibrate", bag, "--robot", robot, "--json", robot),
                      "--json", "the robot file")
    assert snapshot(recording) == before


def test_calibrate_out_never_overwrites_the_bag(calibration_dir, capsys):
    before = snapshot(calibration_dir)
    bag = calibration_dir / "recording.bag"
    assert_user_error(run(capsys, "calibrate", bag, "--robot", calibration_dir / "robot.yaml", "--out", bag),
                      "--out", "the bag it reads")
    assert snapshot(calibration_dir) == before


def test_follow_out_never_overwrites_the_followed_episode(episode_dir, tmp_path, capsys):
    folder = tmp_path / "live"
    folder.mkdir()
    (folder / "episode.json").write_bytes((episode_dir / "episode.json").read_bytes())
    before = snapshot(folder)
    assert_user_error(run(capsys, "estimate", "--follow", folder, "--out", folder / "episode.json",
                          "--idle-timeout", "1"), "--out", "the episode it follows")
    # The same file by another name (a symlink to it) is the same file.
    (tmp_path / "alias.json").symlink_to(folder / "episode.json")
    assert_user_error(run(capsys, "estimate", "--follow", folder, "--out", tmp_path / "alias.json",
                          "--idle-timeout", "1"), "the episode it follows")
    assert snapshot(folder) == before


def test_follow_out_never_overwrites_a_mesh_the_followed_episode_names(episode_data, tmp_path, capsys):
    from multiscope.models import load_model

    folder = tmp_path / "live"
    folder.mkdir()
    load_model("hex_key").mesh.export(folder / "tool.stl")
    episode_data["objects"]["tool"] = {"name": "my_hex_key", "mesh": "tool.stl", "scale": 1.0}
    (folder / "episode.json").write_text(json.dumps(episode_data))
    before = snapshot(folder)
    assert_user_error(run(capsys, "estimate", "--follow", folder, "--out", folder / "tool.stl", "--idle-timeout", "1",
                          "--poll", "0.05"), "--out", "the tool mesh")
    assert snapshot(folder) == before


def test_config_out_never_overwrites_the_config_it_reads(tmp_path, capsys):
    config = tmp_path / "c.yaml"
    config.write_text("# my override\nn_opp: 40\n")
    assert_user_error(run(capsys, "config", "--config", config, "--out", config), "--out", "the configuration")
    assert config.read_text() == "# my override\nn_opp: 40\n"


def test_a_hard_link_to_the_episode_is_the_episode(episode_dir, tmp_path, capsys):
    link = tmp_path / "hard.json"
    os.link(episode_dir / "episode.json", link)
    before = link.read_bytes()
    assert_user_error(run(capsys, "estimate", episode_dir / "episode.json", "--out", link), "the episode it reads")
    assert link.read_bytes() == before


def test_an_output_name_too_long_for_the_file_system_is_one_line(episode_dir, tmp_path, capsys):
    long_name = tmp_path / ("x" * 300 + ".json")
    assert_user_error(run(capsys, "estimate", episode_dir / "episode.json", "--out", long_name),
                      "--out", "not a usable file name")
    assert_user_error(run(capsys, "simulate", "--seed", "1", "--out", tmp_path / ("y" * 300)),
                      "--out", "not a usable folder name")


# ---------------------------------------------------------------------------------------------
# Principle 2: every file written atomically, bags too


def test_an_interrupted_bag_write_leaves_no_bag_and_a_rerun_succeeds(tmp_path, monkeypatch):
    from multiscope.recordings import writer
    from test_recordings_bad_bags import topics

    real = writer._write_bag

    def interrupted(path, fmt, data):
        real(path, fmt, data[:1])  # part of the bag is on disk ...
        raise KeyboardInterrupt  # ... when Ctrl-C arrives

    monkeypatch.setattr(writer, "_write_bag", interrupted)
    with pytest.raises(KeyboardInterrupt):
        writer.write_bag(tmp_path / "recording.bag", "ros1", topics())
    assert list(tmp_path.iterdir()) == []  # no partial bag, no hidden staging folder
    monkeypatch.setattr(writer, "_write_bag", real)
    for fmt, name in (("ros1", "recording.bag"), ("ros2", "recording")):
        path = writer.write_bag(tmp_path / fmt / name, fmt, topics())
        from multiscope.recordings.bag import Bag

        with Bag(path) as bag:
            assert "/tool/franka_state_controller/franka_states" in bag.topics
        assert sorted(p.name for p in (tmp_path / fmt).iterdir()) == [name]


def test_simulate_into_a_folder_with_an_earlier_recording_refuses_to_leave_it_stale(recording, tmp_path, capsys):
    folder = tmp_path / "rec"
    folder.mkdir()
    for name in ("recording.bag", "robot.yaml", "episode.json"):
        (folder / name).write_bytes((recording / name).read_bytes())
    before = snapshot(folder)
    err = assert_user_error(run(capsys, "simulate", "--tool", "hex_key", "--actions", "1", "--seed", "9",
                                "--out", folder), "--out", "recording.bag and robot.yaml", "earlier recording")
    assert "never deletes a recording" in err
    assert snapshot(folder) == before


# ---------------------------------------------------------------------------------------------
# Principle 4: nothing the user wrote is silently ignored


def test_a_key_given_twice_in_a_json_file_is_refused(episode_data, tmp_path, capsys):
    text = json.dumps(episode_data)
    doubled = text[:-1] + ', "meta": {}}'
    path = tmp_path / "twice.json"
    path.write_text(doubled)
    assert_user_error(run(capsys, "inspect", path), str(path), "'meta' appears twice")
    with pytest.raises(ConfigError, match="'n_opp' appears twice"):
        files.parse_json('{"n_opp": 10, "n_opp": 20}', "c.json", "configuration", ConfigError)


def test_a_key_given_twice_in_yaml_is_refused(recording, tmp_path, capsys):
    config = tmp_path / "c.yaml"
    config.write_text("n_opp: 10\nseed: 1\nn_opp: 20\n")
    assert_user_error(run(capsys, "config", "--config", config), str(config), "'n_opp' appears twice", "line 3")
    robot = tmp_path / "robot.yaml"
    robot.write_text((recording / "robot.yaml").read_text() + "name: another\n")
    assert_user_error(run(capsys, "ft-calibrate", recording / "recording.bag", "--robot", robot),
                      "'name' appears twice")


def test_a_misspelled_episode_key_is_refused_with_a_hint(episode_data, tmp_path, capsys):
    action = episode_data["actions"][0]
    action["sensor_covarience"] = [[0.0] * 6] * 6
    path = write_episode(tmp_path / "e.json", episode_data)
    assert_user_error(run(capsys, "inspect", path), "actions[0].sensor_covarience", "did you mean sensor_covariance?")


def test_a_misspelled_robot_description_key_is_refused_with_a_hint():
    data = json.loads(DEFAULT_CONFIG_PATH.read_text())
    data["arms"]["probe"]["max_griper_width"] = 0.05
    with pytest.raises(ConfigError, match=r"arms.probe.max_griper_width: unknown field \(did you mean max_gripper_width"):
        RobotConfig.from_dict(data, source="r.json", base_dir=DEFAULT_CONFIG_PATH.parent)


def test_a_scale_on_a_built_in_is_refused_not_ignored(episode_data, tmp_path, capsys):
    episode_data["objects"]["tool"]["scale"] = 1000
    path = write_episode(tmp_path / "e.json", episode_data)
    assert_user_error(run(capsys, "inspect", path), "objects.tool.scale", "1000 with no mesh", "built-in")


def test_use_actions_repeated_or_under_follow_is_refused(episode_dir, tmp_path, capsys):
    assert_user_error(run(capsys, "estimate", episode_dir / "episode.json", "--out", tmp_path / "r.json",
                          "--use-actions", "1,1"), "--use-actions", "action 1 given more than once")
    assert_user_error(run(capsys, "estimate", "--follow", episode_dir, "--out", tmp_path / "r.json",
                          "--use-actions", "1"), "--use-actions with --follow")
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("record, needles", [
    ({**result_record([0, 1]), "version": 99}, ["version: 99", "upgrade multiscope"]),
    (result_record([0, 0, 0, 0, 0]), ["steps[1].action: 0 repeats steps[0]'s action 0"]),
    (result_record([1, 0]), ["steps[1].action: 0 comes after"]),
])
def test_evaluate_refuses_a_result_of_another_version_or_repeating_an_action(episode_dir, tmp_path, capsys,
                                                                            record, needles):
    path = tmp_path / "result.json"
    path.write_text(json.dumps(record))
    assert_user_error(run(capsys, "evaluate", path, episode_dir / "truth.json"), str(path), *needles)
    assert_user_error(run(capsys, "task", path, episode_dir / "truth.json", "--tool", "wrench"), *needles)


def _record(seed, **extra):
    return {"format": "multiscope.trial", "version": 3, "seed": seed, "aim": "truth", "noise": 0.0, "config": {},
            "steps": [{"tool": {"trans_err_cm": 1.0, "rot_err_deg": 1.0},
                       "probe": {"trans_err_cm": 1.0, "rot_err_deg": 1.0}}],
            "final": {"tool": {"trans_err_cm": 1.0 + seed, "rot_err_deg": 0.0},
                      "probe": {"trans_err_cm": 1.0, "rot_err_deg": 0.0}},
            "runtime_s": 1.0, **extra}


def _job(seed):
    return _record(seed, fresh=True)


@pytest.mark.parametrize("on_disk, why", [
    (_record(0), "seed: 0, but its key is for seed 1"),  # a seed-0 record copied over seed 1's
    ({}, "format: expected 'multiscope.trial'"),
    ("a string", "expected a trial record"),
    (_record(1, final={"tool": {"trans_err_cm": "NaN"}}), "final.tool"),
    (_record(1, version=99), "version: 99"),
])
def test_reproduce_reruns_a_record_that_does_not_match_its_key(tmp_path, on_disk, why):
    from multiscope.experiments.runner import RecordWarning, check_trial_record, run_jobs

    path = tmp_path / "seed1.json"
    path.write_text(json.dumps(on_disk))
    expected = {"seed": 1, "aim": "truth", "noise": 0.0, "config": {}}
    with pytest.warns(RecordWarning, match=why):
        records = run_jobs([path], _job, [(1,)], progress=False, check=lambda i, r: check_trial_record(r, expected))
    assert records[0]["seed"] == 1 and records[0]["fresh"]
    assert json.loads(path.read_text())["fresh"]
    # A record that matches its key is kept, not rerun.
    path.write_text(json.dumps(_record(1)))
    records = run_jobs([path], _job, [(1,)], progress=False, check=lambda i, r: check_trial_record(r, expected))
    assert "fresh" not in records[0]


def test_reproduce_with_trials_as_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "trials").write_text("not a folder")
    assert_user_error(run(capsys, "reproduce", "table1", "--trials", "1", "--rows", "full", "--out", tmp_path),
                      "--out", "trials", "is a file; expected a folder")


def test_a_follow_rewrite_that_changes_an_estimated_action_is_refused(episode_dir):
    from dataclasses import replace

    from multiscope.estimator.inputs import episode_models
    from multiscope.estimator.online import OnlineEstimate

    episode = load_episode(episode_dir / "episode.json")
    first = replace(episode, **{k: {arm: v[:1] for arm, v in getattr(episode, k).items()}
                                for k in ("joint_positions", "gripper_widths", "wrenches")},
                    commanded=episode.commanded[:1] if episode.commanded else None)
    from test_filter_state import CONFIG as config
    online = OnlineEstimate(first, episode_models(first, "e.json"), config, source="e.json")
    online.add(first)
    changed = replace(episode, wrenches={arm: v.copy() for arm, v in episode.wrenches.items()})
    changed.wrenches["tool"][0, 0] += 0.5
    with pytest.raises(EpisodeError, match=r"actions\[0\] changed between updates"):
        online.add(changed)


def test_follow_waits_out_a_half_written_rewrite_and_names_a_symlink_loop(episode_dir, tmp_path, capsys):
    folder = tmp_path / "live"
    folder.mkdir()
    text = (episode_dir / "episode.json").read_text()
    (folder / "episode.json").write_text(text[: len(text) // 2])
    (folder / "done").write_text("")
    code, out, err = run(capsys, "estimate", "--follow", folder, "--idle-timeout", "1", "--poll", "0.05")
    assert code == 2
    assert "waiting for the next rewrite" in err and "not valid JSON (truncated?)" in err.splitlines()[-1]
    loop = tmp_path / "loop"
    loop.mkdir()
    (loop / "episode.json").symlink_to(loop / "episode.json")
    assert_user_error(run(capsys, "estimate", "--follow", loop, "--idle-timeout", "1"), "a symlink loop")


# ---------------------------------------------------------------------------------------------
# Principle 5: everything is bounded


def test_a_fifo_or_a_device_is_refused_before_it_is_opened(tmp_path, capsys):
    fifo = tmp_path / "episode.json"
    os.mkfifo(fifo)
    assert_user_error(run(capsys, "inspect", fifo), str(fifo), "is a pipe (FIFO)")
    assert_user_error(run(capsys, "inspect", "/dev/zero"), "/dev/zero", "is a device")
    bag = tmp_path / "x.bag"
    os.mkfifo(bag)
    assert_user_error(run(capsys, "ft-calibrate", bag), str(bag), "not a regular file")


def test_an_input_over_the_size_cap_is_refused(episode_dir, capsys, monkeypatch):
    monkeypatch.setattr(files, "MAX_FILE_BYTES", 1000)
    assert_user_error(run(capsys, "inspect", episode_dir / "episode.json"), "larger than the 1000 bytes")


def test_an_obj_naming_a_fifo_as_its_material_loads_without_blocking(tmp_path):
    from multiscope.models.mesh_io import load_mesh_file

    os.mkfifo(tmp_path / "m.mtl")
    obj = tmp_path / "t.obj"
    obj.write_text("mtllib m.mtl\nv 0 0 0\nv 0.03 0 0\nv 0 0.03 0\nv 0 0 0.03\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    done = {}
    thread = threading.Thread(target=lambda: done.setdefault("mesh", load_mesh_file(obj)), daemon=True)
    thread.start()
    thread.join(30)
    assert not thread.is_alive(), "loading the OBJ blocked on its FIFO material"
    assert len(done["mesh"][0].faces) == 4


@pytest.mark.parametrize("text, needle", [
    ("a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [{', '.join([f'*{p}'] * 10)}]\n" for p, c in zip("abcdef", "bcdefg")), "expands to more than"),
    ("a: " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
])
def test_yaml_alias_bombs_and_deep_nesting_are_refused(recording, tmp_path, capsys, text, needle):
    config = tmp_path / "c.yaml"
    config.write_text(text)
    assert_user_error(run(capsys, "config", "--config", config), str(config), needle)
    robot = tmp_path / "robot.yaml"
    robot.write_text(text)
    assert_user_error(run(capsys, "import-bag", recording / "recording.bag", "--robot", robot,
                          "--out", tmp_path / "out"), str(robot), needle)


def test_an_episode_with_too_many_actions_is_refused(episode_data):
    episode_data["actions"] = episode_data["actions"][:1] * (MAX_EPISODE_ACTIONS + 1)
    with pytest.raises(EpisodeError, match=f"{MAX_EPISODE_ACTIONS + 1} actions, more than the {MAX_EPISODE_ACTIONS}"):
        episode_from_dict(episode_data, source="e.json")


@pytest.mark.parametrize("flags, needle", [
    (["--rate", "1e9"], "--rate 1e+09: expected a joint-state rate from 10 to 1000 Hz"),
    (["--waypoints", "1000000"], "--waypoints 1000000: expected 2 to 50"),
    (["--waypoints", "50", "--rate", "1000"], "50000 samples"),
])
def test_simulate_calibration_rate_and_waypoints_are_bounded(tmp_path, capsys, flags, needle):
    assert_user_error(run(capsys, "simulate-calibration", "--out", tmp_path / "cal", *flags), needle)
    assert not (tmp_path / "cal").exists()


# ---------------------------------------------------------------------------------------------
# Principle 3: physics checked where data enter


def test_a_joint_beyond_its_urdf_limit_is_refused(episode_data, tmp_path, capsys):
    episode_data["actions"][0]["joint_positions"]["probe"][6] = 3.05
    path = write_episode(tmp_path / "e.json", episode_data)
    assert_user_error(run(capsys, "inspect", path), "actions[0].joint_positions.probe",
                      "joint 7 (panda_joint7) at 3.05 rad is outside its URDF limits [-2.967, 2.967]")


def test_a_gripper_wider_than_the_robots_is_refused(episode_data, tmp_path, capsys):
    episode_data["actions"][1]["gripper_width"]["tool"] = 0.095
    path = write_episode(tmp_path / "e.json", episode_data)
    assert_user_error(run(capsys, "inspect", path), "actions[1].gripper_width.tool",
                      "wider than this arm's gripper opens", "max_gripper_width 0.08 m")


def test_absurd_poses_are_refused_before_they_reach_a_report(episode_dir, tmp_path, capsys):
    truth = json.loads((episode_dir / "truth.json").read_text())
    truth["poses"]["tool"] = [1e308, 0.0, 0.0]
    with pytest.raises(EpisodeError, match=r"poses.tool: .*beyond 10 m"):
        truth_from_dict(truth, source="t.json")
    record = result_record([0])
    record["steps"][0]["tool"]["estimate"] = [0.0, 1e308, 0.0]
    path = tmp_path / "r.json"
    path.write_text(json.dumps(record))
    assert_user_error(run(capsys, "evaluate", path, episode_dir / "truth.json", "--json", tmp_path / "e.json"),
                      "steps[0].tool.estimate", "beyond 10 m")
    assert not (tmp_path / "e.json").exists()


def test_a_sign_flipped_wrench_is_refused_naming_the_action(episode_data, tmp_path, capsys):
    for action in episode_data["actions"]:
        action["wrench"]["probe"] = [-v for v in action["wrench"]["probe"]]
    path = write_episode(tmp_path / "e.json", episode_data)
    for command in (["inspect", path], ["estimate", path, "--out", tmp_path / "r.json"]):
        assert_user_error(run(capsys, *command), "actions[0]", "deg from equal and opposite in W", "sign flipped")
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("gain", [9.81, 1 / 4.45])
def test_a_wrench_in_other_units_is_refused_naming_the_action_and_the_ratio(episode_data, tmp_path, capsys, gain):
    """One wrist read in kgf (9.81 N each) or in lbf (1/4.45 as many): the two sizes of one contact differ."""
    for action in episode_data["actions"]:
        action["wrench"]["probe"] = [gain * v for v in action["wrench"]["probe"]]
    path = write_episode(tmp_path / "e.json", episode_data)
    for command in (["inspect", path], ["estimate", path, "--out", tmp_path / "r.json"]):
        err = assert_user_error(run(capsys, *command), "actions[0]", "differ", "-fold in size", "other units")
        ratio = float(err.split("differ ")[1].split("-fold")[0])
        assert ratio == pytest.approx(max(gain, 1 / gain), rel=0.02), err
    assert not (tmp_path / "r.json").exists()


def test_import_bag_refuses_a_sign_flipped_sensor(recording, tmp_path, capsys):
    import yaml

    data = yaml.safe_load((recording / "robot.yaml").read_text())
    data["arms"]["probe"]["wrench"]["sign"] = -1  # on the wrong arm
    robot = tmp_path / "robot.yaml"
    robot.write_text(yaml.safe_dump(data))
    bag = recording / "recording.bag"
    assert_user_error(run(capsys, "import-bag", bag, "--robot", robot, "--out", tmp_path / "ep"),
                      str(bag), "contact 1 (", "deg from equal and opposite", "sign flipped")
    assert not (tmp_path / "ep" / "episode.json").exists()
    # The robot file as written imports (the check passes a real contact).
    assert run(capsys, "import-bag", bag, "--robot", recording / "robot.yaml", "--out", tmp_path / "ok")[0] == 0


def test_ft_calibrate_names_a_dead_sensor(tmp_path, capsys):
    from multiscope.recordings.writer import write_bag
    from test_recordings_bad_bags import robot_yaml, topics  # noqa: F401

    bag = write_bag(tmp_path / "dead.bag", "ros1", topics("dead_sensor"))
    code, out, err = run(capsys, "ft-calibrate", bag)
    assert code == 0
    assert "/probe/ft_sensor/wrench is all zero over the whole recording: a dead sensor" in err
    assert "/tool/" not in err  # the live source is not blamed


def test_calibrate_write_refuses_a_fit_that_leaves_centimetres(calibration_dir, tmp_path, capsys):
    text = (calibration_dir / "robot.yaml").read_text()
    robot = tmp_path / "robot.yaml"
    # The hands joined elsewhere than the robot file says: the fit cannot close the gap.
    robot.write_text(_misjoined(text))
    before = robot.read_bytes()
    err = assert_user_error(run(capsys, "calibrate", calibration_dir / "recording.bag", "--robot", robot, "--write"),
                            "mm RMS remains after the fit", "were the hands joined")
    assert robot.read_bytes() == before and "left as it was" in err


def _misjoined(text: str) -> str:
    """The robot file with its calibration coupling moved by 15 cm (the hands joined elsewhere)."""
    import yaml

    data = yaml.safe_load(text)
    coupling = data["calibration"]["tool_E_T_probe_E"]
    coupling["xyz"] = [float(v) + 0.15 for v in coupling.get("xyz", [0, 0, 0])]
    return yaml.safe_dump(data, sort_keys=False)


# ---------------------------------------------------------------------------------------------
# Principle 7: messages name the right thing


def test_a_missing_joint_name_blames_joint_names_not_home():
    data = json.loads(DEFAULT_CONFIG_PATH.read_text())
    data["arms"]["probe"]["joint_names"] = data["arms"]["probe"]["joint_names"][:6]
    with pytest.raises(ConfigError, match=r"arms.probe.joint_names: .* \(missing panda_joint7\)"):
        RobotConfig.from_dict(data, source="r.json", base_dir=DEFAULT_CONFIG_PATH.parent)


def test_a_bad_urdf_in_an_episode_keeps_its_file_name_whole(episode_data, tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'>")
    episode_data["robot"]["arms"]["tool"]["urdf"] = str(bad)
    with pytest.raises(EpisodeError) as caught:
        episode_from_dict(episode_data, source="e.json")
    assert str(caught.value).startswith("e.json: robot")
    assert "robot./" not in str(caught.value) and str(bad) in str(caught.value)


def test_calibrate_span_outside_the_bag_says_so(calibration_dir, capsys):
    assert_user_error(run(capsys, "calibrate", calibration_dir / "recording.bag", "--robot",
                          calibration_dir / "robot.yaml", "--span", "100,200"),
                      "--span 100,200: outside the 0.000..", "that both arms' joint streams")


def test_a_binary_stl_with_trailing_bytes_loads_with_a_warning(tmp_path):
    import trimesh

    from multiscope.models.mesh_io import ModelWarning, load_mesh_file

    path = tmp_path / "box.stl"
    trimesh.creation.box((0.02, 0.02, 0.05)).export(path)
    path.write_bytes(path.read_bytes() + b"\x00" * 37)
    with pytest.warns(ModelWarning, match="37 bytes after its 12 triangles"):
        mesh, _ = load_mesh_file(path)
    assert len(mesh.faces) == 12


def test_load_state_with_a_string_count_is_a_state_error(setup, tmp_path):
    from multiscope.estimator.multiscope import MultiScope
    from multiscope.estimator.state_io import StateError, load_state, save_state
    from test_filter_state import CONFIG

    objects, observations = setup
    estimator = MultiScope(objects, CONFIG)
    state, _ = estimator.update(estimator.init_state(), observations[0])
    path = save_state(state, tmp_path / "ok.npz")
    with np.load(path, allow_pickle=False) as saved:
        arrays = {key: saved[key] for key in saved.files}
    header = json.loads(str(arrays["header"]))
    header["n_actions"] = "three"
    arrays["header"] = np.array(json.dumps(header))
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(StateError, match=r"bad.npz: n_actions: expected a whole number >= 0, got 'three'"):
        load_state(tmp_path / "bad.npz", estimator)


def test_swapped_tool_and_probe_are_named_as_such_by_inspect_and_estimate(episode_data, tmp_path, capsys):
    objects = episode_data["objects"]
    objects["tool"], objects["probe"] = objects["probe"], objects["tool"]
    path = write_episode(tmp_path / "e.json", episode_data)
    for command in (["inspect", path], ["estimate", path, "--out", tmp_path / "r.json"]):
        assert_user_error(run(capsys, *command), "objects.tool: no pose in the tool arm's prior is a valid grasp of probe",
                          "are the tool and probe swapped")


def test_a_mesh_of_two_bodies_apart_is_refused_and_touching_shells_are_kept(tmp_path):
    import trimesh

    from multiscope.errors import MeshError
    from multiscope.models.mesh_io import load_mesh_file

    a = trimesh.creation.box((0.02, 0.01, 0.05))
    b = trimesh.creation.box((0.02, 0.01, 0.05))
    b.apply_translation((0.3, 0.0, 0.0))
    apart = tmp_path / "apart.stl"
    trimesh.util.concatenate([a, b]).export(apart)
    with pytest.raises(MeshError, match=r"apart.stl: 2 separate bodies, up to 28.0 cm apart"):
        load_mesh_file(apart)
    c = trimesh.creation.box((0.02, 0.01, 0.05))
    c.apply_translation((0.0, 0.0, 0.04))  # overlaps a: one object exported as two shells
    touching = tmp_path / "touching.stl"
    trimesh.util.concatenate([a, c]).export(touching)
    mesh, _ = load_mesh_file(touching)
    assert len(mesh.faces) == 24


def test_a_large_hole_fill_says_how_much_of_the_surface_it_made(tmp_path):
    import trimesh

    from multiscope.models.mesh_io import ModelWarning, load_mesh_file

    box = trimesh.creation.box((0.02, 0.02, 0.05))
    top = np.flatnonzero(box.face_normals[:, 2] > 0.9)  # the 2 x 2 cm end: 8 % of the surface
    holed = trimesh.Trimesh(box.vertices, np.delete(box.faces, top, axis=0), process=False)
    path = tmp_path / "holed.stl"
    holed.export(path)
    with pytest.warns(ModelWarning, match=r"the filling is 8.\d % of the surface, enough to have changed the shape"):
        load_mesh_file(path)
