"""Site figure: the LiDAR map from above with the drive, and one stereo frame against the map."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..geometry import pose_to_matrix, transform_points  # noqa: E402
from ..io import read_cloud  # noqa: E402
from .robot import CAMERA_EXTRINSIC  # noqa: E402

log = logging.getLogger(__name__)


def read_drive(bag_dir: str | Path) -> tuple[list[tuple[int, np.ndarray]], list[tuple[int, np.ndarray]]]:
    """(stamp_ns, T_map_base) ground-truth poses and (stamp_ns, (H,W,4) x,y,z,rgb) clouds of a drive bag."""
    from rosbags.rosbag2 import Reader

    from .bag import POINTS_TOPIC, POSE_TOPIC, TYPESTORE

    poses, clouds = [], []
    with Reader(bag_dir) as reader:
        for conn, ts, raw in reader.messages():
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == POSE_TOPIC:
                p, q = msg.pose.position, msg.pose.orientation
                poses.append((ts, pose_to_matrix(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))))
            elif conn.topic == POINTS_TOPIC:
                arr = np.frombuffer(msg.data.tobytes(), dtype=np.float32).reshape(msg.height, msg.width, 4)
                clouds.append((ts, arr))
    return poses, clouds


def _project(points: np.ndarray, stereo: dict) -> np.ndarray:
    """(H,W) depth image of camera-frame points under the stereo config's pinhole (nearest point per pixel)."""
    W, H, f = int(stereo["width"]), int(stereo["height"]), float(stereo["focal_px"])
    z = points[:, 2]
    u = np.round(points[:, 0] / z * f + (W - 1) / 2).astype(int)
    v = np.round(points[:, 1] / z * f + (H - 1) / 2).astype(int)
    ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    depth = np.full((H, W), np.inf)
    np.minimum.at(depth, (v[ok], u[ok]), z[ok])
    return np.where(np.isfinite(depth), depth, np.nan)


def site_figure(demo_dir: str | Path, name: str, out: str | Path, frame: int | None = None) -> Path:
    """Render the site PNG (map top view + trajectory, stereo frame over the map, stereo depth image)."""
    demo_dir, out = Path(demo_dir), Path(out)
    meta = json.loads((demo_dir / f"{name}.json").read_text())
    map_pts = read_cloud(demo_dir / meta["map"][0])
    poses, clouds = read_drive(demo_dir / name)
    k = len(clouds) // 2 if frame is None else frame
    T_map_base = poses[k][1]
    xyz = clouds[k][1][..., :3]
    valid = np.isfinite(xyz).all(axis=-1)
    st_map = transform_points(T_map_base @ CAMERA_EXTRINSIC, xyz[valid].astype(np.float64))
    st_map = st_map[st_map[:, 2] > 0.1]  # drop the floor, as for the map panel
    traj = np.array([T[:3, 3] for _, T in poses])
    ceiling = np.percentile(map_pts[:, 2], 99.5)
    walls = map_pts[(map_pts[:, 2] > 0.15) & (map_pts[:, 2] < ceiling - 0.25)]

    fig, ax = plt.subplots(1, 3, figsize=(18, 6.2), gridspec_kw={"width_ratios": [1.25, 1.0, 1.0]})
    a = ax[0]
    a.scatter(walls[:, 0], walls[:, 1], s=0.05, c=walls[:, 2], cmap="viridis", rasterized=True)
    a.plot(traj[:, 0], traj[:, 1], "r-", lw=1.5, label="ground-truth drive")
    a.plot(*traj[0, :2], "go", ms=7, label="start")
    a.plot(*T_map_base[:2, 3], "k*", ms=12, label=f"frame {k}")
    a.set_title(f"LiDAR map (seed {meta['seed']}, {meta['family']}, {meta['map_points']:,} pts at "
                f"{meta['map_voxel'] * 100:.0f} cm) from above")
    a.set_aspect("equal")
    a.legend(loc="upper right", fontsize=8)
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")

    b = ax[1]
    c = (np.median(st_map[:, :2], axis=0) + T_map_base[:2, 3]) / 2 if len(st_map) else T_map_base[:2, 3]
    r = 5.0
    win = map_pts[(np.abs(map_pts[:, 0] - c[0]) < r) & (np.abs(map_pts[:, 1] - c[1]) < r) & (map_pts[:, 2] > 0.1)
                  & (map_pts[:, 2] < ceiling - 0.25)]
    b.scatter(win[:, 0], win[:, 1], s=0.3, c="0.55", label=f"LiDAR map ({len(win):,} pts)", rasterized=True)
    b.scatter(st_map[:, 0], st_map[:, 1], s=0.3, c="tab:red", alpha=0.5,
              label=f"stereo frame ({len(st_map):,} pts)", rasterized=True)
    b.plot(*T_map_base[:2, 3], "k*", ms=12)
    b.set_xlim(c[0] - r, c[0] + r)
    b.set_ylim(c[1] - r, c[1] + r)
    b.set_aspect("equal")
    b.set_title("stereo frame (ground-truth pose) on the map, floor and ceiling cut:\n"
                "dense, noisy, short-range, with holes vs the precise LiDAR map", fontsize=10)
    b.legend(loc="upper right", fontsize=8, markerscale=10)

    d = ax[2]
    if xyz.shape[0] == 1:  # stored as voxel centroids: project them back into the camera image
        depth = _project(xyz[0][valid[0]], meta["stereo"])
        title = (f"stored frame projected into the {depth.shape[1]}x{depth.shape[0]} image\n"
                 f"({meta['store_voxel'] * 100:.0f} cm voxel centroids, {int(valid.sum()):,} pts)")
    else:
        depth = np.where(valid, xyz[..., 2], np.nan)
        title = f"stereo depth {xyz.shape[1]}x{xyz.shape[0]} (white: holes, {100 * (1 - valid.mean()):.0f} %)"
    im = d.imshow(depth, cmap="turbo", vmin=0.0, vmax=meta["stereo"]["max_range"])
    d.set_title(title, fontsize=10)
    fig.colorbar(im, ax=d, fraction=0.035, label="z [m]")
    d.axis("off")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90, metadata={"Software": None})
    plt.close(fig)
    log.info("wrote %s", out)
    return out
