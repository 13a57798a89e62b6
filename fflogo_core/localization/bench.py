"""Localizer benchmark on a simulated drive bag: accuracy, latency, and small_gicp GICP tracking on the same frames.

    python -m fflogo_core.localization.bench bags/demo/demo [more bags] [--variant NAME:key=value,...] [--gicp]
        [--frames N] [--truth-fitness] [--json out.json]

A variant's key `prior=odometry` predicts from the bag's wheel odometry (`fflogo simulate bag --odometry`).

The bag folder's parent holds `map.pcd` and `<bag>.json` (extrinsic, kidnap frame), as `fflogo simulate bag` writes.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..geometry import finite_points, pose_to_matrix, registration_errors, transform_points
from ..io import read_cloud
from .config import LocalizerConfig
from .alignment import score
from .localizer import Estimate, Localizer, tracking_frame, valid_points
from .motion import MotionModel
from .odometry import OdometryBuffer

log = logging.getLogger(__name__)


@dataclass
class Drive:
    """Frames (stamp, sensor points), ground truth per stamp, extrinsic, map and kidnap frame of one bag."""

    frames: list[tuple[float, np.ndarray]]
    truth: dict[float, np.ndarray]
    T_base_sensor: np.ndarray
    map_points: np.ndarray
    kidnap_frame: int | None = None
    meta: dict = field(default_factory=dict)
    odometry: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (stamp, T_odom_base) when recorded


def pointcloud2_xyz(msg: object) -> np.ndarray:
    """Float64 x,y,z of a little/big-endian PointCloud2 by field offsets (invalid rows kept): (H,W,3) when organised
    (height > 1), else (N,3)."""
    offs = {f.name: f.offset for f in msg.fields}
    n = msg.width * msg.height
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)[: n * msg.point_step].reshape(n, msg.point_step)
    dt = np.dtype(">f4" if msg.is_bigendian else "<f4")
    pts = np.stack([buf[:, offs[k]:offs[k] + 4].copy().view(dt)[:, 0] for k in ("x", "y", "z")], axis=1).astype(np.float64)
    return pts.reshape(msg.height, msg.width, 3) if msg.height > 1 else pts


def read_drive(bag: str | Path, max_frames: int | None = None) -> Drive:
    """Read a simulated drive: points and ground-truth topics, map.pcd and the JSON beside the bag."""
    from rosbags.rosbag2 import Reader  # noqa: PLC0415 - only the benchmark needs rosbags
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    bag = Path(bag)
    meta_path = bag.parent / f"{bag.name}.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    T_bs = np.asarray(meta.get("extrinsic", {}).get("T_base_camera", np.eye(4)), dtype=np.float64)
    topics = meta.get("topics", {"points": "/stereo/points", "pose": "/ground_truth/pose"})
    store = get_typestore(Stores.ROS2_JAZZY)
    frames, truth, odom = [], {}, []
    with Reader(bag) as reader:
        wanted = [c for c in reader.connections if c.topic in (topics["points"], topics["pose"], topics.get("odom"))]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            if conn.topic == topics["points"]:
                if max_frames is None or len(frames) < max_frames:
                    frames.append((stamp, pointcloud2_xyz(msg)))
            elif conn.topic == topics["pose"]:
                p, q = msg.pose.position, msg.pose.orientation
                truth[round(stamp, 6)] = pose_to_matrix(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
            elif conn.topic == topics.get("odom"):
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                odom.append((stamp, pose_to_matrix(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))))
    frames.sort(key=lambda f: f[0])
    kidnap = (meta.get("kidnap") or {}).get("frame")
    return Drive(frames, truth, T_bs, read_cloud(bag.parent / "map.pcd"), kidnap, meta, sorted(odom, key=lambda o: o[0]))


def run_localizer(drive: Drive, config: LocalizerConfig | None = None, odometry: bool = False) -> list[Estimate]:
    """Run the Localizer over every frame of the drive; with odometry, each frame's T_odom_base (interpolated from
    the drive's odometry) is the motion prior."""
    cfg = config or LocalizerConfig(T_base_sensor=drive.T_base_sensor)
    return process_frames(Localizer(drive.map_points, cfg), drive, odometry)


def process_frames(loc: Localizer, drive: Drive, odometry: bool = False) -> list[Estimate]:
    """Every frame of the drive through loc, with the drive's odometry (interpolated at each stamp) as the motion
    prior when asked (and recorded), else constant velocity. A frame placed from a global pose that a later search
    confirmed gets that estimate, as the node publishes it late (Localizer.take_confirmed)."""
    buffer = OdometryBuffer(capacity=len(drive.odometry) + 2)
    for stamp, T in drive.odometry if odometry else ():
        buffer.add(stamp, T)
    return localize_in_order(loc, ((pts, stamp, buffer.at(stamp)) for stamp, pts in drive.frames))


