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

The estimator reads observations only (an :class:`~multiscope.episode.Episode`)
and never imports the simulator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from multiscope.errors import EpisodeError
from multiscope.estimator import cpfgrasp as cpf
from multiscope.estimator import losses as L
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.resampling import systematic_resample
from multiscope.estimator.validity import grasp_valid
from multiscope.prior import PoseBox
from multiscope.transforms import invert, pose2d_to_matrix, rotate_vectors, transform_points

ARMS = ("tool", "probe")


@dataclass(frozen=True)
class ActionObservation:
    """What one action gives the estimator, per arm: ``W_T_E`` ``(4, 4)``, wrench ``(6,)`` in E, whitening ``(6, 6)``.

    ``sensor_sigma`` (arm -> ``(sigma_F, sigma_T)``, N and N*m) is set when the
    episode states its sensor noise; the pair losses then widen their scales by
    what that noise does to a contact point and a force direction.
    """

    W_T_E: dict[str, np.ndarray]
    wrench: dict[str, np.ndarray]
    whitening: dict[str, np.ndarray]
    sensor_sigma: dict[str, tuple[float, float]] | None = None


@dataclass(frozen=True)
class _Scales:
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


def action_scales(obs: ActionObservation, config: EstimatorConfig, reach: dict[str, float]) -> _Scales:
    """How far sensor noise moves a contact point (m) and a force direction (rad), added in quadrature.

    For a point force ``f`` at ``r`` (in E) the measured line of action passes the
    true contact at about ``sqrt(sigma_T^2 + (|r| sigma_F)^2) / |f|`` and turns by
    ``sigma_F / |f|``. ``|r|`` is not known before the contact is, so ``reach``
    (arm -> m, the farthest the object reaches from E) bounds it.
    """
    base_friction = None if config.friction_angle_sigma_deg is None else np.deg2rad(config.friction_angle_sigma_deg)
    if not obs.sensor_sigma:
        zeros = {arm: 0.0 for arm in ARMS}
        return _Scales(config.scale_contact, config.scale_force, {arm: base_friction for arm in ARMS},
                       zeros, zeros, zeros)
    contact2, force2, friction, offset = config.scale_contact**2, config.scale_force**2, {}, {}
    torque_term, force_term = {}, {}
    for arm in ARMS:
        sigma_f, sigma_t = obs.sensor_sigma[arm]
        f = max(float(np.linalg.norm(obs.wrench[arm][:3])), 1e-9)
        lever = reach[arm]
        offset[arm] = float(np.sqrt(sigma_t**2 + (lever * sigma_f) ** 2) / f)
        torque_term[arm], force_term[arm] = sigma_t / f, sigma_f / f
        contact2 += offset[arm] ** 2
        force2 += 3 * sigma_f**2
        friction[arm] = None if base_friction is None else float(np.hypot(base_friction, sigma_f / f))
    return _Scales(float(np.sqrt(contact2)), float(np.sqrt(force2)), friction, offset, torque_term, force_term)


@dataclass
class ObjectSetup:
    """One arm's object as the estimator needs it."""

    geometry: ObjectGeometry
    prior: PoseBox
    finger_points_E: np.ndarray
    pad_points_E: np.ndarray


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


@dataclass
class _Evaluation:
    states: dict[str, cpf.ClpState]
    pair_t: np.ndarray  # (P,) indices into the tool population
    pair_p: np.ndarray
    score_c: np.ndarray  # S_C (Eq. 6) per pair, no memory
    score_opp: np.ndarray  # S_OPP (Eq. 7) per pair
    contact_E: dict[str, np.ndarray]  # (n, 3) per OPP


