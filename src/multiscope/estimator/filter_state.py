"""The filter's records: what MultiSCOPE keeps between actions and what each stage hands the next.

- :class:`ObjectSetup`: one arm's object (geometry, prior box, grasp rule);
- :class:`FilterState`: the belief carried from one action to the next (the carried
  pairs, the memory of finished actions as :class:`MemoryEntry`, the random stream's state);
- :class:`ActionEstimate`: the estimate after one action (with its stage timings);
- :class:`Proposal`, :class:`Consistency`, :class:`Carried`: the SCOPE loop's stages' outputs.

Poses are ``[x, z, theta]`` of O in that arm's E (m, m, rad), keyed by arm ("tool", "probe").
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from multiscope.errors import EpisodeError
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.observations import ActionObservation
from multiscope.prior import PoseBox
from multiscope.robot.hand import GraspRule

if TYPE_CHECKING:
    from multiscope.estimator.pair_model import LossScales


def timed(stage_s: dict[str, float], name: str, t0: float) -> float:
    """Add the seconds since ``t0`` (``time.perf_counter``) to ``stage_s[name]``; returns now."""
    t1 = time.perf_counter()
    stage_s[name] = stage_s.get(name, 0.0) + (t1 - t0)
    return t1


@dataclass
class ObjectSetup:
    """One arm's object as the estimator needs it."""

    geometry: ObjectGeometry
    prior: PoseBox
    grasp: GraspRule  # the same rule the simulator draws its true poses with

    def valid(self, poses: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: which of ``poses`` ``(n, 3)`` (``[x, z, theta]`` of O in E) are valid grasps."""
        return self.grasp.valid(poses)

    def sample_prior(self, n: int, rng: np.random.Generator, arm: str = "object") -> np.ndarray:
        """``(n, 3)`` grasp-valid poses drawn uniformly from the prior box, from ``rng``.

        Draws in batches of ``max(2 n, 16)``, up to 50; if fewer than ``n`` were valid, repeats
        some at random. Raises :class:`EpisodeError` (naming ``arm``) when none of the prior is a
        valid grasp.
        """
        out = np.empty((0, 3))
        for _ in range(50):
            cand = self.prior.sample(rng, max(2 * n, 16))
            out = np.concatenate([out, cand[self.valid(cand)]])
            if len(out) >= n:
                return out[:n]
        if len(out) == 0:
            raise EpisodeError(f"{arm}: no pose in the prior is a valid grasp of {self.geometry.name}")
        return out[rng.integers(0, len(out), n)]


@dataclass
class ActionEstimate:
    """The estimate after one action.

    Attributes:
        poses: arm -> ``(3,)`` estimate ``[x, z, theta]``.
        spread: arm -> ``(3,)`` weighted standard deviation of the final pairs.
        particles: arm -> ``(P, 3)`` the final pairs' poses, with ``weights`` ``(P,)``.
        contact_E: arm -> ``(3,)`` estimated contact point of this action in E.
        dropped: whether this action dropped the previous one from memory.
        runtime_s: seconds spent on this action.
        stage_s: stage -> seconds spent in it during this action (cpfgrasp, pair_losses,
            resample_noise, joint_search, refine).
        covariance: arm -> ``(3, 3)`` the belief's covariance from the joint refinement (None without one).
        fit: the chi-square test of the refined fit (:class:`~multiscope.estimator.consistency.FitTest`).
    """

    poses: dict[str, np.ndarray]
    spread: dict[str, np.ndarray]
    particles: dict[str, np.ndarray]
    weights: np.ndarray
    contact_E: dict[str, np.ndarray]
    score: float
    dropped: bool
    runtime_s: float
    stage_s: dict[str, float] = field(default_factory=dict)
    action: int = -1  # the episode action it follows
    covariance: dict[str, np.ndarray] | None = None  # arm -> (3, 3), from the joint refinement
    refined: bool = False
    fit: object | None = None  # the refined fit's FitTest (estimator/consistency.py), when a refinement ran
    from_miss: bool = False  # the belief re-weighed on a poke that touched nothing (estimator/free_space.py)


@dataclass
class MemoryEntry:
    """What the filter keeps of one finished action.

    Attributes:
        action: its index among the actions used.
        active: False once memory dropout has removed its contact cloud.
        W_T_E: arm -> ``(4, 4)`` E's pose during the action.
        scales: the loss scales its noise implied.
        lines: arm -> ``(r0 (3,), d (3,))``, the measured line of action in that arm's E.
        cloud: arm -> ``(points_E (Q, 3), weights (Q,))``, the contact cloud (Eq. 8), filled
            by the next action's consistency check; None until then.
    """

    action: int
    active: bool
    W_T_E: dict[str, np.ndarray]
    scales: LossScales
    lines: dict[str, tuple[np.ndarray, np.ndarray]]
    observation: ActionObservation | None = None
    cloud: dict[str, tuple[np.ndarray, np.ndarray]] | None = None

    def copy(self) -> "MemoryEntry":
        return dataclasses.replace(self)


@dataclass
class FilterState:
    """The belief MultiSCOPE carries from one action to the next.

    Attributes:
        poses: arm -> ``(n_opp, 3)`` the carried object-pose particles (empty before the first action).
        memory: one :class:`MemoryEntry` per finished action.
        carried_contacts: arm -> ``(n_opp, 3)`` each carried pair's contact estimate in E.
        score_c_last: mean ``S_C`` of the carried pairs at the end of the last action.
        n_actions: actions taken so far.
        rng_state: the random stream's state (numpy ``bit_generator.state``).
        initial_poses: arm -> the first action's starting population (the prior draws).
        refined: arm -> ``(3,)`` the last joint refinement's poses (a start for the next).
        free_sweeps: the :class:`~multiscope.estimator.free_space.FreeSweep` of each miss so far.
    """

    poses: dict[str, np.ndarray]
    memory: list[MemoryEntry]
    carried_contacts: dict[str, np.ndarray] | None
    score_c_last: float | None
    n_actions: int
    rng_state: dict
    initial_poses: dict[str, np.ndarray] | None = None
    refined: dict[str, np.ndarray] | None = None
    free_sweeps: tuple = ()  # the misses so far (estimator/free_space.py FreeSweep), evidence for the posterior


@dataclass
class Proposal:
    """The first step's population (:meth:`MultiScope.propose`).

    Attributes:
        poses: arm -> ``(n, 3)`` the carried pairs' poses first, then fresh prior draws.
        clp_idx: arm -> the CLPs each pose starts from (sample indices).
        initial: arm -> the first action's starting population (the prior draws).
        n_carried: how many leading poses were carried in (the aligned pairs).
    """

    poses: dict[str, np.ndarray]
    clp_idx: dict[str, np.ndarray]
    initial: dict[str, np.ndarray] | None
    n_carried: int


@dataclass(frozen=True)
class Consistency:
    """The consistency check of the pairs carried into a new action (:func:`consistency_check`).

    Attributes:
        cloud: arm -> ``(points_E (Q, 3), weights (Q,))``, the previous action's contact cloud
            (Eq. 8): the carried contacts, weighted by their consistency with the new action.
        score_c0: mean finite ``S_C`` of the carried pairs under the new action (inf if none).
        dropout: whether memory dropout fires (``S_C0 > delta_c * max(S_C-1, 1)``).
    """

    cloud: dict[str, tuple[np.ndarray, np.ndarray]]
    score_c0: float
    dropout: bool


@dataclass(frozen=True)
class Carried:
    """What the last step hands to the next action (:func:`carry`).

    Attributes:
        poses: arm -> ``(n, 3)`` the best ``n`` pairs' poses, best first (repeated if fewer pairs).
        contacts: arm -> ``(n, 3)`` their contact estimates in E.
        score_c_last: mean finite ``S_C`` over them (None if none is finite).
    """

    poses: dict[str, np.ndarray]
    contacts: dict[str, np.ndarray]
    score_c_last: float | None

