"""A saved filter state resumes exactly where it stopped; a bad state file is a one-line error."""

import numpy as np
import pytest

from multiscope.estimator.multiscope import MultiScope
from multiscope.estimator.state_io import StateError, load_state, save_state
from test_filter_state import ARMS, CONFIG, _assert_same_tree, _same_estimates, _snapshot, setup  # noqa: F401


def test_save_then_load_resumes_with_the_same_numbers(setup, tmp_path):
    objects, observations = setup
    estimator = MultiScope(objects, CONFIG)
    state = estimator.init_state()
    straight = []
    for obs in observations:
        state, estimate = estimator.update(state, obs)
        straight.append(estimate)

    # Stop after two pokes, save, load into a fresh estimator with the same objects and
    # configuration, and take the third: the same estimate, to the bit.
    again = MultiScope(objects, CONFIG)
    state = again.init_state()
    for obs in observations[:2]:
        state, _ = again.update(state, obs)
    path = save_state(state, tmp_path / "belief.npz")
    loaded = load_state(path, MultiScope(objects, CONFIG))
    _assert_same_tree(_snapshot(state)["poses"], _snapshot(loaded)["poses"])
    assert loaded.rng_state == state.rng_state and loaded.n_actions == 2
    for saved, back in zip(state.memory, loaded.memory):
        for arm in ARMS:
            np.testing.assert_array_equal(saved.observation.wrench[arm], back.observation.wrench[arm])
            np.testing.assert_array_equal(saved.lines[arm][0], back.lines[arm][0])
        assert saved.scales == back.scales and saved.active == back.active
    _, resumed = MultiScope(objects, CONFIG).update(loaded, observations[2])
    _same_estimates([straight[2]], [resumed])
    # The file holds no pickled objects.
    with np.load(path, allow_pickle=False) as data:
        assert all(data[key].dtype != object for key in data.files)


def test_bad_state_files_are_one_line_errors(setup, tmp_path):
    objects, observations = setup
    estimator = MultiScope(objects, CONFIG)
    with pytest.raises(StateError, match="not found"):
        load_state(tmp_path / "none.npz", estimator)
    truncated = tmp_path / "cut.npz"
    state, _ = estimator.update(estimator.init_state(), observations[0])
    data = save_state(state, tmp_path / "ok.npz").read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(StateError, match="cut.npz: not a readable filter state"):
        load_state(truncated, estimator)
    other = tmp_path / "other.npz"
    np.savez(other, poses_tool=np.zeros((2, 3)))
    with pytest.raises(StateError, match="other.npz: no header"):
        load_state(other, estimator)
    nan = tmp_path / "nan.npz"
    with np.load(tmp_path / "ok.npz", allow_pickle=False) as saved:
        arrays = {key: saved[key] for key in saved.files}
    arrays["poses_tool"] = arrays["poses_tool"].copy()
    arrays["poses_tool"][0, 0] = np.nan
    np.savez(nan, **arrays)
    with pytest.raises(StateError, match=r"nan.npz: poses_tool: not finite"):
        load_state(nan, estimator)
