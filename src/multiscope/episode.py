"""Episodes (observations only) and their truth, as versioned JSON files.

An episode holds what a robot has: per action, both arms' joint positions and
gripper widths and each arm's external wrench ``Gamma_EE = [F; T]`` on the hand,
at E's origin, in E (N, N·m). A truth file (simulation only, a separate file)
holds what the estimator must never see. Arms are keyed ``"tool"`` and ``"probe"``.

Episode file (``save_episode`` / ``load_episode``)::

    {
      "format": "multiscope.episode", "version": 1,
      "source": "simulation" | "recording",
      "robot": {...},                       # a robot description (multiscope.robot.config)
      "objects": {"tool":  {"name": "wrench", "mesh": null, "scale": 1.0},
                  "probe": {"name": "probe",  "mesh": null, "scale": 1.0}},
      "actions": [                          # one entry per poke, in order
        {"joint_positions": {"tool": [7 rad], "probe": [7 rad]},
         "gripper_width":   {"tool": m, "probe": m},
         "wrench":          {"tool": [Fx, Fy, Fz, Tx, Ty, Tz], "probe": [...]},   # N, N·m, in E
         "sensor_covariance": {"tool": [[6x6]], "probe": [[6x6]]},               # optional
         "commanded": {"push_W": [3], "start_q": [7 rad], ...}}                   # optional
      ],
      "meta": {...}                         # free-form provenance
    }

``commanded`` is what the robot's controller knew it asked for: the unit push
direction of the guarded move in W and the probe arm's joints at its stand-off
start (plus free-form keys, such as the target's name). The estimator may use it;
it is never the truth.

Truth file (``save_truth`` / ``load_truth``)::

    {
      "format": "multiscope.truth", "version": 1,
      "poses": {"tool": [x, z, theta], "probe": [x, z, theta]},   # m, m, rad, in each arm's E
      "actions": [
        {"contact_point_W": [3], "contact_point_E": {"tool": [3], "probe": [3]},
         "force_W": {"tool": [3], "probe": [3]}, ...any further keys describing the action}
      ]
    }

Loading validates shapes, units (gripper width in metres, 0..0.1; wrenches in N
and N·m, not mN), finiteness, joint counts and a plausible ``Sigma_m`` (positive
definite, noise standard deviations in ``MIN_SENSOR_SIGMA..MAX_SENSOR_SIGMA``);
mesh paths are relative to the episode file's folder. Any problem raises
:class:`multiscope.errors.EpisodeError` with one line naming the file and the
field, e.g. ``episode.json: actions[2].wrench.tool: NaN``. Files are written with
Python's shortest round-trip float repr, so a save/load round trip is lossless and
the same episode always gives the same bytes.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.arms import ARMS
from multiscope.errors import ConfigError, EpisodeError

EPISODE_FORMAT = "multiscope.episode"
TRUTH_FORMAT = "multiscope.truth"
VERSION = 1

#: Plausibility bounds (units checks). A 3 N poke recorded in mN would be 3000.
MAX_GRIPPER_WIDTH = 0.1  # m
MAX_FORCE = 500.0  # N
MAX_TORQUE = 100.0  # N·m
MAX_JOINT_ABS = 2 * math.pi  # rad; degrees would exceed it
MAX_POSITION_ABS = 10.0  # m, for truth points
#: An in-hand pose's angle beyond this (rad) is no angle a grasp has (radians, not degrees or garbage).
MAX_ANGLE_ABS = 4 * math.pi
#: Recorded joint positions may pass the URDF's limits by this much (rad): encoder noise, a soft-limit overshoot.
JOINT_LIMIT_SLACK = 0.02
#: Recorded gripper widths may pass the arm's ``max_gripper_width`` by this much (m): finger calibration.
GRIPPER_WIDTH_SLACK = 0.002
#: Most actions an episode may hold: each is a poke, and the estimator's memory grows with every one
#: (the paper uses 5; ``simulate --actions`` at most 100).
MAX_EPISODE_ACTIONS = 500
#: The keys an episode, its objects and its actions may hold (any other is refused: a misspelled
#: ``sensor_covarience`` would otherwise be dropped unseen).
EPISODE_KEYS = ("format", "version", "source", "robot", "objects", "actions", "meta")
OBJECT_KEYS = ("name", "mesh", "scale")
ACTION_KEYS = ("joint_positions", "gripper_width", "wrench", "sensor_covariance", "commanded")
TRUTH_KEYS = ("format", "version", "poses", "actions", "meta")
#: Plausible standard deviations of a wrist sensor's noise, from the eigenvalues of
#: ``Sigma_m`` (N and N·m alike): 1e-6 is far below any force-torque sensor's
#: resolution, and MAX_FORCE is as large as a poke may be.
MIN_SENSOR_SIGMA = 1e-6
MAX_SENSOR_SIGMA = MAX_FORCE


@dataclass
class ObjectRef:
    """Which object an arm holds: a built-in name, or a mesh file and its scale (metres per unit).

    In a file, ``mesh`` is relative to the episode file's folder (or absolute);
    :func:`load_episode` makes it absolute and :func:`save_episode` writes it
    relative to the folder it saves into, so an episode folder can be moved with
    its meshes.
    """

    name: str
    mesh: str | None = None
    scale: float = 1.0


#: Parsed robot descriptions, by their JSON text (the few a process sees).
_ROBOT_CONFIGS: dict[str, object] = {}


@dataclass
class Episode:
    """Observations of one MultiSCOPE run.

    Attributes:
        robot: robot description as a plain dict (see :mod:`multiscope.robot.config`).
        objects: arm -> ObjectRef.
        joint_positions: arm -> ``(A, 7)`` radians.
        gripper_widths: arm -> ``(A,)`` metres.
        wrenches: arm -> ``(A, 6)`` external wrench on the hand at E, in E.
        sensor_covariance: arm -> ``(A, 6, 6)`` ``Sigma_m`` when known, else absent.
        commanded: per action, what the controller commanded (``push_W`` (3,) unit, world;
            ``start_q`` (7,) rad; free-form keys), or None when not recorded.
        source: "simulation" or "recording"; meta: free-form provenance.
    """

    robot: dict
    objects: dict[str, ObjectRef]
    joint_positions: dict[str, np.ndarray]
    gripper_widths: dict[str, np.ndarray]
    wrenches: dict[str, np.ndarray]
    sensor_covariance: dict[str, np.ndarray] = field(default_factory=dict)
    commanded: list[dict] | None = None
    source: str = "simulation"
    meta: dict = field(default_factory=dict)

    @property
    def n_actions(self) -> int:
        return int(self.wrenches["tool"].shape[0])

    def push_W(self, action: int) -> np.ndarray | None:
        """The commanded unit push direction ``(3,)`` of an action (world), if recorded."""
        if not self.commanded or self.commanded[action] is None or "push_W" not in self.commanded[action]:
            return None
        return np.asarray(self.commanded[action]["push_W"], dtype=float)

    def robot_config(self, source: str = "episode.robot"):
        """The :class:`multiscope.robot.config.RobotConfig` this episode was recorded with (parsed once per
        description: an online estimate asks for it at every poke; ``source`` names it in an error)."""
        from multiscope.robot.config import RobotConfig

        key = json.dumps(self.robot, sort_keys=True, default=str)
        if key not in _ROBOT_CONFIGS:
            if len(_ROBOT_CONFIGS) >= 8:
                _ROBOT_CONFIGS.pop(next(iter(_ROBOT_CONFIGS)))
            _ROBOT_CONFIGS[key] = RobotConfig.from_dict(self.robot, source=source)
        return _ROBOT_CONFIGS[key]


@dataclass
class Truth:
    """Ground truth of a simulated episode.

    Attributes:
        poses: arm -> ``(3,)`` true in-hand pose ``[x, z, theta]`` in that arm's E.
        contact_points_W: ``(A, 3)`` true contact point per action, world frame.
        contact_points_E: arm -> ``(A, 3)`` the same point in that arm's E.
        forces_W: arm -> ``(A, 3)`` contact force on that arm's object, world frame.
        actions: per action, a dict describing it (name, target, what was touched:
            ``"contact": "tool" | "other" | "none"``, the true normal, whether it slipped).
        meta: free-form (the simulator's friction coefficient and normal force).
    """

    poses: dict[str, np.ndarray]
    contact_points_W: np.ndarray
    contact_points_E: dict[str, np.ndarray]
    forces_W: dict[str, np.ndarray]
    actions: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    @property
    def n_actions(self) -> int:
        return int(self.contact_points_W.shape[0])


# ---------------------------------------------------------------------------------------------
# Writing


def _plain(value):
    """numpy -> JSON-ready Python (floats as Python floats, arrays as nested lists)."""
    if isinstance(value, np.ndarray):
        return value.astype(float).tolist() if value.dtype.kind == "f" else value.tolist()
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _mesh_relative_to(mesh: str | None, folder: Path) -> str | None:
    """A mesh path as an episode in ``folder`` stores it: relative to ``folder`` where possible."""
    if not mesh:
        return mesh
    absolute = Path(os.path.abspath(mesh))
    try:
        return Path(os.path.relpath(absolute, os.path.abspath(folder))).as_posix()
    except ValueError:  # another drive (Windows)
        return str(absolute)


def episode_to_dict(ep: Episode) -> dict:
    """The JSON-ready form of an episode (see the module docstring for the layout)."""
    actions = []
    for i in range(ep.n_actions):
        action = {
            "joint_positions": {arm: _plain(ep.joint_positions[arm][i]) for arm in ARMS},
            "gripper_width": {arm: float(ep.gripper_widths[arm][i]) for arm in ARMS},
            "wrench": {arm: _plain(ep.wrenches[arm][i]) for arm in ARMS},
        }
        if ep.sensor_covariance:
            action["sensor_covariance"] = {
                arm: _plain(ep.sensor_covariance[arm][i]) for arm in ARMS if arm in ep.sensor_covariance
            }
        if ep.commanded and ep.commanded[i] is not None:
            action["commanded"] = _plain(ep.commanded[i])
        actions.append(action)
    return {
        "format": EPISODE_FORMAT,
        "version": VERSION,
        "source": ep.source,
        "robot": _plain(ep.robot),
        "objects": {
            arm: {"name": ref.name, "mesh": ref.mesh, "scale": float(ref.scale)} for arm, ref in ep.objects.items()
        },
        "actions": actions,
        "meta": _plain(ep.meta),
    }


def save_episode(ep: Episode, path: str | Path) -> None:
    """Validate ``ep`` and write it to ``path`` as JSON (atomically: a temp file, then rename).

    Raises:
        EpisodeError: the episode would not load back (the message names the field).
    """
    folder = Path(path).parent
    objects = {arm: replace(ref, mesh=_mesh_relative_to(ref.mesh, folder)) for arm, ref in ep.objects.items()}
    data = episode_to_dict(replace(ep, objects=objects))
    episode_from_dict(data, source=Path(path).name)  # refuse to write what cannot be read back
    files.write_json(path, data)


def truth_to_dict(truth: Truth) -> dict:
    """The JSON-ready form of a truth record."""
    actions = []
    for i in range(truth.n_actions):
        extra = _plain(truth.actions[i]) if i < len(truth.actions) else {}
        action = {
            "contact_point_W": _plain(truth.contact_points_W[i]),
            "contact_point_E": {arm: _plain(truth.contact_points_E[arm][i]) for arm in ARMS},
            "force_W": {arm: _plain(truth.forces_W[arm][i]) for arm in ARMS},
        }
        action.update({k: v for k, v in extra.items() if k not in action})
        actions.append(action)
    return {
        "format": TRUTH_FORMAT,
        "version": VERSION,
        "poses": {arm: _plain(np.asarray(truth.poses[arm], dtype=float)) for arm in ARMS},
        "actions": actions,
        "meta": _plain(truth.meta),
    }


def save_truth(truth: Truth, path: str | Path) -> None:
    """Validate and write a truth record to ``path`` as JSON."""
    data = truth_to_dict(truth)
    truth_from_dict(data, source=Path(path).name)
    files.write_json(path, data)


# ---------------------------------------------------------------------------------------------
# Reading and validation


class _Checker:
    """Typed field access whose errors read ``<file>: <field path>: <problem>``."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, problem: str):
        raise EpisodeError(f"{self.source}: {where}: {problem}")

    def get(self, obj, key: str, where: str, kind=None):
        if not isinstance(obj, dict):
            self.fail(where or "(top level)", f"expected an object, got {type(obj).__name__}")
        full = f"{where}.{key}" if where else key
        if key not in obj:
            self.fail(full, "missing")
        value = obj[key]
        if kind is not None and not isinstance(value, kind):
            names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            self.fail(full, f"expected {names}, got {type(value).__name__} {_short(value)}")
        return value

    def array(self, value, where: str, shape: tuple[int, ...]) -> np.ndarray:
        """A float array of exactly ``shape``; rejects strings, booleans, nulls, NaN and inf."""
        if not _is_numeric_tree(value):
            self.fail(where, f"expected numbers of shape {list(shape)}, got {_short(value)}")
        try:
            arr = np.asarray(value, dtype=float) if isinstance(value, (list, int, float)) else None
        except ValueError:  # ragged nesting
            self.fail(where, f"expected numbers of shape {list(shape)}, got uneven nesting {_short(value)}")
        except OverflowError:
            self.fail(where, f"a number too large for a float in {_short(value)}")
        if arr is None or arr.dtype == object:
            self.fail(where, f"expected numbers of shape {list(shape)}, got {_short(value)}")
        if arr.shape != shape:
            self.fail(where, f"expected shape {list(shape)}, got {list(arr.shape)}")
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            label = "NaN" if np.isnan(arr[idx]) else "infinite"
            sub = "".join(f"[{i}]" for i in idx)
            self.fail(where, f"{label}" + (f" at {sub}" if sub else ""))
        return arr

    def number(self, value, where: str) -> float:
        return float(self.array(value, where, ()))


def _check_covariance(c: _Checker, S: np.ndarray, where: str) -> None:
    """``Sigma_m`` must be symmetric positive definite, with noise a real sensor could have.

    Its eigenvalues are variances (N^2 or (N·m)^2); their square roots must lie in
    ``[MIN_SENSOR_SIGMA, MAX_SENSOR_SIGMA]``. A singular matrix, or one of
    ``1e-300 I`` or ``1e300 I``, would make the whitened wrench infinitely sure or
    meaningless while the estimate still looked confident.
    """
    scale = max(float(np.abs(S).max()), 1e-300)
    if not np.allclose(S, S.T, rtol=1e-9, atol=1e-12 * scale):
        c.fail(where, "not symmetric")
    with np.errstate(all="ignore"):
        eigenvalues = np.linalg.eigvalsh(0.5 * (S + S.T))
    if not np.isfinite(eigenvalues).all():
        c.fail(where, f"entries up to {scale:.3g} are implausibly large for a sensor's noise variance")
    smallest, largest = float(eigenvalues.min()), float(eigenvalues.max())
    if smallest < -1e-12 * scale:
        c.fail(where, f"not positive semi-definite (eigenvalue {smallest:.3g})")
    if smallest <= 0:
        c.fail(where, f"singular (smallest eigenvalue {smallest:.3g}): Sigma_m must be positive definite")
    low, high = math.sqrt(smallest), math.sqrt(largest)
    if low < MIN_SENSOR_SIGMA:
        c.fail(where, f"a noise standard deviation of {low:.3g} (N or N·m) is implausibly small "
                      f"(expected {MIN_SENSOR_SIGMA:g}..{MAX_SENSOR_SIGMA:g}); Sigma_m holds variances, not standard deviations")
    if high > MAX_SENSOR_SIGMA:
        c.fail(where, f"a noise standard deviation of {high:.3g} (N or N·m) is implausibly large "
                      f"(expected {MIN_SENSOR_SIGMA:g}..{MAX_SENSOR_SIGMA:g})")


def _is_numeric_tree(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return True
    if isinstance(value, list):
        return all(_is_numeric_tree(v) for v in value)
    return False


def _short(value, limit: int = 40) -> str:
    text = json.dumps(value) if not isinstance(value, float) or math.isfinite(value) else str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _read_json(path: str | Path, what: str) -> tuple[dict, str]:
    return files.read_json(path, what, EpisodeError), str(path)


def _check_header(c: _Checker, data, fmt: str) -> None:
    if not isinstance(data, dict):
        c.fail("(top level)", f"expected a JSON object, got {type(data).__name__}")
    got = data.get("format")
    if got != fmt:
        c.fail("format", f"expected {fmt!r}, got {got!r}")
    version = data.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        c.fail("version", f"expected an integer, got {version!r}")
    if version > VERSION:
        c.fail("version", f"{version} is newer than this multiscope reads ({VERSION}); upgrade multiscope")
    if version < 1:
        c.fail("version", f"expected >= 1, got {version}")


def episode_from_dict(data, *, source: str = "<episode>", base_dir: Path | None = None) -> Episode:
    """Validate a parsed episode JSON object and build the :class:`Episode`.

    Raises:
        EpisodeError: one line, ``<source>: <field>: <problem>``.
    """
    c = _Checker(source)
    _check_header(c, data, EPISODE_FORMAT)
    files.unknown_keys_error(data, EPISODE_KEYS, "", source, EpisodeError)
    src = c.get(data, "source", "", str)
    if src not in ("simulation", "recording"):
        c.fail("source", f"expected 'simulation' or 'recording', got {_short(src)}")
    robot = c.get(data, "robot", "", dict)
    from multiscope.robot.config import RobotConfig

    try:
        robot_config = RobotConfig.from_dict(robot, source=source, base_dir=base_dir)
    except ConfigError as exc:
        message = str(exc)
        prefix = f"{source}: "
        # "<source>: arms.tool.home: ..." becomes "<source>: robot.arms.tool.home: ..."; a message about
        # another file (the URDF it names) keeps that file's name whole.
        raise EpisodeError(f"{source}: robot." + message[len(prefix):] if message.startswith(prefix)
                           else f"{source}: robot: {message}") from None
    n_joints = {arm: robot_config.arm(arm).n_dof for arm in ARMS}
    arm_configs = {arm: robot_config.arm(arm) for arm in ARMS}

    objects_data = c.get(data, "objects", "", dict)
    objects = {}
    for arm in ARMS:
        entry = c.get(objects_data, arm, "objects", dict)
        files.unknown_keys_error(entry, OBJECT_KEYS, f"objects.{arm}", source, EpisodeError)
        name = c.get(entry, "name", f"objects.{arm}", str)
        mesh = entry.get("mesh")
        if mesh is not None and (not isinstance(mesh, str) or not mesh.strip()):
            c.fail(f"objects.{arm}.mesh", f"expected a path or null, got {_short(mesh)}")
        scale = c.number(entry.get("scale", 1.0), f"objects.{arm}.scale")
        if not scale > 0:
            c.fail(f"objects.{arm}.scale", f"expected > 0, got {scale}")
        if mesh is None and scale != 1.0:
            c.fail(f"objects.{arm}.scale", f"{scale:g} with no mesh: a scale applies to a mesh file, and the "
                                           f"built-in {name!r} is in metres already (give objects.{arm}.mesh, or "
                                           "remove the scale)")
        objects[arm] = ObjectRef(name=name, mesh=mesh, scale=scale)
    extra = set(objects_data) - set(ARMS)
    if extra:
        key = sorted(map(str, extra))[0]
        c.fail(f"objects.{key}", f"unknown arm{files.did_you_mean(key, ARMS)}; expected tool and probe")

    actions = c.get(data, "actions", "", list)
    if not actions:
        c.fail("actions", "empty (an episode needs at least one action)")
    if len(actions) > MAX_EPISODE_ACTIONS:
        c.fail("actions", f"{len(actions)} actions, more than the {MAX_EPISODE_ACTIONS} an episode may hold "
                          "(split the recording into episodes)")
    q = {arm: [] for arm in ARMS}
    widths = {arm: [] for arm in ARMS}
    wrenches = {arm: [] for arm in ARMS}
    covs = {arm: [] for arm in ARMS}
    commanded: list[dict | None] = []
    has_cov = None
    for i, action in enumerate(actions):
        where = f"actions[{i}]"
        if not isinstance(action, dict):
            c.fail(where, f"expected an object, got {_short(action)}")
        files.unknown_keys_error(action, ACTION_KEYS, where, source, EpisodeError)
        jp = c.get(action, "joint_positions", where, dict)
        gw = c.get(action, "gripper_width", where, dict)
        wr = c.get(action, "wrench", where, dict)
        cov = action.get("sensor_covariance")
        if has_cov is None:
            has_cov = cov is not None
        elif has_cov != (cov is not None):
            c.fail(f"{where}.sensor_covariance", "present in some actions and not in others")
        for arm in ARMS:
            f = f"{where}.joint_positions.{arm}"
            value = c.get(jp, arm, f"{where}.joint_positions")
            if isinstance(value, list) and _is_numeric_tree(value) and len(value) != n_joints[arm]:
                c.fail(f, f"expected {n_joints[arm]} joint positions, got {len(value)}")
            qa = c.array(value, f, (n_joints[arm],))
            if np.any(np.abs(qa) > MAX_JOINT_ABS):
                c.fail(f, f"{qa.tolist()} exceeds 2*pi: joint positions must be radians")
            _check_joint_limits(c, qa, arm_configs[arm], f)
            q[arm].append(qa)

            f = f"{where}.gripper_width.{arm}"
            w = c.number(c.get(gw, arm, f"{where}.gripper_width"), f)
            if not 0.0 <= w <= MAX_GRIPPER_WIDTH:
                c.fail(f, f"{w} is not a gripper opening in metres (0..{MAX_GRIPPER_WIDTH})")
            if w > arm_configs[arm].max_gripper_width + GRIPPER_WIDTH_SLACK:
                c.fail(f, f"{w:g} m is wider than this arm's gripper opens (robot.arms.{arm}.max_gripper_width "
                          f"{arm_configs[arm].max_gripper_width:g} m)")
            widths[arm].append(w)

            f = f"{where}.wrench.{arm}"
            g = c.array(c.get(wr, arm, f"{where}.wrench"), f, (6,))
            with np.errstate(over="ignore"):  # 1e300 N: an infinite norm, refused just below
                force, torque = np.linalg.norm(g[:3]), np.linalg.norm(g[3:])
            if force > MAX_FORCE:
                c.fail(f, f"|F| = {force:.4g} exceeds {MAX_FORCE} N: forces must be newtons (not mN)")
            if torque > MAX_TORQUE:
                c.fail(f, f"|T| = {torque:.4g} exceeds {MAX_TORQUE} N·m: torques must be N·m (not N·mm)")
            wrenches[arm].append(g)

            if has_cov:
                f = f"{where}.sensor_covariance.{arm}"
                if not isinstance(cov, dict):
                    c.fail(f"{where}.sensor_covariance", f"expected an object, got {_short(cov)}")
                S = c.array(c.get(cov, arm, f"{where}.sensor_covariance"), f, (6, 6))
                _check_covariance(c, S, f)
                covs[arm].append(S)
        commanded.append(_commanded(c, action.get("commanded"), f"{where}.commanded", n_joints["probe"],
                                    arm_configs["probe"]))

    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        c.fail("meta", f"expected an object, got {_short(meta)}")
    return Episode(
        robot=robot,
        objects=objects,
        joint_positions={arm: np.array(q[arm]) for arm in ARMS},
        gripper_widths={arm: np.array(widths[arm]) for arm in ARMS},
        wrenches={arm: np.array(wrenches[arm]) for arm in ARMS},
        sensor_covariance={arm: np.array(covs[arm]) for arm in ARMS} if has_cov else {},
        commanded=commanded if any(cmd is not None for cmd in commanded) else None,
        source=src,
        meta=meta,
    )


def _check_joint_limits(c: _Checker, q: np.ndarray, arm_config, where: str) -> None:
    """``q`` ``(n,)`` rad within the URDF's joint limits (plus :data:`JOINT_LIMIT_SLACK`), else fail naming the joint."""
    lower, upper = arm_config.chain.lower, arm_config.chain.upper
    bad = np.flatnonzero((q < lower - JOINT_LIMIT_SLACK) | (q > upper + JOINT_LIMIT_SLACK))
    if bad.size:
        j = int(bad[0])
        c.fail(where, f"joint {j + 1} ({arm_config.joint_names[j]}) at {q[j]:.4g} rad is outside its URDF limits "
                      f"[{lower[j]:.4g}, {upper[j]:.4g}] rad")


def _commanded(c: _Checker, value, where: str, n_joints: int, arm_config=None) -> dict | None:
    """An action's optional ``commanded`` record: ``push_W`` a unit 3-vector, ``start_q`` the probe arm's joints."""
    if value is None:
        return None
    if not isinstance(value, dict):
        c.fail(where, f"expected an object, got {_short(value)}")
    out = dict(value)
    if "push_W" in value:
        push = c.array(value["push_W"], f"{where}.push_W", (3,))
        if abs(float(np.linalg.norm(push)) - 1.0) > 1e-6:
            c.fail(f"{where}.push_W", f"expected a unit direction, got length {np.linalg.norm(push):.4g}")
        out["push_W"] = push.tolist()
    if "start_q" in value:
        q = c.array(value["start_q"], f"{where}.start_q", (n_joints,))
        if np.any(np.abs(q) > MAX_JOINT_ABS):
            c.fail(f"{where}.start_q", f"{q.tolist()} exceeds 2*pi: joint positions must be radians")
        if arm_config is not None:
            _check_joint_limits(c, q, arm_config, f"{where}.start_q")
        out["start_q"] = q.tolist()
    return out


#: Both arms must feel at least this force (N) for their directions to be compared (a contact, not noise).
MIN_OPPOSED_FORCE = 0.5
#: The two arms' contact forces in W may be at most this far (deg) from equal and opposite: the F/T
#: noise of a real wrist turns them by tens of degrees at most; a flipped sign turns one by 180.
MAX_OPPOSITION_DEG = 120.0
#: ... and at most this ratio apart in size: noise changes a 3 N contact's size by tens of percent; a sensor
#: in other units (kgf: 9.8, lbf: 4.4) or with a wrong gain by a factor.
MAX_FORCE_RATIO = 2.0
#: ... where they differ by more than this (N): two light touches' sizes are mostly noise.
MIN_FORCE_DIFFERENCE = 1.0


def opposed_forces_problem(episode: Episode, source: str, labels: list[str] | None = None) -> str | None:
    """Why the two arms' forces at some action cannot be one contact (None if they can).

    The probe pushes the tool and the tool the probe, so the forces the two hands feel
    (each arm's ``F`` of ``Gamma_EE``, in its E) are equal and opposite in W once turned by
    each arm's ``R_W_E`` (forward kinematics of the recorded joints). An action where both
    arms feel at least :data:`MIN_OPPOSED_FORCE` and their forces in W are more than
    :data:`MAX_OPPOSITION_DEG` from opposite (the forces point the same way) is a sign-flipped
    or mis-framed F/T source, and one where their sizes differ more than :data:`MAX_FORCE_RATIO`-fold
    (and by :data:`MIN_FORCE_DIFFERENCE`) a source in other units or with a wrong gain: the estimate would be confidently wrong. The first
    such action is named (``labels[i]``, default ``actions[i]``).
    """
    robot = episode.robot_config()
    forces_W = {}
    for arm in ARMS:
        R_WE = robot.arm(arm).fk(np.asarray(episode.joint_positions[arm], dtype=float))[..., :3, :3]
        forces_W[arm] = np.einsum("aij,aj->ai", R_WE, episode.wrenches[arm][:, :3])
    norms = {arm: np.linalg.norm(forces_W[arm], axis=1) for arm in ARMS}
    for i in range(episode.n_actions):
        if min(norms[arm][i] for arm in ARMS) < MIN_OPPOSED_FORCE:
            continue
        cosine = -float(forces_W["tool"][i] @ forces_W["probe"][i]) / (norms["tool"][i] * norms["probe"][i])
        off = float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
        if off > MAX_OPPOSITION_DEG:
            label = labels[i] if labels is not None else f"actions[{i}]"
            return (f"{source}: {label}: the two arms' contact forces are {off:.0f} deg from equal and opposite "
                    f"in W (|F| tool {norms['tool'][i]:.3g} N, probe {norms['probe'][i]:.3g} N), but one contact pushes "
                    "the two hands opposite ways: one arm's F/T source has its sign flipped (a robot file's "
                    "arms.<arm>.wrench.sign) or its frame is wrong")
        big, small = max(norms["tool"][i], norms["probe"][i]), min(norms["tool"][i], norms["probe"][i])
        ratio = big / small
        if ratio > MAX_FORCE_RATIO and big - small > MIN_FORCE_DIFFERENCE:
            label = labels[i] if labels is not None else f"actions[{i}]"
            return (f"{source}: {label}: the two arms' contact forces differ {ratio:.1f}-fold in size (|F| tool "
                    f"{norms['tool'][i]:.3g} N, probe {norms['probe'][i]:.3g} N), but one contact pushes both hands "
                    f"equally: one arm's F/T source is in other units or has a wrong gain (a robot file's "
                    "arms.<arm>.wrench)")
    return None


def check_opposed_forces(episode: Episode, source: str) -> None:
    """Raise :class:`EpisodeError` with :func:`opposed_forces_problem`'s reason, if there is one."""
    problem = opposed_forces_problem(episode, source)
    if problem:
        raise EpisodeError(problem)


def load_episode(path: str | Path) -> Episode:
    """Read and validate an episode file.

    Returns:
        The :class:`Episode`; arrays are float64, mesh paths absolute (a relative one
        is relative to the episode file's folder).
    Raises:
        EpisodeError: missing, truncated, mistyped, non-finite or implausible content,
        in one line naming the file and the field.
    """
    data, source = _read_json(path, "episode")
    episode = episode_from_dict(data, source=source, base_dir=Path(path).parent)
    folder = Path(os.path.abspath(path)).parent
    episode.objects = {arm: replace(ref, mesh=os.path.normpath(folder / ref.mesh) if ref.mesh else ref.mesh)
                       for arm, ref in episode.objects.items()}
    return episode


def in_hand_pose(c: "_Checker | str", value, where: str) -> np.ndarray:
    """An in-hand pose ``[x, z, theta]`` (m, m, rad): three finite numbers, ``|x|, |z|`` at most
    :data:`MAX_POSITION_ABS` and ``|theta|`` at most :data:`MAX_ANGLE_ABS` (1e308 m is finite, and absurd).

    ``c`` is a checker, or the file's name (errors are then :class:`EpisodeError` naming it).
    """
    c = _Checker(c) if isinstance(c, str) else c
    pose = c.array(value, where, (3,))
    if np.abs(pose[:2]).max() > MAX_POSITION_ABS:
        c.fail(where, f"{pose.tolist()}: an in-hand offset beyond {MAX_POSITION_ABS:g} m (expected [x, z, theta] "
                      "in metres and radians)")
    if abs(pose[2]) > MAX_ANGLE_ABS:
        c.fail(where, f"{pose.tolist()}: theta {pose[2]:.4g} is beyond {MAX_ANGLE_ABS:.4g} rad (expected radians)")
    return pose


def truth_from_dict(data, *, source: str = "<truth>") -> Truth:
    """Validate a parsed truth JSON object and build the :class:`Truth`."""
    c = _Checker(source)
    _check_header(c, data, TRUTH_FORMAT)
    files.unknown_keys_error(data, TRUTH_KEYS, "", source, EpisodeError)
    poses_data = c.get(data, "poses", "", dict)
    poses = {arm: in_hand_pose(c, c.get(poses_data, arm, "poses"), f"poses.{arm}") for arm in ARMS}
    actions = c.get(data, "actions", "", list)
    points_W, points_E, forces, extras = [], {a: [] for a in ARMS}, {a: [] for a in ARMS}, []
    for i, action in enumerate(actions):
        where = f"actions[{i}]"
        if not isinstance(action, dict):
            c.fail(where, f"expected an object, got {_short(action)}")
        p = c.array(c.get(action, "contact_point_W", where), f"{where}.contact_point_W", (3,))
        if np.abs(p).max() > MAX_POSITION_ABS:
            c.fail(f"{where}.contact_point_W", f"{p.tolist()} is beyond {MAX_POSITION_ABS} m: expected metres")
        points_W.append(p)
        pe = c.get(action, "contact_point_E", where, dict)
        fw = c.get(action, "force_W", where, dict)
        for arm in ARMS:
            point_E = c.array(c.get(pe, arm, f"{where}.contact_point_E"), f"{where}.contact_point_E.{arm}", (3,))
            if np.abs(point_E).max() > MAX_POSITION_ABS:
                c.fail(f"{where}.contact_point_E.{arm}", f"{point_E.tolist()} is beyond {MAX_POSITION_ABS} m: "
                                                         "expected metres")
            points_E[arm].append(point_E)
            f = c.array(c.get(fw, arm, f"{where}.force_W"), f"{where}.force_W.{arm}", (3,))
            if np.linalg.norm(f) > MAX_FORCE:
                c.fail(f"{where}.force_W.{arm}", f"|F| = {np.linalg.norm(f):.4g} exceeds {MAX_FORCE} N")
            forces[arm].append(f)
        extras.append({k: v for k, v in action.items() if k not in ("contact_point_W", "contact_point_E", "force_W")})
        contact = extras[-1].get("contact", "tool")
        if contact not in ("tool", "other", "none"):
            c.fail(f"{where}.contact", f"expected 'tool', 'other' or 'none', got {_short(contact)}")
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        c.fail("meta", f"expected an object, got {_short(meta)}")
    return Truth(
        poses=poses,
        contact_points_W=np.array(points_W).reshape(-1, 3),
        contact_points_E={arm: np.array(points_E[arm]).reshape(-1, 3) for arm in ARMS},
        forces_W={arm: np.array(forces[arm]).reshape(-1, 3) for arm in ARMS},
        actions=extras,
        meta=meta,
    )


def load_truth(path: str | Path) -> Truth:
    """Read and validate a truth file (see the module docstring); errors as for :func:`load_episode`."""
    data, source = _read_json(path, "truth")
    return truth_from_dict(data, source=source)
