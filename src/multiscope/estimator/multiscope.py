"""SCOPE (Alg. 2) and MultiSCOPE (Alg. 3): object-pose particle filters over actions.

State is kept small: per object, ``n`` object-pose particles (OPPs) ``[x, z, theta]``
in that arm's E, each with its CLPs. At every SCOPE step:

1. CPFGrasp runs for every OPP of both objects (batched).
2. Every tool x probe combination is scored with the cheap losses (L_C, L_F,
   L_Gamma, L_M and grasp validity); the ``n_pairs_scored`` best, plus the
   carried pairs, also get the penetration loss L_P.
3. The best pairs survive unchanged ("preventing divergence"); the rest of the
   population is importance-resampled from the pair weights ``exp(-S)`` and
   perturbed by the noise model, whose spread shrinks over the steps.

Between actions the top pairs move on without noise; their consistency with the
new action (``S_C``, Eq. 6) weights their contact points into each object's
contact cloud, and an action whose pairs turn out inconsistent (``S_C0 >
delta_c * S_C-1``) is dropped from the contact cloud and the noise widened
(memory dropout). The lines of action measured in earlier actions are
measurements, not estimates, so dropout never removes them.

:meth:`MultiScope.update` runs these as stages, each a function or method that can
be called and tested alone: :meth:`~MultiScope.propose` (the carried pairs and fresh
prior draws), :meth:`~MultiScope.weigh` (CPFGrasp and the pair losses),
:func:`consistency_check` (the contact cloud and memory dropout),
:meth:`~MultiScope.resample` (elites kept, the rest drawn and perturbed),
:meth:`~MultiScope.estimate`, :func:`carry` (the top pairs for the next action) and
:meth:`~MultiScope.refine_estimate` (the joint search, the joint refinement and its covariance).
``update(state, observation)`` returns a new state and estimate and changes nothing it is
given, the estimator included: the random stream lives in the state (``rng_state``), the
stage timings in the estimate (``stage_s``).

This module holds the SCOPE loop; its parts live by job:
:mod:`~multiscope.estimator.filter_state` (the records), :mod:`~multiscope.estimator.pair_model`
(the pair measurement model), :mod:`~multiscope.estimator.posterior` (the point estimate,
the joint refinement and the mixture) and :mod:`~multiscope.estimator.line_model` (the
line-of-action model the refinement, the joint search and planning share). Their public
names are re-exported here.

The estimator reads observations only (an :class:`~multiscope.episode.Episode`)
and never imports the simulator.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from multiscope.arms import ARMS
from multiscope.estimator import cpfgrasp as cpf
from multiscope.estimator import losses as L
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.filter_state import (ActionEstimate, Carried, Consistency, FilterState, MemoryEntry,
                                               ObjectSetup, Proposal, timed)
from multiscope.estimator.geometry import object_reach
from multiscope.estimator.joint_search import distinct_modes
from multiscope.estimator.observations import ActionObservation
from multiscope.estimator.pair_model import (LossScales, PairEvaluation, PairModel, action_scales,
                                             consistency_check)
from multiscope.estimator.posterior import Posterior, mixture_covariance, point_estimate
from multiscope.estimator.refine import Refinement
from multiscope.estimator.resampling import elite_resample

__all__ = ["ActionEstimate", "Carried", "Consistency", "FilterState", "LossScales", "MemoryEntry", "MultiScope",
           "ObjectSetup", "PairEvaluation", "Proposal", "Refinement", "action_scales", "carry", "consistency_check",
           "mixture_covariance", "point_estimate"]


def carry(ev: PairEvaluation, score: np.ndarray, poses: dict[str, np.ndarray], n: int) -> Carried:
    """The ``n`` best pairs by ``score`` (``(P,)``, stable order), unperturbed, for the next action."""
    order = np.resize(np.argsort(score, kind="stable")[:n], n)
    finite = ev.score_c[order][np.isfinite(ev.score_c[order])]
    return Carried(
        poses={"tool": poses["tool"][ev.pair_t[order]], "probe": poses["probe"][ev.pair_p[order]]},
        contacts={"tool": ev.contact_E["tool"][ev.pair_t[order]], "probe": ev.contact_E["probe"][ev.pair_p[order]]},
        score_c_last=float(np.mean(finite)) if len(finite) else None,
    )


class MultiScope:
    """The MultiSCOPE estimator for one tool and one probe.

    Holds the objects and the configuration, which :meth:`update` never changes: it reads a
    :class:`FilterState` and returns a new one. (:meth:`run`, a loop over :meth:`update`, keeps its
    last ``state`` and ``initial_poses``.)

    Args:
        objects: arm ("tool", "probe") -> :class:`ObjectSetup`.
        config: all constants; ``config.seed`` seeds every random choice.
    """

    def __init__(self, objects: dict[str, ObjectSetup], config: EstimatorConfig):
        self.objects = objects
        self.config = config.validate()
        # How far each object reaches from E over the prior (m), for the noise scales.
        self.reach = {arm: object_reach(obj.geometry.points_O, obj.prior.half_widths) for arm, obj in objects.items()}
        self.pair_model = PairModel(objects, self.config, self.reach)
        self.posterior = Posterior(objects, self.config)

    # ------------------------------------------------------------------ stages
    def sample_prior(self, arm: str, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` grasp-valid poses drawn uniformly from the arm's prior box, from ``rng``."""
        return self.objects[arm].sample_prior(n, rng, arm)

    def valid(self, arm: str, poses: np.ndarray) -> np.ndarray:
        """``(n,)`` which of ``poses`` ``(n, 3)`` are valid grasps of ``arm``'s object."""
        return self.objects[arm].valid(poses)

    def _noise(self, arm: str, poses: np.ndarray, sigma: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The noise model: Gaussian steps, reflected into the prior box; invalid grasps keep their parent."""
        box = self.objects[arm].prior.half_widths
        moved = poses + rng.normal(size=poses.shape) * sigma
        moved = np.where(moved > box, 2 * box - moved, moved)
        moved = np.where(moved < -box, -2 * box - moved, moved)
        moved = np.clip(moved, -box, box)
        ok = self.valid(arm, moved)
        return np.where(ok[:, None], moved, poses)

    def _sigma(self, arm: str, action: int, step: int, gain: float) -> np.ndarray:
        c = self.config
        start = np.maximum(np.array(c.noise_initial) * c.noise_action_decay**action, c.noise_final)
        frac = step / max(1, c.scope_steps - 2)
        sigma = start * (np.array(c.noise_final) / start) ** min(frac, 1.0) * gain
        return sigma * (c.probe_noise_ratio if arm == "probe" else 1.0)

    def weigh(self, obs: ActionObservation, poses: dict[str, np.ndarray], clp_idx: dict[str, np.ndarray],
              cpf_steps: int, memory_entries: list[MemoryEntry], error_min: dict[str, float],
              rng: np.random.Generator, stage_s: dict[str, float] | None = None) -> PairEvaluation:
        """CPFGrasp and the pair losses of one population (:meth:`PairModel.weigh
        <multiscope.estimator.pair_model.PairModel.weigh>`); ``stage_s`` collects its timings."""
        return self.pair_model.weigh(obs, poses, clp_idx, cpf_steps, memory_entries, error_min, rng,
                                     {} if stage_s is None else stage_s)

    # ------------------------------------------------------------------ the filter
    def init_state(self) -> FilterState:
        """The belief before any action: nothing carried, the random stream seeded from ``config.seed``."""
        return FilterState(poses={arm: np.zeros((0, 3)) for arm in ARMS}, memory=[], carried_contacts=None,
                           score_c_last=None, n_actions=0,
                           rng_state=np.random.default_rng(self.config.seed).bit_generator.state)

    def propose(self, state: FilterState, rng: np.random.Generator) -> Proposal:
        """The first step's population: the carried pairs, then fresh draws from the prior, and their CLPs.

        Each action's first step also scores fresh draws from the prior, so a mode the
        population lost (or never found) can come back if it fits all the measurements so
        far; resampling returns the population to ``n_opp``. Draws from ``rng``, the filter's stream.
        """
        c = self.config
        n = c.n_opp
        n_fresh = max(0, c.n_opp_search - n)
        poses = state.poses
        if state.n_actions == 0 and n_fresh == 0:
            poses = {arm: self.sample_prior(arm, n, rng) for arm in ARMS}
        if n_fresh:
            poses = {arm: np.concatenate([poses[arm], self.sample_prior(arm, n_fresh, rng)]) for arm in ARMS}
        initial = {arm: p.copy() for arm, p in poses.items()} if state.n_actions == 0 else state.initial_poses
        clp_idx = {arm: cpf.initial_clps(self.objects[arm].geometry, len(poses[arm]), c, rng) for arm in ARMS}
        return Proposal(poses, clp_idx, initial, min(len(state.poses["tool"]), n))

    def update(self, state: FilterState, obs: ActionObservation) -> tuple[FilterState, ActionEstimate]:
        """One action of MultiSCOPE (Alg. 3's loop body): the new state and the estimate after it.

        The stages, each a method or function of its own: :meth:`propose`, then per SCOPE
        step :meth:`weigh`, on the first step :func:`consistency_check` (memory dropout),
        and :meth:`resample`; after the last step :meth:`estimate`, :func:`carry` and,
        when configured, :meth:`refine_estimate`. Nothing given is changed (``state``, ``obs``,
        the estimator): the random stream starts from ``state.rng_state`` and ends in the new
        state's, the stage timings end in the estimate's ``stage_s``. The same state and
        observation give the same result.
        """
        c = self.config
        n_elite = max(1, int(round(c.elite_fraction * c.n_opp)))
        rng = np.random.default_rng()
        rng.bit_generator.state = state.rng_state
        stage_s: dict[str, float] = {}
        t_action = time.perf_counter()
        memory = [entry.copy() for entry in state.memory]
        error_min = {arm: np.inf for arm in ARMS}
        proposal = self.propose(state, rng)
        poses, clp_idx = proposal.poses, proposal.clp_idx
        gain, dropped = 1.0, False
        for i in range(c.scope_steps):
            ev = self.weigh(obs, poses, clp_idx, c.cpf_steps_first if i == 0 else c.cpf_steps, memory, error_min,
                            rng, stage_s)
            t0 = time.perf_counter()
            score = ev.score_c if i == 0 else ev.score_opp
            if i == 0 and state.n_actions > 0 and state.carried_contacts is not None:
                check = consistency_check(ev.score_c, ev.pair_t, ev.pair_p, proposal.n_carried,
                                          state.carried_contacts, state.score_c_last, c.delta_c)
                memory[-1].cloud = check.cloud
                if check.dropout:
                    memory[-1].active = False
                    gain, dropped = c.dropout_noise_gain, True
            if i + 1 < c.scope_steps:
                poses, clp_idx = self.resample(ev, score, poses, c.n_opp, n_elite, state.n_actions, i, gain, rng)
            timed(stage_s, "resample_noise", t0)
        # Last step: the estimate, and the top pairs carried to the next action unperturbed.
        estimate = self.estimate(ev, score, poses, time.perf_counter() - t_action, dropped, stage_s, obs.action)
        carried = carry(ev, score, poses, c.n_opp)
        memory.append(MemoryEntry(action=state.n_actions, active=True, W_T_E=obs.W_T_E,
                                  scales=action_scales(obs, c, self.reach),
                                  lines={arm: L.line_of_action(obs.wrench[arm]) for arm in ARMS}, observation=obs))
        carried_poses = carried.poses
        if c.refine:
            estimate, carried_poses = self.refine_estimate(estimate, carried.poses, memory, ev, score, poses,
                                                           state.refined, t_action, state.free_sweeps)
        elif c.filter_belief == "refined":
            estimate = self.posterior.filter_belief(estimate, memory, t_action)
        new_state = FilterState(
            poses=carried_poses,
            memory=memory,
            carried_contacts=carried.contacts,
            score_c_last=carried.score_c_last,
            n_actions=state.n_actions + 1,
            rng_state=rng.bit_generator.state,
            initial_poses=proposal.initial,
            refined=None if not estimate.refined else {arm: estimate.poses[arm].copy() for arm in ARMS},
            free_sweeps=state.free_sweeps,
        )
        return new_state, estimate

    def note_miss(self, state: FilterState, sweep, last: ActionEstimate | None) -> tuple[FilterState, ActionEstimate | None]:
        """A poke that touched nothing (``sweep``, a :class:`~multiscope.estimator.free_space.FreeSweep`): the new
        state, which carries it into every later refinement and search, and, once there is a refined belief
        (``last``, the estimate after the last action), that belief weighed against it.

        The re-weighed belief refines from the carried pairs (best first) and the last estimate, as an
        action's refinement does, with the new miss among the evidence: a mode the probe swept through
        loses its weight, and the estimate moves to the best mode it did not cross. Nothing given is
        changed; with ``free_space`` off, or before the first contact, only the state records the miss.
        """
        new_state = dataclasses.replace(state, free_sweeps=tuple(state.free_sweeps) + (sweep,))
        c = self.config
        if not (c.free_space and c.refine) or last is None or not state.memory:
            return new_state, None
        t_action = time.perf_counter()
        pairs = ({arm: state.poses[arm][j] for arm in ARMS} for j in range(len(state.poses["tool"])))
        modes = distinct_modes(pairs, c.refine_modes, c.mode_separation)
        moved = dataclasses.replace(last, stage_s={}, from_miss=True)
        estimate, carried = self.posterior.refine_from_modes(moved, state.poses, state.memory, modes, state.refined,
                                                              t_action, new_state.free_sweeps)
        refined = {arm: estimate.poses[arm].copy() for arm in ARMS} if estimate.refined else state.refined
        return dataclasses.replace(new_state, poses=carried, refined=refined), estimate

    def refine_estimate(self, estimate: ActionEstimate, carried_poses: dict[str, np.ndarray],
                        memory: list[MemoryEntry], ev: PairEvaluation, score: np.ndarray,
                        poses: dict[str, np.ndarray], previous: dict[str, np.ndarray] | None,
                        t_action: float, sweeps=()) -> tuple[ActionEstimate, dict[str, np.ndarray]]:
        """The joint refinement over every poke so far (:meth:`Posterior.refine_estimate
        <multiscope.estimator.posterior.Posterior.refine_estimate>`): a new estimate and the new carried
        poses; nothing given is changed. ``sweeps``: the misses so far."""
        return self.posterior.refine_estimate(estimate, carried_poses, memory, ev, score, poses, previous, t_action,
                                              sweeps)

    def run(self, observations: list[ActionObservation],
            on_action: Callable[[int, ActionEstimate], None] | None = None) -> list[ActionEstimate]:
        """Run MultiSCOPE over the actions in order; returns one estimate per action.

        A loop over :meth:`update` from :meth:`init_state`: the same observations give
        the same estimates however often it is called.
        """
        state = self.init_state()
        results = []
        for a, obs in enumerate(observations):
            state, estimate = self.update(state, obs)
            if a == 0:
                self.initial_poses = state.initial_poses
            results.append(estimate)
            if on_action is not None:
                on_action(a, estimate)
        self.state = state
        return results

    def resample(self, ev: PairEvaluation, score: np.ndarray, poses: dict[str, np.ndarray], n: int, n_elite: int,
                 action: int, step: int, gain: float,
                 rng: np.random.Generator) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """The next step's ``n`` pairs: the ``n_elite`` best unchanged, the rest drawn by weight and perturbed.

        Returns arm -> ``(n, 3)`` poses and arm -> the CLPs each inherits from its parent.
        The perturbation is the noise model (:meth:`_sigma`, widened by ``gain``). Draws from ``rng``.
        """
        # Tempered: weights exp(-score / T). The pair losses are sums of many terms, each scaled to
        # about one sigma, and exp(-score) collapses the population onto one mode within a few steps.
        chosen = elite_resample(score / self.config.resample_temperature, n, n_elite, rng)
        new_poses, new_idx = {}, {}
        for arm, parents in (("tool", ev.pair_t[chosen]), ("probe", ev.pair_p[chosen])):
            p = poses[arm][parents]
            noised = self._noise(arm, p[n_elite:], self._sigma(arm, action, step, gain), rng)
            new_poses[arm] = np.concatenate([p[:n_elite], noised])
            new_idx[arm] = ev.states[arm].idx[parents]
        return new_poses, new_idx

    def estimate(self, ev: PairEvaluation, score: np.ndarray, poses: dict[str, np.ndarray], runtime: float,
                 dropped: bool, stage_s: dict[str, float] | None = None, action: int = -1) -> ActionEstimate:
        """The estimate from the scored pairs (:func:`~multiscope.estimator.posterior.point_estimate`, by the
        configured ``estimate`` rule), with a copy of the stage timings ``stage_s``."""
        return point_estimate(ev, score, poses, self.config.estimate, runtime, dropped, dict(stage_s or {}), action)
