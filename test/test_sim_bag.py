"""The bundled demo bag reads back with rosbags (types, counts, stamps); drives are reproducible; kidnapping."""
from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from fflogo_core.geometry import xyz_rpy_to_matrix
from fflogo_core.io import read_cloud
from fflogo_core.sim.bag import TYPESTORE, BagConfig, write_drive
from fflogo_core.sim.figure import read_drive
from fflogo_core.sim.robot import CAMERA_EXTRINSIC
from fflogo_core.sim.seeds import DRIVE_SEEDS
from fflogo_core.sim.stereo import StereoConfig

DEMO = Path(__file__).resolve().parents[1] / "bags" / "demo"


@pytest.mark.skipif(not (DEMO / "demo").is_dir(), reason="bundled demo bag missing")
def test_demo_bag_types_counts_and_stamps():
    meta = json.loads((DEMO / "demo.json").read_text())
    assert meta["seed"] in DRIVE_SEEDS and 20.0 <= meta["duration_s"] <= 40.0
    n = meta["frames"]
    np.testing.assert_allclose(xyz_rpy_to_matrix(meta["extrinsic"]["xyz"], meta["extrinsic"]["rpy"]), CAMERA_EXTRINSIC,
                               atol=1e-12)
    with Reader(DEMO / "demo") as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {"/stereo/points": "sensor_msgs/msg/PointCloud2",
                          "/ground_truth/pose": "geometry_msgs/msg/PoseStamped"}
        counts = {t: 0 for t in topics}
        stamps: dict[str, list[int]] = {t: [] for t in topics}
        for conn, ts, raw in reader.messages():
            counts[conn.topic] += 1
            if conn.topic == "/stereo/points" and counts[conn.topic] % 50 != 1:
                stamps[conn.topic].append(ts)
                continue
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            h = msg.header
            assert h.stamp.sec * 1_000_000_000 + h.stamp.nanosec == ts  # header stamp == bag timestamp
            stamps[conn.topic].append(ts)
            if conn.topic == "/stereo/points":
                assert h.frame_id == "camera_optical"
                assert [f.name for f in msg.fields] == ["x", "y", "z", "rgb"]
                assert [f.offset for f in msg.fields] == [0, 4, 8, 12] and {f.datatype for f in msg.fields} == {7}
                assert msg.point_step == 16 and msg.row_step == 16 * msg.width and not msg.is_dense
                assert len(msg.data) == msg.row_step * msg.height
                xyz = np.frombuffer(msg.data.tobytes(), np.float32).reshape(msg.height, msg.width, 4)[..., :3]
                if meta.get("store_voxel"):  # stored as voxel centroids of the camera's frame: one row, all finite
                    assert msg.height == 1 and msg.width > 1000 and np.isfinite(xyz).all()
                    assert np.nanmax(xyz[..., 2]) <= meta["stereo"]["max_range"] + meta["store_voxel"]
                else:
                    assert msg.height == meta["stereo"]["height"] > 1
                    assert np.isnan(xyz).any() and np.isfinite(xyz).all(axis=-1).mean() > 0.3
            else:
                assert h.frame_id == "map"
    assert counts == {"/stereo/points": n, "/ground_truth/pose": n}
    for t in topics:
        np.testing.assert_allclose(np.diff(stamps[t]), 1e9 / meta["rate_hz"], atol=2)
    assert len(read_cloud(DEMO / "map.pcd")) == meta["map_points"]
    size = sum(f.stat().st_size for f in DEMO.rglob("*") if f.is_file() and not f.name.endswith(".ffdesc.npz"))
    assert size < 20e6  # the bundled files; the node's descriptor cache (gitignored) is written beside the map


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_kidnapped_drive_is_reproducible(tmp_path):
    cfg = BagConfig(duration=3.0, rate=10.0, stereo=StereoConfig(width=48, height=36), max_size=12.0,
                    map_voxel=0.1, map_spacing=4.0, kidnap_at=1.5)
    m1 = write_drive(tmp_path / "a", 2_000_123, "kid", cfg)
    write_drive(tmp_path / "b", 2_000_123, "kid", cfg)
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")  # bit-for-bit
    assert m1["kidnap"]["frame"] == 15 and m1["frames"] == 30
    poses, clouds = read_drive(tmp_path / "a" / "kid")
    P = np.array([T[:3, 3] for _, T in poses])
    steps = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert steps[14] > 2.0 and np.delete(steps, 14).max() < 0.2  # one teleport, smooth elsewhere
    assert len(clouds) == 30 and clouds[0][1].shape == (36, 48, 4)
    other = write_drive(tmp_path / "c", 2_000_124, "kid", replace(cfg, kidnap_at=None))
    assert other["kidnap"] is None and (tmp_path / "c" / "map.pcd").is_file()


def test_matcher_drive_is_reproducible_and_voxel_storage_shrinks_it(tmp_path):
    from fflogo_core.sim.stereo import MatcherConfig

    stereo = StereoConfig(model="matcher", width=96, height=72, matcher=MatcherConfig(num_disparities=16))
    cfg = BagConfig(duration=0.5, rate=10.0, stereo=stereo, max_size=12.0, map_voxel=0.1, map_spacing=4.0)
    write_drive(tmp_path / "a", 2_000_125, "m", cfg)
    write_drive(tmp_path / "b", 2_000_125, "m", cfg)
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")  # the matcher model is deterministic too
    _, organised = read_drive(tmp_path / "a" / "m")
    meta = write_drive(tmp_path / "c", 2_000_125, "m", replace(cfg, store_voxel=0.1))
    assert meta["store_voxel"] == 0.1
    _, voxels = read_drive(tmp_path / "c" / "m")
    for (_, full), (_, small) in zip(organised, voxels):
        assert full.shape == (72, 96, 4) and small.shape[0] == 1
        valid = np.isfinite(full[..., :3]).all(axis=-1)
        assert 0 < small.shape[1] < valid.sum()
        assert np.isfinite(small[..., :3]).all()
        lo, hi = full[valid][:, :3].min(0), full[valid][:, :3].max(0)
        assert (small[0, :, :3] >= lo - 1e-4).all() and (small[0, :, :3] <= hi + 1e-4).all()