def localize_in_order(loc: Localizer, frames: Iterable[tuple[np.ndarray, float, np.ndarray | None]]) -> list[Estimate]:
    """loc.process on each (points, stamp, odom) in order; a frame placed from a global pose that a later search
    confirmed gets that late estimate, as the node publishes it (Localizer.take_confirmed)."""
    out: list[Estimate] = []
    index: dict[float, int] = {}
    for points, stamp, odom in frames:
        index[stamp] = len(out)
        out.append(loc.process(points, stamp, odom))
        for est in loc.take_confirmed():
            out[index[est.stamp]] = est
    return out


def run_gicp(drive: Drive, T_first: np.ndarray, config: LocalizerConfig, start: int = 1) -> list[tuple[int, np.ndarray, float]]:
    """small_gicp GICP tracking (constant-velocity prediction, map preprocessed once): (frame, pose, seconds)."""
    import small_gicp  # noqa: PLC0415 - optional peer

    target, tree = small_gicp.preprocess_points(drive.map_points, downsampling_resolution=config.map_voxel, num_neighbors=10)
    motion = MotionModel(config.max_prediction_dt)
    motion.update(T_first, drive.frames[start - 1][0])
    out = []
    for i in range(start, len(drive.frames)):
        stamp, pts = drive.frames[i]
        t = time.perf_counter()
        pts = finite_points(pts)
        r2 = np.einsum("ij,ij->i", pts, pts)
        pts = transform_points(config.T_base_sensor, pts[(r2 >= config.frame_min_range**2) & (r2 <= config.frame_max_range**2)])
        source, _ = small_gicp.preprocess_points(pts, downsampling_resolution=config.frame_voxel, num_neighbors=10)
        res = small_gicp.align(target, source, tree, motion.predict(stamp), registration_type="GICP",
                               max_correspondence_distance=config.icp_max_distance, num_threads=1, max_iterations=config.icp_max_iterations)
        dt = time.perf_counter() - t
        motion.update(res.T_target_source, stamp)
        out.append((i, np.asarray(res.T_target_source), dt))
    return out


def _stats(x: list[float] | np.ndarray) -> dict[str, float]:
    """median / p95 / max of a list (NaN when empty)."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def evaluate(drive: Drive, estimates: list[Estimate]) -> dict:
    """Accuracy, flags and latency of the localizer's estimates against the ground truth."""
    rows = []
    for i, ((stamp, _), e) in enumerate(zip(drive.frames, estimates)):
        gt = drive.truth.get(round(stamp, 6))
        re, te = registration_errors(e.pose, gt) if (e.pose is not None and gt is not None) else (np.nan, np.nan)
        rows.append((i, e, re, te))
    first = next((i for i, e, _, _ in rows if e.accepted), None)
    after = [r for r in rows if first is not None and r[0] >= first]
    acc = [r for r in after if r[1].accepted]
    track_lat = [r[1].latency for r in acc if r[1].mode == "tracking"]
    glob_lat = [r[1].latency for r in rows if r[1].mode == "global" and r[1].accepted]
    out = {
        "frames": len(rows), "first_localized_frame": first,
        "pose_share_after_first": float(np.mean([r[1].pose is not None for r in after])) if after else 0.0,
        "accepted_share_after_first": len(acc) / len(after) if after else 0.0,
        "accepted": len(acc), "flagged": len(after) - len(acc),
        "te_m": _stats([r[3] for r in acc]), "re_deg": _stats([r[2] for r in acc]),
        "unflagged_over_0.3m": int(sum(r[3] > 0.3 for r in acc)),
        "tracking_latency_s": {"p50": float(np.percentile(track_lat, 50)) if track_lat else float("nan"),
                               "p95": float(np.percentile(track_lat, 95)) if track_lat else float("nan")},
        "global_latency_s": _stats(glob_lat),
        "fallback_latency_s": _stats([r[1].latency for r in after if r[1].mode == "fallback"]),
        "frame_latency_s": {"p50": float(np.percentile([r[1].latency for r in after[1:]], 50)) if len(after) > 1 else float("nan"),
                            "p95": float(np.percentile([r[1].latency for r in after[1:]], 95)) if len(after) > 1 else float("nan")},
        "modes": {m: sum(r[1].mode == m and r[1].accepted for r in rows) for m in ("global", "tracking", "fallback")},
        "jump_checks": _stats([r[1].timings["jump_check"] for r in rows if "jump_check" in r[1].timings]),
        "jump_checks_run": sum("jump_check" in r[1].timings for r in rows),
        "flagged_ambiguous": sum("ambiguous" in r[1].reason for r in rows if not r[1].accepted),
    }
    if drive.kidnap_frame is not None:
        k = drive.kidnap_frame
        back = next((r[0] for r in rows[k:] if r[1].accepted and r[3] < 0.3 and r[1].mode == "global"), None)
        out["kidnap"] = {"frame": k, "relocalized_frame": back, "frames_to_relocalize": None if back is None else back - k,
                         "statuses": [r[1].status for r in rows[k:k + 6]]}
    return out


