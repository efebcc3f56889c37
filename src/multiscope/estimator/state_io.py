"""Saving and loading the filter's state: a belief you can keep, move and resume (npz, never pickle).

A :class:`~multiscope.estimator.multiscope.FilterState` is written as one ``.npz``
file of plain arrays plus a JSON header (``"format": "multiscope.filter_state"``,
``"version": 2``; version 1, without misses, is read too) stored as text in the same file. Loading uses ``allow_pickle=False``
and checks every array's shape and finiteness, naming the file and the entry.

What is stored: the carried pairs, their contacts, the memory (each earlier action's
observation: both arms' ``W_T_E``, wrench, whitening and stated noise; its active flag
and contact cloud), the last consistency score, the random stream's state, the
last refinement and each miss's free sweep (E's poses in W). What is not: the loss scales and lines of action, which follow from
the observations and the estimator's configuration and are recomputed on load, so a
state is resumed by the estimator that made it (or one with the same objects and
configuration): ``update(load_state(path, estimator), next_observation)``.
"""

from __future__ import annotations

import io
import zipfile
import json
from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.arms import ARMS
from multiscope.errors import MultiscopeError
from multiscope.estimator import losses as L
from multiscope.estimator.filter_state import FilterState, MemoryEntry
from multiscope.estimator.free_space import FreeSweep
from multiscope.estimator.multiscope import MultiScope
from multiscope.estimator.pair_model import action_scales
from multiscope.estimator.observations import ActionObservation

STATE_FORMAT = "multiscope.filter_state"
STATE_VERSION = 2
#: Versions read: 1 has no misses (free sweeps).
READABLE_VERSIONS = (1, 2)


class StateError(MultiscopeError):
    """A saved filter state that is missing, truncated, of another format or inconsistent."""


def _rng_to_json(state: dict) -> dict:
    """numpy's bit-generator state with its 128-bit integers as text (JSON readers cap integer size)."""
    return json.loads(json.dumps(state, default=str), parse_int=str)


def _rng_from_json(data: dict) -> dict:
    def back(value):
        if isinstance(value, dict):
            return {k: back(v) for k, v in value.items()}
        if isinstance(value, str) and value.lstrip("-").isdigit():
            return int(value)
        return value

    return back(data)


def save_state(state: FilterState, path: str | Path) -> Path:
    """Write ``state`` to ``path`` (``.npz``), atomically."""
    arrays: dict[str, np.ndarray] = {}
    memory = []
    for k, entry in enumerate(state.memory):
        ob = entry.observation
        if ob is None:
            raise StateError(f"{path}: memory entry {k} has no observation to save")
        for arm in ARMS:
            arrays[f"m{k}_{arm}_W_T_E"] = np.asarray(ob.W_T_E[arm], dtype=float)
            arrays[f"m{k}_{arm}_wrench"] = np.asarray(ob.wrench[arm], dtype=float)
            arrays[f"m{k}_{arm}_whitening"] = np.asarray(ob.whitening[arm], dtype=float)
            if entry.cloud is not None:
                arrays[f"m{k}_{arm}_cloud_points"] = np.asarray(entry.cloud[arm][0], dtype=float)
                arrays[f"m{k}_{arm}_cloud_weights"] = np.asarray(entry.cloud[arm][1], dtype=float)
        if ob.push_W is not None:
            arrays[f"m{k}_push_W"] = np.asarray(ob.push_W, dtype=float)
        memory.append({"action": int(entry.action), "active": bool(entry.active), "cloud": entry.cloud is not None,
                       "observed_action": int(ob.action), "push": ob.push_W is not None,
                       "sensor_sigma": None if not ob.sensor_sigma else
                       {arm: [float(v) for v in ob.sensor_sigma[arm]] for arm in ARMS}})
    for arm in ARMS:
        arrays[f"poses_{arm}"] = np.asarray(state.poses[arm], dtype=float).reshape(-1, 3)
        if state.carried_contacts is not None:
            arrays[f"carried_{arm}"] = np.asarray(state.carried_contacts[arm], dtype=float)
        if state.initial_poses is not None:
            arrays[f"initial_{arm}"] = np.asarray(state.initial_poses[arm], dtype=float)
        if state.refined is not None:
            arrays[f"refined_{arm}"] = np.asarray(state.refined[arm], dtype=float)
    for k, sweep in enumerate(state.free_sweeps):
        arrays[f"sweep{k}_W_T_Et"] = np.asarray(sweep.W_T_Et, dtype=float)
        arrays[f"sweep{k}_W_T_Ep_start"] = np.asarray(sweep.W_T_Ep_start, dtype=float)
        arrays[f"sweep{k}_W_T_Ep_stop"] = np.asarray(sweep.W_T_Ep_stop, dtype=float)
    header = {"format": STATE_FORMAT, "version": STATE_VERSION, "n_actions": int(state.n_actions),
              "sweeps": [int(sweep.action) for sweep in state.free_sweeps],
              "score_c_last": state.score_c_last, "rng_state": _rng_to_json(state.rng_state), "memory": memory,
              "carried": state.carried_contacts is not None, "initial": state.initial_poses is not None,
              "refined": state.refined is not None}
    arrays["header"] = np.array(json.dumps(header))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return files.write_bytes(path, buffer.getvalue())


