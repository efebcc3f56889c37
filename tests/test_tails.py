"""Tail figures: median, p95, max, trials off, and confidently wrong trials (a narrow and wrong belief)."""

import numpy as np
import pytest

from multiscope.experiments.evaluate import tail_summary
from multiscope.experiments.report import tail_lines


def _record(seed, tool_cm, tool_deg, probe_cm, probe_deg, in_90=(True, True), failed=False):
    if failed:
        return {"seed": seed, "failed": True, "error": "x"}
    final = {"tool": {"trans_err_cm": tool_cm, "rot_err_deg": tool_deg},
             "probe": {"trans_err_cm": probe_cm, "rot_err_deg": probe_deg}}
    last = {"tool": {"in_90": in_90[0]}, "probe": {"in_90": in_90[1]}}
    return {"seed": seed, "final": final, "steps": [{"tool": {"in_90": True}, "probe": {"in_90": True}}, last]}


def test_quantiles_counts_and_confident_failures():
    records = [_record(0, 0.1, -1.0, 0.2, 0.5),
               _record(1, 0.3, 2.0, 0.6, 1.0, in_90=(True, True)),      # probe off, but its region holds the truth
               _record(2, 1.4, -24.0, 0.1, 0.2, in_90=(False, True)),   # tool off and outside its region: confident
               _record(3, 0.2, 4.0, 0.1, 0.1, in_90=(True, False)),     # tool off by rotation; probe outside but not off
               _record(4, 0.0, 0.0, 0.0, 0.0, failed=True)]
    tail = tail_summary(records)
    assert tail["trials"] == 4
    tool_cm = np.array([0.1, 0.3, 1.4, 0.2])
    assert tail["tool"]["trans_cm"]["median"] == pytest.approx(0.25)
    assert tail["tool"]["trans_cm"]["p95"] == pytest.approx(np.percentile(tool_cm, 95))
    assert tail["tool"]["trans_cm"]["max"] == 1.4
    assert tail["tool"]["rot_deg"]["max"] == 24.0 and tail["tool"]["rot_deg"]["median"] == pytest.approx(3.0)
    assert tail["tool"]["off"] == 2 and tail["probe"]["off"] == 1 and tail["off"] == 3
    assert tail["confidently_wrong"] == {"count": 1, "seeds": [2]}
    summary = {"rows": [{"row": "5%", "ours": {"tail": tail}}]}
    line = next(l for l in tail_lines(summary) if l.startswith("| `5%`"))
    assert "0.25 / " in line and "/ 1.40 |" in line and "| 3/4 | 1 | — |" in line


def test_no_finished_trial_gives_empty_quantiles():
    tail = tail_summary([_record(0, 0, 0, 0, 0, failed=True)])
    assert tail["trials"] == 0 and tail["tool"]["trans_cm"]["median"] is None and tail["confidently_wrong"]["count"] == 0


def _task_record(success, tool_sd_m, tool_sd_deg, consistent=True):
    """A record whose last step reports a tool covariance of these standard deviations (x, z; theta)."""
    cov = np.diag([tool_sd_m**2, tool_sd_m**2, np.deg2rad(tool_sd_deg) ** 2]).tolist()
    last = {"tool": {"covariance": cov}, "probe": {}, "fit": {"consistent": consistent}}
    return {"task_success": success, "steps": [last]}


def test_warned_counts_more_pokes_needed_for_the_task_tolerance_on_the_tools_region():
    from multiscope.experiments.evaluate import TASK_TOLERANCE_DEG, TASK_TOLERANCE_M, task_warnings

    # The 90 % disc's radius is sqrt(4.605) sd (2.15 sd); its rotation half-width sqrt(2.706) sd (1.64 sd).
    wide = TASK_TOLERANCE_M / 2.0      # 2.15 x 0.95 mm: beyond 1.9 mm
    narrow = TASK_TOLERANCE_M / 2.3    # 2.15 x 0.83 mm: inside
    calm = TASK_TOLERANCE_DEG / 2.0    # 1.64 x 0.5 deg: inside
    records = [_task_record(False, wide, calm),                    # failed, warned by the region
               _task_record(False, narrow, calm, consistent=False),  # failed, warned by the fit test
               _task_record(False, narrow, calm),                  # failed, not warned: a miss nothing told
               _task_record(True, narrow, calm),                   # succeeded, not warned
               _task_record(True, narrow, TASK_TOLERANCE_DEG),     # succeeded, warned by its rotation (1.64 deg)
               {"task_success": None, "steps": [{}]}]              # no task: not counted
    warned = task_warnings(records)
    assert (warned["failed"], warned["failed_warned"], warned["succeeded"], warned["succeeded_warned"]) == (3, 2, 2, 1)
    assert task_warnings([{"task_success": None, "steps": []}]) is None
