"""The prior over in-hand poses, shared by the simulator (random offsets) and the estimator.

Uniform boxes over ``[x, z, theta]`` in each arm's E frame (metres, radians), centred
on the nominal grasp (offset 0). ``--random-offset`` draws true offsets from the
whole box, never a smaller one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PoseBox:
    """Half-widths of a uniform box around the nominal in-hand pose."""

    x: float
    z: float
    theta: float

    @property
    def half_widths(self) -> np.ndarray:
        return np.array([self.x, self.z, self.theta])

    def sample(self, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
        """Uniform samples ``(3,)`` (or ``(n, 3)``) from the box."""
        size = (3,) if n is None else (n, 3)
        return rng.uniform(-1.0, 1.0, size=size) * self.half_widths

    def contains(self, pose: np.ndarray) -> np.ndarray:
        return np.all(np.abs(np.asarray(pose)) <= self.half_widths + 1e-12, axis=-1)


TOOL_PRIOR = PoseBox(x=0.02, z=0.02, theta=np.deg2rad(15.0))
PROBE_PRIOR = PoseBox(x=0.01, z=0.01, theta=np.deg2rad(10.0))
DEFAULT_PRIOR = {"tool": TOOL_PRIOR, "probe": PROBE_PRIOR}