def load_state(path: str | Path, estimator: MultiScope) -> FilterState:
    """Read a state written by :func:`save_state`, for ``estimator`` (whose configuration recomputes the scales).

    Raises:
        StateError: one line naming the file and what is wrong.
    """
    path = Path(path)
    from multiscope import files

    files.check_input_file(path, "filter state", StateError)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except FileNotFoundError:
        raise StateError(f"{path}: filter state file not found") from None
    except IsADirectoryError:
        raise StateError(f"{path}: is a folder, expected a filter state (.npz)") from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise StateError(f"{path}: not a readable filter state (.npz): {str(exc).splitlines()[0]}") from None
    if "header" not in arrays:
        raise StateError(f"{path}: no header: not a multiscope filter state")
    try:
        header = json.loads(str(arrays["header"]))
    except json.JSONDecodeError:
        raise StateError(f"{path}: header: not valid JSON") from None
    if not isinstance(header, dict) or header.get("format") != STATE_FORMAT:
        raise StateError(f"{path}: format: expected {STATE_FORMAT!r}, got {header.get('format') if isinstance(header, dict) else header!r}")
    if header.get("version") not in READABLE_VERSIONS:
        raise StateError(f"{path}: version: expected one of {list(READABLE_VERSIONS)}, got {header.get('version')!r}")

    def array(key: str, shape: tuple) -> np.ndarray:
        if key not in arrays:
            raise StateError(f"{path}: {key}: missing")
        value = np.asarray(arrays[key], dtype=float)
        if value.shape != shape:
            raise StateError(f"{path}: {key}: expected shape {list(shape)}, got {list(value.shape)}")
        if not np.all(np.isfinite(value)):
            raise StateError(f"{path}: {key}: not finite")
        return value

    try:
        poses = {arm: array(f"poses_{arm}", (arrays[f"poses_{arm}"].shape[0], 3)) for arm in ARMS}
        memory = []
        for k, item in enumerate(header["memory"]):
            W_T_E = {arm: array(f"m{k}_{arm}_W_T_E", (4, 4)) for arm in ARMS}
            wrench = {arm: array(f"m{k}_{arm}_wrench", (6,)) for arm in ARMS}
            whitening = {arm: array(f"m{k}_{arm}_whitening", (6, 6)) for arm in ARMS}
            sigma = item.get("sensor_sigma")
            obs = ActionObservation(W_T_E=W_T_E, wrench=wrench, whitening=whitening,
                                    sensor_sigma=None if sigma is None else {arm: tuple(sigma[arm]) for arm in ARMS},
                                    action=int(item["observed_action"]),
                                    push_W=array(f"m{k}_push_W", (3,)) if item.get("push") else None)
            cloud = None
            if item.get("cloud"):
                cloud = {arm: (array(f"m{k}_{arm}_cloud_points", (arrays[f"m{k}_{arm}_cloud_points"].shape[0], 3)),
                               array(f"m{k}_{arm}_cloud_weights", (arrays[f"m{k}_{arm}_cloud_weights"].shape[0],)))
                         for arm in ARMS}
            memory.append(MemoryEntry(action=int(item["action"]), active=bool(item["active"]), W_T_E=W_T_E,
                                      scales=action_scales(obs, estimator.config, estimator.reach),
                                      lines={arm: L.line_of_action(wrench[arm]) for arm in ARMS},
                                      observation=obs, cloud=cloud))
        n = len(poses["tool"])
        carried = {arm: array(f"carried_{arm}", (n, 3)) for arm in ARMS} if header.get("carried") else None
        initial = ({arm: array(f"initial_{arm}", (arrays[f"initial_{arm}"].shape[0], 3)) for arm in ARMS}
                   if header.get("initial") else None)
        refined = {arm: array(f"refined_{arm}", (3,)) for arm in ARMS} if header.get("refined") else None
        rng_state = _rng_from_json(header["rng_state"])
        np.random.default_rng().bit_generator.state = rng_state  # refuses a malformed state
        score_c_last = None if header.get("score_c_last") is None else float(header["score_c_last"])
        sweeps = []
        for k, action in enumerate(header.get("sweeps", [])):
            if isinstance(action, bool) or not isinstance(action, int) or action < 0:
                raise StateError(f"{path}: sweeps[{k}]: expected an action index >= 0, got {str(action)[:40]!r}")
            sweeps.append(FreeSweep(action, array(f"sweep{k}_W_T_Et", (4, 4)), array(f"sweep{k}_W_T_Ep_start", (4, 4)),
                                    array(f"sweep{k}_W_T_Ep_stop", (4, 4))))
        n_actions = header["n_actions"]
        if isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 0:
            raise StateError(f"{path}: n_actions: expected a whole number >= 0, got {str(n_actions)[:40]!r}")
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise StateError(f"{path}: inconsistent filter state ({type(exc).__name__}: {exc})") from None
    return FilterState(poses=poses, memory=memory, carried_contacts=carried, score_c_last=score_c_last,
                       n_actions=n_actions, rng_state=rng_state, initial_poses=initial, refined=refined,
                       free_sweeps=tuple(sweeps))
