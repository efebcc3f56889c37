"""The Panda hand in the end-effector frame E, and the one grasp rule.

E sits at the centre between the finger pads (``panda_grasptarget``, 103.4 mm
from the hand flange), y along the closing direction, z out of the palm. The
Franka Hand's fingers are about 54 mm long from the palm (the palm's face is
about 45 mm behind E, the finger tips about 10 mm past it) and 21 mm wide; each
carries a pad about 18 mm wide (x) and 20 mm tall (z), centred on E in x and z.
With an opening ``width`` the pads' faces are the planes ``y = +-width / 2`` and
the fingers extend outwards from there.

**The grasp rule** (:class:`GraspRule`), used by the simulator when it draws or
places a true in-hand pose and by the estimator for every particle, so that the
two can never disagree: a pose ``[x, z, theta]`` of an object in E is a grasp when

* no point of the finger bodies' inner faces or of the palm's face (a 3 mm grid,
  :func:`contact_points_E`) lies more than ``tolerance`` (0.5 mm) inside the
  object: the fingers cannot pass through it, and it cannot reach into the palm;
* at least ``MIN_PAD_COVERAGE`` of the pads' footprint on the mid-plane ``y = 0``
  (a 2 mm grid, :func:`pad_points_E`) lies inside the object: it is between the
  pads at all.

Both tests read the object's signed distance (its cached grid SDF), so the same
model gives the same answer everywhere.

:func:`hand_boxes_E` gives the fingers and the palm as boxes, for collision
checks (the simulator's guarded moves, the planner's clearance checks).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from multiscope.transforms import pose2d_to_matrix

PAD_WIDTH = 0.018  # m, along x
PAD_HEIGHT = 0.020  # m, along z, centred on E
FINGER_WIDTH = 0.021  # m, along x
FINGER_THICKNESS = 0.012  # m, along y, outward from the pad face
FINGER_TIP_Z = 0.010  # m, finger tips past E's origin
PALM_Z = -0.045  # m, the palm's face (the hand body behind it)
PALM_DEPTH = 0.063  # m, the hand's extent along x
PALM_THICKNESS = 0.010  # m of palm volume behind its face, for collision boxes
PANDA_MAX_OPENING = 0.08  # m, the Franka Hand's largest opening
MIN_PAD_COVERAGE = 0.25  # fraction of the pad area the object must cover to be held at all
FINGER_GRID = 0.003  # m, spacing of the finger and palm points of the grasp rule
PAD_GRID = 0.002  # m, spacing of the pad points of the grasp rule
FINGER_TOLERANCE = 0.0005  # m a finger or palm point may sit inside the object


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in E: ``lo`` and ``hi`` corners ``(3,)`` (m)."""

    name: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def half_extents(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.hi) - np.asarray(self.lo))

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.hi) + np.asarray(self.lo))


def hand_boxes_E(width: float) -> list[Box]:
    """The two finger bodies and the palm as boxes in E for an opening ``width`` (m)."""
    half = 0.5 * width
    fx = 0.5 * FINGER_WIDTH
    px = 0.5 * PALM_DEPTH
    outer = half + FINGER_THICKNESS
    return [
        Box("finger+y", (-fx, half, PALM_Z), (fx, outer, FINGER_TIP_Z)),
        Box("finger-y", (-fx, -outer, PALM_Z), (fx, -half, FINGER_TIP_Z)),
        Box("palm", (-px, -outer, PALM_Z - PALM_THICKNESS), (px, outer, PALM_Z)),
    ]


