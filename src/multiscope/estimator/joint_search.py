"""The global search over both poses against every poke at once (cross-entropy on a profile cost).

The particle filter takes the pokes one at a time: each action's SCOPE steps resample
around the pairs the earlier actions left, so under sensor noise it keeps the answer
of the pokes it saw first, and the joint refinement can only polish the modes it is
handed (its basin is a few millimetres wide: the cones and the surfaces change in
steps between facets). Measured on recorded honest pokes, in most noisy misses the
pokes fit the true poses better than the estimate (docs/estimator.md, "The global
search"). This stage searches the six pose numbers directly against the joint cost of
every poke so far, and hands its best distinct modes to the refinement as starts.

**The profile cost** of a candidate pair of poses is what is left of the refinement's
whitened cost (:class:`multiscope.estimator.line_model.LineModel`) when each poke's contact
is chosen at its best, cheaply:

1. every contact is a sample of the probe's surface (the probe pokes; its samples are
   thinned to ``joint_search_sample_spacing``); the ``joint_search_line_shortlist``
   samples nearest both arms' measured lines of action (whitened by each line's
   spread) are kept, without placing every sample in the world: a sample's line rows
   are a 4 x 3 matrix per candidate times the sample;
2. for those, the tool's signed distance; the ``joint_search_contact_shortlist`` best by
   lines and surface are each slid by one linear least-squares step (both lines, both
   surfaces linearised, the step held to ``joint_search_slide_sigma``), which takes the
   samples' spacing out;
3. at each slid contact, exactly: both lines and both surfaces; at the
   ``joint_search_cone_shortlist`` best, both friction cones too (the configured ``refine_cone``); the one with the lowest
   cost is the poke's contact;
4. each poke's cost through the refinement's soft-L1 loss, summed over the pokes, plus
   a penalty for probe points inside the tool at any poke.

**The search** is the cross-entropy method: ``joint_search_candidates`` pairs (the
starts given, the rest drawn from the prior box), then per iteration the best
``joint_search_elite_fraction`` are kept and the rest redrawn around them with a
Gaussian whose spread shrinks from ``joint_search_spread_first`` to ``_last`` of the prior
half-widths. Its best distinct pairs are the modes. Only the elite matter between
iterations, and the worst elite cost is known: a redrawn pair whose cost over its first
pokes is already above it is not evaluated at the rest (a third of a trial's poke
evaluations; the same search, to the bit).

The cost is evaluated for hundreds of candidates at once (numpy over candidates x
samples x pokes), which is what makes the search fast. The library alternative is
``scipy.optimize.differential_evolution(vectorized=True, init=...)``; the
cross-entropy loop is written here (twenty lines) because its budget is fixed
(iterations x candidates, so an update's time is known), it narrows around the
elites at a set rate, and a redraw that is no valid grasp keeps its parent, which
differential evolution's bound constraints cannot express.

Nothing here reads a true pose: it sees the same observations as the filter.
"""

from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

from multiscope.arms import ARMS
from multiscope.estimator import profile_kernel
from multiscope.estimator.line_model import LineModel
from multiscope.models.sdf import signed_distance
from multiscope.transforms import rot_y

def _translation(poses: np.ndarray) -> np.ndarray:
    """``(K, 3)`` poses ``[x, z, theta]`` -> ``(K, 3)`` their translations in E."""
    return np.stack([poses[:, 0], np.zeros(len(poses)), poses[:, 1]], axis=1)


