"""Rosbag replay harness: bag clouds -> real rclpy publisher -> the localizer node (a subprocess) -> scored poses.

The bag is read with rosbags; each /stereo/points message is published as its raw CDR bytes at the bag's timing
(scaled by `rate`; rate 0 = lockstep: the next frame goes out once the node reported the previous one). A real
subscriber records /fflogo/pose and the node's per-frame /diagnostics; poses are scored against
/ground_truth/pose by header stamp.
"""
from __future__ import annotations

import json
import logging
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from scipy.spatial.transform import Rotation
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from fflogo_core.io import read_cloud

from . import bagio, dds, scoring
from . import tf as tf_io
from .convert import pose_msg_to_matrix, stamp_to_ns, stamp_to_sec
from .diagnostics import values_of
from .node import RELIABILITY, choose_reliability, latched_qos

log = logging.getLogger(__name__)
REPO_PARAMS = Path(__file__).resolve().parents[1] / "config" / "localizer.yaml"


@dataclass
class ReplayOptions:
    """What to replay, where to write, and how to run the node."""

    bag: Path
    out: Path
    params: Path | None = None  # None: config/localizer.yaml of this checkout, else the installed share copy
    rate: float = 1.0  # bag-time speed factor; 0 = lockstep
    node_cmd: list[str] | None = None  # default: this Python running fflogo_ros.node
    overrides: dict[str, str] = field(default_factory=dict)  # extra `-p name:=value`
    use_bag_map: bool = True  # map_path := the map beside the bag
    use_bag_extrinsic: bool = True  # extrinsic.* := the drive JSON's camera extrinsic
    max_frames: int | None = None
    initial_pose_from_gt: bool = False  # start the node from the first ground-truth pose (skips global search)
    domain_id: int | None = None  # None: $ROS_DOMAIN_ID, else a random one (isolates concurrent replays)
    startup_timeout: float = 180.0
    # lockstep: longest wait for the node's answer to one frame (a global search at 720p takes seconds); a frame left
    # unanswered is counted ('unanswered' in the summary) and the replay goes on. Realtime: the final idle wait.
    frame_timeout: float = 60.0
    publish_reliability: str = "reliable"  # QoS of the replayed clouds: 'reliable' (camera drivers' default) or 'best_effort'
    odometry: bool = True  # also publish the bag's wheel odometry (/odom, odom -> base_link on /tf) when it has some
    env: dict[str, str] = field(default_factory=dict)  # extra environment of the node process
    # Fast DDS profile of both participants (the replay's publisher, which stands in for the camera driver, and the
    # node): 'bundled' = fflogo_ros/fastdds_large_clouds.xml unless the environment names one, 'none', or a path
    fastdds_profile: str = "bundled"


@dataclass
class ReplayResult:
    """Rows, summary and written files of one replay."""

    rows: list[scoring.FrameRow]
    summary: dict[str, Any]
    files: dict[str, Path]
    node_returncode: int | None
    final_diagnostics: dict[str, str]


