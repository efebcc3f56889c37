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


#: An object is "off" beyond these (cm, deg): the tail figures count such trials.
OFF_CM, OFF_DEG = 0.5, 3.0


def tail_summary(records: list[dict]) -> dict:
    """The tail of a set of trial records, per object and over both (finished trials only).

    Per object: the median, p90, p95 and max of the final translation error (cm) and of the
    final |rotation| (deg), and how many trials end beyond :data:`OFF_CM` or :data:`OFF_DEG`.
    ``off``: trials where either object is. ``confidently_wrong``: trials where an object is
    off while the truth lies outside the 90 % region the estimate reported for it at the
    last poke (a belief narrow and wrong), with their seeds. Percentiles are numpy's linear
    ones: over fewer than 20 trials p95 lies between the two largest errors.
    """
    done = [r for r in records if not r.get("failed")]
    out: dict = {"trials": len(done)}
    wrong = set()
    for arm in ("tool", "probe"):
        trans = np.array([r["final"][arm]["trans_err_cm"] for r in done], dtype=float)
        rot = np.abs(np.array([r["final"][arm]["rot_err_deg"] for r in done], dtype=float))
        off = (trans > OFF_CM) | (rot > OFF_DEG)
        out[arm] = {"trans_cm": _quantiles(trans), "rot_deg": _quantiles(rot), "off": int(off.sum())}
        for r, is_off in zip(done, off):
            last = (r["steps"][-1].get(arm) or {}) if r.get("steps") else {}
            if is_off and last.get("in_90") is False:
                wrong.add(r.get("seed"))
    out["off"] = sum(_off(r) for r in done)
    out["confidently_wrong"] = {"count": len(wrong), "seeds": sorted(wrong, key=str)}
    out["warned"] = task_warnings(done)
    return out


#: The bolt task's tolerance on the tool's pose: the jaw's clearance on each side of the head (1.9 mm) and,
#: at the jaw's ~11 cm from the grasp, the turn that uses it (1 deg).
TASK_TOLERANCE_M, TASK_TOLERANCE_DEG = 0.0019, 1.0


def task_warnings(records: list[dict]) -> dict | None:
    """Whether ``more_pokes_needed`` told the robot in time: over the trials with a task, those whose task
    failed and those where it succeeded, how many ended with the tool's 90 % region beyond the task's
    tolerance (:data:`TASK_TOLERANCE_M`, :data:`TASK_TOLERANCE_DEG`) or a failed fit test at the last step
    (``more_pokes_needed`` yes). None without tasks."""
    from multiscope.estimator.credible import Tolerance, more_pokes_needed

    tolerance = Tolerance(TASK_TOLERANCE_M, np.deg2rad(TASK_TOLERANCE_DEG))
    counts = {"failed": 0, "failed_warned": 0, "succeeded": 0, "succeeded_warned": 0}
    for r in records:
        if r.get("task_success") is None or not r.get("steps"):
            continue
        last = r["steps"][-1]
        cov = (last.get("tool") or {}).get("covariance")
        consistent = (last.get("fit") or {}).get("consistent", True)
        warned = cov is None or more_pokes_needed({"tool": np.asarray(cov, dtype=float)}, tolerance, consistent)
        kind = "succeeded" if r["task_success"] else "failed"
        counts[kind] += 1
        counts[f"{kind}_warned"] += int(warned)
    if counts["failed"] + counts["succeeded"] == 0:
        return None
    return {"tolerance": {"translation_m": TASK_TOLERANCE_M, "rotation_deg": TASK_TOLERANCE_DEG}, **counts}


def _off(record: dict) -> bool:
    return any(record["final"][arm]["trans_err_cm"] > OFF_CM or abs(record["final"][arm]["rot_err_deg"]) > OFF_DEG
               for arm in ("tool", "probe"))


def _quantiles(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"median": None, "p90": None, "p95": None, "max": None}
    p50, p90, p95 = np.percentile(values, [50, 90, 95])
    return {"median": float(p50), "p90": float(p90), "p95": float(p95), "max": float(values.max())}
