"""Choosing pokes for a mesh nobody tuned for: wide, robust faces first, then new directions.

Candidates come from the tool's outline in its mid-plane (the mesh's section at
``y = 0``, where the probe meets it): points every ``spacing`` along the outline,
each pushed along its inward normal (tip pokes), and the outline's convex corners
pressed by the probe's side (flank pokes). Points within ``hand_clearance`` of the
grasp are left out (the fingers are there).

Each time a poke is needed, the candidates are ranked under the current belief:

- **robustness**: the share of the belief's samples under which the probe tip's
  path (the believed line, moved by each sample's tool pose and probe tip offset)
  still meets the tool: a long face square to the push scores 1 under the whole
  prior, a small feature only once the estimate is good;
- **novelty**: how different the push is from the pokes made so far (its
  direction, and where along the face it acts), so that the set spans the
  directions the tool's pose needs: both sides of a face (the tool's offset
  across it against the probe's along its axis), two places on one side (the
  rotation), the other directions (the offset along the face).

A flank poke is offered once three tip pokes have landed, for the probe's
rotation. The score is ``robustness * (0.25 + novelty)``, with robustness below
``min_robustness`` ruled out while anything else passes. The planner then plans
the best candidates in order (:func:`multiscope.planning.plan.plan_poke`).
"""

from __future__ import annotations

import numpy as np

from multiscope.planning.belief import PoseBelief
from multiscope.planning.targets import PokeTarget
from multiscope.transforms import pose2d_to_matrix

SPACING = 0.004  # m between outline candidates
HAND_CLEARANCE = 0.018  # m: no candidate lower than this (O's z) -- the fingers reach to E z = +10 mm
MIN_ROBUSTNESS = 0.8
RAY_BACKOFF = 0.08  # m: the tip path starts this far back along the push


def _outline(mesh) -> list[np.ndarray]:
    """Closed outlines ``(K, 2)`` in (x, z) of the mesh's section at y = 0, counter-clockwise (outward = right of travel)."""
    section = mesh.section(plane_origin=[0.0, 0.0, 0.0], plane_normal=[0.0, 1.0, 0.0])
    if section is None:
        return []
    loops = []
    for entity in section.entities:
        pts = np.asarray(section.vertices[entity.points], dtype=float)[:, [0, 2]]
        if len(pts) < 3:
            continue
        if np.linalg.norm(pts[0] - pts[-1]) > 1e-9:
            pts = np.vstack([pts, pts[:1]])
        x, z = pts[:, 0], pts[:, 1]
        area = 0.5 * np.sum(x[:-1] * z[1:] - x[1:] * z[:-1])
        loops.append(pts if area > 0 else pts[::-1])
    return loops


