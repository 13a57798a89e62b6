"""Replay a rosbag2 drive through the localizer node and score it against ground truth."""
from __future__ import annotations

import argparse
import shlex
from pathlib import Path


def parse_params(items: list[str]) -> dict[str, str]:
    """`-p NAME:=VALUE` arguments as {NAME: VALUE}; ValueError on one without `:=`."""
    overrides = {}
    for item in items:
        name, sep, value = item.partition(":=")
        if not sep:
            raise ValueError(f"--param expects NAME:=VALUE, got {item!r}")
        overrides[name] = value
    return overrides


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of `fflogo replay`."""
    parser.add_argument("bag", type=Path, help="rosbag2 folder, or a drive folder holding one (map.pcd beside it)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (CSV, TUM, plot, summary, node log)")
    parser.add_argument("--params", type=Path, default=None, help="node params YAML (default: config/localizer.yaml)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="bag-time speed factor (1 = real time); 0 = lockstep, one frame after the other")
    parser.add_argument("--initial-pose-from-gt", action="store_true",
                        help="start the node from the first ground-truth pose (quick checks; skips global search)")
    parser.add_argument("--max-frames", type=int, default=None, help="replay only the first N clouds")
    parser.add_argument("--node-cmd", default=None,
                        help="command that starts the node (default: this Python -m fflogo_ros.node), e.g. the "
                             "colcon-installed install/fflogo_ros/lib/fflogo_ros/localizer")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="extra node parameter (repeatable), as in --ros-args -p")
    parser.add_argument("--no-bag-map", action="store_true", help="keep map_path from the params file")
    parser.add_argument("--no-bag-extrinsic", action="store_true", help="keep extrinsic.* from the params file")
    parser.add_argument("--frame-timeout", type=float, default=60.0,
                        help="lockstep: seconds to wait for the node's answer to a frame before counting it unanswered")
    parser.add_argument("--no-odometry", action="store_true",
                        help="do not publish the bag's wheel odometry (/odom, /tf), so the node runs without it")
    parser.add_argument("--publish-qos", choices=["reliable", "best_effort"], default="reliable",
                        help="reliability of the replayed clouds (camera drivers publish reliable by default)")
    parser.add_argument("--fastdds-profile", default="bundled", metavar="bundled|none|PATH",
                        help="Fast DDS XML profile of the replay's publisher and the node: 'bundled' (fflogo's 4 MB "
                             "socket buffers, unless FASTRTPS_DEFAULT_PROFILES_FILE names one), 'none', or a file")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID of the replay (default: $ROS_DOMAIN_ID, else a random one)")


def run(args: argparse.Namespace) -> int:
    """Run the replay, print the summary table; exit 1 when no frame was localized."""
    from .replay import ReplayOptions, run_replay  # noqa: PLC0415 - rclpy only when the command runs
    from .scoring import format_summary  # noqa: PLC0415

    overrides = parse_params(args.param)
    opts = ReplayOptions(bag=args.bag, out=args.out, params=args.params, rate=args.rate, max_frames=args.max_frames,
                         initial_pose_from_gt=args.initial_pose_from_gt,
                         node_cmd=shlex.split(args.node_cmd) if args.node_cmd else None, overrides=overrides,
                         use_bag_map=not args.no_bag_map, use_bag_extrinsic=not args.no_bag_extrinsic,
                         domain_id=args.domain_id, frame_timeout=args.frame_timeout,
                         publish_reliability=args.publish_qos, odometry=not args.no_odometry,
                         fastdds_profile=args.fastdds_profile)
    result = run_replay(opts)
    print(format_summary(result.summary))
    for name, path in result.files.items():
        print(f"{name:<17} {path}")
    return 0 if result.summary["published"] else 1
