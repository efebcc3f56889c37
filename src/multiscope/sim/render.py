"""A picture of a poke: PyBullet's TinyRenderer (works in DIRECT mode, no screen) plus matplotlib overlays.

The scene is rebuilt from an episode and its truth (joint positions of the chosen
action, true in-hand poses), rendered from a camera looking at the contact, and
the contact point and the force on the tool are drawn over it by projecting them
with the same view and projection matrices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from multiscope.sim._pybullet import p

from multiscope import files
from multiscope.arms import ARMS
from multiscope.episode import Episode, Truth
from multiscope.errors import ConfigError
from multiscope.models.object_model import ObjectModel
from multiscope.robot.config import RobotConfig
from multiscope.sim.world import SimWorld
from multiscope.transforms import pose2d_to_matrix

#: Camera direction (world, from the contact towards the eye): the probe arm's side, a little
#: towards -y and from above, so the tool's face, the probe and the poke all show.
CAMERA_DIRECTION = np.array([0.75, -0.55, 0.45])


#: Other camera directions tried, in order, when an arm hides the contact from the first.
CAMERA_ALTERNATIVES = (np.array([0.75, 0.55, 0.45]), np.array([0.6, -0.3, 0.9]), np.array([0.6, 0.3, -0.5]),
                       np.array([0.5, -0.8, -0.2]), np.array([0.9, 0.0, 0.1]))


def _clear_view(world, contact_W: np.ndarray, distance: float) -> np.ndarray:
    """The first camera direction from which a ray to the contact meets only the two objects (or nothing)."""
    objects = {world.held[arm].body for arm in ARMS}
    for candidate in (CAMERA_DIRECTION, *CAMERA_ALTERNATIVES):
        direction = candidate / np.linalg.norm(candidate)
        eye = contact_W + distance * direction
        # Stop just short of the contact: what lies between the eye and the contact hides it.
        target = contact_W + 0.01 * direction
        hit = p.rayTest(eye.tolist(), target.tolist(), physicsClientId=world.client)[0]
        if hit[0] < 0 or hit[0] in objects:
            return direction
    return CAMERA_DIRECTION / np.linalg.norm(CAMERA_DIRECTION)


def project_points(points_W: np.ndarray, view: list, projection: list, width: int, height: int) -> np.ndarray:
    """Pixel coordinates ``(N, 2)`` (x right, y down) of world points ``(N, 3)`` under PyBullet's matrices.

    ``view`` and ``projection`` are PyBullet's 16-element column-major OpenGL matrices.
    """
    V = np.asarray(view, dtype=float).reshape(4, 4).T
    P = np.asarray(projection, dtype=float).reshape(4, 4).T
    pts = np.atleast_2d(np.asarray(points_W, dtype=float))
    clip = (P @ V @ np.c_[pts, np.ones(len(pts))].T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    return np.stack([(ndc[:, 0] + 1.0) * 0.5 * width, (1.0 - ndc[:, 1]) * 0.5 * height], axis=1)


def render_scene(
    tool: ObjectModel,
    probe: ObjectModel,
    episode: Episode,
    truth: Truth,
    path: str | Path,
    *,
    action: int = 0,
    robot: RobotConfig | None = None,
    width: int = 800,
    height: int = 600,
    distance: float = 0.42,
) -> Path:
    """Render the scene at one action's contact, with the contact point and the force drawn; write a PNG.

    Args:
        tool, probe: the models the episode was simulated with.
        episode, truth: the episode (joint positions) and its truth (poses, contacts, forces).
        path: the image file to write (PNG).
        action: which action (0-based).
        robot: the set-up; from the episode if None.
        distance: camera distance (m) from the contact.
    Returns:
        The path written.
    Raises:
        ConfigError: ``action`` out of range.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not 0 <= action < episode.n_actions:
        raise ConfigError(f"--picture-action {action + 1}: the episode has {episode.n_actions} actions "
                          f"(choose from 1..{episode.n_actions})")
    robot = robot if robot is not None else episode.robot_config()
    contact_W = truth.contact_points_W[action]
    force_tool_W = truth.forces_W["tool"][action]
    info = truth.actions[action] if truth.actions else {}
    touched = info.get("contact", "tool")
    if not np.any(force_tool_W):  # no contact: look at the probe's tip where the move stopped
        robot_probe = (robot if robot is not None else episode.robot_config()).arm("probe")
        W_T_Ep = robot_probe.fk(episode.joint_positions["probe"][action])
        tip = probe.tip if probe.tip is not None else np.zeros(3)
        contact_W = (W_T_Ep @ pose2d_to_matrix(truth.poses["probe"]) @ np.append(tip, 1.0))[:3]
    with SimWorld(robot) as world:
        world.hold("tool", tool, truth.poses["tool"])
        world.hold("probe", probe, truth.poses["probe"])
        for arm in ARMS:
            world.set_arm(arm, episode.joint_positions[arm][action])
            world.set_gripper(arm, episode.gripper_widths[arm][action])
        direction = _clear_view(world, contact_W, distance)
        eye = contact_W + distance * direction
        view = p.computeViewMatrix(eye.tolist(), contact_W.tolist(), [0.0, 0.0, 1.0], physicsClientId=world.client)
        projection = p.computeProjectionMatrixFOV(50.0, width / height, 0.02, 5.0, physicsClientId=world.client)
        _, _, rgba, _, _ = p.getCameraImage(
            width, height, view, projection, renderer=p.ER_TINY_RENDERER,
            lightDirection=(direction + [0.0, 0.0, 1.0]).tolist(), shadow=0, physicsClientId=world.client,
        )
    image = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    arrow_length = 0.05  # m, for 3 N
    force_dir = force_tool_W / max(np.linalg.norm(force_tool_W), 1e-12)
    start_W = contact_W - arrow_length * force_dir
    (c_px, s_px) = project_points(np.stack([contact_W, start_W]), view, projection, width, height)

    fig, ax = plt.subplots(figsize=(width / 100, height / 100), dpi=100)
    ax.imshow(image)
    ax.annotate(
        "", xy=c_px, xytext=s_px,
        arrowprops=dict(arrowstyle="-|>", color="yellow", lw=2.5, mutation_scale=18),
    )
    ax.plot(*c_px, "o", ms=9, mfc="none", mec="red", mew=2.5)
    name = info.get("name", f"action {action}")
    what = (f"contact (red), force on the tool {np.linalg.norm(force_tool_W):.1f} N (yellow)" if touched == "tool"
            else f"{touched.upper()}: {info.get('detail', 'no contact with the tool')}")
    pose_t, pose_p = truth.poses["tool"], truth.poses["probe"]
    ax.set_title(
        f"poke {action + 1}/{episode.n_actions} '{name}' on {tool.name}: {what}\n"
        f"true offsets: tool [{pose_t[0] * 100:.1f} cm, {pose_t[1] * 100:.1f} cm, {np.rad2deg(pose_t[2]):.1f} deg], "
        f"probe [{pose_p[0] * 100:.1f} cm, {pose_p[1] * 100:.1f} cm, {np.rad2deg(pose_p[2]):.1f} deg]",
        fontsize=9,
    )
    ax.set_axis_off()
    fig.tight_layout()
    try:
        return files.save_figure(fig, path)
    finally:
        plt.close(fig)
