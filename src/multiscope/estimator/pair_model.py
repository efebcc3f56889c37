"""The pair measurement model: how well a tool pose and a probe pose together explain one action.

For one action, every tool x probe combination of the two populations is scored
(:meth:`PairModel.weigh`): CPFGrasp per pose (the contact point that best explains
that arm's wrench), then the pair losses -- the two contacts must be the same world
point (L_C), the forces opposite (L_F), each wrench explained (L_Gamma), the earlier
actions' contact clouds and lines of action met (L_M, :meth:`PairModel.line_memory`),
and the objects not inside each other (L_P, :meth:`PairModel.penetration`). Each loss
is divided by its scale, widened by the stated sensor noise (:func:`action_scales`).

:func:`consistency_check` is the same model asked of the pairs carried into a new
action: how consistent they are with it (memory dropout, and the previous action's
contact cloud).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from multiscope.arms import ARMS
from multiscope.estimator import cpfgrasp as cpf
from multiscope.estimator import fast_paths
from multiscope.estimator import losses as L
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.filter_state import Consistency, MemoryEntry, ObjectSetup, timed
from multiscope.estimator.line_model import force_norm, line_offset
from multiscope.estimator.observations import ActionObservation
from multiscope.estimator.pair_kernel import pair_sums
from multiscope.estimator.resampling import weights_from_scores
from multiscope.transforms import invert, pose2d_to_matrix, rotate_vectors, transform_points


@dataclass(frozen=True)
class LossScales:
    """Per-action loss scales: the configured ones, widened by the stated sensor noise."""

    contact: float  # m
    force: float  # N
    friction: dict[str, float | None]  # arm -> rad (None: the flat cone)
    line_offset: dict[str, float]  # arm -> m, how far the noise moves the line of action sideways (at reach)
    torque_term: dict[str, float]  # arm -> m, sigma_T / |f|
    force_term: dict[str, float]  # arm -> rad, sigma_F / |f| (times the lever gives metres)

    def contact_scale(self, lever: dict[str, np.ndarray], base: float) -> np.ndarray:
        """``(n_t, n_p)`` contact scale with the noise evaluated at each pose's own lever ``|r|`` (m)."""
        var = {arm: self.torque_term[arm] ** 2 + (lever[arm] * self.force_term[arm]) ** 2 for arm in ARMS}
        return np.sqrt(base**2 + var["tool"][:, None] + var["probe"][None, :])


def action_scales(obs: ActionObservation, config: EstimatorConfig, reach: dict[str, float]) -> LossScales:
    """How far sensor noise moves a contact point (m) and a force direction (rad), added in quadrature.

    For a point force ``f`` at ``r`` (in E) the measured line of action passes the
    true contact at about ``sqrt(sigma_T^2 + (|r| sigma_F)^2) / |f|`` and turns by
    ``sigma_F / |f|``. ``|r|`` is not known before the contact is, so ``reach``
    (arm -> m, the farthest the object reaches from E) bounds it.
    """
    base_friction = None if config.friction_angle_sigma_deg is None else np.deg2rad(config.friction_angle_sigma_deg)
    if not obs.sensor_sigma:
        zeros = {arm: 0.0 for arm in ARMS}
        return LossScales(config.scale_contact, config.scale_force, {arm: base_friction for arm in ARMS},
                       zeros, zeros, zeros)
    contact2, force2, friction, offset = config.scale_contact**2, config.scale_force**2, {}, {}
    torque_term, force_term = {}, {}
    for arm in ARMS:
        sigma_f, sigma_t = obs.sensor_sigma[arm]
        f = force_norm(obs.wrench[arm])
        offset[arm] = line_offset(sigma_f, sigma_t, f, reach[arm])
        torque_term[arm], force_term[arm] = sigma_t / f, sigma_f / f
        contact2 += offset[arm] ** 2
        force2 += 3 * sigma_f**2
        friction[arm] = None if base_friction is None else float(np.hypot(base_friction, sigma_f / f))
    return LossScales(float(np.sqrt(contact2)), float(np.sqrt(force2)), friction, offset, torque_term, force_term)


