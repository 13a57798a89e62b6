"""The localizer node in-process over loopback DDS: malformed streams, /initialpose, relocalize, latched map."""
from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from fflogo_core.io import write_cloud
from fflogo_ros import node as node_mod
from fflogo_ros import pointcloud as pc
from fflogo_ros.diagnostics import values_of
from fflogo_ros.malformed import KINDS, corrupt

FLOOR_Z = 0.7  # the synthetic room's floor is not at 0, so the /initialpose z fit shows


def room_map(path: Path, seed: int = 0) -> Path:
    """A 10 x 8 x 3 m box room (floor at FLOOR_Z) with two boxes, as a .pcd."""
    rng = np.random.default_rng(seed)
    n = 4000
    parts = [np.c_[rng.uniform(0, 10, n), rng.uniform(0, 8, n), np.full(n, FLOOR_Z)],
             np.c_[rng.uniform(0, 10, n), rng.uniform(0, 8, n), np.full(n, FLOOR_Z + 3)],
             np.c_[np.zeros(n), rng.uniform(0, 8, n), rng.uniform(0, 3, n) + FLOOR_Z],
             np.c_[np.full(n, 10.0), rng.uniform(0, 8, n), rng.uniform(0, 3, n) + FLOOR_Z],
             np.c_[rng.uniform(0, 10, n), np.zeros(n), rng.uniform(0, 3, n) + FLOOR_Z],
             np.c_[rng.uniform(0, 10, n), np.full(n, 8.0), rng.uniform(0, 3, n) + FLOOR_Z],
             np.c_[rng.uniform(2, 3, n // 4), np.full(n // 4, 2.0), rng.uniform(0, 1, n // 4) + FLOOR_Z]]
    return write_cloud(path, np.concatenate(parts))


class Probe(Node):
    """Test-side node: publishes clouds and /initialpose, records /diagnostics and the latched map."""

    def __init__(self, context: rclpy.Context) -> None:
        """Publishers, subscribers and the relocalize client."""
        super().__init__("probe", context=context)
        self.diag: dict[str, str] = {}
        self.maps: list[PointCloud2] = []
        self.cloud_pub = self.create_publisher(PointCloud2, "/stereo/points", 10)
        self.initial_pub = self.create_publisher(PoseWithCovarianceStamped, "/initialpose", 10)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.create_subscription(PointCloud2, "/fflogo/map", self.maps.append, node_mod.latched_qos())
        self.relocalize = self.create_client(Trigger, "/fflogo/relocalize")
        self.odom_pub = self.create_publisher(Odometry, "/odom", 100)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        """Keep the latest localizer status values."""
        values = values_of(msg)
        if values:
            self.diag = values


def wait(predicate, timeout: float = 10.0) -> bool:
    """Poll predicate until true or timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.fixture(scope="module")
def running(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[node_mod.LocalizerNode, Probe]]:
    """The localizer on a synthetic room map, with a probe node, spinning in a background executor."""
    map_path = room_map(tmp_path_factory.mktemp("node") / "room.pcd")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    loc = node_mod.LocalizerNode(context=ctx, parameter_overrides=[
        Parameter("map_path", value=str(map_path)), Parameter("diagnostics_period", value=0.2),
        Parameter("initialpose.base_height", value=0.1),
        # fixed: 'auto' re-subscribes when the publishers' QoS changes, and nodes of earlier test modules in this
        # domain may linger in discovery for a while (the choice itself: test_input_reliability_follows_the_publishers)
        Parameter("input_qos.reliability", value="reliable")])
    probe = Probe(ctx)
    executor = MultiThreadedExecutor(num_threads=2, context=ctx)
    executor.add_node(loc)
    executor.add_node(probe)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    assert wait(lambda: probe.cloud_pub.get_subscription_count() > 0 and probe.diag), "node not discovered"
    yield loc, probe
    executor.shutdown(timeout_sec=2.0)
    loc.close()
    loc.destroy_node()
    probe.destroy_node()
    rclpy.shutdown(context=ctx)


def _cloud(n: int = 200, frame: str = "camera_optical", stamp: float = 1.0) -> PointCloud2:
    """A valid cloud of n points in front of the camera."""
    pts = np.random.default_rng(n).uniform([-1, -1, 1], [1, 1, 4], size=(n, 3))
    return pc.xyz_to_cloud(pts, frame, stamp, rgb=np.zeros((n, 3)))


def malformed_clouds() -> dict[str, PointCloud2]:
    """One cloud per malformed category, with distinct stamps."""
    return {kind: corrupt(_cloud(stamp=10.0 + i), kind) for i, kind in enumerate(KINDS)}


def test_latched_map_reaches_late_subscriber(running: tuple[node_mod.LocalizerNode, Probe]) -> None:
    """The map is published once, transient local: the probe (created after it) still gets it, in the map frame."""
    _loc, probe = running
    assert wait(lambda: probe.maps)
    assert probe.maps[0].header.frame_id == "map" and probe.maps[0].width > 1000


def test_survives_malformed_stream(running: tuple[node_mod.LocalizerNode, Probe]) -> None:
    """Every malformed category is dropped, counted in diagnostics by category; the node keeps serving."""
    loc, probe = running
    base = loc.stats.malformed
    clouds = malformed_clouds()
    for k, msg in enumerate(clouds.values(), start=1):
        probe.cloud_pub.publish(msg)
        assert wait(lambda k=k: int(probe.diag.get("frames_malformed", -1)) >= base + k), probe.diag
    for _ in range(3):  # and a burst, with no waiting
        for msg in clouds.values():
            probe.cloud_pub.publish(msg)
    assert wait(lambda: probe.diag.get("failure") == "malformed input")
    d = probe.diag
    assert set(KINDS) | {pc.OUT_OF_ORDER} == set(pc.CATEGORIES)
    for category in clouds:
        assert f"{category}=" in d["malformed_categories"], (category, d["malformed_categories"])
    assert d["frames_processed"] == "0" and int(d["frames_received"]) >= len(clouds)
    probe.cloud_pub.publish(_cloud(n=20, stamp=30.0))  # valid, but far too few points: processed and rejected
    assert wait(lambda: probe.diag.get("frames_processed") == "1"), probe.diag
    assert probe.diag["failure"] == "weak overlap" and probe.diag["status"] == "initializing"
    assert probe.diag["frames_rejected"] == "1" and probe.diag["last_outcome"] == "processed"
    assert probe.relocalize.wait_for_service(timeout_sec=5.0)
    future = probe.relocalize.call_async(Trigger.Request())
    assert wait(future.done) and future.result().success


def _initialpose(x: float, y: float, z: float = 0.0, frame: str = "map", w: float = 1.0) -> PoseWithCovarianceStamped:
    """An RViz-like /initialpose."""
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = x, y, z
    msg.pose.pose.orientation.w = w
    return msg


def test_initialpose_checked_and_z_fitted(running: tuple[node_mod.LocalizerNode, Probe]) -> None:
    """Wrong frame, NaN and a pose off the map are rejected; a good one gets z = floor under (x, y) + base_height."""
    loc, probe = running
    loc.last_initial_pose = None
    probe.initial_pub.publish(_initialpose(5.0, 4.0, frame="odom"))
    probe.initial_pub.publish(_initialpose(float("nan"), 4.0))
    probe.initial_pub.publish(_initialpose(5.0, 4.0, w=0.0))
    probe.initial_pub.publish(_initialpose(500.0, -500.0))  # no map under it
    time.sleep(0.5)
    assert loc.last_initial_pose is None
    probe.initial_pub.publish(_initialpose(5.0, 4.0))
    assert wait(lambda: loc.last_initial_pose is not None)
    T = loc.last_initial_pose
    assert T[0, 3] == 5.0 and T[1, 3] == 4.0
    assert abs(T[2, 3] - (FLOOR_Z + 0.1)) < 0.02


def _stamped(sec: int, nanosec: int = 0) -> PointCloud2:
    """A valid cloud with a raw header stamp (20 points: rejected as weak overlap at once, no global search)."""
    msg = _cloud(n=20)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


def test_header_stamps_checked(running: tuple[node_mod.LocalizerNode, Probe]) -> None:
    """Zero, negative, non-normalised and far-future stamps, duplicates and small steps back are dropped by category;
    a jump back of more than stamps.reset_after restarts the localization and the frame is processed."""
    loc, probe = running

    def counted(key: str, n: int) -> bool:
        return wait(lambda: int(probe.diag.get(key, -1)) >= n)

    processed = int(probe.diag["frames_processed"])
    probe.cloud_pub.publish(_stamped(1000))
    assert counted("frames_processed", processed + 1), probe.diag
    now = int(time.time())
    for msg in (_stamped(999, 500_000_000), _stamped(1000), _stamped(0), _stamped(-5), _stamped(7, 4_000_000_000),
                _stamped(now + 3600)):
        # one at a time: the input is keep-last depth 1, so a loaded machine could overwrite a cloud sent 50 ms after
        # the previous one before the executor takes it
        malformed = int(probe.diag["frames_malformed"])
        probe.cloud_pub.publish(msg)
        assert counted("frames_malformed", malformed + 1), probe.diag
    cats = dict(kv.split("=") for kv in probe.diag["malformed_categories"].split(","))
    assert int(cats["out_of_order"]) >= 2 and int(cats["bad_stamp"]) >= 3, cats
    assert int(probe.diag["frames_processed"]) == processed + 1
    probe.cloud_pub.publish(_stamped(100))  # 900 s back: a restarted source
    assert counted("frames_processed", processed + 2) and probe.diag["stamp_resets"] == "1", probe.diag
    probe.cloud_pub.publish(_stamped(now - 10))  # a jump forward is time passing: processed
    assert counted("frames_processed", processed + 3), probe.diag


def _odometry(t: float, x: float, frame: str = "odom", child: str = "base_link") -> Odometry:
    """An odometry sample at stamp t, x metres along odom's x axis."""
    msg = Odometry(child_frame_id=child)
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int(round((t % 1) * 1e9))
    msg.pose.pose.position.x, msg.pose.pose.orientation.w = x, 1.0
    return msg


def test_odometry_used_while_it_flows_and_dropped_cleanly(running: tuple[node_mod.LocalizerNode, Probe]) -> None:
    """Odometry on /odom makes the odometry source 'topic' and predicts the frames it covers; a frame after the
    odometry stopped is processed without it; samples in the wrong frames or out of order are counted."""
    loc, probe = running
    base = int(probe.diag["frames_processed"])
    rejected = loc.stats.odometry_rejected
    t0 = float(int(time.time()) - 8)  # after the stamp test's last frame (now - 10), before the clock
    for k in range(11):
        probe.odom_pub.publish(_odometry(t0 + 0.05 * k, 0.02 * k))
    probe.odom_pub.publish(_odometry(t0 + 0.6, 0.3, frame="map"))  # wrong parent frame
    probe.odom_pub.publish(_odometry(t0 + 0.1, 0.05))  # older than the newest sample
    assert wait(lambda: loc.odometry.newest_stamp is not None and loc.odometry.newest_stamp >= t0 + 0.5)
    assert wait(lambda: loc.stats.odometry_rejected >= rejected + 2)
    frames = int(probe.diag.get("frames_odometry", 0))
    probe.cloud_pub.publish(_stamped(int(t0), 300_000_000))  # covered by odometry
    assert wait(lambda: int(probe.diag["frames_processed"]) == base + 1), probe.diag
    assert probe.diag["odometry_source"] == "topic" and int(probe.diag["frames_odometry"]) == frames + 1, probe.diag
    probe.cloud_pub.publish(_stamped(int(t0) + 2))  # odometry stopped 1.5 s before: constant velocity
    assert wait(lambda: int(probe.diag["frames_processed"]) == base + 2), probe.diag
    assert int(probe.diag["frames_odometry"]) == frames + 1 and int(probe.diag["odometry_rejected"]) >= rejected + 2


def test_relocalize_burst_all_answered(running: tuple[node_mod.LocalizerNode, Probe]) -> None:
    """50 relocalize calls at once: every caller gets its answer."""
    _loc, probe = running
    assert probe.relocalize.wait_for_service(timeout_sec=5.0)
    futures = [probe.relocalize.call_async(Trigger.Request()) for _ in range(50)]
    assert wait(lambda: all(f.done() for f in futures), timeout=20.0), sum(f.done() for f in futures)
    assert all(f.result().success for f in futures)


def test_missing_map_exits_nonzero(tmp_path: Path) -> None:
    """A missing, empty or wrong-format map_path: exit code 1, not a traceback."""
    assert node_mod.main(["localizer", "--ros-args", "-p", f"map_path:={tmp_path / 'nope.pcd'}"]) == node_mod.EXIT_MAP
    (tmp_path / "map.txt").write_text("1 2 3\n")
    assert node_mod.main(["localizer", "--ros-args", "-p", f"map_path:={tmp_path / 'map.txt'}"]) == node_mod.EXIT_MAP
    assert node_mod.main(["localizer"]) == node_mod.EXIT_MAP
    write_cloud(tmp_path / "tiny.pcd", np.ones((3, 3)))
    assert node_mod.main(["localizer", "--ros-args", "-p", f"map_path:={tmp_path / 'tiny.pcd'}"]) == node_mod.EXIT_MAP


def test_bad_parameter_exits_2(tmp_path: Path) -> None:
    """A non-numeric value for a float parameter is reported as a bad parameter."""
    m = room_map(tmp_path / "m.pcd")
    argv = ["localizer", "--ros-args", "-p", f"map_path:={m}", "-p", "localizer.crop_radius:=abc"]
    assert node_mod.main(argv) == node_mod.EXIT_PARAMS
    argv = ["localizer", "--ros-args", "-p", f"map_path:={m}", "-p", "input_qos.reliability:=sometimes"]
    assert node_mod.main(argv) == node_mod.EXIT_PARAMS


def test_input_reliability_follows_the_publishers() -> None:
    """'auto' is reliable only when every publisher is; fixed settings win; no publisher keeps the current choice."""
    from rclpy.qos import ReliabilityPolicy as R

    choose = node_mod.choose_reliability
    assert choose("auto", [R.RELIABLE, R.RELIABLE], None) == R.RELIABLE
    assert choose("auto", [R.RELIABLE, R.BEST_EFFORT], R.RELIABLE) == R.BEST_EFFORT
    assert choose("auto", [], None) == R.BEST_EFFORT and choose("auto", [], R.RELIABLE) == R.RELIABLE
    assert choose("reliable", [R.BEST_EFFORT], None) == R.RELIABLE
    assert choose("best_effort", [R.RELIABLE], None) == R.BEST_EFFORT
    with pytest.raises(ValueError):
        choose("sometimes", [], None)
