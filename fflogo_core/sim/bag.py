"""rosbag2 drives: organised stereo PointCloud2 and ground-truth PoseStamped, plus the map and a JSON beside them."""
from __future__ import annotations

import json
import logging
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import open3d as o3d
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer
from rosbags.typesys import Stores, get_typestore

from ..geometry import matrix_to_pose, to_o3d
from .lidar import MAPPING_LIDAR
from .mapping import build_map, write_map
from .odometry import OdometryConfig, simulate_odometry
from .robot import CAMERA_EXTRINSIC, CAMERA_RPY, CAMERA_XYZ, DriveConfig, camera_pose, drive
from .scenes import SceneConfig, generate_scene
from .stereo import StereoConfig, StereoFrame, capture, stereo_preset

log = logging.getLogger(__name__)

POINTS_TOPIC, POSE_TOPIC, ODOM_TOPIC, TF_TOPIC = "/stereo/points", "/ground_truth/pose", "/odom", "/tf"
CAMERA_FRAME, MAP_FRAME, BASE_FRAME, ODOM_FRAME = "camera_optical", "map", "base_link", "odom"
START_TIME = 1_767_225_600.0  # 2026-01-01T00:00:00Z: fixed so bags are reproducible
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@dataclass
class BagConfig:
    """What a simulated drive bag holds: duration, rate, stereo camera, map, kidnapping, compression."""

    duration: float = 20.0
    rate: float = 10.0
    stereo: StereoConfig = field(default_factory=lambda: stereo_preset("zed-vga"))
    drive: DriveConfig = field(default_factory=DriveConfig)
    max_size: float = 18.0
    family: str | None = None  # scene family (default: chosen by the seed)
    map_voxel: float = 0.05
    map_spacing: float = 2.5
    map_ply: bool = False
    kidnap_at: float | None = None  # seconds into the drive at which the robot is carried elsewhere
    kidnap_distance: float | None = None  # carried this far (m, the nearest free place to it); None: the farthest place
    odometry: OdometryConfig | None = None  # wheel odometry (/odom and odom -> base_link on /tf); None: none
    compress: bool = True
    store_voxel: float | None = None  # store each frame as its voxel centroids (unorganised) to keep a bag small
    start_time: float = START_TIME


def _stamp(t: float) -> object:
    """builtin_interfaces/Time from float seconds (rounded to the nanosecond)."""
    ns = int(round(t * 1e9))
    return TYPESTORE.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(t: float, frame: str) -> object:
    """std_msgs/Header."""
    return TYPESTORE.types["std_msgs/msg/Header"](stamp=_stamp(t), frame_id=frame)


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """Pack 0-1 RGB into the PCL float32 'rgb' field (0x00RRGGBB bits)."""
    c = np.clip(np.round(np.asarray(rgb) * 255.0), 0, 255).astype(np.uint32)
    return ((c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]).view(np.float32)


def pointcloud2(frame: StereoFrame, t: float, frame_id: str = CAMERA_FRAME) -> object:
    """Organised sensor_msgs/PointCloud2 with x,y,z,rgb float32 (point_step 16, NaN invalid)."""
    T = TYPESTORE.types
    H, W, _ = frame.points.shape
    arr = np.empty((H, W, 4), dtype=np.float32)
    arr[..., :3] = frame.points
    arr[..., 3] = pack_rgb(frame.rgb) if frame.rgb is not None else np.float32(0.0)
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
              for i, n in enumerate(("x", "y", "z", "rgb"))]
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(t, frame_id), height=H, width=W, fields=fields, is_bigendian=False, point_step=16,
        row_step=16 * W, data=np.frombuffer(arr.tobytes(), dtype=np.uint8), is_dense=False)


def voxel_frame(frame: StereoFrame, voxel: float) -> StereoFrame:
    """The valid points of a frame as one row of voxel centroids (with their mean colours): a storage reduction."""
    pcd = to_o3d(frame.cloud())
    if frame.rgb is not None:
        pcd.colors = o3d.utility.Vector3dVector(frame.rgb[frame.valid].astype(np.float64))
    down = pcd.voxel_down_sample(voxel)
    pts = np.asarray(down.points, dtype=np.float32)[None]
    rgb = np.asarray(down.colors, dtype=np.float32)[None] if frame.rgb is not None else None
    return StereoFrame(points=pts, rgb=rgb, true_depth=np.full(pts.shape[:2], np.nan))