@dataclass
class PairEvaluation:
    """What :meth:`PairModel.weigh` makes of one population: the scored tool x probe pairs.

    Attributes:
        states: arm -> CPFGrasp's state per pose (its CLPs, wrench errors).
        pair_t, pair_p: ``(P,)`` each scored pair's index into the tool and the probe population.
        score_c: ``(P,)`` ``S_C`` (Eq. 6) per pair, without the memory (inf: not a valid grasp pair).
        score_opp: ``(P,)`` ``S_OPP`` (Eq. 7) per pair, ``S_C`` plus the memory.
        contact_E: arm -> ``(n, 3)`` each pose's contact estimate in E.
    """

    states: dict[str, cpf.ClpState]
    pair_t: np.ndarray  # (P,) indices into the tool population
    pair_p: np.ndarray
    score_c: np.ndarray  # S_C (Eq. 6) per pair, no memory
    score_opp: np.ndarray  # S_OPP (Eq. 7) per pair
    contact_E: dict[str, np.ndarray]  # (n, 3) per OPP


def consistency_check(score_c: np.ndarray, pair_t: np.ndarray, pair_p: np.ndarray, n_carried: int,
                      carried_contacts: dict[str, np.ndarray], score_c_last: float | None,
                      delta_c: float) -> Consistency:
    """Memory dropout's test, and the contact cloud of the previous action.

    Args:
        score_c: ``(P,)`` ``S_C`` of the scored pairs under the new action.
        pair_t, pair_p: ``(P,)`` their tool and probe indices; the carried pair ``k`` is
            the aligned pair ``(k, k)`` with ``k < n_carried``.
        carried_contacts: arm -> ``(n_carried, 3)`` the carried pairs' contacts in E.
        score_c_last: the mean ``S_C`` the carried pairs had at the end of the previous action.
        delta_c: the dropout ratio.
    """
    aligned = (pair_t == pair_p) & (pair_t < n_carried)
    s_aligned = score_c[aligned]
    order = pair_t[aligned]
    w = weights_from_scores(s_aligned)
    cloud = {arm: (carried_contacts[arm][order], w) for arm in ARMS}
    score_c0 = float(np.mean(s_aligned[np.isfinite(s_aligned)])) if np.isfinite(s_aligned).any() else np.inf
    dropout = score_c_last is not None and score_c0 > delta_c * max(score_c_last, 1.0)
    return Consistency(cloud, score_c0, bool(dropout))


