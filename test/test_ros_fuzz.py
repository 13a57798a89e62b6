"""Hostile input: the fuzzer's expected outcomes checked offline, then a bounded fuzz of the node (subprocess)."""
from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

from fflogo_ros import fuzz
from fflogo_ros import pointcloud as pc
from fflogo_ros.stamps import check_stamp

# the fuzz mutates organised clouds (row_step, height): it plays the organised analytic demo (conftest.analytic_demo)
SEED = 2_000_900  # fixed: the same few hundred messages every run


def _node_verdict(built: PointCloud2 | bytes, now: float, last_ns: int) -> str:
    """What the node must make of a message, by the same checks in the same order as LocalizerRuntime._handle
    (stamp, frame, layout), on the message as it arrives (serialized and deserialized)."""
    try:
        raw = built if isinstance(built, bytes) else serialize_message(built)
        msg = deserialize_message(raw, PointCloud2)
    except Exception:  # noqa: BLE001 - the middleware drops what it cannot deserialize
        return fuzz.NOT_RECEIVED
    try:
        check_stamp(msg.header.stamp, now, last_ns * 1e-9, 2.0, 5.0)
        if msg.header.frame_id not in ("camera_optical", "base_link"):
            return pc.UNKNOWN_FRAME
        pc.cloud_to_xyz(msg)
    except pc.MalformedCloud as exc:
        return exc.category
    return fuzz.VALID


@pytest.fixture(scope="module")
def ctx_factory(analytic_demo: Path) -> Callable[[], tuple[fuzz.Ctx, float, int]]:
    """Builder contexts on the demo drive's first frames (stamps 100 s in the past, the last parsed one 5 ms before)."""
    drive = fuzz.Drive(analytic_demo, 5)
    kit = fuzz.Kit("camera_optical", "base_link", fuzz._extrinsic_matrix(drive.drive))
    rng = np.random.default_rng(SEED)

    def make() -> tuple[fuzz.Ctx, float, int]:
        now = time.time()
        last = int((now - 100.0) * 1e9)
        return fuzz.Ctx(drive.next(), last + 5_000_000, last, now, rng, kit), now, last
    return make


def test_expected_outcomes_are_honest(ctx_factory) -> None:
    """Every category's expected outcome is what the parser and stamp checks give (valid stays valid)."""
    cats = fuzz.cloud_categories()
    assert len(cats) >= 40
    assert {c.expected for c in cats.values()} >= set(pc.CATEGORIES) | {fuzz.VALID, fuzz.NOT_RECEIVED}
    wrong = {}
    for name, cat in cats.items():
        ctx, now, last = ctx_factory()
        got = _node_verdict(cat.build(ctx), now, last)
        if got != cat.expected:
            wrong[name] = (cat.expected, got)
    assert not wrong, wrong


def test_point_step_2g_on_an_empty_cloud_is_empty(ctx_factory) -> None:
    """point_step >= 2^31 on an empty cloud must be a MalformedCloud (empty), not a ValueError from numpy."""
    ctx, now, last = ctx_factory()
    msg = deserialize_message(serialize_message(fuzz.cloud_categories()["point_step_2g_empty"].build(ctx)), PointCloud2)
    with pytest.raises(pc.MalformedCloud):
        pc.cloud_to_xyz(msg)


def test_restamp_raw_round_trip() -> None:
    """Raw CDR re-stamping changes only header.stamp (any int32 sec / uint32 nanosec)."""
    msg = pc.xyz_to_cloud(np.ones((4, 3)), "camera_optical", 5.0)
    raw = serialize_message(msg)
    for sec, nanosec in ((1_700_000_000, 123), (-(2**31), 2**32 - 1), (0, 0)):
        out = deserialize_message(fuzz.restamp_raw(raw, sec, nanosec), PointCloud2)
        assert (out.header.stamp.sec, out.header.stamp.nanosec) == (sec, nanosec)
        assert bytes(out.data) == bytes(msg.data) and out.header.frame_id == "camera_optical"


