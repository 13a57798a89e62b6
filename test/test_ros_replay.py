"""Bag replay through the node over loopback DDS: a small simulated drive with malformed clouds injected."""
from __future__ import annotations

from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from fflogo_ros import bagio
from fflogo_ros.malformed import KINDS, corrupt
from fflogo_core.sim.stereo import StereoConfig
from fflogo_ros.replay import ReplayOptions, run_replay

# node-behaviour drives: small analytic frames keep the suite short (the VGA test below uses the matcher model)
SMALL = StereoConfig(model="analytic", width=120, height=90)

SEED = 2_000_700  # test drives: seeds 2_000_000.. (docs/ARCHITECTURE.md)
INJECT_NS = 40_000_000  # a malformed cloud 40 ms after every second good frame


def malformed_drive(root: Path) -> tuple[Path, int, int]:
    """Simulate a 1.5 s drive, then rewrite its bag with a malformed cloud after every second frame."""
    from fflogo_core.sim.bag import BagConfig, write_drive

    write_drive(root, SEED, name="clean", cfg=BagConfig(duration=1.5, max_size=12.0, compress=False, stereo=SMALL))
    clean = root / "clean"
    messages: list[tuple[str, object, int]] = []
    good = injected = 0
    for i, (t, raw) in enumerate(bagio.iter_raw(clean, bagio.CLOUD_TOPIC)):
        msg = deserialize_message(raw, PointCloud2)
        messages.append((bagio.CLOUD_TOPIC, msg, t))
        good += 1
        if i % 2 == 0:
            bad = corrupt(msg, KINDS[injected % len(KINDS)])
            bad.header.stamp.nanosec += INJECT_NS  # stays < 1e9: sim stamps are on 100 ms ticks
            messages.append((bagio.CLOUD_TOPIC, bad, t + INJECT_NS))
            injected += 1
    messages += [(bagio.GT_TOPIC, deserialize_message(raw, bagio.PoseStamped), t)
                 for t, raw in bagio.iter_raw(clean, bagio.GT_TOPIC)]
    out = root / "malformed"
    out.mkdir()
    bagio.write_bag(out / "malformed", sorted(messages, key=lambda m: m[2]))
    (out / "map.pcd").symlink_to(root / "map.pcd")
    (out / "malformed.json").write_text((root / "clean.json").read_text())
    return out, good, injected


@pytest.mark.slow
def test_replay_malformed_bag(tmp_path: Path) -> None:
    """The node survives every malformed cloud, counts each, localizes every good frame; outputs are written."""
    bag, good, injected = malformed_drive(tmp_path / "drive")
    assert bagio.find_drive(bag).extrinsic is not None
    res = run_replay(ReplayOptions(bag=bag, out=tmp_path / "out", rate=0.0, initial_pose_from_gt=True,
                                   overrides={"localizer.global_initial_pose_radius": "4.0"}))
    s = res.summary
    assert res.node_returncode == 0, res.files["node_log"].read_text()[-2000:]
    assert s["frames"] == good + injected and s["malformed"] == injected and s["node_frames_malformed"] == injected
    assert s["published"] == good, s
    assert s["te_median_m"] < 0.05 and s["te_max_m"] < 0.3 and s["gross_errors"] == 0
    assert s["unanswered"] == 0 and s["node_frames_dropped"] == 0
    for key in ("csv", "tum_estimate", "tum_ground_truth", "plot", "summary"):
        assert res.files[key].is_file() and res.files[key].stat().st_size > 0, key
    lines = res.files["tum_estimate"].read_text().splitlines()
    assert len(lines) == good and all(len(line.split()) == 8 for line in lines)


VGA_SEED = 2_000_710  # test drives: seeds 2_000_000.. (docs/ARCHITECTURE.md)


@pytest.mark.slow
def test_replay_vga_drive_with_the_shipped_engine(tmp_path: Path) -> None:
    """A 1.5 s drive at 640x480 (organised x,y,z,rgb, point_step 16, 4.9 MB per cloud; the matcher stereo model)
    through the node as shipped (FF-LOGO tracking, input QoS auto -> reliable): every cloud arrives and is answered,
    at least 12 of the 15 are posed, none grossly wrong, and the map's FF descriptors are cached beside the map."""
    from fflogo_core.sim.bag import BagConfig, write_drive

    root = tmp_path / "drive"
    write_drive(root, VGA_SEED, name="vga", cfg=BagConfig(duration=1.5, max_size=12.0, compress=False,
                                                        stereo=StereoConfig(model="matcher", width=640, height=480)))
    raw = next(bagio.iter_raw(root / "vga", bagio.CLOUD_TOPIC))[1]
    msg = deserialize_message(raw, PointCloud2)
    assert (msg.width, msg.height, msg.point_step) == (640, 480, 16) and [f.name for f in msg.fields] == ["x", "y", "z", "rgb"]
    res = run_replay(ReplayOptions(bag=root / "vga", out=tmp_path / "out", rate=0.0, initial_pose_from_gt=True,
                                   frame_timeout=60.0))
    s = res.summary
    log = res.files["node_log"].read_text()
    assert res.node_returncode == 0, log[-2000:]
    assert s["frames"] == 15 and s["node_frames_received"] == 15 and s["unanswered"] == 0, s
    # matcher stereo: 12 of 15 were posed when this test moved to it (analytic stereo: 15 of 15 at < 2 cm)
    assert s["published"] >= 12 and s["gross_errors"] == 0 and s["te_median_m"] < 0.05, s
    assert (root / "map.pcd.ffdesc.npz").is_file() and "cache built" in log
    assert "reliable subscription" in log


