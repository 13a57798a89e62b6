"""Fuzz the localizer node with malformed, hostile and huge clouds and abusive commands; check it survives and counts."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of `fflogo fuzz`."""
    parser.add_argument("--messages", type=int, default=1000,
                        help="messages of the hostile phase (clouds, /initialpose, relocalize calls; at least the "
                             "coverage round of every category once)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the message sequence")
    parser.add_argument("--bag", type=Path, default=Path("bags/demo"),
                        help="drive whose map the node loads and whose clouds are the good frames")
    parser.add_argument("--out", type=Path, default=Path("out/fuzz"), help="output folder (fuzz_summary.json, node.log)")
    parser.add_argument("--rate", type=float, default=200.0, help="publish rate of the bursts in Hz (0: as fast as possible)")
    parser.add_argument("--huge-share", type=float, default=0.01,
                        help="share of the hostile-phase messages that are 1280x720 clouds (14.7 MB each)")
    parser.add_argument("--final-frames", type=int, default=30, help="good frames at the end that must be localized")
    parser.add_argument("--params", type=Path, default=None, help="node params YAML (default: config/localizer.yaml)")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="extra node parameter (repeatable), as in --ros-args -p")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else a random one)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the fuzz, print the table; exit 0 only when every criterion holds, else 1 with the reasons."""
    from tqdm import tqdm  # noqa: PLC0415

    from .fuzz import FuzzConfig, format_report, run_fuzz  # noqa: PLC0415 - rclpy only when the command runs
    from .replay_cli import parse_params  # noqa: PLC0415

    overrides = parse_params(args.param)
    cfg = FuzzConfig(messages=args.messages, seed=args.seed, bag=args.bag, out=args.out, rate=args.rate,
                     huge_share=args.huge_share, final_frames=args.final_frames,
                     params=args.params, overrides=overrides,
                     domain_id=args.domain_id)
    with tqdm(desc="fuzz", unit="msg", disable=args.no_progress, mininterval=2.0) as bar:
        try:
            report = run_fuzz(cfg, progress=bar.update, on_total=lambda n: setattr(bar, "total", n))
        except RuntimeError as exc:  # the node did not start
            log.error("%s", exc)
            return 1
    print(format_report(report))
    print(f"{'summary':<9} {cfg.out / 'fuzz_summary.json'}")
    print(f"{'node log':<9} {report['node_log']}")
    if not report["ok"]:
        for reason in report["failures"]:
            log.error("fuzz failed: %s", reason)
    return 0 if report["ok"] else 1
