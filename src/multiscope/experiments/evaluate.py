"""Errors of an estimate against the truth (paper Sec. IV-D): translation in cm, signed rotation in degrees."""

from __future__ import annotations

import numpy as np

from multiscope.transforms import wrap_angle


def pose_errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """``(trans_err_cm, rot_err_deg)`` for in-hand poses ``[x, z, theta]``.

    Translation is ``|(x, z)_est - (x, z)_true|``; rotation is the signed
    ``theta_est - theta_true`` wrapped to ``[-180, 180)`` degrees.
    """
    estimate = np.asarray(estimate, dtype=float)
    truth = np.asarray(truth, dtype=float)
    trans = float(np.hypot(*(estimate[:2] - truth[:2]))) * 100.0
    rot = float(np.rad2deg(wrap_angle(estimate[2] - truth[2])))
    return trans, rot


def summarize(values: list[float]) -> dict:
    """Mean, standard deviation and mean absolute value of a list (the paper's tables use mean ± stdev)."""
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return {"mean": None, "std": None, "mean_abs": None, "n": 0}
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0,
            "mean_abs": float(np.abs(arr).mean()), "n": int(arr.size)}
