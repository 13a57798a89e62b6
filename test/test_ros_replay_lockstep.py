"""Lockstep replay never hangs: a frame the node never answers is waited for frame_timeout, counted, and passed."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2

from fflogo_ros import replay, scoring
from fflogo_ros.bagio import Drive

STAMPS_NS = [1_000_000_000 + i * 100_000_000 for i in range(4)]


class FakeNode:
    """Answers every published cloud in its diagnostics at once, except the stamps in `silent`."""

    wait_for = replay.Recorder.wait_for

    def __init__(self, silent: set[int]) -> None:
        self.cond = threading.Condition()
        self.diags: dict[int, dict[str, str]] = {}
        self.poses: dict[int, np.ndarray] = {}
        self.sent: dict[int, float] = {}  # as the Recorder: publication times, pose arrival times
        self.arrived: dict[int, float] = {}
        self.silent = silent
        self.cloud_pub = self
        self.odom_pub = self.tf_pub = None  # the drive has no odometry

    def publish(self, raw: bytes) -> None:
        from rclpy.serialization import deserialize_message

        stamp = deserialize_message(raw, PointCloud2).header.stamp
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        if ns not in self.silent:
            with self.cond:
                self.diags[ns] = {"status": "tracking", "mode": "tracking", "fitness": "0.9", "alignment_ms": "5"}
                self.poses[ns] = np.eye(4)
                self.cond.notify_all()


def _clouds(monkeypatch) -> None:
    """Make the replay read four empty clouds with STAMPS_NS instead of a bag."""
    def iter_topics(_bag: Path, _topics: list[str]):
        for ns in STAMPS_NS:
            msg = PointCloud2()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            yield ns, replay.bagio.CLOUD_TOPIC, serialize_message(msg)
    monkeypatch.setattr(replay.bagio, "iter_topics", iter_topics)


def test_lockstep_unanswered_frame_times_out_and_is_counted(monkeypatch, tmp_path: Path) -> None:
    _clouds(monkeypatch)
    node = FakeNode(silent={STAMPS_NS[2]})
    opts = replay.ReplayOptions(bag=tmp_path, out=tmp_path, rate=0.0, frame_timeout=0.5)
    t = time.monotonic()
    stamps = replay._publish_frames(opts, Drive(bag=tmp_path, map_path=None, meta={}), node)
    took = time.monotonic() - t
    assert stamps == STAMPS_NS  # every frame was sent, the one after the silent frame too
    assert 0.5 <= took < 3.0  # waited for the silent frame once, for its timeout, not forever
    rows = replay._rows(stamps, node, {ns: np.eye(4) for ns in STAMPS_NS})
    summary = scoring.summarize(rows)
    assert summary["unanswered"] == 1 and [r.status for r in rows].count("unanswered") == 1
    assert rows[2].status == "unanswered" and summary["published"] == 3


def test_lockstep_stops_waiting_once_the_node_is_gone(monkeypatch, tmp_path: Path) -> None:
    _clouds(monkeypatch)
    node = FakeNode(silent=set(STAMPS_NS))
    opts = replay.ReplayOptions(bag=tmp_path, out=tmp_path, rate=0.0, frame_timeout=30.0)
    t = time.monotonic()
    stamps = replay._publish_frames(opts, Drive(bag=tmp_path, map_path=None, meta={}), node, alive=lambda: False)
    assert stamps == STAMPS_NS and time.monotonic() - t < 2.0
    assert scoring.summarize(replay._rows(stamps, node, {}))["unanswered"] == 4
