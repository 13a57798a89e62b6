"""The `fflogo_localizer` rclpy node: stereo PointCloud2 in, pose of base_link in the LiDAR map out.

Thin by design: parameters (fflogo_ros.params), PointCloud2 parsing (fflogo_ros.pointcloud), and publishing.
The callbacks only queue the cloud (at most `worker_queue_depth` waiting, the oldest dropped beyond) and commands;
one worker thread runs `Localizer.process`, so the executor keeps counting (and dropping) frames while a frame is
being registered.
"""
from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidTopicNameException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.service import Service
from rclpy.timer import Timer
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from fflogo_core.geometry import invert, to_o3d, transform_points
from fflogo_core.io import read_cloud
from fflogo_core.localization import Estimate, Localizer
from fflogo_core.localization.descriptors import cache_path_for
from fflogo_core.localization.localizer import catch_up_subset

from . import diagnostics as diag
from . import tf as tf_out
from .convert import covariance_to_msg, matrix_to_pose_msg, pose_msg_to_matrix, stamp_to_sec
from .initial_pose import floor_height
from fflogo_core.localization.odometry import OdometryBuffer
from .params import NODE_NAME, ParamError, Settings, all_params, check_params_files, check_value, unknown_names
from .pointcloud import UNKNOWN_FRAME, MalformedCloud, cloud_to_xyz, xyz_to_cloud
from .stamps import CLOCK_RESET, check_stamp

EXIT_OK, EXIT_MAP, EXIT_PARAMS = 0, 1, 2


class MapError(RuntimeError):
    """The map file is missing, unreadable or unusable."""


class FrameQueue:
    """Bounded mailbox: put() appends and, past `depth` waiting items, drops the oldest (reported as dropped);
    take() waits for the oldest. depth 1 = always the latest; depth 2 absorbs one slow frame without a drop."""

    def __init__(self, depth: int = 1) -> None:
        """Empty queue holding at most depth items."""
        self._cond = threading.Condition()
        self._items: deque[Any] = deque()
        self._depth = max(int(depth), 1)
        self._closed = False

    def put(self, item: Any) -> Any:
        """Store item; returns the oldest waiting item when it was dropped to make room, else None."""
        with self._cond:
            self._items.append(item)
            dropped = self._items.popleft() if len(self._items) > self._depth else None
            self._cond.notify()
            return dropped

    def take(self, timeout: float = 0.2) -> Any:
        """The oldest waiting item, or None after timeout or once closed."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        """Wake the waiting worker for shutdown."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


def latched_qos() -> QoSProfile:
    """Reliable + transient local, keep last 1: late joiners (RViz) get the map."""
    return QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}


def input_qos(reliability: ReliabilityPolicy, depth: int = 1) -> QoSProfile:
    """Input QoS: keep last depth (stale frames are dropped while the node is busy), volatile, given reliability."""
    qos = QoSProfile(depth=max(int(depth), 1), history=HistoryPolicy.KEEP_LAST, reliability=reliability)
    qos.durability = qos_profile_sensor_data.durability
    return qos


def choose_reliability(setting: str, offered: list[ReliabilityPolicy], current: ReliabilityPolicy | None) -> ReliabilityPolicy:
    """Input reliability for the setting: fixed, or 'auto' = reliable when every publisher offers it, best effort
    when any does not (a reliable subscriber cannot hear it); with no publisher, the current one (best effort first)."""
    if setting in RELIABILITY:
        return RELIABILITY[setting]
    if setting != "auto":
        raise ValueError(f"input_qos.reliability must be 'auto', 'reliable' or 'best_effort', got {setting!r}")
    if not offered:
        return current if current is not None else ReliabilityPolicy.BEST_EFFORT
    reliable = all(r == ReliabilityPolicy.RELIABLE for r in offered)
    return ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT


def load_map(path: str) -> np.ndarray:
    """Read the map cloud; MapError with a clear message when the path is empty, missing or unreadable."""
    if not path:
        raise MapError("parameter 'map_path' is empty: set it to the prebuilt LiDAR map (.pcd or .ply)")
    p = Path(path).expanduser()
    if p.suffix.lower() not in (".pcd", ".ply"):
        raise MapError(f"map_path {str(p)!r}: expected a .pcd or .ply file")
    try:
        return read_cloud(p)
    except (FileNotFoundError, ValueError, OSError) as exc:
        raise MapError(f"cannot load map_path {str(p.resolve())!r}: {exc}") from exc