def _grid(lo, hi, spacing: float) -> np.ndarray:
    axes = [np.linspace(a, b, max(2, int(np.ceil((b - a) / spacing)) + 1)) if b > a else np.array([a])
            for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def contact_points_E(width: float, spacing: float = FINGER_GRID, margin: float = 0.001) -> np.ndarray:
    """The hand's surfaces an object between the pads could touch: ``(F, 3)`` points in E (m).

    The two finger bodies' inner faces, ``margin`` outside the pad planes
    ``y = +-width / 2`` (so an object exactly ``width`` thick, touching the pads,
    is clear of them), from the palm to the finger tips; and the palm's face
    ``z = PALM_Z`` over the hand's depth between the fingers.
    """
    half = 0.5 * width
    fx, px = 0.5 * FINGER_WIDTH, 0.5 * PALM_DEPTH
    y0 = half + margin
    inner = _grid((-fx, y0, PALM_Z), (fx, y0, FINGER_TIP_Z), spacing)
    palm = _grid((-px, -y0, PALM_Z), (px, y0, PALM_Z), spacing)
    return np.concatenate([inner, inner * np.array([1.0, -1.0, 1.0]), palm])


def pad_points_E(spacing: float = PAD_GRID) -> np.ndarray:
    """The pads' footprint on the mid-plane ``y = 0``: ``(G, 3)`` points in E (m), independent of the opening."""
    return _grid((-0.5 * PAD_WIDTH, 0.0, -0.5 * PAD_HEIGHT), (0.5 * PAD_WIDTH, 0.0, 0.5 * PAD_HEIGHT), spacing)


@dataclass(frozen=True)
class GraspVerdict:
    """The grasp rule's answer for ``n`` poses.

    Attributes:
        valid: ``(n,)`` bool.
        pad_coverage: ``(n,)`` fraction of the pad points inside the object.
        finger_depth: ``(n,)`` deepest finger or palm point inside the object (m, >= 0).
    """

    valid: np.ndarray
    pad_coverage: np.ndarray
    finger_depth: np.ndarray

    def reason(self, i: int = 0) -> str | None:
        """Why pose ``i`` is not a grasp, in words (None if it is)."""
        if self.valid[i]:
            return None
        if self.pad_coverage[i] < MIN_PAD_COVERAGE:
            return (f"the object covers {self.pad_coverage[i]:.0%} of the finger pad (needs {MIN_PAD_COVERAGE:.0%}): "
                    "it would not be between the fingers")
        return (f"a finger or the palm would be {self.finger_depth[i] * 1000:.1f} mm inside the object "
                "(too thick for the opening there, or reaching into the palm)")


class GraspRule:
    """Which in-hand poses of one object, held at opening ``width`` (m), are grasps (see the module docstring).

    Args:
        sdf: the object's signed distance in O (negative inside).
        width: the gripper opening (m).
        tolerance: m a finger or palm point may sit inside the object.
        min_pad_coverage: the fraction of the pads' footprint the object must cover.
        finger_grid, pad_grid: m, spacings of the finger/palm and the pad points.
    """

    def __init__(self, sdf, width: float, *, tolerance: float = FINGER_TOLERANCE,
                 min_pad_coverage: float = MIN_PAD_COVERAGE, finger_grid: float = FINGER_GRID,
                 pad_grid: float = PAD_GRID):
        self.sdf = sdf
        self.width = float(width)
        self.tolerance = float(tolerance)
        self.min_pad_coverage = float(min_pad_coverage)
        self.finger_grid = float(finger_grid)
        self.pad_grid = float(pad_grid)
        # pose bytes -> (valid, pad coverage, finger depth): the filter asks again about the poses it kept
        # (a sixth of a trial's questions; see verdict).
        self._answers: dict[bytes, tuple[bool, float, float]] = {}

    @cached_property
    def finger_points_E(self) -> np.ndarray:
        return contact_points_E(self.width, self.finger_grid)

    @cached_property
    def pad_points_E(self) -> np.ndarray:
        return pad_points_E(self.pad_grid)

    def _placed(self, poses: np.ndarray, points_E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand points ``points_E`` in each object's frame at ``poses`` ``(n, 3)``: their least signed distance,
        or 0 where none is inside, ``(n,)``, and how many lie inside the object ``(n,)``."""
        from multiscope.models.sdf import placed_inside_summary  # here: multiscope.models imports this module

        E_T_O = pose2d_to_matrix(poses)
        R, t = E_T_O[:, :3, :3], E_T_O[:, :3, 3]
        R_T = np.swapaxes(R, 1, 2)  # p_O = R^T (p_E - t)
        return placed_inside_summary(self.sdf, R_T, -np.einsum("kij,kj->ki", R_T, t), points_E)

    #: Poses whose answers are kept; past it the store starts again (a search's thousands of one-off candidates).
    REMEMBERED = 20000

    def verdict(self, poses: np.ndarray) -> GraspVerdict:
        """Apply the rule to ``poses`` ``(n, 3)`` (or ``(3,)``) ``[x, z, theta]`` (m, rad).

        The answer for a pose is a function of its exact value, and the filter asks about the same
        poses again (the pairs it carries, each SCOPE step's population once noised and once weighed):
        answers are remembered per pose (its bytes) and only new poses are placed.
        """
        poses = np.ascontiguousarray(np.atleast_2d(np.asarray(poses, dtype=float)))
        answers = self._answers
        keys = [row.tobytes() for row in poses]
        known = [answers.get(key) for key in keys]
        new = [i for i, answer in enumerate(known) if answer is None]
        valid, coverage, depth = np.empty(len(poses), dtype=bool), np.empty(len(poses)), np.empty(len(poses))
        if len(new) < len(poses):
            old = [i for i, answer in enumerate(known) if answer is not None]
            valid[old], coverage[old], depth[old] = np.array([known[i] for i in old]).T
        if new:
            placed = poses[new]
            depth[new] = d = np.maximum(-self._placed(placed, self.finger_points_E)[0], 0.0)
            coverage[new] = f = self._placed(placed, self.pad_points_E)[1] / len(self.pad_points_E)
            valid[new] = ok = (d <= self.tolerance) & (f >= self.min_pad_coverage)
            if len(answers) + len(new) > self.REMEMBERED:
                answers.clear()
            answers.update(zip((keys[i] for i in new), zip(ok.tolist(), f.tolist(), d.tolist())))
        return GraspVerdict(valid, coverage, depth)

    def valid(self, poses: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: which ``poses`` ``(n, 3)`` are grasps."""
        return self.verdict(poses).valid

    def problem(self, pose: np.ndarray) -> str | None:
        """Why one ``pose`` ``(3,)`` is not a grasp (None if it is)."""
        return self.verdict(np.asarray(pose, dtype=float)[None]).reason(0)


def grasp_rule(model) -> GraspRule:
    """The grasp rule for an :class:`~multiscope.models.object_model.ObjectModel` at its own ``grasp_width``."""
    return GraspRule(model.sdf, model.grasp_width)
