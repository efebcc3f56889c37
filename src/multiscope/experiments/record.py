"""The trial record: what ``multiscope trial --json`` and a reproduction's ``trials/`` hold, as a typed,
versioned record, and its one reader (:meth:`TrialRecord.from_dict`, :func:`load_trial_record`).

JSON layout (``"format": "multiscope.trial"``, version :data:`TRIAL_VERSION`), keys in this order::

    {"format", "version", "tool", "probe", "seed", "noise", "aim", "choice", "until", "offsets", "losses",
     "actions": [poke names], "contact_rate", "skipped_targets", "truth": {arm: [x, z, theta]},
     "initial": {arm: [[x, z, theta], ...]} (the prior's particles; left out by a sweep that keeps none),
     "steps": [STEP, ...] (one per poke, in order), "final": {arm: {"estimate", "spread", "trans_err_cm",
     "rot_err_deg"}}, "bound", "search", "task_success", "task", "runtime_s", "timing_s", "config",
     "world" (only outside the ideal world)}

    STEP = {"action", "name", "contact", "slipped", "used", "memory_dropout", "runtime_s", "stage_s",
            "skipped" (why not used), "detail" (what the poke touched),
            "fit" (the refined fit's chi-square test: chi2, dof, p_value, consistent, inflation),
            "tool": ARM, "probe": ARM,
            "weights" (left out by a sweep that keeps no particles)}
    ARM  = {"estimate": [x, z, theta] | null (before any estimate), "spread", "covariance", "nees", "in_90",
            "trans_err_cm" (cm), "rot_err_deg" (signed deg), "particles" ((P, 3); left out likewise)}

Poses in m and rad in E (:mod:`multiscope.transforms`). The reader checks every field it knows
(shapes, finiteness, in-hand bounds) and the relations between them (one step per poke, in
order; the final estimate is the last step's). A key a file leaves out stays out when the record
is written again, so :meth:`TrialRecord.to_dict` gives back exactly the JSON it was read from.

A trial that raised is recorded as failed (``{"format", "failed": true, "error", ...}``,
:func:`multiscope.experiments.runner.failed_record`): that is no trial record, and
:func:`read_trial` returns it as the dict it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.arms import ARMS
from multiscope.errors import RecordError
from multiscope.records import (ABSENT, Record, array, boolean, covariance, field_of, finite_number, in_hand_pose,
                                integer, join, list_of, obj, record_of, text)

TRIAL_FORMAT = "multiscope.trial"
TRIAL_VERSION = 3  # 3: task_success filled (the bolt task) and the task's outcome under "task"

E = RecordError


def _arm_map(check):
    """``{"tool": ..., "probe": ...}``, each value read with ``check``."""

    def checked(value, where):
        if not isinstance(value, dict):
            raise RecordError(f"{where}: expected an object with tool and probe, got {type(value).__name__}")
        for arm in ARMS:
            if arm not in value:
                raise RecordError(f"{join(where, arm)}: missing")
            check(value[arm], join(where, arm))
        return value

    return checked


@dataclass(kw_only=True)
class TrialArm(Record):
    """One object's estimate and errors after a poke (``estimate`` None before any estimate)."""

    error = RecordError
    estimate: list | None = field_of(in_hand_pose(E, nullable=True), required=False)
    spread: list | None = field_of(array(E, (3,), nullable=True), required=False)
    covariance: list = field_of(covariance(E), required=False)
    nees: float = field_of(finite_number(E, at_least=0), required=False)
    in_90: bool = field_of(boolean(E), required=False)
    trans_err_cm: float | None = field_of(finite_number(E, nullable=True, at_least=0))
    rot_err_deg: float | None = field_of(finite_number(E, nullable=True))
    particles: list = field_of(array(E, (-1, 3)), required=False)


@dataclass(kw_only=True)
class TrialStep(Record):
    """What one poke did (the simulator's word: scoring only) and the estimate after it."""

    error = RecordError
    action: int = field_of(integer(E, at_least=0), required=False)
    name: str = field_of(text(E), required=False)
    contact: str = field_of(text(E), required=False)
    slipped: bool = field_of(boolean(E), required=False)
    used: bool = field_of(boolean(E), required=False)
    memory_dropout: bool = field_of(boolean(E), required=False)
    runtime_s: float = field_of(finite_number(E, at_least=0), required=False)
    stage_s: dict = field_of(obj(E), required=False)
    skipped: str = field_of(text(E), required=False)
    detail: str = field_of(text(E), required=False)
    fit: dict = field_of(obj(E), required=False)
    tool: TrialArm = field_of(record_of(TrialArm))
    probe: TrialArm = field_of(record_of(TrialArm))
    weights: list = field_of(array(E, (-1,)), required=False)

    def arm(self, name: str) -> TrialArm:
        return getattr(self, name)


def _final_arm(value, where):
    """The final estimate of one object: finite errors (the reports average them)."""
    if not isinstance(value, dict) or not all(
            isinstance(value.get(k), (int, float)) and not isinstance(value.get(k), bool)
            and np.isfinite(value.get(k)) for k in ("trans_err_cm", "rot_err_deg")):
        raise RecordError(f"{where}: expected finite trans_err_cm and rot_err_deg")
    return FinalArm.from_dict(value, where)


@dataclass(kw_only=True)
class FinalArm(Record):
    error = RecordError
    estimate: list = field_of(in_hand_pose(E), required=False)
    spread: list = field_of(array(E, (3,)), required=False)
    trans_err_cm: float = field_of(finite_number(E, at_least=0))
    rot_err_deg: float = field_of(finite_number(E))


