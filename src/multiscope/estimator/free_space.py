"""A poke that touched nothing, as evidence: the probe's swept path was free space.

A guarded poke moves the probe arm's E in a straight line from its commanded stand-off
(``commanded.start_q``) to where it stopped (the action's joints). When the wrists felt
nothing on the way (:func:`multiscope.estimator.observations.contact_problem`), no point of
the probe came into the tool anywhere along that line: pose pairs under which the probe
would have crossed the tool are unlikely. Before this, a miss was only left out, and a
belief could hold poses the robot had just swept through.

The evidence is a cost on a pose pair, in the whitened units of the refinement's: for
each miss, the deepest any of the probe's points (thinned to
``joint_search_penetration_points``) would have reached into the tool at positions
``free_space_step`` apart along the line, less ``free_space_tolerance`` (the guarded
move's detection depth and the models' error), over ``free_space_sigma``, squared and
halved. It joins the joint search's profile cost and every refined mode's cost, so the
search avoids such pairs and the belief's mixture weighs them down
(:mod:`multiscope.estimator.posterior`). The filter's particle weights do not see it.

Only what the robot knows enters: its joints (through forward kinematics), its command
and the models. An episode without a recorded stand-off gives no sweep, and its misses
stay only left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.arms import ARMS
from multiscope.models.sdf import placed_distance_summary
from multiscope.transforms import rot_y

#: The most positions a sweep is checked at (a long miss is checked at this many, evenly).
MAX_POSITIONS = 40


@dataclass(frozen=True)
class FreeSweep:
    """One miss: E's poses in W, the tool arm's (``W_T_Et``) and the probe arm's at the stand-off and at the stop.

    ``action`` is the poke's index in its episode.
    """

    action: int
    W_T_Et: np.ndarray
    W_T_Ep_start: np.ndarray
    W_T_Ep_stop: np.ndarray

    @property
    def travel(self) -> float:
        """m the probe's E moved along the sweep."""
        return float(np.linalg.norm(self.W_T_Ep_stop[:3, 3] - self.W_T_Ep_start[:3, 3]))


def sweep_from_episode(episode, action: int, robot=None) -> FreeSweep | None:
    """The free sweep of ``episode``'s action ``action`` (0-based), or None when it records no stand-off."""
    command = episode.commanded[action] if episode.commanded else None
    if not command or "start_q" not in command:
        return None
    robot = robot or episode.robot_config()
    q_tool = np.asarray(episode.joint_positions["tool"][action], dtype=float)
    q_probe = np.asarray(episode.joint_positions["probe"][action], dtype=float)
    start = robot.arm("probe").fk(np.asarray(command["start_q"], dtype=float))
    return FreeSweep(int(action), robot.arm("tool").fk(q_tool), start, robot.arm("probe").fk(q_probe))


class FreeSpace:
    """The cost of pose pairs against the misses ``sweeps`` (see the module docstring).

    Args:
        objects: arm -> :class:`~multiscope.estimator.filter_state.ObjectSetup`.
        sweeps: the :class:`FreeSweep` s so far.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig` (``free_space*``,
            ``joint_search_penetration_points``).
    """

    def __init__(self, objects: dict, sweeps, config):
        self.objects, self.config = objects, config
        self.sweeps = list(sweeps) if config.free_space else []
        geo = objects["probe"].geometry
        self.points = geo.points_O[::max(1, len(geo.points_O) // config.joint_search_penetration_points)]
        # Per sweep, the tool's E from the probe's E at each position: Et_T_Ep(s) = Et_T_W W_T_Ep(s).
        self.moves = []
        for sweep in self.sweeps:
            n = int(min(MAX_POSITIONS, max(2, np.ceil(sweep.travel / config.free_space_step) + 1)))
            s = np.linspace(0.0, 1.0, n)
            W_R_Et, W_t_Et = sweep.W_T_Et[:3, :3], sweep.W_T_Et[:3, 3]
            start, stop = sweep.W_T_Ep_start, sweep.W_T_Ep_stop
            # A guarded move holds the orientation; the translation runs start -> stop.
            t_W = start[:3, 3][None] + s[:, None] * (stop[:3, 3] - start[:3, 3])[None]
            R = W_R_Et.T @ start[:3, :3]
            t = (t_W - W_t_Et) @ W_R_Et  # W_R_Et^T (t_W - W_t_Et), row-wise
            self.moves.append((R, t))

    def __bool__(self) -> bool:
        return bool(self.sweeps)

    def depth(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        """``(K, n_sweeps)`` m: the deepest the probe would have reached into the tool along each sweep, for the
        pairs ``poses`` (arm -> ``(K, 3)``); negative: how near it passed."""
        K = len(poses["tool"])
        out = np.empty((K, len(self.moves)))
        if not self.moves:
            return out
        R_p, R_t = rot_y(poses["probe"][:, 2]), rot_y(poses["tool"][:, 2])
        t_p = np.stack([poses["probe"][:, 0], np.zeros(K), poses["probe"][:, 1]], axis=1)
        t_t = np.stack([poses["tool"][:, 0], np.zeros(K), poses["tool"][:, 1]], axis=1)
        R_t_T = np.swapaxes(R_t, 1, 2)
        for j, (R, t) in enumerate(self.moves):
            # tool O <- probe O: R_t^T (R (R_p p + t_p) + t(s) - t_t), for every pair and position s.
            G = R_t_T @ R @ R_p  # (K, 3, 3), the same at every position
            shift = np.einsum("kij,ksj->ksi", R_t_T, (t_p @ R.T)[:, None] + t[None] - t_t[:, None])  # (K, S, 3)
            S = shift.shape[1]
            least, _ = placed_distance_summary(self.objects["tool"].geometry.sdf, np.repeat(G, S, axis=0),
                                               shift.reshape(-1, 3), self.points)
            out[:, j] = -least.reshape(K, S).min(axis=1)
        return out

    def cost(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        """``(K,)`` the whitened cost of the pairs ``poses`` against every miss (0 without misses)."""
        K = len(poses["tool"])
        if not self.moves:
            return np.zeros(K)
        c = self.config
        beyond = np.maximum(self.depth(poses) - c.free_space_tolerance, 0.0) / c.free_space_sigma
        return 0.5 * np.sum(beyond**2, axis=1)

    def pair_cost(self, pair: dict[str, np.ndarray]) -> float:
        """:meth:`cost` of one pair (arm -> ``(3,)``)."""
        return float(self.cost({arm: np.asarray(pair[arm], dtype=float)[None] for arm in ARMS})[0])
