"""The lifecycle node driven through its lifecycle services, as nav2's lifecycle manager does: configure (fails on a
missing map, then succeeds), activate, deactivate, cleanup; poses only while active."""
from __future__ import annotations

import threading
import time
from itertools import islice
from pathlib import Path

import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2

from fflogo_ros import bagio
from fflogo_ros.lifecycle import LifecycleLocalizerNode
from fflogo_ros.params import NODE_NAME

from test_ros_node import wait

DEMO = Path(__file__).resolve().parents[1] / "bags" / "demo"


class Manager(Node):
    """Test-side lifecycle manager: change_state / get_state clients, a cloud publisher and a pose recorder."""

    def __init__(self, context: rclpy.Context) -> None:
        """Clients, publisher, subscriber."""
        super().__init__("manager", context=context)
        self.change = self.create_client(ChangeState, f"/{NODE_NAME}/change_state")
        self.get = self.create_client(GetState, f"/{NODE_NAME}/get_state")
        self.cloud_pub = self.create_publisher(PointCloud2, "/stereo/points", QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        self.poses: list[PoseStamped] = []
        self.create_subscription(PoseStamped, "/fflogo/pose", self.poses.append, 50)

    def transition(self, transition_id: int) -> bool:
        """Request a transition; its success."""
        future = self.change.call_async(ChangeState.Request(transition=Transition(id=transition_id)))
        assert wait(future.done, 60.0), f"transition {transition_id} not answered"
        return bool(future.result().success)

    def state(self) -> int:
        """The node's current lifecycle state id."""
        future = self.get.call_async(GetState.Request())
        assert wait(future.done, 10.0)
        return int(future.result().current_state.id)


@pytest.mark.slow
def test_lifecycle_transitions_and_poses_only_while_active(tmp_path: Path) -> None:
    """unconfigured -> configure fails on a missing map -> configure -> inactive (no subscription, no pose) ->
    active (poses) -> inactive (no pose) -> cleanup (map and localizer released) -> unconfigured."""
    drive = bagio.find_drive(DEMO)
    xyz, rpy = drive.extrinsic
    clouds = [raw for _, raw in islice(bagio.iter_raw(drive.bag, bagio.CLOUD_TOPIC), 14)]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = LifecycleLocalizerNode(context=ctx, parameter_overrides=[
        Parameter("map_path", value=str(tmp_path / "missing.pcd")), Parameter("extrinsic.xyz", value=xyz),
        Parameter("extrinsic.rpy", value=rpy), Parameter("diagnostics_period", value=0.2),
        # one pose per frame from the first: the global confirmation is the localizer's and the replay tests' to check
        Parameter("localizer.global_confirm_frames", value=1)])
    mgr = Manager(ctx)
    executor = MultiThreadedExecutor(num_threads=3, context=ctx)
    executor.add_node(node)
    executor.add_node(mgr)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        assert mgr.change.wait_for_service(timeout_sec=10.0) and mgr.get.wait_for_service(timeout_sec=10.0)
        assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
        assert not mgr.transition(Transition.TRANSITION_CONFIGURE)  # the map is missing
        assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
        node.set_parameters([Parameter("map_path", value=str(drive.map_path))])
        assert mgr.transition(Transition.TRANSITION_CONFIGURE)
        assert mgr.state() == State.PRIMARY_STATE_INACTIVE and node.localizer is not None

        for raw in clouds[:3]:  # inactive: nobody listens, nothing is published
            mgr.cloud_pub.publish(raw)
        time.sleep(1.0)
        assert mgr.cloud_pub.get_subscription_count() == 0 and not mgr.poses

        assert mgr.transition(Transition.TRANSITION_ACTIVATE)
        assert mgr.state() == State.PRIMARY_STATE_ACTIVE
        assert wait(lambda: mgr.cloud_pub.get_subscription_count() > 0, 10.0)
        for k, raw in enumerate(clouds[3:10], start=1):  # one at a time: the first runs the global search
            mgr.cloud_pub.publish(raw)
            wait(lambda k=k: len(mgr.poses) >= k, 20.0)
        active_poses = len(mgr.poses)
        assert active_poses >= 5, active_poses

        assert mgr.transition(Transition.TRANSITION_DEACTIVATE)
        assert mgr.state() == State.PRIMARY_STATE_INACTIVE
        assert wait(lambda: mgr.cloud_pub.get_subscription_count() == 0, 10.0)
        for raw in clouds[10:]:
            mgr.cloud_pub.publish(raw)
        time.sleep(1.0)
        assert len(mgr.poses) == active_poses

        assert mgr.transition(Transition.TRANSITION_CLEANUP)
        assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
        assert node.localizer is None and node.map_points is None
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.close()
        node.destroy_node()
        mgr.destroy_node()
        rclpy.shutdown(context=ctx)