@dataclass(kw_only=True)
class TrialFinal(Record):
    error = RecordError
    tool: FinalArm = field_of(_final_arm)
    probe: FinalArm = field_of(_final_arm)

    def arm(self, name: str) -> FinalArm:
        return getattr(self, name)


def _final(value, where):
    if not isinstance(value, dict):
        raise RecordError(f"{where}.tool: expected finite trans_err_cm and rot_err_deg")
    return TrialFinal.from_dict(value, where)


@dataclass(kw_only=True)
class TrialRecord(Record):
    """One finished trial (module docstring). Build it with the constructor, read it with :meth:`from_dict`."""

    error = RecordError
    format: str = field_of(text(E))
    version: int = field_of(integer(E))
    tool: str = field_of(text(E), required=False)
    probe: str = field_of(text(E), required=False)
    seed: int = field_of(integer(E), required=False)
    noise: float = field_of(finite_number(E, at_least=0), required=False)
    aim: str = field_of(text(E), required=False)
    choice: str = field_of(text(E), required=False)
    until: dict | None = field_of(obj(E, nullable=True), required=False)
    offsets: str = field_of(text(E), required=False)
    losses: str = field_of(text(E), required=False)
    actions: list = field_of(list_of(text(E), E), required=False)
    contact_rate: float = field_of(finite_number(E, at_least=0), required=False)
    skipped_targets: list = field_of(list_of(lambda v, w: v, E), required=False)
    truth: dict = field_of(_arm_map(in_hand_pose(E)), required=False)
    initial: dict | None = field_of(lambda v, w: None if v is None else _arm_map(array(E, (-1, 3)))(v, w),
                                    required=False)
    steps: list = field_of(list_of(record_of(TrialStep), E, nonempty=True))
    final: TrialFinal = field_of(_final)
    bound: dict | None = field_of(obj(E, nullable=True), required=False)
    search: dict | None = field_of(obj(E, nullable=True), required=False)
    task_success: bool | None = field_of(boolean(E, nullable=True), required=False)
    task: dict | None = field_of(obj(E, nullable=True), required=False)
    runtime_s: float = field_of(finite_number(E, at_least=0))
    timing_s: dict = field_of(obj(E), required=False)
    config: dict = field_of(obj(E), required=False)
    world: dict = field_of(obj(E), required=False)

    @classmethod
    def from_dict(cls, data, where: str = "trial record") -> "TrialRecord":
        """Check ``data`` (a parsed trial record; ``where`` names it, ``"FILE"``) and build the record.

        Raises:
            RecordError: another format (a failed trial's record included: see :func:`read_trial`), another
            version, a bad field, or fields that disagree (steps out of order, a final estimate that is not
            the last step's).
        """
        if not isinstance(data, dict):
            raise RecordError(f"{where}: expected a trial record (an object), got {type(data).__name__}")
        if data.get("format") != TRIAL_FORMAT:
            raise RecordError(f"{where}: format: expected {TRIAL_FORMAT!r}, got {str(data.get('format'))[:40]!r}")
        if data.get("failed"):
            raise RecordError(f"{where}: failed: the record of a trial that raised ({str(data.get('error'))[:60]})")
        if data.get("version") != TRIAL_VERSION:
            raise RecordError(f"{where}: version: {str(data.get('version'))[:20]}, expected {TRIAL_VERSION}")
        return super().from_dict(data, where)

    def check_relations(self, where: str) -> None:
        actions = [s.action for s in self.steps if s.action is not ABSENT]
        for i in range(1, len(actions)):
            if actions[i] <= actions[i - 1]:
                what = "repeats" if actions[i] == actions[i - 1] else "comes after"
                raise RecordError(f"{where}: steps[{i}].action: {actions[i]} {what} steps[{i - 1}]'s action "
                                  f"{actions[i - 1]}; a record holds one step per poke, in order")
        if self.actions is not ABSENT and all(s.name is not ABSENT for s in self.steps) \
                and self.actions != [s.name for s in self.steps]:
            raise RecordError(f"{where}: actions: {self.actions} are not the steps' names")
        for arm in ARMS:
            final, last = self.final.arm(arm), self.steps[-1].arm(arm)
            if final.estimate is not ABSENT and last.estimate is not ABSENT and final.estimate != last.estimate:
                raise RecordError(f"{where}: final.{arm}.estimate: {final.estimate} is not the last step's "
                                  f"{last.estimate}")


def read_trial(data, where: str = "trial record"):
    """A record from a trials folder: a :class:`TrialRecord`, or a failed trial's record as its dict
    (``failed`` true, its ``error`` a string).

    Raises:
        RecordError: neither (see :meth:`TrialRecord.from_dict`).
    """
    if isinstance(data, dict) and data.get("format") == TRIAL_FORMAT and data.get("failed"):
        if not isinstance(data.get("error"), str):
            raise RecordError(f"{where}: a failed record without its error")
        return data
    return TrialRecord.from_dict(data, where)


def load_trial_record(path):
    """:func:`read_trial` of the JSON file at ``path`` (errors name it)."""
    from multiscope import files

    return read_trial(files.read_json(path, "trial record", RecordError), str(path))


def load_trial_records(folder) -> list:
    """Every record in ``folder/*.json`` (a reproduction's ``trials/``), by file name, each through :func:`read_trial`."""
    from pathlib import Path

    return [load_trial_record(p) for p in sorted(Path(folder).glob("*.json"))]
