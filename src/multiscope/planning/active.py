"""The next poke chosen by the belief: expected information gain (``multiscope trial --active``).

The paper leaves the choice of pokes to the future; this goes one step: each next
poke is the candidate (a point on the tool's outline pushed along its normal, or
a convex corner pressed by the probe's side: :class:`~multiscope.planning.choose.TargetChooser`'s
candidates) that is expected to shrink the belief most, in the spirit of Hebert
et al., "The next best touch for model-based localization" (ICRA 2013), with
a D-optimal criterion:

    gain(t) = P(touch | t) * mean_s [ log det(L + I_t(s)) - log det(L) ] * (0.25 + novelty(t))

- ``L`` is the current belief's information (the inverse of both objects'
  covariances, one block each);
- ``I_t(s)`` is the Fisher information about both poses that poke ``t`` would give
  if the poses were the belief's sample ``s``: the poke is simulated against the
  sample (the contact at the target on the tool as the sample places it, the probe
  posed as the planner would pose it, a normal force along the push) and measured
  through the same wrench model and noise as the estimator's refinement
  (:func:`multiscope.estimator.bounds.pose_information`: the contact and the force
  are nuisance parameters);
- ``P(touch | t)`` is the share of the belief's samples under which the probe's path
  meets the tool (the robustness of :class:`TargetChooser`);
- ``novelty(t)`` (:meth:`TargetChooser.novelty`) how new its direction and place are.

The candidates are the robust-and-new rule's 16 best; the gain orders them. On an
unseen spatula (10 seeds, 3 pokes) this ends at 0.64 cm against 0.96 cm for random
pokes, and the rule alone at 0.38 cm (docs/pokes.md, with why).

Nothing here reads a true pose: only the belief and the models. The log-det is
unchanged by the choice of units (m against rad), which is why it is the criterion.
"""

from __future__ import annotations

import numpy as np

from multiscope.arms import ARMS
from multiscope.estimator.bounds import pose_information
from multiscope.estimator.observations import ActionObservation
from multiscope.planning.belief import PoseBelief
from multiscope.planning.choose import TargetChooser
from multiscope.planning.plan import _Candidate
from multiscope.planning.targets import PokeTarget

#: The force a poke is expected to press with (N), as the simulator and the paper do.
EXPECTED_FORCE = 3.0
#: The wrench noise assumed when the episode states none, as a fraction of |F| and |T|: what the
#: estimator's own model floors are worth (a noiseless sensor still leaves the models' error).
MODEL_NOISE = 0.01
FORCE_FLOOR, TORQUE_FLOOR = 0.5, 0.5 * 0.05  # N and N*m, the floors of the stated noise at 100 %
#: The gain is weighed by ``NOVELTY_FLOOR + novelty`` (TargetChooser.novelty: a new direction or place):
#: the linearised gain at the belief's samples trusts the belief's shape, and a repeat of a poke the
#: estimator has already used adds less than its information says (its contact is the same nuisance).
NOVELTY_FLOOR = 0.25


def _whitening(wrench: np.ndarray, level: float) -> np.ndarray:
    sigma = np.concatenate([np.full(3, max(level * np.linalg.norm(wrench[:3]), level * FORCE_FLOOR)),
                            np.full(3, max(level * np.linalg.norm(wrench[3:]), level * TORQUE_FLOOR))])
    return np.diag(1.0 / sigma)


def expected_observation(scene, target: PokeTarget, tool_pose: np.ndarray, probe_pose: np.ndarray, level: float,
                         W_T_Et: np.ndarray) -> tuple[ActionObservation, np.ndarray, np.ndarray]:
    """The observation poke ``target`` would give were the poses ``tool_pose`` and ``probe_pose``: the
    observation, the contact (W) and the force on the tool (W)."""
    beliefs = {"tool": PoseBelief.exact(tool_pose), "probe": PoseBelief.exact(probe_pose)}
    cand = _Candidate(scene, target, beliefs, W_T_Et, 1, target.tilt)
    c, f = cand.contact_W, EXPECTED_FORCE * cand.push_W
    W_T_E = {"tool": W_T_Et, "probe": cand.W_T_Ep0}
    wrench, whitening = {}, {}
    for arm, force in (("tool", f), ("probe", -f)):
        R, p = W_T_E[arm][:3, :3], W_T_E[arm][:3, 3]
        wrench[arm] = np.concatenate([R.T @ force, R.T @ np.cross(c - p, force)])
        whitening[arm] = _whitening(wrench[arm], level)
    return ActionObservation(W_T_E=W_T_E, wrench=wrench, whitening=whitening), c, f