class PairModel:
    """The pair losses of one action for the tool x probe combinations of two populations.

    Args:
        objects: arm -> :class:`~multiscope.estimator.filter_state.ObjectSetup`.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig`.
        reach: arm -> how far (m) the object reaches from E over its prior
            (:func:`~multiscope.estimator.geometry.object_reach`), the lever that bounds the line noise.
    """

    def __init__(self, objects: dict[str, ObjectSetup], config: EstimatorConfig, reach: dict[str, float]):
        self.objects, self.config, self.reach = objects, config, reach

    def weigh(self, obs: ActionObservation, poses: dict[str, np.ndarray], clp_idx: dict[str, np.ndarray],
              cpf_steps: int, memory_entries: list[MemoryEntry], error_min: dict[str, float],
              rng: np.random.Generator, stage_s: dict[str, float]) -> PairEvaluation:
        """CPFGrasp for every pose of both objects, then the pair losses of the tool x probe combinations.

        Args:
            obs: this action's observation.
            poses: arm -> ``(n, 3)`` the population; ``clp_idx`` arm -> each pose's starting CLPs.
            cpf_steps: CPFGrasp's iterations.
            memory_entries: the finished actions (their contact clouds and lines of action).
            error_min: arm -> the smallest valid wrench error seen this action; lowered in place
                (the caller's running minimum over its SCOPE steps).
            rng: the filter's stream (CPFGrasp's CLP moves).
            stage_s: the caller's stage timings; ``cpfgrasp`` and ``pair_losses`` are added to it.
        """
        c = self.config
        n = poses["tool"].shape[0]
        scales = action_scales(obs, c, self.reach)
        t0 = time.perf_counter()
        states, tops, eps, mem, valid, contact_E = {}, {}, {}, {}, {}, {}
        for arm in ARMS:
            geo = self.objects[arm].geometry
            E_T_O = pose2d_to_matrix(poses[arm])
            state = cpf.cpfgrasp(geo, E_T_O, clp_idx[arm], obs.wrench[arm], obs.whitening[arm], c, rng, cpf_steps,
                                 friction_sigma=scales.friction[arm])
            states[arm] = state
            pts_E, f_E, s = cpf.top_clps(state, c.top_k_clp)
            W_T_E = obs.W_T_E[arm]
            tops[arm] = (transform_points(W_T_E, pts_E), rotate_vectors(W_T_E, f_E), s)
            eps[arm] = state.wrench_error
            contact_E[arm] = cpf.contact_estimate(state)
            valid[arm] = self.objects[arm].valid(poses[arm])
            mem[arm] = np.zeros(n)
            active = [m for m in memory_entries if m.active and m.cloud is not None and arm in m.cloud]
            if c.losses.memory and c.memory_mode in ("cloud", "both") and active:
                cloud_pts = np.concatenate([m.cloud[arm][0] for m in active])
                cloud_w = np.concatenate([m.cloud[arm][1] for m in active])
                mem[arm] = L.memory_loss(cloud_pts, cloud_w, E_T_O, geo.sdf) / c.scale_memory
            finite = eps[arm][valid[arm]]
            if len(finite):
                error_min[arm] = min(error_min[arm], float(finite.min()))
        t0 = timed(stage_s, "cpfgrasp", t0)

        # Cheap losses for every tool x probe combination.
        cheap = np.zeros((n, n))
        sums = None
        if (c.losses.contact or c.losses.force) and fast_paths.ENABLED:  # both in one compiled pass (None without numba)
            sums = pair_sums(tops["tool"][0], tops["tool"][1], tops["tool"][2],
                             tops["probe"][0], tops["probe"][1], tops["probe"][2])
        if c.losses.contact:
            l_c = sums[0] if sums is not None else L.pairwise_contact_loss(tops["tool"][0], tops["tool"][2],
                                                                            tops["probe"][0], tops["probe"][2])
            cheap += l_c / scales.contact_scale({arm: np.linalg.norm(contact_E[arm], axis=1) for arm in ARMS},
                                                c.scale_contact)
        if c.losses.force:
            l_f = sums[1] if sums is not None else L.pairwise_force_loss(tops["tool"][1], tops["tool"][2],
                                                                          tops["probe"][1], tops["probe"][2])
            cheap += l_f / scales.force
        if c.losses.wrench:
            lw_t = L.wrench_loss(eps["tool"], error_min["tool"]) / c.scale_wrench
            lw_p = L.wrench_loss(eps["probe"], error_min["probe"]) / c.scale_wrench
            cheap += lw_t[:, None] + lw_p[None, :]
        memory = mem["tool"][:, None] + mem["probe"][None, :]
        if c.losses.memory and c.memory_mode in ("lines", "both"):
            memory = memory + self.line_memory(poses, memory_entries)
        invalid = ~(valid["tool"][:, None] & valid["probe"][None, :])
        ranked = np.where(invalid, np.inf, cheap + memory)

        # The best combinations, and the carried (aligned) pairs, get L_P as well.
        m = min(c.n_pairs_scored, n * n)
        best = np.argpartition(ranked.ravel(), m - 1)[:m]
        flat = np.unique(np.concatenate([best, np.arange(n) * n + np.arange(n)]))
        pair_t, pair_p = np.divmod(flat, n)
        score_c = cheap[pair_t, pair_p].copy()
        if c.losses.penetration:
            score_c += self.penetration(obs, poses, contact_E, pair_t, pair_p) / c.scale_penetration
        score_c = np.where(invalid[pair_t, pair_p], np.inf, score_c)
        score_opp = score_c + memory[pair_t, pair_p]
        timed(stage_s, "pair_losses", t0)
        return PairEvaluation(states, pair_t, pair_p, score_c, score_opp, contact_E)

    def line_memory(self, poses: dict[str, np.ndarray], entries: list[MemoryEntry]) -> np.ndarray:
        """Consistency of every tool x probe combination with earlier actions' lines of action ``(n, n)``.

        For each earlier action both arms measured the line the contact force acted
        along (exactly, from the wrench). Under a candidate pose that line must enter
        the object where the surface faces the force; the tool's and the probe's entry
        points must be the same world point. Costs: the distance between the two entry
        points (/ ``scale_contact``), the friction-angle prior at each, and
        ``line_miss_penalty`` where a line misses an object.
        """
        c = self.config
        n = poses["tool"].shape[0]
        total = np.zeros((n, n))
        cone = np.arctan(c.mu)
        for entry in entries:
            points_W, own, levers = {}, {}, {}
            scales = entry.scales
            for arm in ARMS:
                sigma = scales.friction[arm]
                geo = self.objects[arm].geometry
                r0, d = entry.lines[arm]
                # A noisy line is known only to within its sideways offset: it must enter
                # the object grown by twice that (a thin probe tip would be missed otherwise).
                if sigma is not None:  # the friction-angle prior: the angle to the normal
                    pts_E, angle, hit = L.line_entry_points(r0, d, pose2d_to_matrix(poses[arm]), geo.sdf,
                                                            geo.center_O, geo.radius, normal_at=geo.normal_at,
                                                            inflate=2.0 * scales.line_offset[arm])
                    cost = 0.5 * (np.nan_to_num(angle) / sigma) ** 2
                else:  # the flat cone: how far the force leaves the cone of the surface there (edges included)
                    pts_E, beyond, hit = L.line_entry_points(
                        r0, d, pose2d_to_matrix(poses[arm]), geo.sdf, geo.center_O, geo.radius,
                        inflate=2.0 * scales.line_offset[arm],
                        cone_at=lambda p_O, d_O, g=geo: g.cone_violation(p_O, d_O, cone)[0])
                    cost = 0.5 * (np.nan_to_num(beyond) / np.deg2rad(c.refine_angle_sigma_deg)) ** 2
                # Capped: one line that no pose explains (an outlier) costs no more than a miss.
                own[arm] = np.where(hit, np.minimum(cost, c.line_miss_penalty), c.line_miss_penalty)
                points_W[arm] = np.where(hit[:, None], transform_points(entry.W_T_E[arm], pts_E[:, None, :])[:, 0], 0.0)
                levers[arm] = np.where(hit, np.linalg.norm(np.nan_to_num(pts_E), axis=1), 0.0)
            gap = np.linalg.norm(points_W["tool"][:, None, :] - points_W["probe"][None, :, :], axis=-1)
            gap = gap / scales.contact_scale(levers, c.scale_contact)
            both_hit = np.isfinite(own["tool"])[:, None]  # misses already carry their penalty
            total += np.minimum(np.where(both_hit, gap, 0.0), c.line_miss_penalty) + own["tool"][:, None] + own["probe"][None, :]
        return total

    def penetration(self, obs: ActionObservation, poses: dict[str, np.ndarray], contact_E: dict[str, np.ndarray],
                     pair_t: np.ndarray, pair_p: np.ndarray) -> np.ndarray:
        """L_P per pair: each object's surface points near its estimated contact, tested in the other's SDF."""
        c = self.config
        E_T_O = {arm: pose2d_to_matrix(poses[arm]) for arm in ARMS}
        W_T_O = {arm: obs.W_T_E[arm] @ E_T_O[arm] for arm in ARMS}
        near = {}
        for arm in ARMS:
            geo = self.objects[arm].geometry
            contact_O = transform_points(invert(E_T_O[arm]), contact_E[arm][:, None, :])[:, 0]
            k = min(c.n_penetration_points, len(geo.points_O))
            _, idx = geo.tree.query(contact_O, k=k)
            near[arm] = geo.points_O[np.asarray(idx).reshape(len(contact_O), k)]
        pairs = {"tool": pair_t, "probe": pair_p}
        total = np.zeros(len(pair_t))
        for a, b in (("tool", "probe"), ("probe", "tool")):
            O_T_A_in_B = invert(W_T_O[b][pairs[b]]) @ W_T_O[a][pairs[a]]
            total += L.penetration_counts(near[a][pairs[a]], O_T_A_in_B, self.objects[b].geometry.sdf, c.penetration_depth)
        counts = L.penetration_loss(total, c.eps_pp)
        return counts

