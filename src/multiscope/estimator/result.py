"""The estimate result: what ``multiscope estimate`` writes, as a typed, versioned record, and its one reader.

JSON layout (``"format": "multiscope.estimate"``, version :data:`RESULT_VERSION`)::

    {"format", "version",
     "steps": [{"action": i (0-based),
                "tool": OBJECT, "probe": OBJECT,
                "score": s | null (null: no valid grasp), "memory_dropout": bool, "runtime_s": s}],
     "final": {"tool": OBJECT, "probe": OBJECT} (the last step's, without contact_E),
     "fit": {...} (multiscope.estimator.api.fit_report), "warnings": [...], "config": {...},
     "tolerance": {"translation_m", "rotation_rad"}, "more_pokes_needed": bool   (with --tolerance),
     "skipped": [{"action", "reason"}], "episode": path}

    OBJECT = {"estimate": [x, z, theta] (m, m, rad: the object frame O in E, multiscope.transforms),
              "covariance": 3 x 3 (same order and units), "region_90": {...} (credible.region_90),
              "spread": [3], "contact_E": [3] (m, in E; steps only),
              "E_T_O": {"xyz": [m, m, m], "quaternion": [x, y, z, w]},
              "ee_T_O": {"parent": ee link (e.g. panda_hand), "child": "tool_object" | "probe_object",
                         "xyz": [m, m, m], "quaternion": [x, y, z, w]}}

``E_T_O`` is ``estimate`` lifted to 3-D (:func:`multiscope.transforms.pose2d_to_matrix`);
``ee_T_O = ee_T_E @ E_T_O`` is the same pose in the robot description's ee link (E is the
finger-pad centre, ``ee_T_E`` from the robot file: 0.1034 m along panda_hand's z for the
Panda), which is what a robot's TF tree holds: publish it as the transform from ``parent``
to ``child``. Quaternions are scalar-last, unit, with ``w >= 0``.

Versions: 1 (poses only), 2 (covariance, region_90, more_pokes_needed), 3 (E_T_O and ee_T_O).
:func:`load_result` reads all three; :meth:`EstimateResult.to_dict` writes a result back
exactly as it was read (an old version stays that version).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multiscope.arms import ARMS
from multiscope.errors import ResultError
from multiscope.records import (ABSENT, Record, array, boolean, covariance, field_of, finite_number, in_hand_pose,
                                integer, join, list_of, obj, record_of, text)

RESULT_FORMAT = "multiscope.estimate"
RESULT_VERSION = 3  # 2: covariance, region_90 and more_pokes_needed; 3: E_T_O and ee_T_O (xyz + quaternion)

#: How far (max abs entry of the 4 x 4) a stored E_T_O may be from its estimate's before the reader refuses it.
FRAME_TOLERANCE = 1e-9

E = ResultError


def object_frame_name(arm: str) -> str:
    """The TF child frame of the object ``arm`` holds: ``tool_object``, ``probe_object``."""
    return f"{arm}_object"


def matrix_to_xyz_quaternion(T: np.ndarray) -> tuple[list[float], list[float]]:
    """A ``(4, 4)`` rigid transform as ``xyz`` (its translation) and the unit quaternion ``[x, y, z, w]``
    of its rotation (``w >= 0``), both as lists of floats."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(T, dtype=float)[:3, :3]).as_quat()
    if q[3] < 0 or (q[3] == 0 and next(v for v in q if v != 0) < 0):
        q = -q
    return np.asarray(T, dtype=float)[:3, 3].tolist(), q.tolist()


