"""What the task is done on: the wrench's jaw, and a bolt head (or a cylinder) on a post, set in the world.

The jaw (:class:`Jaw`) is a slot in the tool's object frame O: ``|x| < opening / 2``
across, from its floor at ``z = floor_z`` out to the jaw tips at ``z = mouth_z``
(the slot opens towards +z), through the tool's whole thickness along y. Only the
built-in wrench has one (:func:`jaw_of`); a tool without a jaw has no task.

A target (:class:`TaskTarget`) lives in its own frame B: the origin at the centre
of the head, z along the bolt's axis (out of the head's top), x and y along the
head's flats. The head is a square prism (the bolt, 8.9 mm a side: the 1/2" jaw
leaves 1.9 mm a side, paper Sec. IV-D) or a round one (the cylinder of the
paper's real-world check, 3.5 mm a side), ``head_height`` tall; below it a round
post (the bolt's shank, or the cylinder itself) goes down ``post_length``.
``W_T_B`` sets the target in the world. Every part is an exact python-fcl
primitive (box, cylinder); the tool is checked against them on its real mesh
(:mod:`multiscope.task.approach`).

Units: metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import fcl
import numpy as np

from multiscope.collision import Part
from multiscope.errors import ConfigError
from multiscope.models.tools import MM, WRENCH

TARGET_NAMES = ("bolt", "cylinder")

#: Where the targets stand by default: in front of the tool arm (the world is the simulator's,
#: table top at z = 0; see robot/data/bimanual_panda.json), head 25 cm above the table.
DEFAULT_W_T_B = np.array([[1.0, 0.0, 0.0, -0.05],
                          [0.0, 1.0, 0.0, 0.30],
                          [0.0, 0.0, 1.0, 0.25],
                          [0.0, 0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Jaw:
    """A tool's jaw slot, in its object frame O (m): ``|x| < opening / 2``, ``floor_z < z < mouth_z``."""

    opening: float
    floor_z: float
    mouth_z: float
    thickness: float

    @property
    def depth(self) -> float:
        return self.mouth_z - self.floor_z


def wrench_jaw() -> Jaw:
    """The built-in wrench's 1/2" jaw (:data:`multiscope.models.tools.WRENCH`)."""
    mouth = WRENCH["handle_top"] + WRENCH["head_length"]
    return Jaw(opening=WRENCH["jaw_opening"] * MM, floor_z=(mouth - WRENCH["jaw_depth"]) * MM, mouth_z=mouth * MM,
               thickness=WRENCH["thickness"] * MM)


def jaw_of(model) -> Jaw | None:
    """The jaw of a tool model, or None for a tool without a task (every tool but the built-in wrench)."""
    if model.name == "wrench" and (model.info or {}).get("source") == "built-in":
        return wrench_jaw()
    return None


@dataclass(frozen=True)
class TaskTarget:
    """A head on a post, in its frame B (see the module docstring), set in the world at ``W_T_B``.

    Attributes:
        name: ``"bolt"`` or ``"cylinder"``.
        shape: ``"square"`` (a bolt head, flats along B's x and y) or ``"round"``.
        size: the head's side (square) or diameter (round), m.
        head_height: along B's z, m; the head spans ``-head_height / 2 .. +head_height / 2``.
        post_diameter, post_length: the post below the head, m.
        W_T_B: ``(4, 4)`` the target's pose in the world.
    """

    name: str
    shape: str
    size: float
    head_height: float
    post_diameter: float
    post_length: float
    W_T_B: np.ndarray = field(default_factory=lambda: DEFAULT_W_T_B.copy())

    @property
    def half_size(self) -> float:
        """Half the head's width along its flats (or its radius), m."""
        return 0.5 * self.size

    def clearance(self, jaw: Jaw) -> float:
        """The clearance (m) on each side of the head when centred in ``jaw``."""
        return 0.5 * (jaw.opening - self.size)

    def head_outline_B(self, n: int = 64) -> np.ndarray:
        """``(K, 3)`` points of the head's outline at its mid-height, in B (the corners of a square)."""
        h = self.half_size
        if self.shape == "square":
            return np.array([[h, h, 0.0], [-h, h, 0.0], [-h, -h, 0.0], [h, -h, 0.0]])
        a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        return np.column_stack([h * np.cos(a), h * np.sin(a), np.zeros(n)])

    def parts(self) -> list[Part]:
        """The head and the post as fcl parts in the world, labelled ``"<name> head"`` and ``"<name> post"``."""
        if self.shape == "square":
            head = fcl.Box(self.size, self.size, self.head_height)
        else:
            head = fcl.Cylinder(self.half_size, self.head_height)
        B_T_post = np.eye(4)
        B_T_post[2, 3] = -0.5 * self.head_height - 0.5 * self.post_length
        post = fcl.Cylinder(0.5 * self.post_diameter, self.post_length)
        return [Part(f"{self.name} head", head, self.W_T_B.copy()),
                Part(f"{self.name} post", post, self.W_T_B @ B_T_post)]


def bolt_target(W_T_B: np.ndarray | None = None) -> TaskTarget:
    """The paper's square bolt head: 8.9 mm a side (0.35", the smallest a 1/2" jaw still turns: 1.9 mm a
    side), 5.5 mm tall, on a 1/4" (6.35 mm) shank 40 mm long."""
    return TaskTarget("bolt", "square", 0.0089, 0.0055, 0.00635, 0.040,
                      DEFAULT_W_T_B.copy() if W_T_B is None else np.asarray(W_T_B, dtype=float))


def cylinder_target(W_T_B: np.ndarray | None = None) -> TaskTarget:
    """The paper's real-world check: a bare cylinder leaving 3.5 mm a side in the 12.7 mm jaw (5.7 mm across)."""
    d = WRENCH["jaw_opening"] * MM - 2 * 0.0035
    return TaskTarget("cylinder", "round", d, 0.0055, d, 0.040,
                      DEFAULT_W_T_B.copy() if W_T_B is None else np.asarray(W_T_B, dtype=float))


def target_by_name(name: str, W_T_B: np.ndarray | None = None) -> TaskTarget:
    """``"bolt"`` or ``"cylinder"``.

    Raises:
        ConfigError: any other name.
    """
    if name == "bolt":
        return bolt_target(W_T_B)
    if name == "cylinder":
        return cylinder_target(W_T_B)
    raise ConfigError(f"task target {name!r}: expected one of {', '.join(TARGET_NAMES)}")
