"""Episode and truth files: round trips, and one-line errors naming the file and the field."""

import json

import numpy as np
import pytest

from multiscope.episode import (
    Episode, ObjectRef, Truth, load_episode, load_truth, save_episode, save_truth,
)
from multiscope.errors import EpisodeError
from multiscope.robot.config import load_robot_config


def _episode(n=3, cov=True, seed=0):
    rng = np.random.default_rng(seed)
    robot = load_robot_config()
    q = {arm: robot.arm(arm).home + rng.normal(0, 0.1, (n, 7)) for arm in ("tool", "probe")}
    wrenches = {arm: rng.normal(0, 1, (n, 6)) for arm in ("tool", "probe")}
    ep = Episode(
        robot=robot.to_dict(),
        objects={"tool": ObjectRef("wrench"), "probe": ObjectRef("probe")},
        joint_positions=q,
        gripper_widths={"tool": np.full(n, 0.0064), "probe": np.full(n, 0.01)},
        wrenches=wrenches,
        sensor_covariance={arm: np.stack([np.diag(rng.uniform(0.01, 0.1, 6))] * n) for arm in ("tool", "probe")}
        if cov else {},
        meta={"seed": seed},
    )
    return ep


def _truth(n=3):
    rng = np.random.default_rng(5)
    return Truth(
        poses={"tool": np.array([0.01, -0.005, 0.1]), "probe": np.zeros(3)},
        contact_points_W=rng.normal(0, 0.1, (n, 3)),
        contact_points_E={arm: rng.normal(0, 0.05, (n, 3)) for arm in ("tool", "probe")},
        forces_W={"tool": rng.normal(0, 3, (n, 3)), "probe": rng.normal(0, 3, (n, 3))},
        actions=[{"name": f"a{i}", "point_O": [0.0, 0.0, 0.1], "normal_O": [1.0, 0.0, 0.0]} for i in range(n)],
    )


@pytest.mark.parametrize("cov", [True, False])
def test_episode_round_trip_is_lossless(tmp_path, cov):
    ep = _episode(cov=cov)
    path = tmp_path / "episode.json"
    save_episode(ep, path)
    back = load_episode(path)
    assert back.n_actions == 3
    for arm in ("tool", "probe"):
        np.testing.assert_array_equal(back.joint_positions[arm], ep.joint_positions[arm])
        np.testing.assert_array_equal(back.wrenches[arm], ep.wrenches[arm])
        np.testing.assert_array_equal(back.gripper_widths[arm], ep.gripper_widths[arm])
        assert back.joint_positions[arm].dtype == np.float64
        if cov:
            np.testing.assert_array_equal(back.sensor_covariance[arm], ep.sensor_covariance[arm])
    assert bool(back.sensor_covariance) == cov
    assert back.objects["tool"].name == "wrench"
    assert back.meta == {"seed": 0}
    # Saving what was loaded gives the same bytes.
    save_episode(back, tmp_path / "again.json")
    assert (tmp_path / "again.json").read_bytes() == path.read_bytes()
    assert json.loads(path.read_text())["format"] == "multiscope.episode"
    assert back.robot_config().arm("probe").fk(back.joint_positions["probe"]).shape == (3, 4, 4)


def test_truth_round_trip(tmp_path):
    truth = _truth()
    save_truth(truth, tmp_path / "truth.json")
    back = load_truth(tmp_path / "truth.json")
    np.testing.assert_array_equal(back.contact_points_W, truth.contact_points_W)
    np.testing.assert_array_equal(back.forces_W["probe"], truth.forces_W["probe"])
    np.testing.assert_array_equal(back.poses["tool"], truth.poses["tool"])
    assert back.actions[1]["name"] == "a1"


def _mutated(tmp_path, mutate):
    path = tmp_path / "episode.json"
    save_episode(_episode(), path)
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data))
    return path


def _set(path_keys, value):
    def mutate(data):
        obj = data
        for key in path_keys[:-1]:
            obj = obj[key]
        obj[path_keys[-1]] = value
    return mutate


