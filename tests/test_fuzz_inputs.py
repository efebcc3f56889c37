"""Seeded fuzzing of the two files a user writes by hand: an episode and an estimator configuration.

A valid episode and a valid configuration are mutated at random (keys removed or
added, values replaced by other types, signs flipped, sizes changed, NaN and
infinities, huge and tiny numbers, lists truncated or grown, deep wrapping) and
loaded in-process. Every outcome must be either a clean result, one that the
next stages accept as well, or a clean one-line MultiscopeError naming the file.
"""

import copy
import json
import math

import numpy as np
import pytest
import yaml

from multiscope import files
from multiscope.episode import Episode, ObjectRef, episode_from_dict, episode_to_dict
from multiscope.errors import MultiscopeError
from multiscope.estimator.config import EstimatorConfig, config_from_dict, load_config
from multiscope.estimator.inputs import check_estimation_inputs, episode_models
from multiscope.estimator.observations import observations_from_episode
from multiscope.robot.config import load_robot_config

N_CASES = 300
HOSTILE = [None, True, False, 0, -1, 1, 7, 2**70, -(2**70), 10**30, 1e300, -1e300, 1e-300, -1e-300, 0.5,
           float("nan"), float("inf"), -float("inf"), "", "x", "1e-3", "nan", "wrench", [], {}, [1, 2], [[[]]],
           {"a": 1}, [float("nan")] * 6, [0.0] * 6, [[0.0] * 6] * 6]


def _valid_episode() -> dict:
    """A plausible 3-action episode of the wrench and the probe with a sensor covariance (no simulator needed)."""
    rng = np.random.default_rng(0)
    robot = load_robot_config()
    n = 3
    episode = Episode(
        robot=robot.to_dict(),
        objects={"tool": ObjectRef("wrench"), "probe": ObjectRef("probe")},
        joint_positions={arm: robot.arm(arm).home + rng.normal(0, 0.02, (n, 7)) for arm in ("tool", "probe")},
        gripper_widths={"tool": np.full(n, 0.0127), "probe": np.full(n, 0.008)},
        wrenches={arm: rng.normal(0, 1, (n, 6)) for arm in ("tool", "probe")},
        sensor_covariance={arm: np.stack([np.diag([0.05**2] * 3 + [0.004**2] * 3)] * n) for arm in ("tool", "probe")},
        meta={"note": "fuzz seed"},
    )
    return episode_to_dict(episode)