def evaluate_gicp(drive: Drive, results: list[tuple[int, np.ndarray, float]]) -> dict:
    """Accuracy and latency of the GICP tracker."""
    te, re, lat = [], [], []
    for i, T, dt in results:
        gt = drive.truth.get(round(drive.frames[i][0], 6))
        if gt is not None:
            r, t = registration_errors(T, gt)
            re.append(r)
            te.append(t)
        lat.append(dt)
    return {"frames": len(results), "te_m": _stats(te), "re_deg": _stats(re),
            "tracking_latency_s": {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95))}}


def truth_fitness(drive: Drive, loc: Localizer) -> dict:
    """Fitness (the plain inlier share at eval_distance, on the tracking frame, as the relative tests see it; the floors
    judge the precision-weighted share, Alignment.floor) of each frame's ground-truth pose."""
    c = loc.cfg
    fits = [score(loc.map, tracking_frame(valid_points(pts, c), c), drive.truth[round(stamp, 6)], c.eval_distance).fitness
            for stamp, pts in drive.frames if round(stamp, 6) in drive.truth]
    a = np.asarray(fits)
    return {"frames": len(fits), "min": float(a.min()), "p5": float(np.percentile(a, 5)), "median": float(np.median(a)),
            "max": float(a.max()), "below_min_fitness": int((a < c.min_fitness).sum()), "min_fitness": c.min_fitness,
            "below_0.65": int((a < 0.65).sum()), "below_0.7": int((a < 0.7).sum())}


def _row(label: str, d: dict, accepted: str) -> str:
    """One markdown row: frames, accepted, TE / RE, latency."""
    t, r, lat = d["te_m"], d["re_deg"], d["tracking_latency_s"]
    return (f"| {label} | {d['frames']} | {accepted} | {100 * t['median']:.2f} / {100 * t['p95']:.2f} / {100 * t['max']:.2f} "
            f"| {r['median']:.3f} / {r['p95']:.3f} | {1e3 * lat['p50']:.1f} / {1e3 * lat['p95']:.1f} |")


HEAD = ("| tracker | frames | accepted | TE med / p95 / max (cm) | RE med / p95 (deg) | tracking latency p50 / p95 (ms) |\n"
        "|---|---|---|---|---|---|")


def _notes(label: str, loc: dict) -> str:
    """First frame, pose share, gross errors, modes, latency and kidnap recovery of one localizer run."""
    g, f = loc["global_latency_s"], loc["frame_latency_s"]
    text = (f"- {label}: first localized frame {loc['first_localized_frame']}; accepted after it "
            f"{100 * loc['accepted_share_after_first']:.1f} %; accepted > 0.3 m off: {loc['unflagged_over_0.3m']}; "
            f"modes {loc['modes']}; every frame p50 {1e3 * f['p50']:.1f} / p95 {1e3 * f['p95']:.1f} ms; "
            f"global median {g['median']:.2f} s; jump checks {loc['jump_checks_run']} (median "
            f"{loc['jump_checks']['median']:.2f} s), flagged as ambiguous (jump check or global) {loc['flagged_ambiguous']}")
    if "kidnap" in loc:
        text += f"; kidnap at frame {loc['kidnap']['frame']}: relocalized after {loc['kidnap']['frames_to_relocalize']} frames"
    return text


def format_table(name: str, runs: dict[str, dict], gicp: dict | None = None, setup: dict[str, str] | None = None) -> str:
    """Markdown table (one row per localizer variant, plus small_gicp) and one line of notes per variant."""
    lines = [f"### {name}", HEAD]
    lines += [_row(label, loc, f"{loc['accepted']} ({loc['flagged']} flagged)") for label, loc in runs.items()]
    if gicp is not None:
        lines.append(_row("small_gicp GICP", gicp, "-"))
    lines.append("")
    lines += [_notes(label, loc) for label, loc in runs.items()]
    if setup:
        lines.append("- map set-up: " + "; ".join(f"{k} {v}" for k, v in setup.items()))
    return "\n".join(lines)


