"""Particle-filter resampling kernels (pure functions, filterpy-style).

The kernels take weights and return indices; callers index their own particle
arrays (``particles = particles[idx]``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["elite_resample", "log_normalize", "resample_rows", "systematic_resample", "weights_from_scores"]


def log_normalize(log_w: np.ndarray, axis: int = -1) -> np.ndarray:
    """Normalised weights ``exp(log_w) / sum(exp(log_w))``, computed stably.

    The maximum along ``axis`` is subtracted before exponentiating, so log
    weights of any magnitude (e.g. ``-kappa * loss`` with large losses) neither
    overflow nor all underflow to zero.

    Args:
        log_w: log weights (any shape, any additive constant); ``-inf`` marks a
            zero weight.
        axis: the axis along which the weights sum to one.

    Returns:
        Weights, same shape as ``log_w``, non-negative, summing to 1 along ``axis``.

    Raises:
        ValueError: a NaN or ``+inf`` entry, or a slice whose entries are all
            ``-inf`` (no particle has any weight).
    """
    log_w = np.asarray(log_w, dtype=np.float64)
    if np.isnan(log_w).any() or np.isposinf(log_w).any():
        raise ValueError("log_w: expected finite values or -inf, got NaN or +inf")
    if log_w.size == 0:
        return np.zeros_like(log_w)
    top = np.max(log_w, axis=axis, keepdims=True)
    if np.isneginf(top).any():
        raise ValueError("log_w: every entry of a slice is -inf (all weights zero)")
    w = np.exp(log_w - top)
    w /= np.sum(w, axis=axis, keepdims=True)
    return w


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling: one uniform draw, N evenly spaced positions.

    Positions ``u_k = (u + k) / N`` for ``k = 0 .. N-1``, ``u ~ U[0, 1)``, are
    looked up in the cumulative weights; index ``i`` is chosen for the
    positions in ``[C_(i-1), C_i)``. Hence each index appears ``floor(N w_i)``
    or ``ceil(N w_i)`` times (up to the rounding of the cumulative sum), its
    expected count is ``N w_i``, and a zero-weight index never appears. (SCOPE's
    public code stepped its positions off by one, skewing these counts.)

    Args:
        weights: ``(N,)`` non-negative, finite, positive sum (normalised here).
        rng: the random generator that draws ``u``.

    Returns:
        ``(N,)`` int64 indices into ``weights``, sorted ascending.

    Raises:
        ValueError: a bad shape, a negative or non-finite weight, or zero sum.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1:
        raise ValueError(f"weights: expected shape (N,), got {w.shape}")
    n = w.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.all(np.isfinite(w)) or np.any(w < 0.0):
        raise ValueError("weights: expected finite, non-negative values")
    total = w.sum()
    if not total > 0.0:
        raise ValueError("weights: expected a positive sum, got 0")
    cdf = np.cumsum(w / total)
    # Close the cdf at exactly 1 from the last positive weight on, so rounding
    # can neither run past the end nor select a trailing zero-weight index.
    last = int(np.flatnonzero(w > 0.0)[-1])
    cdf[last:] = 1.0
    positions = (rng.random() + np.arange(n)) / n
    idx = np.searchsorted(cdf, positions, side="right")
    return np.minimum(idx, last).astype(np.int64)


def weights_from_scores(score: np.ndarray) -> np.ndarray:
    """Normalised ``exp(-S)`` of ``(N,)`` scores (stable: shifted by the least finite one).

    An infinite score has weight 0; when every score is infinite the weights are uniform.
    """
    finite = np.isfinite(score)
    if not finite.any():
        return np.full(len(score), 1.0 / len(score))
    w = np.where(finite, np.exp(-(score - score[finite].min())), 0.0)
    return w / w.sum()


def elite_resample(score: np.ndarray, n: int, n_elite: int, rng: np.random.Generator) -> np.ndarray:
    """``(n,)`` indices into ``score`` ``(N,)``: the ``n_elite`` best first, then ``n - n_elite`` drawn by weight.

    The elites are the lowest scores in stable order (SCOPE's "preventing divergence").
    The rest are a random subset of a systematic resample of :func:`weights_from_scores`
    (all ``N`` draws shuffled, the first ``n - n_elite`` kept, repeated cyclically when
    ``N < n - n_elite``). Draws from ``rng``: one uniform, then one permutation.
    """
    order = np.argsort(score, kind="stable")
    elite = order[:n_elite]
    drawn = systematic_resample(weights_from_scores(score), rng)
    drawn = drawn[rng.permutation(len(drawn))][: n - n_elite]
    if len(drawn) < n - n_elite:
        drawn = np.resize(drawn, n - n_elite)
    return np.concatenate([elite, drawn])


def resample_rows(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling of every row of ``weights`` ``(n, C)`` at once -> column indices ``(n, C)``.

    Rows must sum to 1. One uniform offset per row; the rows are laid end to end
    (row ``k`` occupies ``[k, k+1)``) so a single ``searchsorted`` serves them all.
    """
    n, c = weights.shape
    cum = np.cumsum(weights, axis=1)
    cum[:, -1] = 1.0
    rows = np.arange(n)[:, None]
    positions = (rng.random((n, 1)) + np.arange(c)) / c
    flat = np.searchsorted((cum + rows).ravel(), (positions + rows).ravel(), side="right")
    return np.minimum(flat.reshape(n, c) - rows * c, c - 1)