class Recorder(Node):
    """Publishes the bag's clouds; records the node's poses and per-frame diagnostics."""

    def __init__(self, context: rclpy.Context, topics: dict[str, str], reliability: str = "reliable",
                 odometry: bool = False, map_frame: str = "map") -> None:
        """Create the cloud publisher (keep last 5, given reliability), the odometry publishers when asked, the pose /
        diagnostics / map subscribers, and a TF listener for the transforms the node publishes from map_frame."""
        super().__init__("fflogo_replay", context=context)
        self.cond = threading.Condition()
        self.map_frame = map_frame
        self.transforms: list[tuple[float, str, np.ndarray]] = []  # (stamp s, child, T_map_child) the node published
        self.poses: dict[int, np.ndarray] = {}
        self.sent: dict[int, float] = {}  # monotonic time each cloud was published, by header stamp
        self.arrived: dict[int, float] = {}  # monotonic time the first pose for each stamp arrived
        self.diags: dict[int, dict[str, str]] = {}
        self.latest: dict[str, str] = {}
        self.map_received = False
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        # keep last 5, as camera drivers publish (a keep-last-1 reliable writer replaces a large sample before it is acknowledged)
        self.cloud_pub = self.create_publisher(PointCloud2, topics["input"], QoSProfile(depth=5, reliability=RELIABILITY[reliability]))
        self.create_subscription(PoseStamped, topics["pose"], self._on_pose, deep)
        self.create_subscription(DiagnosticArray, topics["diagnostics"], self._on_diag, deep)
        self.create_subscription(PointCloud2, topics["map"], self._on_map, latched_qos())
        self.odom_pub = self.create_publisher(Odometry, topics["odom"], 100) if odometry else None
        self.tf_pub = None
        if tf_io.available():
            self.create_subscription(tf_io.TFMessage, topics["tf"], self._on_tf, tf_io.TF_QOS)
            self.tf_pub = self.create_publisher(tf_io.TFMessage, topics["tf"], tf_io.TF_QOS) if odometry else None

    def _on_tf(self, msg: Any) -> None:
        """Keep the transforms from map_frame (the localizer's), by stamp."""
        with self.cond:
            for t in msg.transforms:
                if t.header.frame_id == self.map_frame:
                    self.transforms.append((stamp_to_sec(t.header.stamp), t.child_frame_id, tf_io.transform_to_matrix(t)))

    def _on_pose(self, msg: PoseStamped) -> None:
        """Keep the pose by its header stamp."""
        with self.cond:
            stamp = stamp_to_ns(msg.header.stamp)
            self.poses[stamp] = pose_msg_to_matrix(msg.pose)
            self.arrived.setdefault(stamp, time.monotonic())
            self.cond.notify_all()

    def _on_diag(self, msg: DiagnosticArray) -> None:
        """Keep the localizer's status by the stamp of the frame it reports."""
        values = values_of(msg)
        if values is None:
            return
        sec, _, nsec = values.get("last_stamp", "0.0").partition(".")
        with self.cond:
            self.latest = values
            self.diags[int(sec) * 1_000_000_000 + int(nsec or 0)] = values
            self.cond.notify_all()

    def _on_map(self, _msg: PointCloud2) -> None:
        """Note that the latched map arrived."""
        with self.cond:
            self.map_received = True
            self.cond.notify_all()

    def wait_for(self, predicate: Any, timeout: float) -> bool:
        """Wait (on the recorder's condition) until predicate() holds or timeout passes."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.2))
        return True


def _params_file(opts: ReplayOptions) -> Path:
    """The parameters file to hand the node."""
    if opts.params is not None:
        return Path(opts.params)
    if REPO_PARAMS.is_file():
        return REPO_PARAMS
    from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415

    return Path(get_package_share_directory("fflogo_ros")) / "config" / "localizer.yaml"


def node_values(params: Path) -> dict[str, Any]:
    """The node's ros__parameters in the params file (its own section, else /**)."""
    import yaml  # noqa: PLC0415

    from .params import NODE_NAME  # noqa: PLC0415

    data = yaml.safe_load(params.read_text()) or {}
    return (data.get(NODE_NAME) or data.get("/**") or {}).get("ros__parameters", {})


def _param_group(params: Path, group: str) -> dict[str, Any]:
    """The `group.*` parameters the params file sets, nested (`group: {k: v}`) or flat (`group.k: v`)."""
    values = node_values(params)
    out = dict(values.get(group, {}))
    out.update({k.split(".", 1)[1]: v for k, v in values.items() if k.startswith(group + ".")})
    return out


def _param_value(params: Path, name: str, default: Any) -> Any:
    """A top-level parameter's value in the params file, else default."""
    return node_values(params).get(name, default)


def _load_topics(params: Path) -> dict[str, str]:
    """Topic names from the params file (defaults for the ones it does not set)."""
    from .params import NODE_PARAMS  # noqa: PLC0415

    topics = {p.name.split(".", 1)[1]: p.default for p in NODE_PARAMS if p.name.startswith("topics.")}
    topics.update(_param_group(params, "topics"))
    return topics


