"""Signal kernels for recorded wrenches and joints: noise fits, spikes, stillness, contact windows.

Pure functions over arrays: times ``t`` ``(N,)`` in seconds (increasing), wrenches
``(N, 6)`` ``[F; T]`` (N, N*m), joints ``(N, n)`` (rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

#: MAD -> standard deviation for Gaussian data.
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class NoiseFit:
    """A Gaussian fit of a static window: ``bias`` ``(6,)``, ``covariance`` ``(6, 6)``, ``n`` samples,
    ``n_eff`` the count of independent samples they are worth (lag-1 autocorrelation)."""

    bias: np.ndarray
    covariance: np.ndarray
    n: int
    n_eff: float

    @property
    def sigma(self) -> np.ndarray:
        """``(6,)`` per-axis standard deviations."""
        return np.sqrt(np.diag(self.covariance))


def effective_count(samples: np.ndarray) -> float:
    """How many independent samples ``samples`` ``(N, k)`` are worth: ``N (1 - rho) / (1 + rho)``.

    ``rho`` is the lag-1 autocorrelation averaged over the columns (clipped to
    ``[0, 0.99]``): white noise gives ``N``, a low-passed sensor less.
    """
    x = np.asarray(samples, dtype=float)
    n = x.shape[0]
    if n < 3:
        return float(n)
    x = x - x.mean(axis=0)
    var = (x * x).sum(axis=0)
    ok = var > 0
    if not ok.any():
        return float(n)
    rho = float(np.clip(((x[1:] * x[:-1]).sum(axis=0)[ok] / var[ok]).mean(), 0.0, 0.99))
    return float(n * (1 - rho) / (1 + rho))


def fit_noise(samples: np.ndarray) -> NoiseFit:
    """Bias (mean) and covariance of a static window's wrenches ``(N, 6)`` (N >= 2)."""
    x = np.asarray(samples, dtype=float)
    return NoiseFit(x.mean(axis=0), np.atleast_2d(np.cov(x, rowvar=False)), int(x.shape[0]), effective_count(x))


def robust_sigma(values: np.ndarray) -> np.ndarray:
    """Per-column noise standard deviation ``(k,)`` from the MAD of first differences (contacts barely move it)."""
    d = np.diff(np.asarray(values, dtype=float), axis=0)
    return MAD_TO_SIGMA * np.median(np.abs(d - np.median(d, axis=0)), axis=0) / np.sqrt(2.0)


def find_spike(wrench: np.ndarray, sigma: np.ndarray, spike_force: float, spike_sigmas: float,
               lever: float = 0.1) -> tuple[int, int] | None:
    """The first sample that jumps off its neighbours: ``(index, axis)``, or None.

    A sample is a spike when it differs from the median of the 5 samples around it
    by more than ``max(spike_force, spike_sigmas * sigma)`` on a force axis, or
    ``max(spike_force * lever, spike_sigmas * sigma)`` on a torque axis (``lever`` m).
    A contact ramps up over many samples and follows the median; a glitch does not.
    """
    w = np.asarray(wrench, dtype=float)
    residual = np.abs(w - ndimage.median_filter(w, size=(5, 1), mode="nearest"))
    floor = np.array([spike_force] * 3 + [spike_force * lever] * 3)
    limit = np.maximum(floor, spike_sigmas * np.asarray(sigma, dtype=float))
    bad = np.argwhere(residual > limit)
    if bad.size == 0:
        return None
    i, axis = bad[np.argmin(bad[:, 0])]
    return int(i), int(axis)


def still_mask(t: np.ndarray, q: np.ndarray, window_s: float, tol: float) -> np.ndarray:
    """``(N,)`` bool: the arm is still around each sample (every joint within ``tol`` rad over ``window_s``)."""
    q = np.asarray(q, dtype=float)
    if len(t) < 2:
        return np.ones(len(t), bool)
    dt = float(np.median(np.diff(t)))
    size = max(3, int(round(window_s / max(dt, 1e-9))) | 1)
    spread = ndimage.maximum_filter1d(q, size, axis=0, mode="nearest") - ndimage.minimum_filter1d(q, size, axis=0, mode="nearest")
    return (spread <= tol).all(axis=1)


def runs(t: np.ndarray, mask: np.ndarray, merge_gap_s: float, min_duration_s: float) -> list[tuple[float, float]]:
    """The time spans ``[(start, end)]`` (s) where ``mask`` holds, joined across gaps under ``merge_gap_s``,
    each at least ``min_duration_s`` long."""
    m = np.asarray(mask, bool)
    if not m.any():
        return []
    edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    spans: list[list[float]] = []
    for s, e in zip(starts, ends):
        if spans and t[s] - spans[-1][1] <= merge_gap_s:
            spans[-1][1] = float(t[e])
        else:
            spans.append([float(t[s]), float(t[e])])
    return [(a, b) for a, b in spans if b - a >= min_duration_s]


def overlaps(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> tuple[list[tuple[float, float]], list]:
    """Spans where a span of ``a`` and one of ``b`` overlap, and the spans of either that overlap none."""
    both, lone = [], []
    for s in a:
        hits = [(max(s[0], o[0]), min(s[1], o[1])) for o in b if o[0] < s[1] and s[0] < o[1]]
        both.extend(hits)
        if not hits:
            lone.append(("a", s))
    for o in b:
        if not any(s[0] < o[1] and o[0] < s[1] for s in a):
            lone.append(("b", o))
    return sorted(both), lone


def static_window(t: np.ndarray, ok: np.ndarray, end_time: float, length_s: float) -> tuple[int, int] | None:
    """The latest span of ``length_s`` ending at or before ``end_time`` over which ``ok`` holds throughout.

    Returns:
        Sample indices ``(i0, i1)`` (``t[i0:i1]``), or None when there is no such span.
    """
    t = np.asarray(t, dtype=float)
    bad = np.concatenate([[0], np.cumsum(~np.asarray(ok, bool))])
    ends = np.flatnonzero(t <= end_time)
    if ends.size == 0:
        return None
    i1 = ends + 1  # exclusive end index for windows ending at t[ends]
    i0 = np.searchsorted(t, t[ends] - length_s, side="left")
    long_enough = t[ends] - t[i0] >= 0.9 * length_s
    clean = (bad[i1] - bad[i0]) == 0
    good = np.flatnonzero(long_enough & clean)
    if good.size == 0:
        return None
    k = good[-1]
    return int(i0[k]), int(i1[k])