class TargetChooser:
    """Ranks poke candidates on the tool under a belief (see the module docstring)."""

    def __init__(self, scene, rng: np.random.Generator, *, spacing: float = SPACING,
                 hand_clearance: float = HAND_CLEARANCE, min_robustness: float = MIN_ROBUSTNESS):
        self.scene, self.rng, self.min_robustness = scene, rng, min_robustness
        self.tip_targets, self.flank_targets = self._candidates(scene.tool.mesh, spacing, hand_clearance)
        probe = scene.probe
        tip_z = float(probe.tip[2]) if probe.tip is not None else float(np.asarray(probe.mesh.vertices)[:, 2].max())
        self.flank_height = 0.65 * tip_z

    @staticmethod
    def _candidates(mesh, spacing: float, hand_clearance: float) -> tuple[list[PokeTarget], list[PokeTarget]]:
        tips, corners = [], []
        for loop in _outline(mesh):
            seg = np.diff(loop, axis=0)
            length = np.linalg.norm(seg, axis=1)
            for a, d, L in zip(loop[:-1], seg, length):
                if L < 1e-6:
                    continue
                t = d / L
                outward = np.array([t[1], -t[0]])  # right of travel on a counter-clockwise loop
                for s in np.arange(0.5 * (L % spacing) + 0.5 * spacing, L, spacing) if L > spacing else [0.5 * L]:
                    p = a + s * t
                    if p[1] < hand_clearance:
                        continue
                    tips.append((p, outward))
            # Convex corners: the turn from one edge to the next is to the left (counter-clockwise).
            n_in = np.array([seg[:, 1], -seg[:, 0]]).T / np.maximum(length, 1e-12)[:, None]
            for k in range(len(seg)):
                prev, nxt = seg[k - 1], seg[k]
                turn = prev[0] * nxt[1] - prev[1] * nxt[0]
                if turn <= 1e-12 or loop[k][1] < hand_clearance + 0.01:
                    continue
                bisector = n_in[k - 1] + n_in[k]
                if np.linalg.norm(bisector) < 1e-9:
                    continue
                bisector /= np.linalg.norm(bisector)
                angle = np.arccos(np.clip(n_in[k - 1] @ n_in[k], -1.0, 1.0))
                if angle < np.deg2rad(20.0):
                    continue
                corners.append((loop[k], bisector))
        lift = lambda v: np.array([v[0], 0.0, v[1]])  # noqa: E731
        tip_targets = [PokeTarget(f"face_{i}", lift(p), -lift(n)) for i, (p, n) in enumerate(tips)]
        flank_targets = [PokeTarget(f"corner_{i}", lift(p), -lift(n), flank_height=np.nan, tilt=np.pi / 2)
                         for i, (p, n) in enumerate(corners)]
        return tip_targets, flank_targets

    def robustness(self, targets: list[PokeTarget], beliefs: dict[str, PoseBelief]) -> np.ndarray:
        """``(len(targets),)``: share of belief samples under which the tip's path still meets the tool."""
        if not targets:
            return np.zeros(0)
        mesh = self.scene.tool.mesh
        tool, probe = beliefs["tool"], beliefs["probe"]
        n = max(len(tool.samples), len(probe.samples))
        T_mean = pose2d_to_matrix(tool.mean)
        T_s = pose2d_to_matrix(tool.samples[np.arange(n) % len(tool.samples)])
        # The probe tip's sideways offset (in its plane, across its axis) per sample.
        tip = self.scene.probe.tip if self.scene.probe.tip is not None else np.array([0.0, 0.0, 0.08])
        E_T_mean = pose2d_to_matrix(probe.mean)
        tip_mean = (E_T_mean @ np.append(tip, 1.0))[:3]
        E_T_s = pose2d_to_matrix(probe.samples[np.arange(n) % len(probe.samples)])
        tips_s = (E_T_s @ np.append(tip, 1.0))[:, :3] - tip_mean
        axis = E_T_mean[:3, 2]
        across = np.cross([0.0, 1.0, 0.0], axis)
        lateral = tips_s @ across  # (n,)
        points = np.array([t.point_O for t in targets])
        pushes = np.array([t.push_O for t in targets])
        sideways = np.cross([0.0, 1.0, 0.0], pushes)
        origins_mean = points - RAY_BACKOFF * pushes  # (T, 3) in the believed O
        # In each sample's O: o_s = T_s^-1 T_mean (o + lateral * sideways), d_s = R_s^T R_mean d.
        M = np.linalg.inv(T_s) @ T_mean  # (n, 4, 4)
        o = origins_mean[:, None, :] + lateral[None, :, None] * sideways[:, None, :]  # (T, n, 3)
        o_s = np.einsum("nij,tnj->tni", M[:, :3, :3], o) + M[None, :, :3, 3]
        d_s = np.einsum("nij,tj->tni", M[:, :3, :3], pushes)
        hit = mesh.ray.intersects_any(o_s.reshape(-1, 3), d_s.reshape(-1, 3))
        return hit.reshape(len(targets), n).mean(axis=1)

    @staticmethod
    def novelty(target: PokeTarget, done: list[PokeTarget]) -> float:
        """0 for a repeat of an earlier poke, growing with a new direction or a new place along the face (capped at 2)."""
        if not done:
            return 1.0
        best = np.inf
        for prev in done:
            angle = np.arccos(np.clip(target.push_O @ prev.push_O, -1.0, 1.0)) / (0.5 * np.pi)
            along = np.linalg.norm(np.cross(target.point_O - prev.point_O, prev.push_O)) / 0.04
            best = min(best, angle + min(along, 1.0))
        return float(min(best, 2.0))

    def candidates(self, beliefs: dict[str, PoseBelief], done: list, limit: int = 6) -> list[PokeTarget]:
        """The best ``limit`` targets for the next poke, best first. ``done``: the executed pokes so far."""
        # A poke has landed when the wrists felt it (``measured``): what touched what is the simulator's to know.
        landed = [d.plan.target for d in done if getattr(d, "measured", True)]
        tried = [d.plan.target for d in done]
        pool = list(self.tip_targets)
        if sum(t.kind == "tip" for t in landed) >= 3 and not any(t.kind == "flank" for t in landed):
            pool += [PokeTarget(t.name, t.point_O, t.push_O, self.flank_height, t.tilt) for t in self.flank_targets]
        robust = self.robustness(pool, beliefs)
        novelty = np.array([self.novelty(t, tried) for t in pool])
        score = robust * (0.25 + novelty)
        if (robust >= self.min_robustness).any():
            score = np.where(robust >= self.min_robustness, score, -1.0)
        # A flank poke, once offered, goes first when robust: it is what the probe's rotation needs.
        score = score + np.array([2.0 if t.kind == "flank" else 0.0 for t in pool]) * (robust >= self.min_robustness)
        # Ties (a long face gives many equal candidates) are broken at random, seeded.
        order = np.lexsort((self.rng.random(len(pool)), -score))
        return [pool[i] for i in order[:limit]]


class RandomChooser(TargetChooser):
    """A baseline: any candidate the belief predicts to touch (robustness above ``min_robustness``), at random."""

    def candidates(self, beliefs: dict[str, PoseBelief], done: list, limit: int = 6) -> list[PokeTarget]:
        pool = list(self.tip_targets) + [PokeTarget(t.name, t.point_O, t.push_O, self.flank_height, t.tilt)
                                         for t in self.flank_targets]
        robust = self.robustness(pool, beliefs)
        ok = np.flatnonzero(robust >= self.min_robustness) if (robust >= self.min_robustness).any() \
            else np.argsort(-robust)[:limit]
        return [pool[i] for i in self.rng.permutation(ok)[:limit]]