def xyz_quaternion_to_matrix(xyz, quaternion) -> np.ndarray:
    """The ``(4, 4)`` transform of ``xyz`` (m) and quaternion ``[x, y, z, w]``."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quaternion, dtype=float)).as_matrix()
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


def _quaternion(value, where):
    array(E, (4,))(value, where)
    norm = float(np.linalg.norm(value))
    if abs(norm - 1.0) > 1e-9:
        raise ResultError(f"{where}: expected a unit quaternion [x, y, z, w], got one of norm {norm:.6g}")
    return value


@dataclass
class Transform(Record):
    """A pose as ``xyz`` (m) and a quaternion ``[x, y, z, w]``."""

    error = ResultError
    xyz: list = field_of(array(E, (3,)))
    quaternion: list = field_of(_quaternion)

    def matrix(self) -> np.ndarray:
        """``(4, 4)``."""
        return xyz_quaternion_to_matrix(self.xyz, self.quaternion)


@dataclass
class FrameTransform(Record):
    """A transform between two named frames, as a TF message holds it: ``child`` in ``parent``."""

    error = ResultError
    parent: str = field_of(text(E))
    child: str = field_of(text(E))
    xyz: list = field_of(array(E, (3,)))
    quaternion: list = field_of(_quaternion)

    def matrix(self) -> np.ndarray:
        """``parent_T_child`` ``(4, 4)``."""
        return xyz_quaternion_to_matrix(self.xyz, self.quaternion)


@dataclass
class ObjectEstimate(Record):
    """One object's estimate after a step (or the final one); see the module docstring."""

    error = ResultError
    estimate: list = field_of(in_hand_pose(E))
    covariance: list | None = field_of(covariance(E), required=False)
    region_90: dict = field_of(obj(E), required=False)
    spread: list = field_of(array(E, (3,)), required=False)
    contact_E: list = field_of(array(E, (3,)), required=False)
    E_T_O: Transform = field_of(record_of(Transform), required=False)
    ee_T_O: FrameTransform = field_of(record_of(FrameTransform), required=False)

    @property
    def pose(self) -> np.ndarray:
        """``[x, z, theta]`` ``(3,)`` (m, m, rad)."""
        return np.asarray(self.estimate, dtype=float)

    @property
    def covariance_matrix(self) -> np.ndarray | None:
        """``(3, 3)``, or None in a result written before covariances (version 1)."""
        return None if self.covariance in (None, ABSENT) else np.asarray(self.covariance, dtype=float)

    def check_relations(self, where: str) -> None:
        from multiscope.transforms import pose2d_to_matrix

        if self.E_T_O is not ABSENT:
            gap = float(np.abs(self.E_T_O.matrix() - pose2d_to_matrix(self.pose)).max())
            if gap > FRAME_TOLERANCE:
                raise ResultError(f"{join(where, 'E_T_O')}: {gap:.3g} away from the estimate {self.estimate} "
                                  "(it is the same pose, as xyz and quaternion)")

    @classmethod
    def from_pose(cls, pose, covariance_value=None, region=None, spread=None, contact_E=None, *, arm: str,
                  robot=None, version: int = RESULT_VERSION) -> "ObjectEstimate":
        """One object's entry from arrays (``robot``: the :class:`~multiscope.robot.config.RobotConfig`
        naming the ee link and giving ``ee_T_E``; needed from version 3)."""
        from multiscope.transforms import pose2d_to_matrix

        pose = np.asarray(pose, dtype=float)
        entry = cls(estimate=pose.tolist(),
                    covariance=ABSENT if covariance_value is None else np.asarray(covariance_value).tolist(),
                    region_90=ABSENT if region is None else region,
                    spread=ABSENT if spread is None else np.asarray(spread).tolist(),
                    contact_E=ABSENT if contact_E is None else np.asarray(contact_E).tolist())
        if version >= 3:
            E_T_O = pose2d_to_matrix(pose)
            entry.E_T_O = Transform(*matrix_to_xyz_quaternion(E_T_O))
            arm_config = robot.arm(arm)
            xyz, quat = matrix_to_xyz_quaternion(arm_config.ee_T_E @ E_T_O)
            entry.ee_T_O = FrameTransform(arm_config.ee_link, object_frame_name(arm), xyz, quat)
        return entry


