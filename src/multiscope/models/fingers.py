"""Panda hand geometry in the end-effector frame E, as boxes and points.

E sits at the centre between the finger pads (``panda_grasptarget``, 103.4 mm
from the hand flange), y along the closing direction, z out of the palm. The
Franka Hand's fingers are about 54 mm long from the palm (the palm's face is
about 45 mm behind E, the finger tips about 10 mm past it) and 21 mm wide; each
carries a pad about 18 mm wide (x) and 20 mm tall (z), centred on E in x and z.
With an opening ``width`` the pads' faces are the planes ``y = +-width / 2`` and
the fingers extend outwards from there.

For the grasp-validity check (:func:`multiscope.estimator.validity.grasp_valid`),
for an object pose ``E_T_O``:

* :func:`finger_points_E` must all lie **outside** the object (SDF >= 0, up to a
  tolerance): points filling the two finger bodies, starting ``margin`` outside
  the pad faces, and the palm's face between the fingers. A part of the object
  wider than the opening, or one reaching back into the palm, hits them.
* :func:`pad_points_E` must lie mostly **inside** the object's slab: a grid on the
  pads' footprint projected onto the mid-plane ``y = 0``. If too few are inside,
  the object is not between the pads at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.transforms import pose2d_to_matrix, invert, transform_points


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in E: ``lo`` and ``hi`` corners ``(3,)`` (m)."""

    name: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


PAD_WIDTH = 0.018  # m, along x
PAD_HEIGHT = 0.020  # m, along z, centred on E
FINGER_WIDTH = 0.021  # m, along x
FINGER_THICKNESS = 0.012  # m, along y, outward from the pad face
FINGER_TIP_Z = 0.010  # m, finger tips past E's origin
PALM_Z = -0.045  # m, the palm's face (the hand body behind it)
PALM_DEPTH = 0.063  # m, the hand's extent along x
PALM_THICKNESS = 0.010  # m of palm volume sampled behind its face
MIN_PAD_COVERAGE = 0.25  # fraction of the pad area the object must cover to be held at all


def finger_boxes_E(width: float) -> list[Box]:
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


def pad_boxes_E(width: float) -> list[Box]:
    """The pad faces as (flat) boxes in E for an opening ``width`` (m)."""
    half = 0.5 * width
    return [
        Box("pad+y", (-0.5 * PAD_WIDTH, half, -0.5 * PAD_HEIGHT), (0.5 * PAD_WIDTH, half, 0.5 * PAD_HEIGHT)),
        Box("pad-y", (-0.5 * PAD_WIDTH, -half, -0.5 * PAD_HEIGHT), (0.5 * PAD_WIDTH, -half, 0.5 * PAD_HEIGHT)),
    ]


def _grid(lo, hi, spacing: float) -> np.ndarray:
    axes = [np.linspace(a, b, max(2, int(np.ceil((b - a) / spacing)) + 1)) if b > a else np.array([a]) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def finger_points_E(width: float, spacing: float = 0.003, margin: float = 0.001) -> np.ndarray:
    """Points of the finger bodies and palm that must lie outside the object.

    Args:
        width: gripper opening (m): the pad faces are at ``y = +-width / 2``.
        spacing: grid spacing (m) inside the boxes.
        margin: the finger points start this far (m) outside the pad faces, so an
            object exactly ``width`` thick, touching the pads, is outside them.

    Returns:
        ``(F, 3)`` points in E (m): each finger body filled on a grid from
        ``|y| = width/2 + margin`` outward, and the palm's face ``z = PALM_Z``
        (plus a layer behind it) over the hand's footprint between the fingers.
    """
    half = 0.5 * width
    fx = 0.5 * FINGER_WIDTH
    y0, y1 = half + margin, half + FINGER_THICKNESS
    finger = _grid((-fx, y0, PALM_Z), (fx, y1, FINGER_TIP_Z), spacing)
    px = 0.5 * PALM_DEPTH
    palm = _grid((-px, -y1, PALM_Z - spacing), (px, y1, PALM_Z), spacing)
    mirrored = finger * np.array([1.0, -1.0, 1.0])
    return np.concatenate([finger, mirrored, palm])


def pad_points_E(spacing: float = 0.002) -> np.ndarray:
    """The pads' footprint on the mid-plane ``y = 0``: ``(G, 3)`` points in E (m).

    A grid over ``|x| <= PAD_WIDTH/2``, ``|z| <= PAD_HEIGHT/2``. For a valid grasp
    enough of them lie inside the object (the object fills the space between the
    pads there). Independent of the opening.
    """
    return _grid((-0.5 * PAD_WIDTH, 0.0, -0.5 * PAD_HEIGHT), (0.5 * PAD_WIDTH, 0.0, 0.5 * PAD_HEIGHT), spacing)


def pad_coverage(sdf, poses: np.ndarray, spacing: float = 0.002) -> np.ndarray:
    """Fraction of :func:`pad_points_E` inside the object for in-hand poses.

    Args:
        sdf: the object's :class:`~multiscope.models.object_model.SignedDistance` in O.
        poses: ``(n, 3)`` in-hand poses ``[x, z, theta]`` of O in E (m, rad).

    Returns:
        ``(n,)`` fractions in [0, 1].
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    O_T_E = invert(pose2d_to_matrix(poses))
    pads = pad_points_E(spacing)
    pads_O = transform_points(O_T_E, np.broadcast_to(pads, (len(poses),) + pads.shape))
    distance, _ = sdf(pads_O.reshape(-1, 3))
    return (distance.reshape(len(poses), -1) < 0).mean(axis=1)


def finger_penetration(sdf, poses: np.ndarray, width: float, spacing: float = 0.003) -> np.ndarray:
    """Deepest penetration (m, >= 0) of any finger or palm point into the object, per pose ``(n, 3)``."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    O_T_E = invert(pose2d_to_matrix(poses))
    pts = finger_points_E(width, spacing)
    pts_O = transform_points(O_T_E, np.broadcast_to(pts, (len(poses),) + pts.shape))
    distance, _ = sdf(pts_O.reshape(-1, 3))
    return np.maximum(-distance.reshape(len(poses), -1).min(axis=1), 0.0)