BAD = [
    (_set(["actions", 2, "wrench", "tool", 0], float("nan")), r"actions\[2\]\.wrench\.tool: NaN"),
    (_set(["actions", 1, "joint_positions", "probe"], [0.1] * 6), r"actions\[1\]\.joint_positions\.probe: expected 7 joint positions, got 6"),
    (_set(["actions", 0, "joint_positions", "tool", 3], "x"), r"actions\[0\]\.joint_positions\.tool: expected numbers"),
    (_set(["actions", 0, "gripper_width", "tool"], 6.4), r"actions\[0\]\.gripper_width\.tool: 6.4 is not a gripper opening in metres"),
    (_set(["actions", 0, "wrench", "probe"], [3000.0, 0, 0, 0, 0, 0]), r"actions\[0\]\.wrench\.probe: \|F\| = 3000 exceeds .* newtons"),
    (_set(["actions", 1, "wrench", "probe"], [1.0, 0, 0, 0, 0]), r"actions\[1\]\.wrench\.probe: expected shape \[6\], got \[5\]"),
    (_set(["actions", 0, "joint_positions", "tool"], [45.0] * 7), r"exceeds 2\*pi: joint positions must be radians"),
    (_set(["actions", 0, "sensor_covariance", "tool", 0, 1], 5.0), r"actions\[0\]\.sensor_covariance\.tool: not symmetric"),
    (_set(["actions", 2, "wrench", "tool", 4], float("inf")), r"actions\[2\]\.wrench\.tool: infinite at \[4\]"),
    (_set(["actions", 0, "wrench", "tool", 4], True), r"actions\[0\]\.wrench\.tool: expected numbers"),
    (_set(["format"], "something.else"), r"episode\.json: format: expected 'multiscope\.episode'"),
    (_set(["version"], 2), r"episode\.json: version: 2 is newer"),
    (_set(["objects", "probe"], {"mesh": "x.stl"}), r"objects\.probe\.name: missing"),
    (_set(["robot", "arms", "tool", "home"], [0.0] * 3), r"episode\.json: robot\.arms\.tool\.home"),
    (lambda d: d["actions"][1].pop("wrench"), r"actions\[1\]\.wrench: missing"),
    (lambda d: d["actions"][2].pop("sensor_covariance"), r"actions\[2\]\.sensor_covariance: present in some"),
    (_set(["actions"], []), r"actions: empty"),
]


@pytest.mark.parametrize("mutate,pattern", BAD)
def test_bad_episode_fails_with_one_line_naming_the_field(tmp_path, mutate, pattern):
    path = _mutated(tmp_path, mutate)
    with pytest.raises(EpisodeError, match=pattern) as info:
        load_episode(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path) + ": ")


def test_truncated_and_missing_files(tmp_path):
    path = tmp_path / "episode.json"
    save_episode(_episode(), path)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(EpisodeError, match=r"episode\.json: not valid JSON \(truncated\?\)"):
        load_episode(path)
    path.write_text("")
    with pytest.raises(EpisodeError, match="empty file"):
        load_episode(path)
    with pytest.raises(EpisodeError, match="episode file not found"):
        load_episode(tmp_path / "nope.json")
    path.write_text("[1, 2]")
    with pytest.raises(EpisodeError, match=r"\(top level\): expected a JSON object"):
        load_episode(path)


def test_save_refuses_nan(tmp_path):
    ep = _episode()
    ep.wrenches["probe"][1, 2] = np.nan
    with pytest.raises(EpisodeError, match=r"episode\.json: actions\[1\]\.wrench\.probe: NaN at \[2\]"):
        save_episode(ep, tmp_path / "episode.json")
    assert not (tmp_path / "episode.json").exists()


def test_bad_truth_names_field(tmp_path):
    path = tmp_path / "truth.json"
    save_truth(_truth(), path)
    data = json.loads(path.read_text())
    data["actions"][1]["force_W"]["tool"] = [0.0, float("nan"), 0.0]
    path.write_text(json.dumps(data))
    with pytest.raises(EpisodeError, match=r"truth\.json: actions\[1\]\.force_W\.tool: NaN at \[1\]"):
        load_truth(path)