@dataclass
class Step(Record):
    """The estimate after one action."""

    error = ResultError
    action: int = field_of(integer(E, at_least=0))
    tool: ObjectEstimate = field_of(record_of(ObjectEstimate))
    probe: ObjectEstimate = field_of(record_of(ObjectEstimate))
    score: float | None = field_of(finite_number(E, nullable=True), required=False)
    memory_dropout: bool = field_of(boolean(E), required=False)
    runtime_s: float = field_of(finite_number(E, at_least=0), required=False)

    def arm(self, name: str) -> ObjectEstimate:
        return getattr(self, name)

    @classmethod
    def from_dict(cls, data, where: str):
        action = data.get("action") if isinstance(data, dict) else None
        if isinstance(action, bool) or not isinstance(action, int) or action < 0:  # the old reader's message
            raise ResultError(f"{where}.action: expected an action index >= 0, got {action!r}")
        return super().from_dict(data, where)


@dataclass
class Final(Record):
    error = ResultError
    tool: ObjectEstimate = field_of(record_of(ObjectEstimate))
    probe: ObjectEstimate = field_of(record_of(ObjectEstimate))

    def arm(self, name: str) -> ObjectEstimate:
        return getattr(self, name)


@dataclass
class Skipped(Record):
    error = ResultError
    action: int = field_of(integer(E, at_least=0))
    reason: str = field_of(text(E))