class InformationChooser:
    """Ranks poke candidates by expected information gain under the belief (see the module docstring).

    Args:
        scene: the :class:`~multiscope.planning.plan.PlanningScene`.
        objects: arm -> the estimator's :class:`~multiscope.estimator.multiscope.ObjectSetup` (its geometry).
        config: the estimator's configuration (its wrench model).
        rng: seeds the belief samples and the ties.
        noise: the wrench noise the sensor is known to have, as a fraction (0 = the models' floors only).
        shortlist: how many of the robust-and-new rule's best are scored; samples: belief samples per candidate.
    """

    def __init__(self, scene, objects: dict, config, rng: np.random.Generator, *, noise: float = 0.0,
                 shortlist: int = 16, samples: int = 6):
        self.scene, self.objects, self.config, self.rng = scene, objects, config, rng
        self.base = TargetChooser(scene, rng)
        self.level = max(float(noise), MODEL_NOISE)
        self.shortlist, self.n_samples = shortlist, samples
        self.W_T_Et = scene.robot.arm("tool").fk(scene.q_tool)
        self.last_gains: list[tuple[str, float]] = []

    def _information(self, beliefs: dict[str, PoseBelief]) -> np.ndarray:
        blocks = []
        for arm in ARMS:
            cov = beliefs[arm].covariance
            if cov is None:
                cov = np.cov(beliefs[arm].samples.T) / 4.0 + np.eye(3) * 1e-8  # drawn at twice the spread
            blocks.append(np.linalg.inv(cov))
        L = np.zeros((6, 6))
        L[:3, :3], L[3:, 3:] = blocks
        return L

    def gain(self, target: PokeTarget, beliefs: dict[str, PoseBelief], L: np.ndarray, picks: np.ndarray) -> float:
        """The mean log-det gain of ``target`` over the belief samples ``picks``."""
        _, base = np.linalg.slogdet(L)
        gains = []
        for k in picks:
            tool, probe = beliefs["tool"].samples[k % len(beliefs["tool"].samples)], \
                beliefs["probe"].samples[k % len(beliefs["probe"].samples)]
            try:
                ob, c, f = expected_observation(self.scene, target, tool, probe, self.level, self.W_T_Et)
                info = pose_information(self.objects, [ob], {"tool": tool, "probe": probe}, c[None], f[None],
                                        self.config)
            except Exception:  # noqa: BLE001 - a sample where the probe has no feature to press with: no gain
                gains.append(0.0)
                continue
            gains.append(np.linalg.slogdet(L + 0.5 * (info + info.T))[1] - base)
        return float(np.mean(gains))

    def candidates(self, beliefs: dict[str, PoseBelief], done: list, limit: int = 6) -> list[PokeTarget]:
        """The best ``limit`` targets for the next poke by expected gain, best first.

        The shortlist is the ``shortlist`` best of the robust-and-new rule
        (:meth:`TargetChooser.candidates`: robust under the belief, new, a flank poke once three
        tip pokes have landed); the gain then orders it.
        """
        pool = self.base.candidates(beliefs, done, limit=self.shortlist)
        if not pool:
            return []
        robust = self.base.robustness(pool, beliefs)
        L = self._information(beliefs)
        n = max(len(beliefs["tool"].samples), len(beliefs["probe"].samples))
        samples = self.rng.choice(n, size=min(self.n_samples, n), replace=False)
        tried = [d.plan.target for d in done]
        scores = np.array([robust[i] * self.gain(t, beliefs, L, samples)
                           * (NOVELTY_FLOOR + self.base.novelty(t, tried)) for i, t in enumerate(pool)])
        best = np.argsort(-scores, kind="stable")
        self.last_gains = [(pool[i].name, float(scores[i])) for i in best]
        return [pool[i] for i in best[:limit]]