class LocalizerRuntime:
    """The node's work, shared by the plain node and the lifecycle node (mixed into an rclpy Node).

    Stages as in a managed node: _declare (parameters, at construction), _configure (map, localizer, publishers,
    worker), _activate (subscriptions, service, timers), _deactivate (they go; the worker idles), _cleanup (all goes).
    """

    settings: Settings

    # --- set-up ----------------------------------------------------------------------------------------------------
    def _declare(self) -> Settings:
        """Declare every parameter with its description and return their values (see _read_settings); ParamError
        also for parameters given for this node that it does not declare (typos)."""
        params = all_params()
        for p in params:
            # typed by check_value, not by rclpy (whose errors name no allowed values): any type is accepted here
            self.declare_parameter(p.name, p.default, ParameterDescriptor(description=p.description, dynamic_typing=True))
        overrides = getattr(self, "_parameter_overrides", {})  # rclpy: the values given for this node
        line = unknown_names(list(overrides), [p.name for p in params] + list(self._parameters))
        if line:
            raise ParamError(line)
        return self._read_settings()

    def _read_settings(self) -> Settings:
        """The current parameter values, each checked (ParamError for a wrong type or choice)."""
        return Settings({p.name: check_value(p, self.get_parameter(p.name).value) for p in all_params()})

    def _make_publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        """A publisher (the lifecycle node makes lifecycle publishers)."""
        return self.create_publisher(msg_type, topic, qos)

    def _configure(self) -> None:
        """Load the map and build the localizer (MapError when it fails); create the publishers; start the worker."""
        s = self.settings
        self.stats = diag.FrameStats(overload_window=int(s["overload_window"]), overload_ratio=float(s["overload_ratio"]))
        cfg = s.localizer_config()
        self.map_points = load_map(s["map_path"])
        self.get_logger().info(f"map {s['map_path']}: {len(self.map_points)} points; building the localizer")
        cache = cache_path_for(Path(s["map_path"]).expanduser()) if s["map_descriptor_cache"] else None
        try:
            self.localizer = Localizer(self.map_points, cfg, descriptor_cache=cache)
        except ValueError as exc:  # e.g. too few valid map points
            raise MapError(f"map {s['map_path']!r} is unusable: {exc}") from exc
        if self.localizer.engine is not None:
            self.get_logger().info(f"map FF descriptors: {len(self.localizer.engine.map)} points, cache "
                                   f"{self.localizer.descriptor_cache_status} ({cache}), "
                                   f"{self.localizer.descriptor_seconds:.2f} s")
        self.T_sensor_base = invert(cfg.T_base_sensor)
        self._slot = FrameQueue(int(s["worker_queue_depth"]))
        self._backlog: deque[PointCloud2] = deque(maxlen=max(int(s["catch_up_frames"]), 0))  # dropped, newest last
        self._backlog_lock = threading.Lock()
        self._held: dict[float, Any] = {}  # header stamps of the frames placed from an unconfirmed global pose
        self._commands: list[tuple[str, np.ndarray | None]] = []
        self._cmd_lock = threading.Lock()
        self.last_initial_pose: np.ndarray | None = None  # the latest accepted /initialpose (z fitted)
        if s.initial_pose is not None:
            self._commands.append(("initial_pose", s.initial_pose))
        self.odometry = OdometryBuffer(tolerance=float(s["odometry.tolerance"]))
        self._odom_source: str | None = None if s["odometry.source"] == "auto" else s["odometry.source"]
        self.stats.odometry_source = "none" if s["odometry.source"] in ("auto", "none") else s["odometry.source"]
        self._last_frame_stamp: float | None = None
        self._last_accepted = False  # whether the last frame the worker handled was accepted
        self._T_map_odom: np.ndarray | None = None
        self._publish_tf = bool(s["publish_tf"]) and tf_out.available()
        if s["publish_tf"] and not tf_out.available():
            self.get_logger().warn("publish_tf: tf2_msgs is not installed (./dev setup builds it; a ROS install has "
                                   "it); no transform is published")
        self.pose_pub = self._make_publisher(PoseStamped, s["topics.pose"], 10)
        self.pose_cov_pub = self._make_publisher(PoseWithCovarianceStamped, s["topics.pose_with_covariance"], 10)
        self.diag_pub = self._make_publisher(DiagnosticArray, s["topics.diagnostics"], 10)
        self.map_pub = self._make_publisher(PointCloud2, s["topics.map"], latched_qos())
        self.tf_pub = self._make_publisher(tf_out.TFMessage, s["topics.tf"], tf_out.TF_QOS) if self._publish_tf else None
        self._io: list[Any] = []  # subscriptions, service and timers of the active state
        self._cloud_sub = None
        self._reliability: ReliabilityPolicy | None = None
        self._running = True
        self._worker = threading.Thread(target=self._work, name="fflogo_worker", daemon=True)
        self._worker.start()

    def _activate(self) -> None:
        """Subscribe the input, /initialpose and odometry, serve relocalize, start the timers, publish the map."""
        s = self.settings
        self._update_input_subscription()
        if s["input_qos.reliability"] == "auto":
            self._io.append(self.create_timer(1.0, self._update_input_subscription))
        self._io.append(self.create_subscription(PoseWithCovarianceStamped, s["topics.initialpose"], self._on_initialpose, 10))
        # 'auto': both subscribed; the first source that delivers is used and the other's messages are ignored
        # (_add_odometry). Its subscription stays: destroying one while the executor spins can kill the executor's
        # thread (rclpy's InvalidHandle from the destroyed subscription's event handlers, ros2/rclpy#1284; it did so
        # once in a test run here)
        if s["odometry.source"] in ("topic", "auto"):
            self._io.append(self.create_subscription(Odometry, s["topics.odom"], self._on_odometry, 100))
        if s["odometry.source"] in ("tf", "auto") and tf_out.available():
            self._io.append(self.create_subscription(tf_out.TFMessage, s["topics.tf"], self._on_tf, tf_out.TF_QOS))
        # a deep request queue: a burst of callers (50 at once) all get their answer
        self._io.append(self.create_service(Trigger, s["services.relocalize"], self._on_relocalize,
                                            qos_profile=QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)))
        self._io.append(self.create_timer(max(float(s["diagnostics_period"]), 0.05), self._publish_diagnostics))
        self._publish_map()
        self.get_logger().info(f"ready ({Path(__file__).parent}): {s['topics.input']} ({s['sensor_frame']}) -> {s['topics.pose']} "
                               f"({s['map_frame']} <- {s['base_frame']}); odometry {s['odometry.source']}, "
                               f"tf {'on' if self._publish_tf else 'off'}")

    def _deactivate(self) -> None:
        """Stop listening: the subscriptions, service and timers go; queued frames are dropped."""
        for entity in self._io + ([self._cloud_sub] if self._cloud_sub is not None else []):
            if isinstance(entity, Timer):
                entity.cancel()
                self.destroy_timer(entity)
            elif isinstance(entity, Service):
                self.destroy_service(entity)
            else:
                self.destroy_subscription(entity)
        self._io, self._cloud_sub, self._reliability = [], None, None
        while self._slot.take(timeout=0.0) is not None:
            pass

    def _cleanup(self) -> None:
        """Stop the worker (the current frame finishes first) and release the publishers, localizer and map."""
        self.close()
        for pub in (self.pose_pub, self.pose_cov_pub, self.diag_pub, self.map_pub, self.tf_pub):
            if pub is not None:
                self._destroy_publisher(pub)
        self.localizer = None
        self.map_points = None

    def close(self) -> None:
        """Stop the worker thread (the current frame finishes first); nothing to do before _configure."""
        if getattr(self, "_worker", None) is None:
            return
        self._running = False
        self._slot.close()
        self._worker.join(timeout=30.0)
        self._worker = None

    def _destroy_publisher(self, pub: Any) -> None:
        """Destroy a publisher made by _make_publisher."""
        self.destroy_publisher(pub)

    def _update_input_subscription(self) -> None:
        """(Re)create the input subscription when the chosen reliability changes (see choose_reliability)."""
        s = self.settings
        offered = [i.qos_profile.reliability for i in self.get_publishers_info_by_topic(s["topics.input"])]
        wanted = choose_reliability(s["input_qos.reliability"], offered, self._reliability)
        if wanted == self._reliability:
            return
        if self._cloud_sub is not None:
            self.destroy_subscription(self._cloud_sub)
        self._cloud_sub = self.create_subscription(PointCloud2, s["topics.input"], self._on_cloud,
                                                   input_qos(wanted, s["input_qos.depth"]))
        self._reliability = wanted
        name = "reliable" if wanted == ReliabilityPolicy.RELIABLE else "best_effort"
        self.stats.input_reliability = name
        self.get_logger().info(f"input {s['topics.input']}: {name} subscription (depth {s['input_qos.depth']}, "
                               f"setting {s['input_qos.reliability']!r})")

    def _publish_map(self) -> None:
        """Publish the (voxelised) map once on the latched topic."""
        voxel = float(self.settings["map_publish_voxel"])
        pts = self.map_points
        if voxel > 0:
            pts = np.asarray(to_o3d(pts).voxel_down_sample(voxel).points)
        self.map_pub.publish(xyz_to_cloud(pts, self.settings["map_frame"], self.get_clock().now().to_msg()))

    # --- callbacks (executor thread: cheap) --------------------------------------------------------------------------
    def _on_cloud(self, msg: PointCloud2) -> None:
        """Queue the cloud for the worker; count the one it pushes out as dropped (kept for a catch-up)."""
        dropped = self._slot.put(msg)
        self.stats.on_received(dropped is not None)
        if dropped is not None:
            with self._backlog_lock:
                self._backlog.append(dropped)

    def _add_odometry(self, source: str, parent: str, child: str, stamp: Any, T: Any) -> None:
        """One odometry sample (T: the pose message or transform -> matrix callable) from source, frames checked."""
        s = self.settings
        if self._odom_source is None:
            self._odom_source = self.stats.odometry_source = source  # 'auto': the first source that delivers
            self.get_logger().info(f"odometry from {source}: the motion prior follows {s['odom_frame']} -> {s['base_frame']}")
        if source != self._odom_source:
            return
        try:
            if parent != s["odom_frame"] or child != s["base_frame"]:
                raise ValueError(f"frames {parent!r} -> {child!r}, expected {s['odom_frame']!r} -> {s['base_frame']!r}")
            ok = self.odometry.add(stamp_to_sec(stamp), T())
        except ValueError as exc:
            ok = False
            self.get_logger().warn(f"odometry sample dropped: {exc}", throttle_duration_sec=5.0)
        if not ok:
            self.stats.odometry_rejected += 1

    def _on_odometry(self, msg: Odometry) -> None:
        """nav_msgs/Odometry: T_odom_base at its stamp."""
        self._add_odometry("topic", msg.header.frame_id, msg.child_frame_id, msg.header.stamp,
                           lambda: pose_msg_to_matrix(msg.pose.pose))

    def _on_tf(self, msg: Any) -> None:
        """tf2_msgs/TFMessage: the odom_frame -> base_frame transforms in it (others, ours included, are ignored)."""
        s = self.settings
        for t in msg.transforms:
            if t.header.frame_id == s["odom_frame"] and t.child_frame_id == s["base_frame"]:
                self._add_odometry("tf", t.header.frame_id, t.child_frame_id, t.header.stamp,
                                   lambda t=t: tf_out.transform_to_matrix(t))

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        """Check frame and values, fit z to the map, queue the pose for the worker."""
        s = self.settings
        if msg.header.frame_id not in (s["map_frame"], ""):
            self.get_logger().warn(f"/initialpose in frame {msg.header.frame_id[:64]!r} ignored: expected "
                                   f"{s['map_frame']!r}", throttle_duration_sec=1.0)
            self.stats.initialpose_rejected += 1
            return
        try:
            T = pose_msg_to_matrix(msg.pose.pose)
        except ValueError as exc:
            self.get_logger().warn(f"/initialpose rejected: {exc}", throttle_duration_sec=1.0)
            self.stats.initialpose_rejected += 1
            return
        reach = float(s["localizer.global_initial_pose_radius"])
        near = (self.map_points[:, 0] - T[0, 3]) ** 2 + (self.map_points[:, 1] - T[1, 3]) ** 2 <= reach * reach
        if not near.any():  # a click off the map: the search around it could never succeed
            self.get_logger().warn(f"/initialpose ({T[0, 3]:.2f}, {T[1, 3]:.2f}) rejected: no map point within "
                                   f"{reach:.1f} m (localizer.global_initial_pose_radius)", throttle_duration_sec=1.0)
            self.stats.initialpose_rejected += 1
            return
        if s["initialpose.fit_z"]:
            z = floor_height(self.map_points, T[0, 3], T[1, 3], float(s["initialpose.fit_radius"]))
            if z is None:
                self.get_logger().warn(f"/initialpose: no map floor near ({T[0, 3]:.2f}, {T[1, 3]:.2f}); keeping z={T[2, 3]:.2f}")
            else:
                T[2, 3] = z + float(s["initialpose.base_height"])
        self.get_logger().info(f"initial pose set: xyz {np.round(T[:3, 3], 3).tolist()}")
        self.stats.initialpose_accepted += 1
        self.last_initial_pose = T
        with self._cmd_lock:
            self._commands.append(("initial_pose", T))

    def _on_relocalize(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Queue a global relocalization for the next frame (requests queued meanwhile make one search)."""
        with self._cmd_lock:
            if ("relocalize", None) not in self._commands:
                self._commands.append(("relocalize", None))
        response.success = True
        response.message = "relocalization requested: the next frame is localized globally"
        self.get_logger().info(response.message, throttle_duration_sec=1.0)
        return response

    def _publish_diagnostics(self) -> None:
        """Publish the current status and counters."""
        self.diag_pub.publish(self.stats.to_msg(self.get_clock().now().to_msg()))

    # --- worker thread ---------------------------------------------------------------------------------------------
    def _work(self) -> None:
        """Take the latest cloud, localize it, publish; never dies on a bad frame."""
        while self._running:
            msg = self._slot.take()
            self._apply_commands()
            if msg is None:
                continue
            try:
                self._handle(msg)
            except Exception as exc:  # noqa: BLE001 - one frame must never stop the node
                self.get_logger().error(f"frame failed: {type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                                        throttle_duration_sec=5.0)
                self.stats.on_error(self.localizer.state, f"{type(exc).__name__}: {exc}", msg.header.stamp)
            self._publish_diagnostics()

    def _apply_commands(self) -> None:
        """Hand queued /initialpose and relocalize requests to the core (between frames)."""
        with self._cmd_lock:
            commands, self._commands = self._commands, []
        for name, T in commands:
            if name == "initial_pose":
                self.localizer.set_initial_pose(T)
            else:
                self.localizer.relocalize()

    def _drop(self, exc: MalformedCloud, stamp: Any) -> None:
        """Count and log (throttled) a cloud that cannot be used."""
        self.stats.on_malformed(exc.category, stamp)
        self.get_logger().warn(f"malformed cloud dropped ({self.stats.malformed} so far): {exc}",
                               throttle_duration_sec=float(self.settings["malformed_log_period"]))

    def _stamp_verdict(self, stamp: Any, last: float | None) -> str:
        """check_stamp against the node's clock and the stamps.* parameters (MalformedCloud for a bad stamp)."""
        s = self.settings
        return check_stamp(stamp, self.get_clock().now().nanoseconds * 1e-9, last, float(s["stamps.max_future"]),
                           float(s["stamps.reset_after"]))

    def _check_stamp(self, stamp: Any) -> None:
        """MalformedCloud for a bad stamp; a jump of the clock backwards restarts the localization."""
        if self._stamp_verdict(stamp, self._last_frame_stamp) == CLOCK_RESET:
            self.get_logger().warn(f"input clock jumped back by {self._last_frame_stamp - stamp_to_sec(stamp):.1f} s "
                                   "(restarted source?): localizing globally again")
            self.stats.stamp_resets += 1
            self.localizer.relocalize()
            self.odometry.clear()
            with self._backlog_lock:
                self._backlog.clear()

    def _handle(self, msg: PointCloud2) -> None:
        """Check, parse, localize and publish one cloud."""
        s = self.settings
        try:
            self._check_stamp(msg.header.stamp)
            points = self._sensor_points(msg)
        except MalformedCloud as exc:
            self._drop(exc, msg.header.stamp)
            return
        stamp = stamp_to_sec(msg.header.stamp)
        if int(s["catch_up_tracking_frames"]) > 0 and self._last_accepted and self.localizer.state == "tracking" \
                and self._last_frame_stamp is not None:
            try:  # the frames dropped while the last (accepted) frame was registered, oldest first, before this one
                self._catch_up(self._last_frame_stamp, rounds=1, before=stamp, limit=int(s["catch_up_tracking_frames"]),
                               spread=bool(s["catch_up_tracking_spread"]))
            except Exception as exc:  # noqa: BLE001 - only the catch-up is lost; this frame is still handled
                self.get_logger().error(f"catch-up failed: {type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                                        throttle_duration_sec=5.0)
        self._localize(msg, points, stamp)

    def _localize(self, msg: PointCloud2, points: np.ndarray, stamp: float, confirming_search: bool = False) -> None:
        """Localize one parsed cloud, publish, and go on through the frames dropped meanwhile."""
        s = self.settings
        self._last_frame_stamp = stamp
        odom = self._odometry_at(stamp, wait=True)
        est = self.localizer.process(points, stamp, odom)
        self._last_accepted = est.accepted
        self.stats.on_estimate(est.status, est.accepted, est.reason, est.mode, est.fitness, est.latency,
                               msg.header.stamp, odometry=odom is not None, confirm_search=confirming_search)
        self._publish_confirmed(msg.header.stamp if self.localizer.confirming else None)
        if est.pose is not None and (est.accepted or s["publish_rejected"]):
            self._publish_pose(est, msg.header.stamp)
        if est.mode == "global" and (est.accepted or self.localizer.confirming):
            self._publish_diagnostics()  # this frame's outcome first: a confirming search, the catch-up report newer ones
            if not confirming_search and self.localizer.confirming and s["confirm_next_dropped"] \
                    and (nxt := self._oldest_dropped(stamp)) is not None:
                try:  # the next frame's search confirms it now, before the track through the rest
                    self._localize(*nxt, confirming_search=True)
                    return
                except Exception as exc:  # noqa: BLE001 - this frame was handled; the catch-up below still runs
                    self.get_logger().error(f"confirming search failed: {type(exc).__name__}: {exc}\n"
                                            f"{traceback.format_exc()}", throttle_duration_sec=5.0)
                    self.stats.on_error(self.localizer.state, f"{type(exc).__name__}: {exc}", nxt[0].header.stamp)
            try:  # the frames dropped meanwhile: tracked from the global pose, or from the unconfirmed one for the next search
                self._catch_up(stamp)
            except Exception as exc:  # noqa: BLE001 - the frame itself was handled and counted; only the catch-up is lost
                self.get_logger().error(f"catch-up failed: {type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                                        throttle_duration_sec=5.0)
        elif est.accepted:
            with self._backlog_lock:  # older frames are past; those dropped meanwhile wait for the next frame
                kept = [m for m in self._backlog if stamp_to_sec(m.header.stamp) > stamp]
                self._backlog.clear()
                self._backlog.extend(kept)

    def _odometry_at(self, stamp: float, wait: bool = False) -> np.ndarray | None:
        """T_odom_base at stamp (waiting up to odometry.wait for a sample at or after it), or None."""
        if self._odom_source in (None, "none"):
            return None
        newest = self.odometry.newest_stamp
        if wait and newest is not None and newest < stamp:
            deadline = time.monotonic() + float(self.settings["odometry.wait"])
            while time.monotonic() < deadline and (self.odometry.newest_stamp or 0.0) < stamp:
                time.sleep(0.002)
        return self.odometry.at(stamp)

    def _oldest_dropped(self, after: float) -> tuple[PointCloud2, np.ndarray, float] | None:
        """Take the oldest usable dropped frame newer than `after` out of the backlog: (message, points, stamp)."""
        while True:
            with self._backlog_lock:
                newer = [m for m in self._backlog if stamp_to_sec(m.header.stamp) > after]
                if not newer:
                    return None
                m = min(newer, key=lambda x: stamp_to_sec(x.header.stamp))
                self._backlog.remove(m)
            try:  # the checks of a frame the worker takes (a clock reset or a bad cloud is skipped, already counted)
                if self._stamp_verdict(m.header.stamp, after) != CLOCK_RESET:
                    return m, self._sensor_points(m), stamp_to_sec(m.header.stamp)
            except MalformedCloud:
                pass
            after = stamp_to_sec(m.header.stamp)

    def _catch_up(self, after: float, rounds: int = 5, before: float | None = None, limit: int | None = None,
                  spread: bool = True) -> None:
        """Track through the dropped frames newer than `after` (and older than `before`, which stay in the backlog;
        at most `limit` of them: spread between the last pose and the next frame, or the newest, as
        localizer.catch_up_subset picks them among those with a usable stamp), oldest first: the motion between two
        frames is what ICP from the prediction bridges. Publishes their poses (an unconfirmed pose's once confirmed),
        in rounds while frames keep being dropped meanwhile."""
        for _ in range(rounds):
            with self._backlog_lock:
                items = [m for m in self._backlog if stamp_to_sec(m.header.stamp) > after]
                later = [m for m in items if before is not None and stamp_to_sec(m.header.stamp) >= before]
                items = [m for m in items if before is None or stamp_to_sec(m.header.stamp) < before]
                self._backlog.clear()
                self._backlog.extend(later)
            usable, last = [], after
            for m in items:  # the same checks as a frame the worker takes (stamps first: the track must stay monotonic)
                try:
                    if self._stamp_verdict(m.header.stamp, last) != CLOCK_RESET:
                        usable.append(m)
                        last = stamp_to_sec(m.header.stamp)
                except MalformedCloud:
                    continue  # already counted as dropped
            if limit is not None:  # picked among the usable stamps, so a skipped frame leaves no double gap
                usable = [usable[i] for i in catch_up_subset(len(usable), limit, spread)]
            if not usable:
                return
            frames, msgs = [], []
            for m in usable:
                try:
                    t = stamp_to_sec(m.header.stamp)
                    frames.append((self._sensor_points(m), t, self._odometry_at(t)))
                    msgs.append(m)
                except MalformedCloud:
                    continue  # already counted as dropped; a malformed frame adds nothing to a catch-up
            if self.localizer.confirming:  # tracks the unconfirmed global pose; published once confirmed
                self.localizer.catch_up(frames)
                if not frames or not self.localizer.confirming:  # none left, or the pending pose did not track
                    return
                self._held.update((f[1], m.header.stamp) for f, m in zip(frames, msgs))
                after = frames[-1][1]  # and the frames dropped meanwhile: the next search compares with the newest
                continue
            estimates = self.localizer.catch_up(frames)
            for m, est in zip(msgs, estimates):
                self.stats.on_caught_up(est.fitness, est.latency, m.header.stamp)
                self._publish_pose(est, m.header.stamp)
                self._last_frame_stamp = est.stamp
                self._publish_diagnostics()
            self.get_logger().info(f"caught up {len(estimates)} of {len(frames)} dropped frames")
            if len(estimates) < len(frames) or not estimates:
                return
            after = frames[-1][1]

    def _publish_confirmed(self, held: Any) -> None:
        """Publish, oldest first, the earlier frames' poses that this frame's search confirmed; remember this frame's
        header stamp (held) while its global pose waits for confirmation; forget the held stamps otherwise."""
        late = [(est, self._held[est.stamp]) for est in self.localizer.take_confirmed() if est.stamp in self._held]
        for est, stamp in late:
            self._publish_pose(est, stamp)
        if late:
            self.stats.on_confirmed(len(late))
            self.get_logger().info(f"global pose confirmed: {len(late)} earlier frames published")
        if held is None:
            self._held.clear()
            return
        self._held[stamp_to_sec(held)] = held
        while len(self._held) > 4 * int(self.settings["catch_up_frames"]) + 8:  # a long wait: only the newest count
            self._held.pop(next(iter(self._held)))

    def _sensor_points(self, msg: PointCloud2) -> np.ndarray:
        """Points in sensor_frame (clouds in base_frame are moved there); MalformedCloud otherwise."""
        s = self.settings
        frame = msg.header.frame_id
        if frame not in (s["sensor_frame"], s["base_frame"]):
            raise MalformedCloud(UNKNOWN_FRAME, f"frame_id {frame!r}, expected {s['sensor_frame']!r} or {s['base_frame']!r}")
        points = cloud_to_xyz(msg, max_pixels=self.localizer.cfg.frame_max_pixels)
        return points if frame == s["sensor_frame"] else transform_points(self.T_sensor_base, points)

    def _publish_pose(self, est: Estimate, stamp: Any) -> None:
        """PoseStamped and PoseWithCovarianceStamped of base_frame in map_frame, stamped with the input stamp; the
        transform on /tf for an accepted pose."""
        s = self.settings
        header = Header(frame_id=s["map_frame"], stamp=stamp)
        pose = matrix_to_pose_msg(est.pose)
        self.pose_pub.publish(PoseStamped(header=header, pose=pose))
        msg = PoseWithCovarianceStamped(header=header)
        msg.pose.pose = pose
        msg.pose.covariance = covariance_to_msg(est.covariance)
        self.pose_cov_pub.publish(msg)
        if est.accepted and self.tf_pub is not None:
            self._publish_transform(est.pose, stamp)

    def _publish_transform(self, T_map_base: np.ndarray, stamp: Any) -> None:
        """map -> odom when odometry is in use (from the odometry pose at the frame's stamp as known now, after the
        registration: interpolated where the prediction may have had to extrapolate; without one, the last map -> odom
        again), map -> base_link without odometry; future-dated by transform_tolerance."""
        s = self.settings
        odom = self._odometry_at(stamp_to_sec(stamp))
        when = tf_out.future_dated(stamp, float(s["transform_tolerance"]))
        if self._odom_source in (None, "none"):
            t = tf_out.transform_msg(T_map_base, s["map_frame"], s["base_frame"], when)
        else:
            if odom is not None:
                self._T_map_odom = tf_out.map_to_odom(T_map_base, odom)
            if self._T_map_odom is None:
                return
            t = tf_out.transform_msg(self._T_map_odom, s["map_frame"], s["odom_frame"], when)
        self.tf_pub.publish(tf_out.TFMessage(transforms=[t]))


class LocalizerNode(LocalizerRuntime, Node):
    """The plain rclpy node: configured and active from construction."""

    def __init__(self, **node_kwargs: Any) -> None:
        """Declare parameters (ParamError), load the map (MapError), create the I/O and start the worker."""
        Node.__init__(self, NODE_NAME, **node_kwargs)
        self.settings = self._declare()
        self._configure()
        self._activate()


def run(make_node: Any, argv: list[str] | None = None, activate: Any = None) -> int:
    """Run the node make_node(context-free kwargs) builds until Ctrl-C: exit 1 when the map cannot be loaded, 2 on a
    bad parameter, params file or ROS argument (one line, no traceback). activate(node) runs before spinning."""
    args = sys.argv if argv is None else argv
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")  # fflogo_core's logs
    rlog = rclpy.logging.get_logger(NODE_NAME)  # rcutils logging works before rclpy.init
    try:
        check_params_files(args)
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - rclpy.init raises RCLError etc. on bad ROS arguments
        rlog.fatal(f"bad parameter or ROS argument: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
        return EXIT_PARAMS
    node = None
    code = EXIT_OK
    try:
        node = make_node()
        if activate is not None:
            activate(node)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except MapError as exc:
        rlog.fatal(str(exc))
        code = EXIT_MAP
    except (ValueError, TypeError, ParameterException, InvalidTopicNameException) as exc:
        rlog.fatal(f"bad parameter: {exc}")
        code = EXIT_PARAMS
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        # a Ctrl-C that shuts the context down while the executor builds its wait set surfaces as an RCLError
        # ("the given context is not valid") instead of ExternalShutdownException: a clean stop all the same
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


def main(argv: list[str] | None = None) -> int:
    """Console script `localizer`: the plain node."""
    return run(LocalizerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