@dataclass
class EstimateResult(Record):
    """``multiscope estimate``'s result (module docstring); read it with :func:`load_result`."""

    error = ResultError
    format: str = field_of(text(E))
    version: int = field_of(integer(E, at_least=1))
    steps: list = field_of(list_of(record_of(Step), E))
    final: Final | None = field_of(record_of(Final, nullable=True), required=False)
    fit: dict = field_of(obj(E), required=False)
    warnings: list = field_of(list_of(text(E), E), required=False)
    config: dict = field_of(obj(E), required=False)
    tolerance: dict = field_of(obj(E), required=False)
    more_pokes_needed: bool = field_of(boolean(E), required=False)
    skipped: list = field_of(list_of(record_of(Skipped), E), required=False)
    episode: str = field_of(text(E), required=False)

    @classmethod
    def from_dict(cls, data, where: str) -> "EstimateResult":
        """Check ``data`` (a parsed result; ``where`` names its file) and build the result.

        Raises:
            ResultError: not a result, a version this multiscope does not read, no steps, a bad field,
            or steps that are not one estimate per action in order (an action repeated, or going back).
        """
        if not isinstance(data, dict) or data.get("format") != RESULT_FORMAT or not isinstance(data.get("steps"), list):
            raise ResultError(f"{where}: format: expected a multiscope.estimate result (from `multiscope estimate`)")
        version = data.get("version")
        if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= RESULT_VERSION:
            newer = isinstance(version, int) and not isinstance(version, bool) and version > RESULT_VERSION
            raise ResultError(f"{where}: version: {version!r}; this multiscope reads results of version 1 to "
                              f"{RESULT_VERSION}" + ("; upgrade multiscope" if newer else ""))
        if not data["steps"]:
            raise ResultError(f"{where}: steps: empty (the result holds no estimate)")
        return super().from_dict(data, where)

    def check_relations(self, where: str) -> None:
        actions = [step.action for step in self.steps]
        for i in range(1, len(actions)):
            if actions[i] <= actions[i - 1]:
                what = "repeats" if actions[i] == actions[i - 1] else "comes after"
                raise ResultError(f"{where}: steps[{i}].action: {actions[i]} {what} steps[{i - 1}]'s action "
                                  f"{actions[i - 1]}; a result holds one estimate per action, in order")
        if self.version >= 3:
            entries = [(f"steps[{i}].{arm}", step.arm(arm)) for i, step in enumerate(self.steps) for arm in ARMS]
            entries += [(f"final.{arm}", self.final.arm(arm)) for arm in ARMS] if self.final else []
            for field, entry in entries:
                for key in ("E_T_O", "ee_T_O"):
                    if getattr(entry, key) is ABSENT:
                        raise ResultError(f"{join(where, field)}.{key}: missing (a version {self.version} result "
                                          "gives each pose as xyz and quaternion too)")
        if self.final:
            for arm in ARMS:
                if self.final.arm(arm).estimate != self.steps[-1].arm(arm).estimate:
                    raise ResultError(f"{where}: final.{arm}.estimate: {self.final.arm(arm).estimate} is not the last "
                                      f"step's {self.steps[-1].arm(arm).estimate}")

    @property
    def last(self) -> Step:
        return self.steps[-1]

    def actions(self) -> list[int]:
        """The 0-based action after which each step's estimate was made."""
        return [step.action for step in self.steps]

    @classmethod
    def from_estimates(cls, estimates: list, config, actions: list[int] | None = None, tolerance=None, *,
                       robot, skipped=None, episode: str | None = None) -> "EstimateResult":
        """The result of a run: ``estimates`` (:class:`~multiscope.estimator.filter_state.ActionEstimate`, one per
        action used), the :class:`~multiscope.estimator.config.EstimatorConfig`, ``actions`` (the action
        of each estimate that does not say; default its index), a ``tolerance``
        (:class:`~multiscope.estimator.credible.Tolerance`: the result says whether more pokes are needed),
        the ``robot`` (:class:`~multiscope.robot.config.RobotConfig`: names the frames), ``skipped``
        (``(action, reason)`` pairs) and the ``episode`` file."""
        from multiscope.estimator.api import fit_report
        from multiscope.estimator.credible import belief_covariance, more_pokes_needed, region_90

        steps = []
        for i, est in enumerate(estimates):
            action = int(est.action) if est.action >= 0 else (int(actions[i]) if actions is not None else i)
            arms = {}
            for arm in ARMS:
                cov = belief_covariance(est, arm)
                arms[arm] = ObjectEstimate.from_pose(est.poses[arm], cov, region_90(cov), est.spread[arm],
                                                     est.contact_E[arm], arm=arm, robot=robot)
            steps.append(Step(action, arms["tool"], arms["probe"], est.score if np.isfinite(est.score) else None,
                              est.dropped, est.runtime_s))
        fit = fit_report(estimates)
        final = None
        if steps:
            final = Final(**{arm: ObjectEstimate(**{**vars(steps[-1].arm(arm)), "contact_E": ABSENT}) for arm in ARMS})
        result = cls(format=RESULT_FORMAT, version=RESULT_VERSION, steps=steps, final=final, fit=fit,
                     warnings=[fit["warning"]] if "warning" in fit else [], config=config.to_dict())
        if tolerance is not None and final is not None:
            result.tolerance = {"translation_m": tolerance.translation, "rotation_rad": tolerance.rotation}
            result.more_pokes_needed = more_pokes_needed(
                {arm: np.asarray(steps[-1].arm(arm).covariance) for arm in ARMS}, tolerance,
                fit.get("chi2_test", {}).get("consistent", True))
        if skipped is not None:
            result.skipped = [Skipped(int(a), why) for a, why in skipped]
        if episode is not None:
            result.episode = str(episode)
        return result


def load_result(path) -> EstimateResult:
    """The estimate result at ``path`` (from ``multiscope estimate``), every field checked.

    Raises:
        ResultError: not found, not JSON (a truncated file), not a result, a version this multiscope does not
        read, no steps, a bad field (a pose that is not three finite numbers of an in-hand pose, a covariance that
        is not positive definite, a quaternion that is not the estimate's), or steps that are not one estimate per
        action in order.
    """
    from multiscope import files

    if not Path(path).exists():
        raise ResultError(f"{path}: no such result file")
    return EstimateResult.from_dict(files.read_json(path, "estimate result", ResultError), str(path))
