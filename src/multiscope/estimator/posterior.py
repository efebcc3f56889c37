"""The posterior after an action: the point estimate, the joint refinement over every poke, and the mixture.

After the SCOPE loop's last step the scored pairs give the point estimate
(:func:`point_estimate`: their weighted mean, and spread). :class:`Posterior` then
polishes it against every poke so far (:meth:`Posterior.refine_estimate`): the
filter's distinct modes (:meth:`Posterior.modes`), the joint search's
(:mod:`multiscope.estimator.joint_search`), a few prior draws and the previous
action's estimate are each refined (:func:`multiscope.estimator.refine.refine`),
restarted about the contacts where even the best leaves a poke unexplained
(:meth:`Posterior.turned_about_contact`), and the valid refinements together are the
belief's mixture (:func:`mixture_covariance`).

Nothing here changes what it is given: :meth:`Posterior.refine_estimate` returns a new
estimate and new carried poses.
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np

from multiscope.arms import ARMS
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.consistency import fit_test
from multiscope.estimator.filter_state import ActionEstimate, MemoryEntry, ObjectSetup, timed
from multiscope.estimator.free_space import FreeSpace
from multiscope.estimator.joint_search import distinct_modes, joint_search
from multiscope.estimator.observations import ActionObservation
from multiscope.estimator.pair_model import PairEvaluation
from multiscope.estimator.refine import Refinement, refine
from multiscope.estimator.resampling import weights_from_scores
from multiscope.transforms import invert, transform_points


class Posterior:
    """The joint refinement of one action's estimate over every poke so far.

    Args:
        objects: arm -> :class:`~multiscope.estimator.filter_state.ObjectSetup`.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig` (``refine_*``,
            ``joint_search*``, ``mode_separation``, ``covariance_floor``, ``seed``).
    """

    def __init__(self, objects: dict[str, ObjectSetup], config: EstimatorConfig):
        self.objects, self.config = objects, config

    def sample_prior(self, arm: str, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, 3)`` grasp-valid draws from ``arm``'s prior box (:meth:`ObjectSetup.sample_prior`)."""
        return self.objects[arm].sample_prior(n, rng, arm)

    def valid(self, arm: str, poses: np.ndarray) -> np.ndarray:
        """``(n,)`` which of ``poses`` ``(n, 3)`` are valid grasps of ``arm``'s object."""
        return self.objects[arm].valid(poses)

    def refine_estimate(self, estimate: ActionEstimate, carried_poses: dict[str, np.ndarray],
                        memory: list[MemoryEntry], ev: PairEvaluation, score: np.ndarray,
                        poses: dict[str, np.ndarray], previous: dict[str, np.ndarray] | None,
                        t_action: float, sweeps=()) -> tuple[ActionEstimate, dict[str, np.ndarray]]:
        """The joint refinement over every poke so far: a new estimate with its covariance (and poses when kept).

        Returns it and the carried poses (arm -> ``(n, 3)``), with the refined pair in place of the
        worst when it is kept; ``estimate`` and ``carried_poses`` are not changed. With stated sensor
        noise, a refinement that still leaves a poke unexplained (beyond ``refine_accept_residual``
        sigma) measured a worse guess than the filter's own weighted mean, so it is kept only when
        it fits every poke. Without a stated noise the residuals are in units of the model's own
        floors, and the refinement is kept. ``t_action`` (``time.perf_counter``) is when the action's
        update began: the new estimate's ``runtime_s`` counts from it, and its ``stage_s`` adds
        ``joint_search`` and ``refine`` (without the joint search) to ``estimate``'s. ``sweeps``: the
        misses so far (:mod:`multiscope.estimator.free_space`), evidence against the modes they cross.
        """
        return self.refine_from_modes(estimate, carried_poses, memory, self.modes(ev, score, poses, self.config.refine_modes),
                                      previous, t_action, sweeps)

    def refine_from_modes(self, estimate: ActionEstimate, carried_poses: dict[str, np.ndarray],
                          memory: list[MemoryEntry], modes: list[dict], previous: dict[str, np.ndarray] | None,
                          t_action: float, sweeps=()) -> tuple[ActionEstimate, dict[str, np.ndarray]]:
        """:meth:`refine_estimate` from given starts ``modes`` (pairs, best first) rather than a filter step's."""
        c = self.config
        t0 = time.perf_counter()
        stage_s = dict(estimate.stage_s)
        best, results = self.best_refinement([m.observation for m in memory], modes, previous=previous,
                                             stage_s=stage_s, sweeps=sweeps)
        noisy = any(m.observation.sensor_sigma for m in memory)
        accepted = best is not None and (not noisy or best.max_residual <= c.refine_accept_residual)
        new_poses, covariance, test = estimate.poses, estimate.covariance, None
        if best is not None:
            # The pokes against the stated noise: a fit no pose near the best explains widens the belief.
            test = fit_test(best.chi2, best.dof, c.consistency_alpha)
            centre = best.poses if accepted else estimate.poses
            covariance = {arm: mixture_covariance(results, arm, centre[arm], c.covariance_floor, test.inflation)
                          for arm in ARMS}
        if accepted:
            new_poses = {arm: best.poses[arm].copy() for arm in ARMS}
            # The refined pair joins the carried population in place of the worst.
            carried_poses = dict(carried_poses)
            for arm in ARMS:
                carried_poses[arm] = carried_poses[arm].copy()
                carried_poses[arm][-1] = best.poses[arm]
        timed(stage_s, "refine", t0)
        stage_s["refine"] -= stage_s.get("joint_search", 0.0)  # timed on its own
        refined = dataclasses.replace(estimate, poses=new_poses, covariance=covariance,
                                      refined=estimate.refined or accepted, stage_s=stage_s, fit=test,
                                      runtime_s=time.perf_counter() - t_action)
        return refined, carried_poses

    def filter_belief(self, estimate: ActionEstimate, memory: list[MemoryEntry], t_action: float) -> ActionEstimate:
        """The belief about the filter's own estimate when it is not refined (``refine`` off, ``filter_belief``
        ``refined``): the estimate is kept, its covariance is that of a refinement started from it
        (widened by its fit test, :mod:`multiscope.estimator.consistency`) plus the outer product of the
        refined mode's offset from the estimate, and the models' floor.

        The final particles' own covariance collapses (a few steps of resampling leave one pose
        many times over), and the truth then lies outside its region at nearly every step; the
        refined mode says where the pokes put the poses, and how far from the estimate that is.
        """
        c = self.config
        t0 = time.perf_counter()
        mode = refine(self.objects, [m.observation for m in memory], estimate.poses, c)
        if mode is None:
            return estimate
        test = fit_test(mode.chi2, mode.dof, c.consistency_alpha)
        covariance = {}
        for arm in ARMS:
            d = mode.poses[arm] - estimate.poses[arm]
            covariance[arm] = (np.diag(np.asarray(c.covariance_floor, dtype=float) ** 2)
                               + test.inflation * mode.covariance_of(arm) + np.outer(d, d))
        stage_s = dict(estimate.stage_s)
        timed(stage_s, "belief", t0)
        return dataclasses.replace(estimate, covariance=covariance, fit=test, stage_s=stage_s,
                                   runtime_s=time.perf_counter() - t_action)

    def modes(self, ev: PairEvaluation, score: np.ndarray, poses: dict[str, np.ndarray], k: int) -> list[dict]:
        """Up to ``k`` distinct pairs of the final population, best first (apart by ``mode_separation`` in either object)."""
        order = itertools.takewhile(lambda j: np.isfinite(score[j]), np.argsort(score, kind="stable"))
        return distinct_modes(({"tool": poses["tool"][ev.pair_t[j]], "probe": poses["probe"][ev.pair_p[j]]}
                               for j in order), k, self.config.mode_separation)

    def best_refinement(self, observations: list[ActionObservation], modes: list[dict],
                        previous: dict[str, np.ndarray] | None = None,
                        stage_s: dict[str, float] | None = None, sweeps=()) -> tuple[Refinement | None, list[Refinement]]:
        """The lowest-cost refinement (:mod:`multiscope.estimator.refine`) that is a valid grasp, and every
        valid refinement tried (the belief's mixture, :func:`mixture_covariance`).

        Starts: the filter's ``modes``, the joint search's (:mod:`multiscope.estimator.joint_search`;
        one replaces the best only when lower in cost by ``joint_search_margin``) and the
        ``previous`` action's estimate (which explained every earlier poke). When even the best
        leaves a poke unexplained (a whitened residual
        beyond ``refine_restart_residual``), the best and the previous estimate are restarted
        along the direction the pokes see least: each object turned about its own contact
        with the other (the probe about its tip), over its prior's range. The joint search's seconds
        are added to ``stage_s`` (the caller's timings) as ``joint_search``. A miss in ``sweeps`` adds its
        cost (:class:`~multiscope.estimator.free_space.FreeSpace`) to each refinement's and to the search's.
        """
        best = None
        results: list[Refinement] = []
        free = FreeSpace(self.objects, sweeps, self.config)

        def consider(start: dict, budget: int | None = None, candidate: bool = True,
                     margin: float = 0.0) -> Refinement | None:
            nonlocal best
            result = refine(self.objects, observations, start, self.config, max_evaluations=budget)
            if result is None or not all(self.objects[arm].valid(result.poses[arm][None])[0] for arm in ARMS):
                return None
            if free:  # the misses: a mode the probe would have swept through costs more
                result = dataclasses.replace(result, cost=result.cost + free.pair_cost(result.poses))
            results.append(result)
            if candidate and (best is None or result.cost < best.cost - margin):
                best = result
            return result

        for start in modes:
            consider(start)
        c = self.config
        # A miss cuts the valley one poke leaves: with misses the search runs from the first poke.
        if c.joint_search and (len(observations) >= c.joint_search_from or free):
            # The filter's modes are where its sequential search went; the joint search looks for
            # the poses that fit every poke at once, and its modes compete on the same cost.
            # Its own stream (seed, poke count, 1), as the prior starts below.
            t0 = time.perf_counter()
            starts = list(modes) + ([previous] if previous is not None else [])
            found = joint_search(self.objects, observations, c, np.random.default_rng([c.seed, len(observations), 1]),
                                 starts, self.sample_prior, self.valid, free_space=free if free else None)
            if stage_s is not None:
                timed(stage_s, "joint_search", t0)
            # Where the pokes leave a valley, the filter's modes (which weigh the memory and the
            # pair losses too) choose: a joint mode wins only by a clear margin in cost.
            for start in found:
                consider(start, margin=c.joint_search_margin)
        # A few starts from anywhere in the prior: where the pokes so far leave a curved valley
        # (one poke fixes little), they land along it, and the reported covariance spans it. They
        # widen the belief only: where the pokes leave the poses ambiguous, the filter's modes
        # (which weigh the memory and the pair losses too) choose the estimate.
        # Their own stream (seed, poke count): the filter's draws are the same with or without them.
        rng = np.random.default_rng([self.config.seed, len(observations)])
        for _ in range(self.config.refine_prior_starts):
            consider({arm: self.sample_prior(arm, 1, rng)[0] for arm in ARMS}, budget=self.config.refine_restart_evaluations,
                     candidate=False)
        from_previous = consider(previous) if previous is not None else None
        # With stated sensor noise a 3-sigma residual is common: restart only beyond the acceptance limit.
        noisy = any(ob.sensor_sigma for ob in observations)
        limit = self.config.refine_accept_residual if noisy else self.config.refine_restart_residual
        if best is not None and best.max_residual > limit:
            bases = [best] + ([from_previous] if from_previous is not None and from_previous is not best else [])
            restarted = []
            for base in bases:
                for arm in ARMS:
                    for start in self.turned_about_contact(base, arm, observations):
                        result = consider(start, budget=self.config.refine_restart_evaluations)
                        if result is not None:
                            restarted.append(result)
            # The restarts ran on a small budget: finish the best of them.
            if restarted:
                lead = min(restarted, key=lambda r: r.cost)
                if lead is best:
                    consider(lead.poses)
        return best, results

    def turned_about_contact(self, base: Refinement, arm: str, observations: list[ActionObservation]) -> list[dict]:
        """Starts with ``arm``'s object turned about its mean contact point (in its E) over the prior's theta range."""
        pivot_E = np.mean([transform_points(invert(ob.W_T_E[arm]), c[None])[0]
                           for ob, c in zip(observations, base.contacts_W)], axis=0)
        half = self.objects[arm].prior.half_widths[2]
        starts = []
        for theta in np.linspace(-half, half, self.config.refine_restarts):
            pose = base.poses[arm].copy()
            d = theta - pose[2]
            # Turn about the pivot in E's x-z plane: p' = R(d) (p - pivot) + pivot.
            c, s = np.cos(d), np.sin(d)
            rel = np.array([pose[0] - pivot_E[0], pose[1] - pivot_E[2]])
            pose[0] = pivot_E[0] + c * rel[0] + s * rel[1]
            pose[1] = pivot_E[2] - s * rel[0] + c * rel[1]
            pose[2] = theta
            start = {a: base.poses[a].copy() for a in ARMS}
            start[arm] = np.clip(pose, -self.objects[arm].prior.half_widths, self.objects[arm].prior.half_widths)
            starts.append(start)
        return starts


def point_estimate(ev: PairEvaluation, score: np.ndarray, poses: dict[str, np.ndarray], rule: str, runtime: float,
               dropped: bool, stage_s: dict[str, float], action: int = -1) -> ActionEstimate:
    """The estimate from the scored pairs: weights ``exp(-score)``, pairs below 1e-6 of the best dropped.

    Each object's pose is the weighted mean of its pairs' poses (or the best pair's, with
    ``rule`` ``"best"``, the configuration's ``estimate``), ``spread`` the weighted standard deviation, and the
    contact the weighted mean of the pairs' contact estimates. ``score`` is ``(P,)`` over ``ev``'s pairs;
    ``poses`` arm -> ``(n, 3)`` the population they index.
    """
    w = weights_from_scores(score)
    keep = w > 1e-6 * w.max()
    w = w[keep] / w[keep].sum()
    particles = {"tool": poses["tool"][ev.pair_t[keep]], "probe": poses["probe"][ev.pair_p[keep]]}
    best = int(np.argmin(score[keep]))
    out_pose, spread, contact = {}, {}, {}
    for arm in ARMS:
        mean = w @ particles[arm]
        out_pose[arm] = particles[arm][best] if rule == "best" else mean
        spread[arm] = np.sqrt(np.maximum(w @ (particles[arm] - mean) ** 2, 0.0))
        idx = (ev.pair_t if arm == "tool" else ev.pair_p)[keep]
        contact[arm] = w @ ev.contact_E[arm][idx]
    return ActionEstimate(out_pose, spread, particles, w, contact, float(np.min(score)), dropped, runtime, stage_s,
                          action)


def mixture_covariance(results: list[Refinement], arm: str, centre: np.ndarray, floor,
                       inflation: float = 1.0) -> np.ndarray:
    """``(3, 3)`` the belief's covariance about ``centre``: the refinements as a mixture of Laplace modes.

    Each result ``k`` is a Gaussian ``N(mu_k, C_k)`` of weight ``exp(-cost_k)`` (its
    likelihood; the Laplace evidence's ``sqrt(det C_k)`` is left out, as the short-budget
    restarts have not all converged and their widths are not a mode's); the mixture's second moment about
    ``centre`` is ``sum_k w_k (C_k + d_k d_k^T)`` with ``d_k = mu_k - centre``.
    The models' own floor ``floor`` (m, m, rad; ``EstimatorConfig.covariance_floor``) is added: a collapsed particle set, or
    one sharp mode, is not a belief.

    ``inflation`` (the variance factor ``s^2`` of a failed fit test, :mod:`multiscope.estimator.consistency`)
    forms the belief as if the sensor noise were ``s^2`` times larger: each mode's covariance times ``s^2``,
    the weights tempered to ``exp(-cost / s^2)``.
    """
    costs = np.array([r.cost for r in results])
    w = np.exp(-(costs - costs.min()) / inflation)
    w /= w.sum()
    out = np.diag(np.asarray(floor, dtype=float) ** 2)
    for wk, r in zip(w, results):
        d = r.poses[arm] - centre
        out = out + wk * (inflation * r.covariance_of(arm) + np.outer(d, d))
    return out
