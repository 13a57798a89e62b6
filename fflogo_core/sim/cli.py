"""Simulate sites: LiDAR maps, 3DCSR-layout registration pairs, rosbag2 drives and the site figure."""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .seeds import DEMO_SEED


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the `simulate map|pairs|bag|calibrate|timing|figure` sub-commands."""
    sub = parser.add_subparsers(dest="sim_command", required=True)
    m = sub.add_parser("map", help="prebuilt LiDAR map of one site (binary PCD + PLY)")
    m.add_argument("--seed", type=int, required=True)
    m.add_argument("--out", type=Path, required=True)
    m.add_argument("--family", default=None, help="rooms, corridors, halls or warehouse (default: from the seed)")
    m.add_argument("--max-size", type=float, default=50.0, help="largest site side in metres")
    m.add_argument("--voxel", type=float, default=0.05)
    m.add_argument("--spacing", type=float, default=2.5, help="mapping station spacing in metres")

    p = sub.add_parser("pairs", help="stereo-vs-LiDAR registration pairs in the 3DCSR layout")
    p.add_argument("--seed", type=int, required=True, help="first scene seed")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--count", type=int, default=20)
    p.add_argument("--pairs-per-scene", type=int, default=5)
    p.add_argument("--lidar-mode", choices=["crop", "scan", "mixed"], default="mixed")
    p.add_argument("--vary-sensors", action="store_true", help="randomise LiDAR beams and stereo baseline/noise")
    p.add_argument("--max-size", type=float, default=50.0)
    p.add_argument("--stereo-width", type=int, default=320, help="stereo columns (rows: 3/4 of it)")
    p.add_argument("--stereo-model", choices=["analytic", "matcher"], default="matcher",
                   help="stereo model (the benchmark's first 200 pairs, seeds 1000000.., were made with analytic)")

    b = sub.add_parser("bag", help="rosbag2 drive (stereo PointCloud2 + ground-truth pose) with its map")
    b.add_argument("--seed", type=int, default=DEMO_SEED)
    b.add_argument("--out", type=Path, required=True)
    b.add_argument("--name", default="demo")
    b.add_argument("--duration", type=float, default=20.0)
    b.add_argument("--rate", type=float, default=10.0)
    b.add_argument("--preset", default=None, help="stereo camera preset: zed-vga (the default), zed-hd720, kitti (all the matcher model)")
    b.add_argument("--stereo-model", choices=["analytic", "matcher"], default=None,
                   help="stereo model (default: the preset's)")
    b.add_argument("--width", type=int, default=None, help="stereo columns (default: the preset's)")
    b.add_argument("--height", type=int, default=None, help="stereo rows (default: the preset's)")
    b.add_argument("--max-range", type=float, default=None,
                   help="the camera's maximum depth (m; as ZED's depth_maximum_distance; default: the preset's)")
    b.add_argument("--store-voxel", type=float, default=None,
                   help="store each frame as its voxel centroids (m; unorganised), to keep a bag small")
    b.add_argument("--max-size", type=float, default=18.0)
    b.add_argument("--family", default=None, help="rooms, corridors, halls or warehouse (default: from the seed)")
    b.add_argument("--kidnap-at", type=float, default=None, help="seconds into the drive to teleport the robot")
    b.add_argument("--kidnap-distance", type=float, default=None,
                   help="teleport it this far (m; default: to the farthest free place)")
    b.add_argument("--odometry", action="store_true",
                   help="also record wheel odometry (/odom and odom -> base_link on /tf; drift 2-5 %%, slip)")
    b.add_argument("--map-ply", action="store_true", help="also write map.ply")
    b.add_argument("--no-compress", action="store_true")

    c = sub.add_parser("calibrate", help="stereo realism: view statistics of simulated KITTI-rig frames against kitti_sl_dev")
    c.add_argument("--real", type=Path, default=Path("../shared/data/real/kitti_sl_dev"), help="KITTI-SL root")
    c.add_argument("--frames", type=int, default=17, help="simulated street frames per model")
    c.add_argument("--png", type=Path, default=Path("docs/img/stereo_calibration.png"))
    c.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    c.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="override fields of the matcher model's kitti preset (e.g. disparity_offset=-0.3)")

    tm = sub.add_parser("timing", help="wall time of one stereo frame per camera model and resolution")
    tm.add_argument("--frames", type=int, default=5)

    f = sub.add_parser("figure", help="PNG of a bag's site: map from above, trajectory, one stereo frame")
    f.add_argument("--demo", type=Path, default=Path("bags/demo"), help="folder holding map.pcd and <name>.json")
    f.add_argument("--name", default="demo")
    f.add_argument("--frame", type=int, default=None, help="stereo frame to show (default: the middle one)")
    f.add_argument("--out", type=Path, default=Path("docs/img/site.png"))


def _bar(total: int, desc: str) -> tqdm:
    """A tqdm progress bar."""
    return tqdm(total=total, desc=desc, unit="it", dynamic_ncols=True)


def _run_map(args: argparse.Namespace) -> int:
    from .lidar import MAPPING_LIDAR
    from .mapping import accumulate, stations, write_map
    from .scenes import SceneConfig, generate_scene

    scene = generate_scene(args.seed, args.family, SceneConfig(max_size=args.max_size))
    rng = np.random.default_rng(np.random.SeedSequence([args.seed, 13]))
    xy = stations(scene, rng, args.spacing)
    with _bar(len(xy), "mapping stations") as bar:
        pts = accumulate(scene, xy, MAPPING_LIDAR, rng, args.voxel, bar.update)
    paths = write_map(args.out, pts)
    print(json.dumps({"seed": args.seed, "family": scene.family, "points": len(pts), "stations": len(xy),
                      "files": [str(p) for p in paths]}, indent=1))
    return 0


def _run_pairs(args: argparse.Namespace) -> int:
    from .pairs import PairConfig, write_pairs

    base = PairConfig()
    stereo = replace(base.stereo, width=args.stereo_width, height=args.stereo_width * 3 // 4, model=args.stereo_model)
    cfg = PairConfig(lidar_mode=args.lidar_mode, vary_sensors=args.vary_sensors, stereo=stereo)
    with _bar(args.count, "pairs") as bar:
        root = write_pairs(args.out, args.count, args.seed, args.pairs_per_scene, cfg, args.max_size, bar.update)
    print(json.dumps({"root": str(root), "pairs": args.count, "csv": str(args.out / "pairs.csv")}, indent=1))
    return 0


def _bag_stereo(args: argparse.Namespace, base) -> "StereoConfig":
    """The bag's stereo camera: a preset or the default, with the model and size given on the command line."""
    from .stereo import stereo_preset

    cfg = stereo_preset(args.preset) if args.preset else base.stereo
    over = {k: v for k, v in (("model", args.stereo_model), ("width", args.width), ("height", args.height),
                              ("max_range", args.max_range)) if v}
    return replace(cfg, **over)


