"""TF output: map -> odom (or map -> base_link) as geometry_msgs/TransformStamped on /tf (tf2_msgs/TFMessage)."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion, TransformStamped, Vector3
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fflogo_core.geometry import invert, matrix_to_pose

from .convert import pose_msg_to_matrix

try:  # built into the venv by ./dev setup (interfaces/tf2_msgs), or the system's with a ROS install
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - reported by the node at start-up
    TFMessage = None

# tf2_ros's dynamic broadcaster QoS: reliable, volatile, keep last 100
TF_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)


def available() -> bool:
    """True when tf2_msgs imports."""
    return TFMessage is not None


def map_to_odom(T_map_base: np.ndarray, T_odom_base: np.ndarray) -> np.ndarray:
    """T_map_odom such that T_map_odom @ T_odom_base == T_map_base (what AMCL-style localizers publish)."""
    return np.asarray(T_map_base, dtype=np.float64) @ invert(T_odom_base)


def future_dated(stamp: Time, seconds: float) -> Time:
    """stamp + seconds (the transform is declared valid a little into the future, as AMCL's transform_tolerance)."""
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec + int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def transform_msg(T_parent_child: np.ndarray, parent: str, child: str, stamp: Time) -> TransformStamped:
    """One TransformStamped: child's pose in parent."""
    t, q = matrix_to_pose(np.asarray(T_parent_child, dtype=np.float64))
    msg = TransformStamped()
    msg.header.frame_id, msg.header.stamp, msg.child_frame_id = parent, stamp, child
    msg.transform.translation = Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2]))
    msg.transform.rotation = Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    return msg


def transform_to_matrix(msg: TransformStamped) -> np.ndarray:
    """TransformStamped -> 4x4 (ValueError on NaN or a zero quaternion, via the pose conversion)."""
    tr, r = msg.transform.translation, msg.transform.rotation
    return pose_msg_to_matrix(Pose(position=Point(x=tr.x, y=tr.y, z=tr.z), orientation=r))
