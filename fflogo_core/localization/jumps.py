"""Sudden jumps of the input: a drive's frames, every `period` frames either moved as if the robot were carried
`distance` m in a random direction and turned by a random yaw (`rigid`), or continued from `splice` frames later in
the drive (`splice`: a kidnap, or frames lost in transit).

A rigidly moved frame holds the right points for T_true @ jump^-1, but as the old camera saw them: its occlusions
and free space are the old viewpoint's, so it is hostile input (as a fuzzer sends), where the localizer must flag,
never accept, a look-alike. A spliced frame is what the camera really saw at its new place. Every accepted pose can
be checked against the truth either way.

    python -m fflogo_core.localization.jumps bags/demo/demo [--seed 0] [--frames N] [--splice K]
        [--variant NAME:key=value,...] [--per-frame]
"""
from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field

import numpy as np

from ..geometry import invert, registration_errors, transform_points, xyz_rpy_to_matrix
from .bench import Drive, localize_in_order, parse_variant, read_drive
from .config import LocalizerConfig
from .localizer import Localizer

GROSS_M = 0.3


@dataclass
class JumpRun:
    """Accepted poses, those more than GROSS_M off the moved truth, and accepted frames after each jump."""

    accepted: int = 0
    wrong: list[tuple[int, str, float, float]] = field(default_factory=list)  # (frame, mode, error m, fitness)
    worst: float = 0.0
    accepted_after_jump: dict[int, int] = field(default_factory=dict)
    jump_checks: list[float] = field(default_factory=list)  # seconds of each jump check that ran
    lines: list[str] = field(default_factory=list)  # one per frame: status, mode, fitness, error, reason


def jumped(drive: Drive, seed: int = 0, period: int = 14, distance: float = 1.9,
           splice: int = 0) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """(sensor points, stamp, truth T_map_base) per frame with a jump every period frames (the first at period // 2):
    rigid moves (splice 0) or, with splice > 0, each jump skipping splice frames of the drive (until it ends)."""
    T_bs, jump, rng, out = drive.T_base_sensor, np.eye(4), np.random.default_rng(seed), []
    skipped = 0
    for i, (stamp, points) in enumerate(drive.frames):
        if i % period == period // 2:
            if splice > 0:
                skipped += splice
            else:
                a, yaw = rng.uniform(0, 2 * np.pi), rng.uniform(-np.pi, np.pi)
                jump = xyz_rpy_to_matrix((distance * np.cos(a), distance * np.sin(a), 0.0), (0.0, 0.0, yaw)) @ jump
        if splice > 0:
            if i + skipped >= len(drive.frames):
                break
            src_stamp, src_points = drive.frames[i + skipped]
            out.append((src_points, stamp, drive.truth[round(src_stamp, 6)]))
        else:
            out.append((transform_points(invert(T_bs) @ jump @ T_bs, points), stamp,
                        drive.truth[round(stamp, 6)] @ invert(jump)))
    return out


def run_jumps(drive: Drive, config: LocalizerConfig, seed: int = 0, period: int = 14, distance: float = 1.9,
              splice: int = 0) -> JumpRun:
    """Localize the drive's jumped frames (jumped()); a frame placed from a global pose that a later search confirmed
    is scored with that late estimate (Localizer.take_confirmed)."""
    frames = jumped(drive, seed, period, distance, splice)
    out = JumpRun()
    estimates = localize_in_order(Localizer(drive.map_points, config), ((p, t, None) for p, t, _ in frames))
    for i, (est, (_, _, truth)) in enumerate(zip(estimates, frames)):
        te = registration_errors(est.pose, truth)[1] if est.pose is not None else float("nan")
        if "jump_check" in est.timings:
            out.jump_checks.append(est.timings["jump_check"])
        out.lines.append(f"{i:4d} {est.status:9s} {est.mode:9s} fitness {est.fitness:.3f} error {te:.2f} m {est.reason}")
        if not est.accepted:
            continue
        out.accepted += 1
        out.worst = max(out.worst, te)
        k = (i - period // 2) // period
        out.accepted_after_jump[k] = out.accepted_after_jump.get(k, 0) + 1
        if te > GROSS_M:
            out.wrong.append((i, est.mode, te, est.fitness))
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI: one table row per variant on the same jumped frames."""
    ap = argparse.ArgumentParser(prog="python -m fflogo_core.localization.jumps", description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="rosbag2 folder written by `fflogo simulate bag` (e.g. bags/demo/demo)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the jump directions and turns")
    ap.add_argument("--frames", type=int, default=None, help="only the first N frames")
    ap.add_argument("--period", type=int, default=14, help="frames between jumps")
    ap.add_argument("--distance", type=float, default=1.9, help="rigid jump length (m)")
    ap.add_argument("--splice", type=int, default=0, help="jump by skipping this many frames instead (0: rigid)")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME:KEY=VALUE,...",
                    help="LocalizerConfig variant, repeatable (default: the shipped config)")
    ap.add_argument("--per-frame", action="store_true", help="also print every frame's status, fitness, error, reason")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    drive = read_drive(args.bag, args.frames)
    how = f"skipping {args.splice} frames" if args.splice else f"a {args.distance} m rigid move"
    print(f"{args.bag}: {len(drive.frames)} frames, a jump ({how}) every {args.period}, seed {args.seed}\n")
    print("| variant | accepted | accepted > 0.3 m off | worst accepted error (m) | jump checks (median s) "
          "| wrong frames (mode, error m, fitness) |")
    print("|---|---|---|---|---|---|")
    per_frame = []
    for name, over in [parse_variant(v) for v in (args.variant or ["shipped:"])]:
        r = run_jumps(drive, LocalizerConfig(T_base_sensor=drive.T_base_sensor, **over), args.seed, args.period,
                      args.distance, args.splice)
        wrong = ", ".join(f"{i} ({m}, {te:.2f}, {f:.2f})" for i, m, te, f in r.wrong[:6]) + (" ..." if len(r.wrong) > 6 else "")
        checks = f"{len(r.jump_checks)} ({np.median(r.jump_checks):.2f})" if r.jump_checks else "0"
        print(f"| {name} | {r.accepted} | {len(r.wrong)} | {r.worst:.3f} | {checks} | {wrong} |", flush=True)
        per_frame.append((name, r.lines))
    for name, lines in per_frame if args.per_frame else ():
        print(f"\n{name}: frame, status, mode, fitness, error, reason\n" + "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