def _node_command(opts: ReplayOptions, drive: bagio.Drive, params: Path, gt: dict[int, np.ndarray]) -> list[str]:
    """The node's command line with --ros-args: params file, the drive's map/extrinsic/initial pose, overrides."""
    cmd = list(opts.node_cmd or [sys.executable, "-m", "fflogo_ros.node"])
    args = ["--ros-args", "--params-file", str(params)]
    sets: dict[str, str] = {}
    if opts.use_bag_map and drive.map_path is not None:
        sets["map_path"] = str(drive.map_path.resolve())
    if opts.use_bag_extrinsic and drive.extrinsic is not None:
        xyz, rpy = drive.extrinsic
        sets["extrinsic.xyz"] = json.dumps(xyz)
        sets["extrinsic.rpy"] = json.dumps(rpy)
    if opts.initial_pose_from_gt and gt:
        T0 = gt[min(gt)]
        sets["initial_pose.enabled"] = "true"
        sets["initial_pose.xyz"] = json.dumps(T0[:3, 3].tolist())
        sets["initial_pose.rpy"] = json.dumps(Rotation.from_matrix(T0[:3, :3]).as_euler("xyz").tolist())
    sets.update(opts.overrides)
    for k, v in sets.items():
        args += ["-p", f"{k}:={v}"]
    return cmd + args


def _expected_input_reliability(params: Path, opts: ReplayOptions) -> str:
    """The input reliability the node settles on for this replay's publisher ('reliable' / 'best_effort')."""
    setting = opts.overrides.get("input_qos.reliability") or _param_group(params, "input_qos").get("reliability", "auto")
    chosen = choose_reliability(str(setting).strip('"'), [RELIABILITY[opts.publish_reliability]], None)
    return "reliable" if chosen == RELIABILITY["reliable"] else "best_effort"


def _nearest(gt: dict[int, np.ndarray], stamps: np.ndarray, stamp: int, tol_ns: int = 20_000_000) -> np.ndarray | None:
    """Ground truth at stamp (exact, else the nearest within tol_ns)."""
    if stamp in gt:
        return gt[stamp]
    if not len(stamps):
        return None
    i = int(np.clip(np.searchsorted(stamps, stamp), 1, len(stamps) - 1)) if len(stamps) > 1 else 0
    best = min((stamps[j] for j in {max(i - 1, 0), i}), key=lambda s: abs(int(s) - stamp))
    return gt[int(best)] if abs(int(best) - stamp) <= tol_ns else None


def _publish_frames(opts: ReplayOptions, drive: bagio.Drive, rec: Recorder, alive: Any = lambda: True) -> list[int]:
    """Publish the bag's clouds with their timing (or lockstep: each waits for its answer, at most frame_timeout,
    and not at all once alive() is False), and its odometry in between when the recorder has publishers for it;
    return the clouds' header stamps in order."""
    stamps: list[int] = []
    t0_wall = t0_bag = None
    topics = [bagio.CLOUD_TOPIC] + ([bagio.ODOM_TOPIC] if rec.odom_pub else []) + ([bagio.TF_TOPIC] if rec.tf_pub else [])
    for t_bag, topic, raw in bagio.iter_topics(drive.bag, topics):
        if opts.max_frames is not None and len(stamps) >= opts.max_frames:
            break
        if opts.rate > 0:
            if t0_wall is None:
                t0_wall, t0_bag = time.monotonic(), t_bag
            delay = t0_wall + (t_bag - t0_bag) * 1e-9 / opts.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        if topic != bagio.CLOUD_TOPIC:
            (rec.odom_pub if topic == bagio.ODOM_TOPIC else rec.tf_pub).publish(raw)
            continue
        stamp = stamp_to_ns(deserialize_message(raw, PointCloud2).header.stamp)
        with rec.cond:
            rec.sent[stamp] = time.monotonic()
        rec.cloud_pub.publish(raw)
        stamps.append(stamp)
        if opts.rate <= 0 and not rec.wait_for(lambda s=stamp: s in rec.diags or not alive(), opts.frame_timeout):
            log.warning("frame %d (stamp %d): no answer from the node within %.0f s; counted as unanswered",
                        len(stamps) - 1, stamp, opts.frame_timeout)
    return stamps