def whitening_from_covariance(cov: np.ndarray) -> np.ndarray:
    """``Sigma^{-1/2}`` of a ``(6, 6)`` covariance (symmetric positive definite)."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.any(vals <= 0) or not np.all(np.isfinite(vals)):
        raise EpisodeError("sensor_covariance: not positive definite")
    return (vecs / np.sqrt(vals)) @ vecs.T


def default_whitening(config: EstimatorConfig) -> np.ndarray:
    """Whitening for ``Sigma_m = diag(sigma_F^2 I, sigma_T^2 I)`` from the configuration."""
    return np.diag([1 / config.sigma_force] * 3 + [1 / config.sigma_torque] * 3)


class MultiScope:
    """The MultiSCOPE estimator for one tool and one probe.

    Args:
        objects: arm ("tool", "probe") -> :class:`ObjectSetup`.
        config: all constants; ``config.seed`` seeds every random choice.
    """

    def __init__(self, objects: dict[str, ObjectSetup], config: EstimatorConfig):
        self.objects = objects
        self.config = config.validate()
        self.rng = np.random.default_rng(config.seed)
        # How far each object reaches from E over the prior (m), for the noise scales.
        self.reach = {arm: float(np.linalg.norm(obj.geometry.points_O, axis=1).max() + np.hypot(*obj.prior.half_widths[:2]))
                      for arm, obj in objects.items()}
        self.timers: dict[str, float] = {}

    # ------------------------------------------------------------------ stages
    def _timed(self, name: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.timers[name] = self.timers.get(name, 0.0) + (t1 - t0)
        return t1

    def _valid(self, arm: str, poses: np.ndarray) -> np.ndarray:
        obj = self.objects[arm]
        return grasp_valid(pose2d_to_matrix(poses), obj.geometry.sdf, obj.finger_points_E, obj.pad_points_E)

    def sample_prior(self, arm: str, n: int) -> np.ndarray:
        """``n`` grasp-valid poses drawn uniformly from the arm's prior box."""
        box = self.objects[arm].prior
        out = np.empty((0, 3))
        for _ in range(50):
            cand = box.sample(self.rng, max(2 * n, 16))
            out = np.concatenate([out, cand[self._valid(arm, cand)]])
            if len(out) >= n:
                return out[:n]
        if len(out) == 0:
            raise EpisodeError(f"{arm}: no pose in the prior is a valid grasp of {self.objects[arm].geometry.name}")
        return out[self.rng.integers(0, len(out), n)]

    def _noise(self, arm: str, poses: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """The noise model: Gaussian steps, reflected into the prior box; invalid grasps keep their parent."""
        box = self.objects[arm].prior.half_widths
        moved = poses + self.rng.normal(size=poses.shape) * sigma
        moved = np.where(moved > box, 2 * box - moved, moved)
        moved = np.where(moved < -box, -2 * box - moved, moved)
        moved = np.clip(moved, -box, box)
        ok = self._valid(arm, moved)
        return np.where(ok[:, None], moved, poses)

    def _sigma(self, arm: str, action: int, step: int, gain: float) -> np.ndarray:
        c = self.config
        start = np.maximum(np.array(c.noise_initial) * c.noise_action_decay**action, c.noise_final)
        frac = step / max(1, c.scope_steps - 2)
        sigma = start * (np.array(c.noise_final) / start) ** min(frac, 1.0) * gain
        return sigma * (c.probe_noise_ratio if arm == "probe" else 1.0)

    def _evaluate(self, obs: ActionObservation, poses: dict[str, np.ndarray], clp_idx: dict[str, np.ndarray],
                  cpf_steps: int, memory_entries: list[dict], error_min: dict[str, float]) -> _Evaluation:
        c = self.config
        n = poses["tool"].shape[0]
        scales = action_scales(obs, c, self.reach)
        t0 = time.perf_counter()
        states, tops, eps, mem, valid, contact_E = {}, {}, {}, {}, {}, {}
        for arm in ARMS:
            geo = self.objects[arm].geometry
            E_T_O = pose2d_to_matrix(poses[arm])
            state = cpf.cpfgrasp(geo, E_T_O, clp_idx[arm], obs.wrench[arm], obs.whitening[arm], c, self.rng, cpf_steps,
                                 friction_sigma=scales.friction[arm])
            states[arm] = state
            pts_E, f_E, s = cpf.top_clps(state, c.top_k_clp)
            W_T_E = obs.W_T_E[arm]
            tops[arm] = (transform_points(W_T_E, pts_E), rotate_vectors(W_T_E, f_E), s)
            eps[arm] = state.wrench_error
            contact_E[arm] = cpf.contact_estimate(state)
            valid[arm] = self._valid(arm, poses[arm])
            mem[arm] = np.zeros(n)
            active = [m for m in memory_entries if m["active"] and arm in m.get("cloud", {})]
            if c.losses.memory and c.memory_mode in ("cloud", "both") and active:
                cloud_pts = np.concatenate([m["cloud"][arm][0] for m in active])
                cloud_w = np.concatenate([m["cloud"][arm][1] for m in active])
                mem[arm] = L.memory_loss(cloud_pts, cloud_w, E_T_O, geo.sdf) / c.scale_memory
            finite = eps[arm][valid[arm]]
            if len(finite):
                error_min[arm] = min(error_min[arm], float(finite.min()))
        t0 = self._timed("cpfgrasp", t0)

        # Cheap losses for every tool x probe combination.
        cheap = np.zeros((n, n))
        if c.losses.contact:
            cheap += L.pairwise_contact_loss(tops["tool"][0], tops["tool"][2], tops["probe"][0], tops["probe"][2]) / scales.contact_scale(
                {arm: np.linalg.norm(contact_E[arm], axis=1) for arm in ARMS}, c.scale_contact)
        if c.losses.force:
            cheap += L.pairwise_force_loss(tops["tool"][1], tops["tool"][2], tops["probe"][1], tops["probe"][2]) / scales.force
        if c.losses.wrench:
            lw_t = L.wrench_loss(eps["tool"], error_min["tool"]) / c.scale_wrench
            lw_p = L.wrench_loss(eps["probe"], error_min["probe"]) / c.scale_wrench
            cheap += lw_t[:, None] + lw_p[None, :]
        memory = mem["tool"][:, None] + mem["probe"][None, :]
        if c.losses.memory and c.memory_mode in ("lines", "both"):
            memory = memory + self._line_memory(poses, memory_entries)
        invalid = ~(valid["tool"][:, None] & valid["probe"][None, :])
        ranked = np.where(invalid, np.inf, cheap + memory)

        # The best combinations, and the carried (aligned) pairs, get L_P as well.
        m = min(c.n_pairs_scored, n * n)
        best = np.argpartition(ranked.ravel(), m - 1)[:m]
        flat = np.unique(np.concatenate([best, np.arange(n) * n + np.arange(n)]))
        pair_t, pair_p = np.divmod(flat, n)
        score_c = cheap[pair_t, pair_p].copy()
        if c.losses.penetration:
            score_c += self._penetration(obs, poses, contact_E, pair_t, pair_p) / c.scale_penetration
        score_c = np.where(invalid[pair_t, pair_p], np.inf, score_c)
        score_opp = score_c + memory[pair_t, pair_p]
        self._timed("pair_losses", t0)
        return _Evaluation(states, pair_t, pair_p, score_c, score_opp, contact_E)

    def _line_memory(self, poses: dict[str, np.ndarray], entries: list[dict]) -> np.ndarray:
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
            scales = entry["scales"]
            for arm in ARMS:
                sigma = scales.friction[arm]
                geo = self.objects[arm].geometry
                r0, d = entry["lines"][arm]
                # A noisy line is known only to within its sideways offset: it must enter
                # the object grown by twice that (a thin probe tip would be missed otherwise).
                pts_E, angle, hit = L.line_entry_points(r0, d, pose2d_to_matrix(poses[arm]), geo.sdf,
                                                        geo.center_O, geo.radius, normal_at=geo.normal_at,
                                                        inflate=2.0 * scales.line_offset[arm])
                if sigma is not None:
                    cost = 0.5 * (np.nan_to_num(angle) / sigma) ** 2
                else:
                    cost = np.where(np.nan_to_num(angle) > cone, c.line_miss_penalty, 0.0)
                # Capped: one line that no pose explains (an outlier) costs no more than a miss.
                own[arm] = np.where(hit, np.minimum(cost, c.line_miss_penalty), c.line_miss_penalty)
                points_W[arm] = np.where(hit[:, None], transform_points(entry["W_T_E"][arm], pts_E[:, None, :])[:, 0], 0.0)
                levers[arm] = np.where(hit, np.linalg.norm(np.nan_to_num(pts_E), axis=1), 0.0)
            gap = np.linalg.norm(points_W["tool"][:, None, :] - points_W["probe"][None, :, :], axis=-1)
            gap = gap / scales.contact_scale(levers, c.scale_contact)
            both_hit = np.isfinite(own["tool"])[:, None]  # misses already carry their penalty
            total += np.minimum(np.where(both_hit, gap, 0.0), c.line_miss_penalty) + own["tool"][:, None] + own["probe"][None, :]
        return total

    def _penetration(self, obs: ActionObservation, poses: dict[str, np.ndarray], contact_E: dict[str, np.ndarray],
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

    # ------------------------------------------------------------------ the filter
    def run(self, observations: list[ActionObservation],
            on_action: Callable[[int, ActionEstimate], None] | None = None) -> list[ActionEstimate]:
        """Run MultiSCOPE over the actions in order; returns one estimate per action."""
        c = self.config
        n = c.n_opp
        n_elite = max(1, int(round(c.elite_fraction * n)))
        n_fresh = max(0, c.n_opp_search - n)
        # The first action starts from the fresh draws alone (n_opp of them when there are none).
        poses = {arm: self.sample_prior(arm, n) if n_fresh == 0 else np.zeros((0, 3)) for arm in ARMS}
        memory: list[dict] = []  # one entry per finished action: lines of action, contact cloud, active flag
        carried_contacts: dict[str, np.ndarray] | None = None
        score_c_last: float | None = None
        results = []
        for a, obs in enumerate(observations):
            t_action = time.perf_counter()
            self.timers = {}
            error_min = {arm: np.inf for arm in ARMS}
            # Each action's first step also scores fresh draws from the prior, so a mode
            # the population lost (or never found) can come back if it fits all the
            # measurements so far; resampling returns the population to n_opp.
            if n_fresh:
                poses = {arm: np.concatenate([poses[arm], self.sample_prior(arm, n_fresh)]) for arm in ARMS}
            if a == 0:
                self.initial_poses = {arm: p.copy() for arm, p in poses.items()}
            clp_idx = {arm: cpf.initial_clps(self.objects[arm].geometry, len(poses[arm]), c, self.rng) for arm in ARMS}
            gain, dropped = 1.0, False
            for i in range(c.scope_steps):
                ev = self._evaluate(obs, poses, clp_idx, c.cpf_steps_first if i == 0 else c.cpf_steps, memory, error_min)
                t0 = time.perf_counter()
                if i == 0:
                    score = ev.score_c
                    aligned = (ev.pair_t == ev.pair_p) & (ev.pair_t < n)  # the pairs carried in
                    if a > 0 and carried_contacts is not None:
                        s_aligned = ev.score_c[aligned]
                        order = ev.pair_t[aligned]
                        w = _weights(s_aligned)
                        memory[a - 1]["cloud"] = {arm: (carried_contacts[arm][order], w) for arm in ARMS}
                        score_c0 = float(np.mean(s_aligned[np.isfinite(s_aligned)])) if np.isfinite(s_aligned).any() else np.inf
                        if score_c_last is not None and score_c0 > c.delta_c * max(score_c_last, 1.0):
                            memory[a - 1]["active"] = False
                            gain, dropped = c.dropout_noise_gain, True
                else:
                    score = ev.score_opp
                last = i + 1 == c.scope_steps
                if not last:
                    poses, clp_idx = self._resample(ev, score, poses, n, n_elite, a, i, gain)
                self._timed("resample_noise", t0)
            # Last step: the estimate, and the top pairs carried to the next action unperturbed.
            estimate = self._estimate(ev, score, poses, obs, time.perf_counter() - t_action, dropped)
            order = np.argsort(score, kind="stable")[:n]
            order = np.resize(order, n)
            new_poses = {"tool": poses["tool"][ev.pair_t[order]], "probe": poses["probe"][ev.pair_p[order]]}
            carried_contacts = {"tool": ev.contact_E["tool"][ev.pair_t[order]], "probe": ev.contact_E["probe"][ev.pair_p[order]]}
            finite = ev.score_c[order][np.isfinite(ev.score_c[order])]
            score_c_last = float(np.mean(finite)) if len(finite) else None
            poses = new_poses
            memory.append({"action": a, "active": True, "W_T_E": obs.W_T_E, "scales": action_scales(obs, c, self.reach),
                           "lines": {arm: L.line_of_action(obs.wrench[arm]) for arm in ARMS}})
            results.append(estimate)
            if on_action is not None:
                on_action(a, estimate)
        return results

    def _resample(self, ev: _Evaluation, score: np.ndarray, poses: dict[str, np.ndarray], n: int, n_elite: int,
                  action: int, step: int, gain: float):
        order = np.argsort(score, kind="stable")
        elite = order[:n_elite]
        weights = _weights(score)
        drawn = systematic_resample(weights, self.rng)
        drawn = drawn[self.rng.permutation(len(drawn))][: n - n_elite]
        if len(drawn) < n - n_elite:
            drawn = np.resize(drawn, n - n_elite)
        chosen = np.concatenate([elite, drawn])
        new_poses, new_idx = {}, {}
        for arm, parents in (("tool", ev.pair_t[chosen]), ("probe", ev.pair_p[chosen])):
            p = poses[arm][parents]
            noised = self._noise(arm, p[n_elite:], self._sigma(arm, action, step, gain))
            new_poses[arm] = np.concatenate([p[:n_elite], noised])
            new_idx[arm] = ev.states[arm].idx[parents]
        return new_poses, new_idx

    def _estimate(self, ev: _Evaluation, score: np.ndarray, poses: dict[str, np.ndarray], obs: ActionObservation,
                  runtime: float, dropped: bool) -> ActionEstimate:
        w = _weights(score)
        keep = w > 1e-6 * w.max()
        w = w[keep] / w[keep].sum()
        particles = {"tool": poses["tool"][ev.pair_t[keep]], "probe": poses["probe"][ev.pair_p[keep]]}
        best = int(np.argmin(score[keep]))
        out_pose, spread, contact = {}, {}, {}
        for arm in ARMS:
            mean = w @ particles[arm]
            out_pose[arm] = particles[arm][best] if self.config.estimate == "best" else mean
            spread[arm] = np.sqrt(np.maximum(w @ (particles[arm] - mean) ** 2, 0.0))
            idx = (ev.pair_t if arm == "tool" else ev.pair_p)[keep]
            contact[arm] = w @ ev.contact_E[arm][idx]
        return ActionEstimate(out_pose, spread, particles, w, contact, float(np.min(score)), dropped, runtime, dict(self.timers))


def _weights(score: np.ndarray) -> np.ndarray:
    """Normalised ``exp(-S)`` (stable: shifted by the minimum); all-infinite -> uniform."""
    finite = np.isfinite(score)
    if not finite.any():
        return np.full(len(score), 1.0 / len(score))
    w = np.where(finite, np.exp(-(score - score[finite].min())), 0.0)
    return w / w.sum()
