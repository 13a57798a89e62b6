"""rosbag2 access with `rosbags` (ROS2_JAZZY type store): locate a drive's bag, map and extrinsic; read and write."""
from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

from .convert import pose_msg_to_matrix, stamp_to_ns, stamp_to_sec

CLOUD_TOPIC = "/stereo/points"
GT_TOPIC = "/ground_truth/pose"
ODOM_TOPIC, TF_TOPIC = "/odom", "/tf"  # wheel odometry of drives simulated with --odometry
MAP_NAMES = ("map.pcd", "map.ply")


@dataclass
class Drive:
    """A recorded drive: the rosbag2 folder, the map beside it and the extrinsic from the drive's JSON (if any)."""

    bag: Path
    map_path: Path | None
    meta: dict[str, Any]

    @property
    def extrinsic(self) -> tuple[list[float], list[float]] | None:
        """(xyz, rpy) of the camera in base_link from the drive's JSON, when it has them."""
        return extrinsic_from_meta(self.meta)


def is_bag(path: Path) -> bool:
    """A rosbag2 folder (has metadata.yaml)."""
    return (path / "metadata.yaml").is_file()


def find_drive(path: str | Path) -> Drive:
    """Resolve a rosbag2 folder, or a folder holding exactly one (the demo layout), with its map and JSON."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"bag folder not found: {path}")
    if is_bag(path):
        bag, home = path, path.parent
    else:
        bags = sorted(p for p in path.iterdir() if p.is_dir() and is_bag(p))
        if len(bags) != 1:
            raise ValueError(f"{path}: expected one rosbag2 folder (with metadata.yaml) inside, found {len(bags)}")
        bag, home = bags[0], path
    map_path = next((d / n for d in (bag, home) for n in MAP_NAMES if (d / n).is_file()), None)
    meta_file = next((f for f in (home / f"{bag.name}.json", bag / f"{bag.name}.json") if f.is_file()), None)
    if meta_file is None:
        jsons = sorted(home.glob("*.json"))
        meta_file = jsons[0] if len(jsons) == 1 else None
    meta = json.loads(meta_file.read_text()) if meta_file else {}
    return Drive(bag, map_path, meta)


def extrinsic_from_meta(meta: dict[str, Any]) -> tuple[list[float], list[float]] | None:
    """(xyz, rpy) from a drive JSON: keys camera_xyz/camera_rpy, or an `extrinsic` dict with xyz/rpy."""
    for src in (meta, meta.get("extrinsic", {}) if isinstance(meta.get("extrinsic"), dict) else {}):
        for kx, kr in (("camera_xyz", "camera_rpy"), ("xyz", "rpy"), ("extrinsic_xyz", "extrinsic_rpy")):
            if kx in src and kr in src:
                return [float(v) for v in src[kx]], [float(v) for v in src[kr]]
    return None


def _connections(reader: Reader, topic: str) -> list[Any]:
    """The reader's connections on topic."""
    return [c for c in reader.connections if c.topic == topic]


def count_messages(bag: Path, topic: str) -> int:
    """Number of messages on topic in the bag."""
    with Reader(bag) as reader:
        return sum(c.msgcount for c in _connections(reader, topic))


def iter_raw(bag: Path, topic: str) -> Iterator[tuple[int, bytes]]:
    """(bag time ns, raw CDR bytes) of each message on topic, in bag order."""
    with Reader(bag) as reader:
        for _conn, t, raw in reader.messages(connections=_connections(reader, topic)):
            yield int(t), bytes(raw)


def topics_in(bag: Path) -> set[str]:
    """The topics the bag holds."""
    with Reader(bag) as reader:
        return {c.topic for c in reader.connections}


def iter_topics(bag: Path, topics: list[str]) -> Iterator[tuple[int, str, bytes]]:
    """(bag time ns, topic, raw CDR bytes) of each message on any of topics, in bag order."""
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, t, raw in reader.messages(connections=conns):
            yield int(t), conn.topic, bytes(raw)


def read_odometry(bag: Path, topic: str = ODOM_TOPIC) -> list[tuple[float, np.ndarray]]:
    """(stamp s, T_odom_base) of each nav_msgs/Odometry on topic, in bag order."""
    out = []
    for _t, raw in iter_raw(bag, topic):
        msg = deserialize_message(raw, Odometry)
        out.append((stamp_to_sec(msg.header.stamp), pose_msg_to_matrix(msg.pose.pose)))
    return out


def read_ground_truth(bag: Path, topic: str = GT_TOPIC) -> dict[int, np.ndarray]:
    """Ground-truth T_map_base by header stamp (ns)."""
    out: dict[int, np.ndarray] = {}
    for _t, raw in iter_raw(bag, topic):
        msg = deserialize_message(raw, PoseStamped)
        out[stamp_to_ns(msg.header.stamp)] = pose_msg_to_matrix(msg.pose)
    return out


def write_bag(path: str | Path, messages: list[tuple[str, Any, int]]) -> Path:
    """Write (topic, rclpy message, bag time ns) to a new sqlite3 rosbag2 (for tests and crafted bags)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    path = Path(path)
    with Writer(path, version=8) as writer:
        conns: dict[str, Any] = {}
        for topic, msg, t in messages:
            if topic not in conns:
                kind = type(msg)
                msgtype = f"{kind.__module__.split('.')[0]}/msg/{kind.__name__}"
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], int(t), serialize_message(msg))
    return path