def _run_bag(args: argparse.Namespace) -> int:
    from .bag import BagConfig, write_drive
    from .odometry import OdometryConfig

    base = BagConfig()
    cfg = replace(base, family=args.family, duration=args.duration, rate=args.rate, max_size=args.max_size, kidnap_at=args.kidnap_at,
                  kidnap_distance=args.kidnap_distance,
                  map_ply=args.map_ply, compress=not args.no_compress, odometry=OdometryConfig() if args.odometry else None,
                  stereo=_bag_stereo(args, base), store_voxel=args.store_voxel)
    with _bar(int(round(args.duration * args.rate)), "stereo frames") as bar:
        meta = write_drive(args.out, args.seed, args.name, cfg, bar.update)
    print(json.dumps({k: meta[k] for k in ("seed", "family", "frames", "map_points", "stats", "kidnap", "odometry")}, indent=1))
    return 0


def _run_calibrate(args: argparse.Namespace) -> int:
    from .calibrate import CalibrationConfig, analytic_kitti, figure, real_views, sim_views, summarise, table
    from ..config import parse_overrides, reject_unknown_keys
    from .stereo import StereoConfig, stereo_preset

    cfg = CalibrationConfig(frames=args.frames)
    if not args.real.is_dir():
        raise FileNotFoundError(f"no KITTI-SL folder at {args.real} (pass --real)")
    real = real_views(args.real)
    overrides = parse_overrides(args.set)
    reject_unknown_keys(StereoConfig, overrides)
    models = {"matcher": stereo_preset("kitti", **overrides), "analytic": analytic_kitti()}
    results = {"real": summarise(real, models["matcher"], cfg)}  # the KITTI rig's image for the real views too
    examples = {"real": real[0]}
    for name, stereo in models.items():
        with _bar(cfg.frames, f"{name} frames") as bar:
            views = sim_views(stereo, cfg, bar.update)
        results[name] = summarise(views, stereo, cfg)
        examples[name] = views[0]
    print(table(results, cfg))
    print(figure(results, examples, cfg, args.png))
    if args.json:
        numbers = {k: v.tolist() for k, v in results.items()} | {"bins": list(cfg.bins)}
        args.json.write_text(json.dumps(numbers, indent=1))
    return 0


def _run_timing(args: argparse.Namespace) -> int:
    from .timing import time_frames

    def ms(x: float) -> str:
        return "-" if x != x else f"{x:.0f}"

    print("| camera | ms per frame (median) | render left | render right | match | valid pixels |\n"
          "|---|---:|---:|---:|---:|---:|")
    for r in time_frames(args.frames):
        print(f"| {r['camera']} | {ms(r['ms'])} | {ms(r['render_left'])} | {ms(r['render_right'])} | "
              f"{ms(r['match'])} | {r['valid']:.0%} |")
    return 0


def _run_figure(args: argparse.Namespace) -> int:
    from .figure import site_figure

    print(site_figure(args.demo, args.name, args.out, args.frame))
    return 0


def run(args: argparse.Namespace) -> int:
    """Dispatch to the chosen simulate sub-command."""
    commands = {"map": _run_map, "pairs": _run_pairs, "bag": _run_bag, "figure": _run_figure,
                "calibrate": _run_calibrate, "timing": _run_timing}
    return commands[args.sim_command](args)