ODOM_SEED = 2_000_720  # test drives: seeds 2_000_000.. (docs/ARCHITECTURE.md)


@pytest.mark.slow
def test_replay_with_odometry_tf_chain_matches_ground_truth(tmp_path: Path) -> None:
    """A drive with simulated wheel odometry (/odom and odom -> base_link on /tf, drift and slip): the node predicts
    from odometry and publishes map -> odom; the replay's TF listener (a second node) looks up map -> base_link
    through map -> odom -> base_link at each frame stamp. The transform published for each frame gives the ground
    truth within the pose error; the tf2-style lookup (the previous frame's correction, future-dated) is within a
    few cm at the median. odom -> base_link from /tf works as the source too; without odometry the node publishes
    map -> base_link."""
    from fflogo_core.sim.bag import BagConfig, write_drive
    from fflogo_core.sim.odometry import OdometryConfig

    root = tmp_path / "drive"
    write_drive(root, ODOM_SEED, name="odo", cfg=BagConfig(duration=3.0, max_size=12.0, compress=False,
                                                         odometry=OdometryConfig(), stereo=SMALL))
    assert {bagio.ODOM_TOPIC, bagio.TF_TOPIC} <= bagio.topics_in(root / "odo")
    res = run_replay(ReplayOptions(bag=root / "odo", out=tmp_path / "out", rate=0.0, frame_timeout=60.0))
    s = res.summary
    assert res.node_returncode == 0, res.files["node_log"].read_text()[-2000:]
    assert s["published"] >= 28 and s["gross_errors"] == 0, s
    assert s["node_frames_confirmed"] >= 1, s  # the first global pose, published once the next frame's search agreed
    assert s["node_frames_odometry"] >= 28 and s["tf_chain"] == "map->odom->base_link", s
    assert s["tf_lookup_pct"] >= 95 and s["tf_own_te_max_m"] <= s["te_max_m"] + 1e-3, s
    assert s["tf_te_median_m"] < 0.03, s
    res = run_replay(ReplayOptions(bag=root / "odo", out=tmp_path / "out_tf", rate=0.0, frame_timeout=60.0,
                                   max_frames=8, overrides={"odometry.source": "tf"}))
    assert res.final_diagnostics["odometry_source"] == "tf" and res.summary["node_frames_odometry"] >= 6, res.summary
    assert res.summary["tf_chain"] == "map->odom->base_link" and res.summary["gross_errors"] == 0, res.summary
    res = run_replay(ReplayOptions(bag=root / "odo", out=tmp_path / "out2", rate=0.0, frame_timeout=60.0,
                                   odometry=False, max_frames=8))
    s = res.summary
    assert s["tf_chain"] == "map->base_link" and s["node_frames_odometry"] == 0 and s["tf_lookups"] >= 6, s
    assert s["tf_te_max_m"] < 0.3, s


JUMP_SEEDS = (2_000_730, 2_000_731)  # test drives: seeds 2_000_000.. (docs/ARCHITECTURE.md)


@pytest.mark.slow
@pytest.mark.parametrize("seed", JUMP_SEEDS)
def test_replay_sudden_jump_never_publishes_a_wrong_pose(seed: int, tmp_path: Path) -> None:
    """The input jumps 1.9 m (the robot carried a short way: the case a fuzz run caught the old planar fallback
    accepting a pose 1.56 m / 89.6 deg off): no pose more than 0.3 m off is published as accepted, before or after
    the jump, and the node localizes again after it."""
    from fflogo_core.sim.bag import BagConfig, write_drive

    root = tmp_path / "drive"
    meta = write_drive(root, seed, name="jump", cfg=BagConfig(duration=4.0, max_size=12.0, compress=False,
                                                             kidnap_at=1.5, kidnap_distance=1.9, stereo=SMALL))
    res = run_replay(ReplayOptions(bag=root / "jump", out=tmp_path / "out", rate=0.0, frame_timeout=60.0,
                                   initial_pose_from_gt=True))
    s = res.summary
    assert res.node_returncode == 0, res.files["node_log"].read_text()[-2000:]
    assert s["gross_errors"] == 0, s
    after = [r for r in res.rows if r.index >= meta["kidnap"]["frame"] and r.published]
    assert len(after) >= 10, (len(after), s)