def _paths(tree):
    """Every path (a tuple of keys and indices) to a node of a JSON-like tree, the root included."""
    out, stack = [], [((), tree)]
    while stack:
        path, node = stack.pop()
        out.append(path)
        if isinstance(node, dict):
            stack.extend((path + (k,), v) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((path + (i,), v) for i, v in enumerate(node))
    return out


def _get(tree, path):
    for key in path:
        tree = tree[key]
    return tree


def _mutate(tree, rng: np.random.Generator):
    """One random change somewhere in ``tree`` (in place; returns the new root)."""
    paths = _paths(tree)
    path = paths[rng.integers(len(paths))]
    node = _get(tree, path)
    op = rng.integers(9)
    if op == 0 and isinstance(node, (int, float)) and not isinstance(node, bool):
        new = -node
    elif op == 1 and isinstance(node, (int, float)) and not isinstance(node, bool):
        new = node * 10.0 ** int(rng.choice([-300, -12, -3, 3, 6, 12, 300]))
    elif op == 2 and isinstance(node, list) and node:
        new = node[: rng.integers(len(node))]  # truncated
    elif op == 3 and isinstance(node, list) and node:
        new = node + node[: rng.integers(1, len(node) + 1)]  # grown
    elif op == 4:
        new = [node]  # wrapped one level deeper
    elif op == 5 and isinstance(node, (int, float)) and not isinstance(node, bool):
        new = str(node)  # a number written as text
    elif op == 6 and isinstance(node, dict):
        node[str(rng.choice(["extra", "n_op", "mesh", "format"]))] = HOSTILE[rng.integers(len(HOSTILE))]
        return tree
    else:
        new = copy.deepcopy(HOSTILE[rng.integers(len(HOSTILE))])
    if op == 7 and path:
        parent = _get(tree, path[:-1])
        del parent[path[-1]]  # a missing key or element
        return tree
    if not path:
        return new
    _get(tree, path[:-1])[path[-1]] = new
    return tree


def _assert_clean_error(exc: MultiscopeError, source: str) -> None:
    message = str(exc)
    assert "\n" not in message and message.startswith(source), message
    assert len(message) < 1000, message


@pytest.fixture(scope="module")
def builtin_models():
    from multiscope.models import load_model

    return {"wrench": load_model("wrench"), "probe": load_model("probe")}


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no overflow warnings on the way to a clean error either
def test_fuzzed_episodes_load_cleanly_or_fail_cleanly(builtin_models):
    rng = np.random.default_rng(20240808)
    valid = _valid_episode()
    outcomes = {"loaded": 0, "refused": 0}
    for case in range(N_CASES):
        data = copy.deepcopy(valid)
        for _ in range(rng.integers(1, 4)):
            data = _mutate(data, rng)
        try:
            if case % 2:  # half through the JSON reader, as a file would be
                episode = episode_from_dict(files.parse_json(json.dumps(data), "fuzz.json", "episode"), source="fuzz.json")
            else:
                episode = episode_from_dict(data, source="fuzz.json")
            # What inspect accepts, estimate's input stages accept too.
            overrides = {arm: builtin_models[name] for arm, name in (("tool", "wrench"), ("probe", "probe"))
                         if episode.objects[arm].name == name and not episode.objects[arm].mesh}
            models = episode_models(episode, "fuzz.json", overrides)
            check_estimation_inputs(episode, models, "fuzz.json")
        except MultiscopeError as exc:
            _assert_clean_error(exc, "fuzz.json")
            outcomes["refused"] += 1
            continue
        skipped = []
        observations = observations_from_episode(episode, EstimatorConfig(), source="fuzz.json", skipped=skipped)
        # Every action is either a measurement or skipped as no contact (with its reason).
        assert len(observations) + len(skipped) == episode.n_actions >= 1
        assert all("no contact" in why for _, why in skipped)
        for obs in observations:
            for arm in ("tool", "probe"):
                assert np.isfinite(obs.W_T_E[arm]).all() and np.isfinite(obs.wrench[arm]).all()
                assert np.isfinite(obs.whitening[arm]).all()
        outcomes["loaded"] += 1
    # Both outcomes happen: the fuzzing is neither too gentle nor too harsh to test anything.
    assert outcomes["loaded"] > 20 and outcomes["refused"] > 100, outcomes


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_fuzzed_configs_validate_cleanly_or_fail_cleanly(tmp_path):
    rng = np.random.default_rng(7)
    valid = EstimatorConfig().to_dict()
    outcomes = {"loaded": 0, "refused": 0}
    for case in range(N_CASES):
        data = copy.deepcopy(valid)
        for _ in range(rng.integers(1, 4)):
            data = _mutate(data, rng)
        try:
            if case % 3 == 0:  # a third through a YAML file, as a user writes it
                path = tmp_path / f"fuzz{case}.yaml"
                path.write_text(yaml.safe_dump(data))
                config = load_config(path)
            else:
                config = config_from_dict(data, where="fuzz.yaml")
        except MultiscopeError as exc:
            _assert_clean_error(exc, str(tmp_path / f"fuzz{case}.yaml") if case % 3 == 0 else "fuzz.yaml")
            outcomes["refused"] += 1
            continue
        assert config.validate() is config
        for name, value in config.to_dict().items():
            numbers = value if isinstance(value, list) else [value]
            for v in numbers:
                if isinstance(v, float):
                    assert math.isfinite(v), (name, value)
        assert 2 <= config.n_opp <= 4000 and config.seed >= 0
        outcomes["loaded"] += 1
    assert outcomes["loaded"] >= 10 and outcomes["refused"] > 100, outcomes