def pose_stamped(T_map_base: np.ndarray, t: float, frame_id: str = MAP_FRAME) -> object:
    """geometry_msgs/PoseStamped of the base in the map frame."""
    return TYPESTORE.types["geometry_msgs/msg/PoseStamped"](header=_header(t, frame_id), pose=_pose_msg(T_map_base))


def _pose_msg(T_parent_child: np.ndarray) -> object:
    """geometry_msgs/Pose of a 4x4 transform."""
    T = TYPESTORE.types
    p, q = matrix_to_pose(T_parent_child)
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                       orientation=T["geometry_msgs/msg/Quaternion"](
                                           x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def odometry_msgs(T_odom_base: np.ndarray, t: float) -> tuple[object, object]:
    """nav_msgs/Odometry and the tf2_msgs/TFMessage with odom -> base_link of one odometry sample (twist left 0)."""
    T = TYPESTORE.types
    pose = _pose_msg(T_odom_base)
    cov = np.diag([0.01, 0.01, 1e-4, 1e-4, 1e-4, 0.01]).reshape(-1)
    odom = T["nav_msgs/msg/Odometry"](
        header=_header(t, ODOM_FRAME), child_frame_id=BASE_FRAME,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                               angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)))
    p, o = pose.position, pose.orientation
    tf = T["geometry_msgs/msg/TransformStamped"](
        header=_header(t, ODOM_FRAME), child_frame_id=BASE_FRAME,
        transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=p.x, y=p.y, z=p.z),
                                                   rotation=o))
    return odom, T["tf2_msgs/msg/TFMessage"](transforms=[tf])


def plan_drive(seed: int, cfg: BagConfig) -> tuple[object, list[tuple[float, np.ndarray]], int | None]:
    """Scene, frames (stamp, T_map_base) and the first frame after the kidnapping (None if none)."""
    scene = generate_scene(seed, cfg.family, SceneConfig(max_size=cfg.max_size))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 17]))
    if cfg.kidnap_at is None:
        return scene, drive(scene, rng, cfg.duration, cfg.rate, cfg.drive, cfg.start_time), None
    first = drive(scene, rng, cfg.kidnap_at, cfg.rate, cfg.drive, cfg.start_time)
    here = first[-1][1][:2, 3]
    cand = scene.free_space(rng, 200, clearance=cfg.drive.clearance)
    dist = np.linalg.norm(cand - here, axis=1)
    far = cand[int(np.argmax(dist) if cfg.kidnap_distance is None else np.argmin(np.abs(dist - cfg.kidnap_distance)))]
    t1 = first[-1][0] + 1.0 / cfg.rate
    second = drive(scene, rng, cfg.duration - cfg.kidnap_at, cfg.rate, cfg.drive, t1, start=far)
    return scene, first + second, len(first)