def _wait_idle(rec: Recorder, last_stamp: int | None, timeout: float) -> None:
    """Wait until the node reported the last frame, or its worker has taken every frame it received (for 2 s)."""
    since = time.monotonic()

    def idle() -> bool:
        if last_stamp is not None and last_stamp in rec.diags:
            return True
        v = rec.latest
        try:
            done = int(v["frames_processed"]) + int(v["frames_malformed"]) + int(v["frames_dropped"])
            return done >= int(v["frames_received"]) and time.monotonic() - since > 2.0
        except (KeyError, ValueError):
            return False

    rec.wait_for(idle, timeout)


def stop_node(proc: subprocess.Popen, timeout: float = 40.0) -> int | None:
    """SIGINT the node, then kill it if it does not exit."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return proc.returncode


def _rows(stamps: list[int], rec: Recorder, gt: dict[int, np.ndarray]) -> list[scoring.FrameRow]:
    """One scored row per published frame."""
    gt_stamps = np.array(sorted(gt), dtype=np.int64)
    rows = []
    for i, s in enumerate(stamps):
        d = rec.diags.get(s, {})
        r = scoring.FrameRow(index=i, stamp_ns=s, gt=_nearest(gt, gt_stamps, s), est=rec.poses.get(s))
        r.published = r.est is not None
        r.sent_s = rec.sent.get(s, float("nan"))
        if r.published and s in rec.arrived:
            r.delay_ms = 1e3 * (rec.arrived[s] - r.sent_s)
        if d.get("last_outcome") == "malformed":
            r.status, r.failure = "malformed", d.get("reason", "")
        elif d:
            r.status, r.mode, r.failure = d["status"], d.get("mode", ""), d.get("failure", "")
            r.fitness, r.alignment_ms = float(d.get("fitness", "nan")), float(d.get("alignment_ms", "nan"))
        rows.append(r)
    return rows


def _write_outputs(out: Path, rows: list[scoring.FrameRow], summary: dict[str, Any], drive: bagio.Drive,
                   gt: dict[int, np.ndarray]) -> dict[str, Path]:
    """Per-frame CSV, TUM trajectories, summary JSON and the trajectory plot."""
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "csv": scoring.write_csv(out / "frames.csv", rows),
        "tum_estimate": scoring.write_tum(out / "estimate.tum", [(r.stamp_ns, r.est) for r in rows if r.published]),
        "tum_ground_truth": scoring.write_tum(out / "ground_truth.tum", sorted(gt.items())),
    }
    files["summary"] = out / "summary.json"
    files["summary"].write_text(json.dumps(summary, indent=2) + "\n")
    map_xy = None
    if drive.map_path is not None:
        pts = read_cloud(drive.map_path)
        z0 = np.percentile(pts[:, 2], 1)
        walls = pts[(pts[:, 2] > z0 + 0.2) & (pts[:, 2] < z0 + 2.0)]  # top view without floor and ceiling
        map_xy = walls[:: max(1, len(walls) // 60_000), :2]
    title = (f"{drive.bag.name}: {summary['localized_pct']:.0f}% localized, "
             f"te median {summary['te_median_m'] * 100:.1f} cm")
    files["plot"] = scoring.plot_trajectory(out / "trajectory.png", rows, map_xy, title)
    return files


def replay_env(opts: ReplayOptions, domain: int, environ: Mapping[str, str]) -> tuple[dict[str, str], dict[str, str]]:
    """(the Fast DDS profile variables the replay's own process sets, the node process's whole environment)."""
    own = dds.profile_env(opts.fastdds_profile, environ)
    env = {**environ, **own, "ROS_DOMAIN_ID": str(domain), **opts.env}
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return own, env


def run_replay(opts: ReplayOptions) -> ReplayResult:
    """Replay a bag through the node and score it (see the module docstring)."""
    drive = bagio.find_drive(opts.bag)
    params = _params_file(opts)
    topics = _load_topics(params)
    topics.update({k.split(".", 1)[1]: v for k, v in opts.overrides.items() if k.startswith("topics.")})
    gt = bagio.read_ground_truth(drive.bag)
    domain = opts.domain_id if opts.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID") or
                                                                     random.SystemRandom().randint(10, 100))
    # Fast DDS reads the profile when a process creates its first participant: later replays in one process keep
    # the first one's (the tests set it once, in conftest)
    own, env = replay_env(opts, domain, os.environ)
    os.environ.update(own)
    opts.out.mkdir(parents=True, exist_ok=True)
    cmd = _node_command(opts, drive, params, gt)
    log.info("replay %s (%d GT poses), domain %d: %s", drive.bag, len(gt), domain, " ".join(cmd))
    ctx = rclpy.Context()
    # not sys.argv: the node's `-p NAME:=VALUE` overrides there would read as (deprecated) remap rules of this process
    rclpy.init(args=sys.argv[:1], context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    odometry = opts.odometry and bagio.ODOM_TOPIC in bagio.topics_in(drive.bag)
    rec = Recorder(ctx, topics, opts.publish_reliability, odometry)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(rec)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    log_path = opts.out / "node.log"
    with log_path.open("w") as node_log:
        proc = subprocess.Popen(cmd, env=env, stdout=node_log, stderr=subprocess.STDOUT)
        try:
            wanted = _expected_input_reliability(params, opts)
            ready = rec.wait_for(lambda: proc.poll() is not None or (
                rec.latest and rec.map_received and rec.cloud_pub.get_subscription_count() > 0
                and rec.latest.get("input_reliability", wanted) == wanted), opts.startup_timeout)
            if proc.poll() is not None or not ready:
                raise RuntimeError(f"localizer node {'exited with ' + str(proc.returncode) if proc.poll() is not None else 'not ready'}"
                                   f"; log {log_path}:\n{log_path.read_text()[-3000:]}")
            stamps = _publish_frames(opts, drive, rec, lambda: proc.poll() is None)
            _wait_idle(rec, stamps[-1] if stamps else None, opts.frame_timeout)
            time.sleep(0.3)  # the last pose / diagnostics in flight
        finally:
            code = stop_node(proc)
            executor.shutdown(timeout_sec=2.0)
            rec.destroy_node()
            rclpy.shutdown(context=ctx)
    with rec.cond:
        rows = _rows(stamps, rec, gt)
        final = dict(rec.latest)
        transforms = list(rec.transforms)
    summary = scoring.summarize(rows)
    summary["odometry_published"] = odometry
    jump = (drive.meta.get("kidnap") or {}).get("frame")
    if jump is not None and opts.rate > 0 and len(stamps) > 1:
        period = float(np.median(np.diff(stamps))) * 1e-9 / opts.rate  # wall seconds per frame
        summary.update({f"kidnap_{k}": v for k, v in scoring.recovery(rows, int(jump), period).items()})
    dating = float(opts.overrides.get("transform_tolerance", _param_value(params, "transform_tolerance", 0.1)))
    summary.update(scoring.tf_lookup_errors(transforms, bagio.read_odometry(drive.bag) if odometry else [], gt, stamps,
                                            dating))
    summary.update({f"node_{k}": int(v) for k, v in final.items() if k.startswith("frames_")})
    if stamps and "node_frames_received" in summary:
        summary["received_pct"] = 100.0 * summary["node_frames_received"] / len(stamps)
    files = _write_outputs(opts.out, rows, summary, drive, gt)
    files["node_log"] = log_path
    return ReplayResult(rows, summary, files, code, final)