def _rotate(R: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``R (K, 3, 3)`` applied to each of ``points (K, P, 3)`` (a batched matmul: faster than einsum here)."""
    return np.matmul(points, np.swapaxes(R, 1, 2))


class PokeProfile:
    """The profile cost of candidate pose pairs against every poke (see the module docstring).

    Args:
        objects: arm -> :class:`~multiscope.estimator.multiscope.ObjectSetup`.
        observations: the :class:`~multiscope.estimator.observations.ActionObservation` s so far.
        config: the :class:`~multiscope.estimator.config.EstimatorConfig`.
    """

    def __init__(self, objects: dict, observations: list, config, compiled: bool = True, free_space=None):
        self.objects, self.config, self.compiled, self.free_space = objects, config, compiled, free_space
        self.lines = LineModel(objects, observations, config)  # lines, their spreads, forces, frames
        self.n = len(observations)
        geo = objects["probe"].geometry
        cells = np.floor(geo.points_O / config.joint_search_sample_spacing).astype(np.int64)
        keep = np.sort(np.unique(cells, axis=0, return_index=True)[1])
        self.samples, self.normals = geo.points_O[keep], geo.normals_O[keep]
        self.probe_points = geo.points_O[::max(1, len(geo.points_O) // config.joint_search_penetration_points)]
        # Per poke, both lines' rows: a W point p has whitened rows B p - offset (as the refinement's).
        lines = self.lines
        self.line_matrix = [np.concatenate([lines.line_basis[arm][i] / lines.line_sigma[arm][i] for arm in ARMS])
                            for i in range(self.n)]  # (4, 3) each
        self.line_offset = [np.concatenate([lines.line_basis[arm][i] @ lines.line_point[arm][i] / lines.line_sigma[arm][i]
                                            for arm in ARMS]) for i in range(self.n)]  # (4,) each

    def cost(self, poses: dict[str, np.ndarray], contacts: bool = False, bound: float | None = None):
        """``(K,)`` the profile cost of the pairs ``poses`` (arm -> ``(K, 3)``); with ``contacts``, also each
        poke's chosen contact, ``(n, K, 3)`` in W.

        With ``bound``, a pair whose cost over the pokes so far is already above it is not evaluated at the
        later pokes, and its cost is ``inf`` (every term is >= 0, so its full cost is above ``bound`` too).
        The others' costs are the same to the bit: each pair's cost is its own, summed in the same order.
        """
        c = self.config
        K = len(poses["tool"])
        R_p = rot_y(poses["probe"][:, 2])
        t_p = _translation(poses["probe"])
        R_t_T = np.swapaxes(rot_y(poses["tool"][:, 2]), 1, 2)
        t_t = _translation(poses["tool"])
        total = np.zeros(K)
        chosen = np.full((self.n, K, 3), np.nan)  # a pair left out (bound) keeps NaN at its later pokes
        alive = np.arange(K)  # the pairs still evaluated
        frames = (R_p, t_p, R_t_T, t_t)
        for i in range(self.n):
            contact, poke_cost = self._poke(i, *frames)
            # 4. The refinement's soft-L1 loss, here on each poke's cost: f^2 (sqrt(1 + 2 cost / f^2) - 1), so a
            # poke that no pose explains pulls with a bounded force.
            f2 = c.refine_robust_scale**2
            total[alive] += f2 * (np.sqrt(1.0 + 2.0 * poke_cost / f2) - 1.0)
            chosen[i, alive] = contact
            if bound is not None:
                within = total[alive] <= bound
                if not within.all():
                    alive = alive[within]
                    frames = tuple(f[within] for f in frames)
                if len(alive) == 0:
                    break
        if len(alive) < K:
            poses = {arm: poses[arm][alive] for arm in ARMS}
        if len(alive):
            total[alive] += c.joint_search_penetration_weight * self.penetration(poses)
            if self.free_space is not None:
                total[alive] += self.free_space.cost(poses)
        if len(alive) < K:
            out = np.full(K, np.inf)
            out[alive] = total[alive]
            total = out
        return (total, chosen) if contacts else total

    def _poke(self, i: int, R_p, t_p, R_t_T, t_t):
        """Poke ``i``'s chosen contact ``(K, 3)`` (W) and its cost ``(K,)`` for the pairs with these frames:
        steps 1-3, the friction cones at the ``joint_search_cone_shortlist`` best slid contacts included."""
        c, lines = self.config, self.lines
        K = len(R_p)
        rows = np.arange(K)
        contact_W, contact_O, poke_cost = self._contacts(i, R_p, t_p, R_t_T, t_t)
        n_cone = poke_cost.shape[1]
        # 3. (continued) Both friction cones at the joint_search_cone_shortlist best slid contacts; the best is
        # the poke's contact.
        frames = {"tool": R_t_T, "probe": np.swapaxes(R_p, 1, 2)}
        for arm, R_T in frames.items():
            force_O = np.repeat(R_T @ lines.force_E[arm][i], n_cone, axis=0)
            beyond = self.objects[arm].geometry.cone_excess(contact_O[arm].reshape(-1, 3), force_O,
                                                            np.arctan(c.mu), smooth=c.refine_cone == "smooth")
            poke_cost = poke_cost + 0.5 * (beyond.reshape(K, n_cone) / lines.angle_sigma[arm][i]) ** 2
        pick = np.argmin(poke_cost, axis=1)
        return contact_W[rows, pick], poke_cost[rows, pick]

    def _contacts(self, i: int, R_p, t_p, R_t_T, t_t):
        """Steps 1-3 (without the cones) at poke ``i``: each candidate's ``joint_search_cone_shortlist`` best
        slid contacts, ``(K, n, 3)`` in W, the same in each object's O (arm -> ``(K, n, 3)``), and their cost
        of both lines and both surfaces ``(K, n)``. Compiled (:mod:`multiscope.estimator.profile_kernel`)
        where it can be, else :meth:`_contacts_numpy`, the reference."""
        if not (self.compiled and profile_kernel.available(self.objects)):
            return self._contacts_numpy(i, R_p, t_p, R_t_T, t_t)
        c, lines = self.config, self.lines
        E_R_Wp, E_t_Wp = lines.E_R_W["probe"][i], lines.E_t_W["probe"][i]
        E_R_Wt, E_t_Wt = lines.E_R_W["tool"][i], lines.E_t_W["tool"][i]
        R_p_T = np.swapaxes(R_p, 1, 2)
        # A probe sample p lies in W at A p + a; a W point x in the tool's O at C x + c, the probe's at D x + d.
        A = E_R_Wp.T @ R_p
        a = t_p @ E_R_Wp + E_t_Wp
        C = R_t_T @ E_R_Wt
        c_ = -np.einsum("kij,kj->ki", R_t_T, E_R_Wt @ E_t_Wt + t_t)
        D = R_p_T @ E_R_Wp
        d = -np.einsum("kij,kj->ki", R_p_T, E_R_Wp @ E_t_Wp + t_p)
        contact, tool_O, probe_O, cost = profile_kernel.poke_contacts(
            self.samples, self.normals, A, a, C, c_, D, d, self.line_matrix[i], self.line_offset[i],
            sigma_s=c.refine_surface_sigma, slide_sigma=c.joint_search_slide_sigma,
            n_line=c.joint_search_line_shortlist, n_contact=c.joint_search_contact_shortlist,
            n_cone=c.joint_search_cone_shortlist, tool_sdf=self.objects["tool"].geometry.sdf,
            probe_sdf=self.objects["probe"].geometry.sdf)
        return contact, {"tool": tool_O, "probe": probe_O}, cost

    def _contacts_numpy(self, i: int, R_p, t_p, R_t_T, t_t):
        """:meth:`_contacts` in numpy, over all candidates at once (the compiled kernel's reference)."""
        c, lines = self.config, self.lines
        K = len(R_p)
        sigma_s = c.refine_surface_sigma
        rows = np.arange(K)[:, None]
        W_R_Ep, W_t_Ep = lines.E_R_W["probe"][i].T, lines.E_t_W["probe"][i]
        B, offset = self.line_matrix[i], self.line_offset[i]
        line_rows = self.line_rows(R_p, t_p, i)
        line_cost = np.einsum("krp,krp->kp", line_rows, line_rows)
        L = min(c.joint_search_line_shortlist, line_cost.shape[1])
        near = np.argpartition(line_cost, L - 1, axis=1)[:, :L]
        line_cost = line_cost[rows, near]
        points_W = _rotate(R_p, self.samples[near]) + t_p[:, None]
        points_W = points_W @ W_R_Ep.T + W_t_Ep
        normals_W = _rotate(R_p, self.normals[near]) @ W_R_Ep.T
        # 2. The tool's surface there; the best few slid by one linear step.
        E_R_Wt, W_t_Et = lines.E_R_W["tool"][i], lines.E_t_W["tool"][i]
        tool_O = _rotate(R_t_T, (points_W - W_t_Et) @ E_R_Wt.T - t_t[:, None])
        distance = signed_distance(self.objects["tool"].geometry.sdf, tool_O.reshape(-1, 3)).reshape(K, L)
        m = min(c.joint_search_contact_shortlist, L)
        best = np.argpartition(line_cost + (distance / sigma_s) ** 2, m - 1, axis=1)[:, :m]
        q, n_W = points_W[rows, best], normals_W[rows, best]
        d_t, grad_O = self.objects["tool"].geometry.sdf(tool_O[rows, best].reshape(-1, 3))
        grad_W = _rotate(np.swapaxes(R_t_T, 1, 2), grad_O.reshape(K, m, 3)) @ E_R_Wt  # R_t grad, then to W
        J = np.concatenate([np.broadcast_to(B, (K, m, 4, 3)), grad_W[:, :, None] / sigma_s,
                            n_W[:, :, None] / sigma_s], axis=2)  # (K, m, 6, 3)
        r0 = np.concatenate([q @ B.T - offset,
                             d_t.reshape(K, m, 1) / sigma_s, np.zeros((K, m, 1))], axis=2)
        H = np.einsum("kmri,kmrj->kmij", J, J) + np.eye(3) / c.joint_search_slide_sigma**2
        step = -np.linalg.solve(H, np.einsum("kmri,kmr->kmi", J, r0)[..., None])[..., 0]
        slid = (q + step).reshape(K * m, 3)
        line_res = slid @ B.T - offset
        poke_cost = 0.5 * np.sum(line_res**2, axis=1).reshape(K, m)
        # 3. At each slid contact, exactly: both surfaces (exact, not the linear step's prediction: at an
        # edge the step's tangent plane runs off the object); the joint_search_cone_shortlist best are kept.
        frames = {"tool": (R_t_T, t_t), "probe": (np.swapaxes(R_p, 1, 2), t_p)}
        slid_O = {}
        for arm, (R_T, t) in frames.items():
            local = ((slid - lines.E_t_W[arm][i]) @ lines.E_R_W[arm][i].T).reshape(K, m, 3) - t[:, None]
            slid_O[arm] = _rotate(R_T, local)
            distance = signed_distance(self.objects[arm].geometry.sdf, slid_O[arm].reshape(-1, 3)).reshape(K, m)
            poke_cost = poke_cost + 0.5 * (distance / sigma_s) ** 2
        n_cone = min(c.joint_search_cone_shortlist, m)
        top = np.argpartition(poke_cost, n_cone - 1, axis=1)[:, :n_cone]  # (K, n_cone)
        poke_cost = poke_cost[rows, top]
        kept = slid.reshape(K, m, 3)[rows, top]
        return kept, {arm: slid_O[arm][rows, top] for arm in frames}, poke_cost

    def line_rows(self, R_p: np.ndarray, t_p: np.ndarray, i: int) -> np.ndarray:
        """``(K, 4, P)`` both lines' whitened rows (as the refinement's) of every probe sample at poke ``i``, for
        probe rotations ``R_p (K, 3, 3)`` and translations ``t_p (K, 3)``.

        ``B (W_R_E (R_p p + t_p) + W_t_E) - offset = M_k p + b_k``: one ``4 x 3`` matrix per candidate
        times the samples, without placing every sample in the world.
        """
        W_R_E, W_t_E = self.lines.E_R_W["probe"][i].T, self.lines.E_t_W["probe"][i]
        B = self.line_matrix[i]
        M = np.einsum("rj,jl,klm->krm", B, W_R_E, R_p)
        b = t_p @ (B @ W_R_E).T + (B @ W_t_E - self.line_offset[i])
        return M @ self.samples.T + b[:, :, None]

    def penetration(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        """``(K,)`` the probe's points inside the tool, summed over pokes, in units of
        ``joint_search_penetration_tolerance`` beyond it."""
        lines = self.lines
        K = len(poses["tool"])
        R_p, t_p = rot_y(poses["probe"][:, 2]), _translation(poses["probe"])
        R_t_T, t_t = np.swapaxes(rot_y(poses["tool"][:, 2]), 1, 2), _translation(poses["tool"])
        out = np.zeros(K)
        tolerance = self.config.joint_search_penetration_tolerance
        compiled = self.compiled and profile_kernel.available(self.objects)
        for i in range(self.n):
            # tool O <- probe O: R_t^T (C (R_p p + t_p) + s - t_t), C = E_R_Wt W_R_Ep, s = E_R_Wt (W_t_Ep - W_t_Et)
            C = lines.E_R_W["tool"][i] @ lines.E_R_W["probe"][i].T
            s = lines.E_R_W["tool"][i] @ (lines.E_t_W["probe"][i] - lines.E_t_W["tool"][i])
            shift = np.einsum("kij,kj->ki", R_t_T, t_p @ C.T + s - t_t)
            if compiled:
                profile_kernel.add_penetration(out, self.probe_points, R_t_T @ C @ R_p, shift, tolerance=tolerance,
                                               tool_sdf=self.objects["tool"].geometry.sdf)
                continue
            points = np.swapaxes(R_t_T @ C @ R_p @ self.probe_points.T, 1, 2) + shift[:, None]
            depth = -signed_distance(self.objects["tool"].geometry.sdf, points.reshape(-1, 3)).reshape(K, -1)
            out += np.sum(np.maximum(depth - tolerance, 0.0), axis=1) / tolerance
        return out


def joint_search(objects: dict, observations: list, config, rng: np.random.Generator,
                 starts: list[dict[str, np.ndarray]], sample_prior: Callable[[str, int, np.random.Generator], np.ndarray],
                 valid: Callable[[str, np.ndarray], np.ndarray], free_space=None) -> list[dict[str, np.ndarray]]:
    """The best distinct pose pairs (arm -> ``(3,)``) of a cross-entropy search on :class:`PokeProfile`, best first.

    Args:
        starts: pairs to include in the first population (the filter's modes, the last estimate).
        sample_prior: ``(arm, n, rng) -> (n, 3)`` grasp-valid draws from the arm's prior box.
        valid: ``(arm, (n, 3)) -> (n,)`` whether each pose is a valid grasp (an invalid draw keeps its parent).
        free_space: the misses' :class:`~multiscope.estimator.free_space.FreeSpace`, whose cost joins the profile's.
    Returns:
        At most ``config.joint_search_modes`` pairs, apart by ``config.mode_separation`` in either object.
    """
    if not observations:
        return []
    c = config
    profile = PokeProfile(objects, observations, c, free_space=free_space)
    K = c.joint_search_candidates
    starts = starts[:K]
    half = {arm: objects[arm].prior.half_widths for arm in ARMS}
    population = {arm: np.concatenate([np.array([s[arm] for s in starts]).reshape(-1, 3),
                                       sample_prior(arm, K - len(starts), rng)]) for arm in ARMS}
    n_elite = max(1, int(round(c.joint_search_elite_fraction * K)))
    first, last = c.joint_search_spread_first, c.joint_search_spread_last
    # The elite carry their costs over: the cost of a pair does not depend on the others evaluated with it,
    # so only the redrawn are evaluated (the same numbers as evaluating all, a tenth fewer evaluations).
    cost = profile.cost(population)
    for it in range(c.joint_search_iterations):
        order = np.argsort(cost, kind="stable")
        elite = {arm: population[arm][order[:n_elite]] for arm in ARMS}
        spread = first * (last / first) ** (it / max(1, c.joint_search_iterations - 1))
        parents = rng.integers(0, n_elite, K - n_elite)
        population, redrawn = {}, {}
        for arm in ARMS:
            p = elite[arm][parents]
            moved = np.clip(p + rng.normal(size=p.shape) * half[arm] * spread, -half[arm], half[arm])
            redrawn[arm] = np.where(valid(arm, moved)[:, None], moved, p)
            population[arm] = np.concatenate([elite[arm], redrawn[arm]])
        # Only the n_elite best go on, and the elite's worst cost is already known: a redrawn pair above it
        # is not one of them, and its later pokes need not be evaluated. The last population is ranked in
        # full (its distinct modes may lie beyond its elite).
        bound = cost[order[n_elite - 1]] if it < c.joint_search_iterations - 1 else None
        cost = np.concatenate([cost[order[:n_elite]], profile.cost(redrawn, bound=bound)])
    order = np.argsort(cost, kind="stable")
    return distinct_modes(({arm: population[arm][j].copy() for arm in ARMS} for j in order), c.joint_search_modes,
                          c.mode_separation)


def distinct_modes(pairs: Iterable[dict[str, np.ndarray]], k: int, separation) -> list[dict[str, np.ndarray]]:
    """The first ``k`` of ``pairs`` (best first) that lie apart from every one kept by more than
    ``separation`` (m, m, rad; ``EstimatorConfig.mode_separation``) in either object (the filter's
    modes are chosen the same way)."""
    separation = np.asarray(separation, dtype=float)
    modes: list[dict[str, np.ndarray]] = []
    for pair in pairs:
        if all(max(np.max(np.abs(pair[arm] - m[arm]) / separation) for arm in ARMS) > 1.0 for m in modes):
            modes.append(pair)
            if len(modes) >= k:
                break
    return modes