def test_plan_covers_every_category() -> None:
    """The plan is the same for the same seed, sends every category and command, and has the messages asked for."""
    cfg = fuzz.FuzzConfig(messages=600, seed=SEED)
    cats = fuzz.cloud_categories()
    ips = list(fuzz.initialpose_attacks(1.0, 1.0))
    a = fuzz.make_plan(cfg, cats, ips, np.random.default_rng(SEED))
    b = fuzz.make_plan(cfg, cats, ips, np.random.default_rng(SEED))
    assert a == b
    coverage, main = a
    steps = coverage + main
    assert {s.category for s in steps if s.kind == "cloud"} >= set(cats) and {s.category for s in steps if s.kind == "initialpose"} == set(ips)
    assert {s.kind for s in steps} == {"cloud", "burst", "initialpose", "relocalize"}
    assert sum(s.size for s in steps) >= cfg.messages
    burst_members = {m for s in steps if s.kind == "burst" for m in s.members}
    assert not burst_members & {n for n, c in cats.items() if c.needs_last or c.expected == fuzz.NOT_RECEIVED}


@pytest.mark.slow
def test_fuzz_the_node(tmp_path: Path, analytic_demo: Path) -> None:
    """~450 hostile messages (every category, bursts, /initialpose attacks, 50 relocalize calls at once) against the
    node process: no crash, no uncaught exception, every message accounted by category, counters balanced, the good
    frames at the end localized."""
    # RSS bound looser than the CLI's 10 %: after the coverage round (~380 messages) only ~70 follow here, so the
    # growth measures allocator noise (one 14.7 MB cloud more or less in a free list), not a leak; the 10 % criterion
    # is checked by the long run (`fflogo fuzz --messages 10000`, whose default max_rss_growth is 0.10).
    # its own DDS domain: the fuzz's publishers of hostile QoS and its killed bursts must not linger in the discovery
    # of the other ROS tests of this run (an 'auto' input QoS re-subscribes when the publishers change)
    own_domain = (int(os.environ.get("ROS_DOMAIN_ID", "0")) + 50) % 101
    cfg = fuzz.FuzzConfig(messages=450, seed=SEED, bag=analytic_demo, out=tmp_path / "fuzz", final_frames=20,
                          max_rss_growth=0.25, domain_id=own_domain)
    report = fuzz.run_fuzz(cfg)
    summary = fuzz.format_report(report)
    assert report["ok"], summary + "\n" + "\n".join(report["mismatches"][:20]) + "\n" + "\n".join(report["uncaught_lines"])
    assert not report["crash"] and report["node_returncode"] == 0
    assert report["uncaught_exceptions"] == 0 and report["mismatch_count"] == 0
    cats = report["categories"]
    lockstep = {n: c for n, c in cats.items() if c["sent"] > c["burst_sent"]}
    assert set(lockstep) >= set(fuzz.cloud_categories())
    for name, c in lockstep.items():
        assert c["as_expected"] == c["sent"] - c["burst_sent"], (name, c)
    k = report["counters"]
    assert k["balanced"] and k["frames_received"] <= k["clouds_sent"]
    assert k["frames_malformed"] == sum(k["malformed_categories"].values())
    assert report["bursts"]["count"] >= 2 and report["bursts"]["with_problems"] == 0
    cmd = report["commands"]
    assert cmd["initialpose_accepted"] == 0
    assert cmd["initialpose_rejected"] == sum(cmd["initialpose_sent"].values())
    assert cmd["relocalize"]["succeeded"] == cmd["relocalize"]["calls"] >= fuzz.RELOCALIZE_BURST
    final = report["final_frames"]
    assert final["near_gt"] >= 0.8 * final["sent"], final
    assert (tmp_path / "fuzz" / "fuzz_summary.json").is_file() and (tmp_path / "fuzz" / "node.log").is_file()
