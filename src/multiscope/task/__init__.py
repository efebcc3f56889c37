"""Use the estimate: put the wrench's jaw around a bolt head (paper Sec. IV-D).

The motion is planned from the *estimated* in-hand pose and executed with the
*true* one, checked on the real meshes with python-fcl (no simulator):

- :mod:`~multiscope.task.targets`  the jaw of a tool, and the bolt and cylinder targets set in the world
- :mod:`~multiscope.task.approach` plan (descend, then a straight line in) and execute, success or why not
- :mod:`~multiscope.task.picture`  the estimated and the true wrench against the head (Figs. 9 and 12)

Only the built-in wrench has a jaw; for any other tool :func:`task_for_trial` gives None.
"""

from __future__ import annotations

import numpy as np

from multiscope.task.approach import TaskOutcome, TaskPlan, execute_plan, plan_approach, run_task
from multiscope.task.targets import TARGET_NAMES, Jaw, TaskTarget, bolt_target, cylinder_target, jaw_of, target_by_name

__all__ = ["TARGET_NAMES", "Jaw", "TaskOutcome", "TaskPlan", "TaskTarget", "bolt_target", "cylinder_target",
           "execute_plan", "jaw_of", "plan_approach", "run_task", "target_by_name", "task_for_trial"]


def task_for_trial(model, estimated_pose: np.ndarray, true_pose: np.ndarray, target: str = "bolt") -> TaskOutcome | None:
    """The task's outcome for a tool's final estimate, or None when the tool has no task (no jaw)."""
    jaw = jaw_of(model)
    if jaw is None:
        return None
    return run_task(model, estimated_pose, true_pose, target_by_name(target), jaw)