# Variants compared by default: the shipped engine and the options it replaced as the default.
DEFAULT_VARIANTS = ("ff_logo:", "icp+planar:tracking_refiner=icp,fallback=planar", "logo:tracking_refiner=logo")


def parse_variant(text: str) -> tuple[str, dict]:
    """'NAME:key=value,key=value' -> (NAME, {key: YAML value}); the key `prior` (odometry / velocity) is the motion
    prior, every other key a LocalizerConfig field."""
    name, _, rest = text.partition(":")
    out = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        if key == "prior" and value not in ("odometry", "velocity"):
            raise SystemExit(f"prior must be 'odometry' or 'velocity', got {value!r}")
        if key != "prior" and key not in LocalizerConfig.__dataclass_fields__:
            raise SystemExit(f"unknown LocalizerConfig field {key!r}")
        out[key] = yaml.safe_load(value)
    return name, out


def main(argv: list[str] | None = None) -> int:
    """CLI: benchmark localizer variants (and optionally small_gicp) on one or more bags, the same frames for all."""
    ap = argparse.ArgumentParser(prog="python -m fflogo_core.localization.bench", description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="+", help="rosbag2 folders written by `fflogo simulate bag`")
    ap.add_argument("--frames", type=int, default=None, help="only the first N frames")
    ap.add_argument("--stride", type=int, default=1,
                    help="every Nth frame only (as a node too slow for the camera rate sees them)")
    ap.add_argument("--gicp", action="store_true", help="also run small_gicp GICP tracking on the same frames")
    ap.add_argument("--truth-fitness", action="store_true",
                    help="also print the fitness of each frame's ground-truth pose (what a correct pose can score)")
    ap.add_argument("--json", default=None, help="write the figures as JSON here")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME:KEY=VALUE,...",
                    help="a LocalizerConfig variant (YAML values), repeatable; default: " + " ".join(DEFAULT_VARIANTS))
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    variants = [parse_variant(v) for v in (args.variant or DEFAULT_VARIANTS)]
    report = {}
    for bag in args.bags:
        drive = read_drive(bag, args.frames)
        drive.frames = drive.frames[:: max(args.stride, 1)]
        if drive.kidnap_frame is not None:
            drive.kidnap_frame = -(-drive.kidnap_frame // max(args.stride, 1))  # the first kept frame after it
        runs, setup, truth = {}, {}, None
        for name, over in variants:
            over = dict(over)
            odometry = over.pop("prior", "velocity") == "odometry"
            if odometry and not drive.odometry:
                raise SystemExit(f"{bag}: variant {name!r} asks for the odometry prior, the bag has no odometry "
                                 "(fflogo simulate bag --odometry)")
            cfg = LocalizerConfig(T_base_sensor=drive.T_base_sensor, **over)
            t = time.perf_counter()
            loc = Localizer(drive.map_points, cfg)
            setup[name] = f"{time.perf_counter() - t:.1f} s (FF descriptors {loc.descriptor_seconds:.1f} s)"
            runs[name] = evaluate(drive, process_frames(loc, drive, odometry))
            if args.truth_fitness and truth is None:
                truth = truth_fitness(drive, loc)
        gicp = None
        first = next(iter(runs.values()))["first_localized_frame"]
        if args.gicp and first is not None:
            stop = drive.kidnap_frame or len(drive.frames)
            sub = Drive(drive.frames[:stop], drive.truth, drive.T_base_sensor, drive.map_points)
            T0 = drive.truth.get(round(drive.frames[first][0], 6))
            gicp = evaluate_gicp(drive, run_gicp(sub, T0, LocalizerConfig(T_base_sensor=drive.T_base_sensor), start=first + 1))
        label = f"{Path(bag).parent.name}/{Path(bag).name}" + (f" every {args.stride}th frame" if args.stride > 1 else "")
        text = format_table(label, runs, gicp, setup)
        if truth is not None:
            text += (f"\n- true pose fitness ({truth['frames']} frames): min {truth['min']:.3f} / p5 {truth['p5']:.3f} / "
                     f"median {truth['median']:.3f} / max {truth['max']:.3f}; below min_fitness {truth['min_fitness']}: "
                     f"{truth['below_min_fitness']}, below 0.65: {truth['below_0.65']}, below 0.7: {truth['below_0.7']}")
        print(text + "\n", flush=True)
        report[label] = {"runs": runs, "gicp": gicp, "truth_fitness": truth}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
