"""Grasp validity: an object pose is possible only if the object sits between the fingers.

Two tests per OPP, both batched:

- no finger or palm point lies inside the object (the fingers cannot pass through it);
- enough of the finger-pad area lies inside the object's slab (it is held at all).

The finger and pad points come from :mod:`multiscope.models.fingers`, in E.
"""

from __future__ import annotations

import numpy as np

from multiscope.models import fingers
from multiscope.models.object_model import SignedDistance
from multiscope.transforms import invert, transform_points


def grasp_valid(E_T_O: np.ndarray, sdf: SignedDistance, finger_points_E: np.ndarray,
                pad_points_E: np.ndarray, tolerance: float = 0.0005,
                min_pad_fraction: float = fingers.MIN_PAD_COVERAGE) -> np.ndarray:
    """Which poses ``E_T_O`` ``(n, 4, 4)`` are physically possible grasps -> ``(n,)`` bool.

    Args:
        finger_points_E: ``(F, 3)`` points of the finger bodies and palm, which must be outside.
        pad_points_E: ``(G, 3)`` points on the pad faces' mid-plane (y = 0), at least
            ``min_pad_fraction`` of which must be inside the object.
        tolerance: depth (m) a finger point may sit inside before the pose is rejected.
    """
    n = E_T_O.shape[0]
    O_T_E = invert(E_T_O)
    valid = np.ones(n, dtype=bool)
    if len(finger_points_E):
        finger_O = transform_points(O_T_E, np.broadcast_to(finger_points_E, (n,) + finger_points_E.shape))
        dist, _ = sdf(finger_O.reshape(-1, 3))
        valid &= ~(dist.reshape(n, -1) < -tolerance).any(axis=1)
    if len(pad_points_E):
        pad_O = transform_points(O_T_E, np.broadcast_to(pad_points_E, (n,) + pad_points_E.shape))
        dist, _ = sdf(pad_O.reshape(-1, 3))
        valid &= (dist.reshape(n, -1) < 0).mean(axis=1) >= min_pad_fraction
    return valid
