"""Message types: rosbags' type stores with ``franka_msgs`` registered from the ``.msg`` files shipped here.

ROS 1 bags always carry their message definitions, and ROS 2 bags from Iron on do
too; :class:`rosbags.highlevel.AnyReader` then reads them with no help. Older
ROS 2 bags carry none, so the reader falls back to :func:`typestore` (Humble's
standard messages plus ``franka_msgs/FrankaState``), which also serialises the
simulator's recordings. Type names are spelled as rosbags spells them for ROS 1
and 2 alike (``pkg/msg/Name``).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

MSG_DIR = Path(__file__).resolve().parent / "msg"

FRANKA_STATE = "franka_msgs/msg/FrankaState"
JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

#: What each kind of stream can be read from.
JOINT_TYPES = (FRANKA_STATE, JOINT_STATE)
WRENCH_TYPES = (FRANKA_STATE, WRENCH_STAMPED)
GRIPPER_TYPES = (JOINT_STATE,)


def franka_types() -> dict:
    """rosbags field definitions of ``franka_msgs/msg/FrankaState`` and ``franka_msgs/msg/Errors``."""
    from rosbags.typesys import get_types_from_msg

    types = {}
    types.update(get_types_from_msg((MSG_DIR / "Errors.msg").read_text(), "franka_msgs/msg/Errors"))
    types.update(get_types_from_msg((MSG_DIR / "FrankaState.msg").read_text(), FRANKA_STATE))
    return types


@lru_cache(maxsize=None)
def typestore(ros: int = 2):
    """The type store for ROS ``ros`` (1: Noetic, 2: Humble), with ``franka_msgs`` registered."""
    from rosbags.typesys import Stores, get_typestore

    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    types = franka_types()
    if TF_MESSAGE not in store.types:  # rosbags' Noetic store has no tf2_msgs
        types.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", TF_MESSAGE))
    store.register(types)
    return store


def ros1_name(msgtype: str) -> str:
    """``pkg/msg/Name`` -> ``pkg/Name`` (how ROS 1 spells a type)."""
    return msgtype.replace("/msg/", "/")
