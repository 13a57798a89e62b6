"""tf2_msgs built by ./dev setup (tools/build_tf2_msgs.sh): Jazzy's TFMessage type hash, and /tf over DDS."""
from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
import tf2_msgs
from geometry_msgs.msg import TransformStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from tf2_msgs.msg import TFMessage

# RIHS01 type description hash of Jazzy's tf2_msgs/msg/TFMessage (also in tools/build_tf2_msgs.sh).
JAZZY_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
TRANSLATION = (1.5, -2.25, 0.125)

# A publisher in its own process: it re-enters the venv's python with the given environment, so it also shows
# that the libraries are found with no variable set by the user (the ros_wheels_bootstrapper .pth sets them).
PUBLISHER = """
import sys, time
import rclpy
from rclpy.signals import SignalHandlerOptions
from tf2_msgs.msg import TFMessage
from geometry_msgs.msg import TransformStamped
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("tf2_msgs_test_publisher")
pub = node.create_publisher(TFMessage, "/tf", 100)
t = TransformStamped()
t.header.frame_id, t.child_frame_id = "map", sys.argv[1]
t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = map(float, sys.argv[2:5])
t.transform.rotation.w = 1.0
deadline = time.monotonic() + 20.0  # bounded even if the test dies; the test ends it sooner
while time.monotonic() < deadline:
    pub.publish(TFMessage(transforms=[t]))
    time.sleep(0.1)
"""


def transform(child: str) -> TransformStamped:
    """One map -> child transform at TRANSLATION."""
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = "map", child
    t.header.stamp.sec = 42
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = TRANSLATION
    t.transform.rotation.w = 1.0
    return t


class Listener(Node):
    """Records every transform received on /tf."""

    def __init__(self, context: rclpy.Context) -> None:
        """Subscribe to /tf with tf2's QoS depth."""
        super().__init__("tf2_msgs_test_listener", context=context)
        self.received: list[TransformStamped] = []
        self.create_subscription(TFMessage, "/tf", lambda msg: self.received.extend(msg.transforms), 100)

    def got(self, child: str) -> TransformStamped | None:
        """The first received transform with this child frame, if any."""
        return next((t for t in self.received if t.child_frame_id == child), None)


@pytest.fixture()
def ros() -> Iterator[tuple[rclpy.Context, SingleThreadedExecutor, Listener]]:
    """A dedicated context (domain and localhost-only discovery from conftest) with a /tf listener."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor(context=ctx)
    listener = Listener(ctx)
    executor.add_node(listener)
    yield ctx, executor, listener
    executor.shutdown(timeout_sec=2.0)
    listener.destroy_node()
    rclpy.shutdown(context=ctx)


def spin_until(executor: SingleThreadedExecutor, predicate, timeout: float = 10.0, tick=None) -> bool:
    """Spin until predicate() is true or timeout; tick() (e.g. a publish) runs every ~0.1 s."""
    deadline = time.monotonic() + timeout
    next_tick = 0.0
    while time.monotonic() < deadline:
        if tick is not None and time.monotonic() >= next_tick:
            tick()
            next_tick = time.monotonic() + 0.1
        executor.spin_once(timeout_sec=0.02)
        if predicate():
            return True
    return predicate()


def assert_transform(t: TransformStamped | None, child: str) -> None:
    """The received transform is the one sent."""
    assert t is not None, f"no TFMessage with child_frame_id {child!r} received on /tf in time"
    assert t.child_frame_id == child and t.header.frame_id == "map"
    assert (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z) == TRANSLATION
    assert t.transform.rotation.w == 1.0


def test_type_is_jazzy_tfmessage(ros: tuple[rclpy.Context, SingleThreadedExecutor, Listener]) -> None:
    """The type a publisher announces (name and RIHS01 hash, as other ROS 2 nodes see it) is Jazzy's."""
    ctx, _executor, _listener = ros
    msg = TFMessage(transforms=[transform("probe")])
    assert msg.transforms[0].child_frame_id == "probe"
    node = Node("tf2_msgs_test_hash", context=ctx)
    try:
        node.create_publisher(TFMessage, "/tf", 100)
        infos = [i for i in node.get_publishers_info_by_topic("/tf") if i.node_name == node.get_name()]
        assert [i.topic_type for i in infos] == ["tf2_msgs/msg/TFMessage"]
        assert str(infos[0].topic_type_hash) == JAZZY_HASH
    finally:
        node.destroy_node()


def test_round_trip_same_process(ros: tuple[rclpy.Context, SingleThreadedExecutor, Listener]) -> None:
    """One TFMessage with one TransformStamped goes from one node to another over /tf in this process."""
    ctx, executor, listener = ros
    child = f"tf2_msgs_test_{uuid.uuid4().hex[:8]}"  # unique: ignores any other /tf traffic in this domain
    talker = Node("tf2_msgs_test_talker", context=ctx)
    try:
        pub = talker.create_publisher(TFMessage, "/tf", 100)
        msg = TFMessage(transforms=[transform(child)])
        assert spin_until(executor, lambda: listener.got(child) is not None, tick=lambda: pub.publish(msg))
        assert_transform(listener.got(child), child)
        assert listener.got(child).header.stamp.sec == 42
    finally:
        talker.destroy_node()


def test_round_trip_across_processes(ros: tuple[rclpy.Context, SingleThreadedExecutor, Listener]) -> None:
    """A TFMessage published on /tf by another python process of the venv arrives here."""
    _ctx, executor, listener = ros
    child = f"tf2_msgs_test_{uuid.uuid4().hex[:8]}"
    env = dict(os.environ)  # keeps ROS_DOMAIN_ID and the discovery range from conftest
    if Path(tf2_msgs.__file__).resolve().is_relative_to(Path(sys.prefix).resolve()):
        # The venv's own build: start as a user would, with no library path set.
        for key in ("LD_LIBRARY_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "AMENT_PREFIX_PATH"):
            env.pop(key, None)
    proc = subprocess.Popen([sys.executable, "-c", PUBLISHER, child, *map(str, TRANSLATION)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        spin_until(executor, lambda: listener.got(child) is not None or proc.poll() is not None, timeout=15.0)
        assert proc.poll() is None, f"publisher exited early ({proc.returncode}): {proc.stderr.read()[-2000:]}"
        assert_transform(listener.got(child), child)
    finally:
        proc.kill()
        proc.wait(timeout=10)
