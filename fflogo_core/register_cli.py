"""Register two point clouds with FF-LOGO: prints the 4x4 (source onto target) and the result as JSON."""
from __future__ import annotations

import argparse
import json

import numpy as np

from .config import PRESETS, RegistrationConfig
from .io import read_cloud
from .pipeline import register


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of `fflogo register`."""
    parser.add_argument("source", help="source cloud (.ply/.pcd/.npy), e.g. the stereo cloud")
    parser.add_argument("target", help="target cloud (.ply/.pcd/.npy), e.g. the LiDAR cloud or map")
    parser.add_argument("--features", choices=["auto", "fpfh", "learned", "hybrid"],
                        default=RegistrationConfig.features)
    parser.add_argument("--refine", choices=["logo", "go", "none"], default=RegistrationConfig.refine)
    parser.add_argument("--coarse", choices=["ransac", "lgr", "multi"], default=RegistrationConfig.coarse_method)
    parser.add_argument("--voxel", type=float, default=None,
                        help=f"voxel size (m); every length follows it (default {RegistrationConfig.voxel_size})")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="named scale: " + ", ".join(f"{k} {v} m" for k, v in PRESETS.items()))
    parser.add_argument("--correspondences", type=int, default=RegistrationConfig.num_correspondences)
    parser.add_argument("--keypoints", type=int, default=RegistrationConfig.num_keypoints)
    parser.add_argument("--weights", default=None, help="weights of the learned backend")
    for side in ("source", "target"):
        parser.add_argument(f"--{side}-viewpoint", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                            help=f"the {side} sensor's position in the {side} cloud's frame (default its origin); "
                                 "normals are oriented towards it")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default=None, help="JSON file of RegistrationConfig fields (flags override)")
    parser.add_argument("--out", default=None, help="also write the JSON result to this file")


def config_from_args(args: argparse.Namespace) -> RegistrationConfig:
    """RegistrationConfig from an optional JSON file, overridden by the command-line flags."""
    data: dict = {}
    if args.config:
        with open(args.config, encoding="utf-8") as fh:
            data = json.load(fh)
    cfg = RegistrationConfig.from_dict(data)
    cfg.features, cfg.refine, cfg.coarse_method = args.features, args.refine, args.coarse
    if args.voxel is not None or args.preset is not None or "voxel_size" not in data:
        cfg.voxel_size = args.voxel if args.voxel is not None else PRESETS.get(args.preset or "", cfg.voxel_size)
    cfg.num_correspondences, cfg.num_keypoints = args.correspondences, args.keypoints
    cfg.seed = args.seed
    if args.weights:
        cfg.weights_path = args.weights
    return cfg


def run(args: argparse.Namespace) -> int:
    """Read both clouds, register, print the transform and the JSON result."""
    cfg = config_from_args(args)
    source, target = read_cloud(args.source), read_cloud(args.target)
    result = register(source, target, cfg, source_viewpoint=args.source_viewpoint,
                      target_viewpoint=args.target_viewpoint)
    with np.printoptions(precision=6, suppress=True):
        print(np.asarray(result.transformation))
    text = json.dumps(result.to_dict(), indent=2)
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    return 0