def write_drive(out_dir: str | Path, seed: int, name: str = "drive", cfg: BagConfig | None = None,
                progress: Callable[[int], None] | None = None, overwrite: bool = True) -> dict:
    """Write `<out>/map.pcd`, the rosbag2 folder `<out>/<name>/` and `<out>/<name>.json`; return the metadata."""
    cfg = cfg or BagConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene, frames, kidnap_idx = plan_drive(seed, cfg)
    map_pts = build_map(scene, MAPPING_LIDAR, np.random.default_rng(np.random.SeedSequence([int(seed), 13])),
                        cfg.map_voxel, cfg.map_spacing)
    map_paths = write_map(out, map_pts, "map", ply=cfg.map_ply)
    bag_dir = out / name
    if bag_dir.exists():
        if not overwrite:
            raise FileExistsError(f"bag {bag_dir} exists")
        shutil.rmtree(bag_dir)
    writer = Writer(bag_dir, version=9)
    if cfg.compress:
        writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 19]))
    odom, odom_info = [], None
    if cfg.odometry is not None:
        jumps = () if kidnap_idx is None else (kidnap_idx,)
        odom, odom_info = simulate_odometry(frames, np.random.default_rng(np.random.SeedSequence([int(seed), 23])),
                                            cfg.odometry, jumps)
    valid_share = []
    with writer:
        c_pts = writer.add_connection(POINTS_TOPIC, "sensor_msgs/msg/PointCloud2", typestore=TYPESTORE)
        c_pose = writer.add_connection(POSE_TOPIC, "geometry_msgs/msg/PoseStamped", typestore=TYPESTORE)
        if odom:
            c_odom = writer.add_connection(ODOM_TOPIC, "nav_msgs/msg/Odometry", typestore=TYPESTORE)
            c_tf = writer.add_connection(TF_TOPIC, "tf2_msgs/msg/TFMessage", typestore=TYPESTORE)
        k = 0
        for t, T_map_base in frames:
            while k < len(odom) and odom[k][0] <= t + 1e-9:  # odometry up to this frame, before it
                o_msg, tf_msg = odometry_msgs(odom[k][1], odom[k][0])
                o_ns = int(round(odom[k][0] * 1e9))
                writer.write(c_odom, o_ns, TYPESTORE.serialize_cdr(o_msg, "nav_msgs/msg/Odometry"))
                writer.write(c_tf, o_ns, TYPESTORE.serialize_cdr(tf_msg, "tf2_msgs/msg/TFMessage"))
                k += 1
            frame = capture(scene, camera_pose(T_map_base), cfg.stereo, rng)
            valid_share.append(float(frame.valid.mean()))
            if cfg.store_voxel:
                frame = voxel_frame(frame, cfg.store_voxel)
            ns = int(round(t * 1e9))
            writer.write(c_pose, ns, TYPESTORE.serialize_cdr(pose_stamped(T_map_base, t), "geometry_msgs/msg/PoseStamped"))
            writer.write(c_pts, ns, TYPESTORE.serialize_cdr(pointcloud2(frame, t), "sensor_msgs/msg/PointCloud2"))
            if progress:
                progress(1)
    speeds = np.linalg.norm(np.diff([T[:3, 3] for _, T in frames], axis=0), axis=1) * cfg.rate
    if kidnap_idx is not None:
        speeds = np.delete(speeds, kidnap_idx - 1)
    meta = {
        "seed": int(seed), "family": scene.family, "site_size_m": scene.bounds[1, :2].round(2).tolist(),
        "bag": name, "map": [p.name for p in map_paths], "map_points": int(len(map_pts)), "map_voxel": cfg.map_voxel,
        "frames": len(frames), "rate_hz": cfg.rate, "duration_s": cfg.duration, "start_time": cfg.start_time,
        "topics": {"points": POINTS_TOPIC, "pose": POSE_TOPIC, **({"odom": ODOM_TOPIC, "tf": TF_TOPIC} if odom else {})},
        "frames_id": {"map": MAP_FRAME, "base": BASE_FRAME, "camera": CAMERA_FRAME, "odom": ODOM_FRAME},
        "odometry": None if odom_info is None else {**asdict(cfg.odometry), **odom_info},
        "extrinsic": {"parent": BASE_FRAME, "child": CAMERA_FRAME, "xyz": list(CAMERA_XYZ), "rpy": list(CAMERA_RPY),
                      "T_base_camera": CAMERA_EXTRINSIC.tolist()},
        "stereo": cfg.stereo.to_dict(), "store_voxel": cfg.store_voxel, "mapping_lidar": MAPPING_LIDAR.to_dict(),
        "drive": asdict(cfg.drive),
        "kidnap": None if kidnap_idx is None else {"frame": kidnap_idx, "stamp": frames[kidnap_idx][0]},
        "stats": {"valid_pixel_share_mean": float(np.mean(valid_share)), "speed_mean": float(np.mean(speeds)),
                  "speed_max": float(np.max(speeds)), "path_m": float(np.sum(speeds) / cfg.rate)},
    }
    (out / f"{name}.json").write_text(json.dumps(meta, indent=1) + "\n")
    log.info("wrote %s: %d frames, %d map points", bag_dir, len(frames), len(map_pts))
    return meta
