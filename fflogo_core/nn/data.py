"""Training data: pair sources (simulator, synthetic, 3DMatch), preprocessing into a disk cache, loading."""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from ..config import RegistrationConfig
from ..features.base import Cloud
from ..geometry import transform_points
from ..sampling import coarser, filter_source, isopycnic_sample, sample_for
from ..sim.seeds import TRAINING_SEEDS, check_seed
from .config import LossConfig, PrepareConfig
from .loss import superpoint_overlaps
from .prepare import PreparedCloud, knn_search, point_fpfh, prepare_cloud, prepared_from_dict
from .synthetic import RawPair, synthetic_pair

log = logging.getLogger(__name__)

PairFactory = Callable[[int], RawPair]


@dataclass
class Example:
    """One cached training pair: prepared clouds, ground truth and superpoint overlaps."""

    src: PreparedCloud
    tgt: PreparedCloud
    T: np.ndarray  # source -> target
    overlaps: np.ndarray  # (Ms,Mt)
    family: str
    seed: int

    def tensors(self, device: str | torch.device, dtype: torch.dtype = torch.float32) -> tuple[dict, dict, torch.Tensor, torch.Tensor]:
        """Torch inputs of the pair: (src batch, tgt batch, T, overlaps)."""
        return (
            self.src.tensors(device, dtype),
            self.tgt.tensors(device, dtype),
            torch.as_tensor(self.T, dtype=dtype, device=device),
            torch.as_tensor(self.overlaps, dtype=dtype, device=device),
        )


SIM_PAIRS_PER_SCENE = 4


def sim_pair(seed: int) -> RawPair:
    """Pair `seed` from the simulator: scene seed // 4, pair index seed % 4, varied sensors (training seeds only)."""
    check_seed(seed, TRAINING_SEEDS)
    from ..sim.pairs import PairConfig, make_pair  # imported lazily: the simulator is optional for the tests

    scene = seed // SIM_PAIRS_PER_SCENE
    src, tgt, T, _ov, meta = make_pair(scene, seed % SIM_PAIRS_PER_SCENE, PairConfig(vary_sensors=True))
    return RawPair(src, tgt, T, str(meta["family"]), seed)


def street_pair(seed: int) -> RawPair:
    """Street scene `seed` seen by the KITTI rig (matcher stereo, `kitti` preset, against the HDL-64E scan of the same
    instant, both in the camera frame: T = I), scaled from the outdoor preset's FF grid to the network's training grid
    as LearnedBackend scales outdoor clouds at inference (training seeds only)."""
    check_seed(seed, TRAINING_SEEDS)
    from ..config import PRESETS
    from ..sim.calibrate import street_view
    from ..sim.stereo import stereo_preset

    view = street_view(seed, stereo_preset("kitti"))
    outdoor_grid = RegistrationConfig(voxel_size=PRESETS["outdoor"]).feature_voxel_m
    scale = PrepareConfig().voxel_size / outdoor_grid
    return RawPair(view.stereo * scale, view.lidar * scale, np.eye(4), "street", seed)


def limit_points(cloud: Cloud, max_points: int, centre: np.ndarray) -> Cloud:
    """The max_points points of a cloud nearest to centre (all of them when it is small enough)."""
    if len(cloud.points) <= max_points:
        return cloud
    keep = np.sort(knn_search(cloud.points, centre[None], max_points)[0][0])
    return cloud.subset(keep)


def threedmatch_factory(root: str | Path) -> PairFactory:
    """Pairs of a 3DMatch root (fragments + gt.log) through fflogo_core.datasets.threedmatch, indexed by seed."""
    from ..datasets import threedmatch

    refs = threedmatch.list_pairs(root)
    if not refs:
        raise FileNotFoundError(f"no 3DMatch pairs (gt.log + fragments) under {root}")

    def make(seed: int) -> RawPair:
        """Pair number seed modulo the dataset size."""
        p = threedmatch.load_pair(refs[seed % len(refs)])
        return RawPair(p.source, p.target, p.T_source_to_target, p.scene, seed)

    return make


FACTORIES: dict[str, PairFactory] = {"sim": sim_pair, "street": street_pair, "synthetic": synthetic_pair}


def frontend_clouds(raw: RawPair, prep: PrepareConfig) -> list[Cloud]:
    """(source, target) as the pipeline's FF stage sees them: K^/L^, the source filter, then prep's grid."""
    cfg = replace(RegistrationConfig(), feature_voxel_size=prep.voxel_size)
    K, L = sample_for(raw.source, cfg, "source"), sample_for(raw.target, cfg, "target")
    return [coarser(filter_source(K, cfg), cfg), coarser(L, cfg)]


def build_example(raw: RawPair, prep: PrepareConfig, loss: LossConfig) -> Example:
    """Front end (or isopycnic sampling), a bounded crop (CPU budget), network preprocessing and gt overlaps."""
    if prep.frontend:
        clouds = frontend_clouds(raw, prep)
    else:
        clouds = [isopycnic_sample(c, prep.voxel_size, name=n) for c, n in ((raw.source, "source"), (raw.target, "target"))]
    if prep.max_points:
        rng = np.random.default_rng(raw.seed)
        s = clouds[0].points
        c_src = s[rng.integers(len(s))] * 0.5 + np.median(s, axis=0) * 0.5
        clouds[0] = limit_points(clouds[0], prep.max_points, c_src)
        c_tgt = transform_points(raw.T_source_to_target, clouds[0].points.mean(0)[None])[0]
        clouds[1] = limit_points(clouds[1], prep.max_points, c_tgt + rng.uniform(-1.5, 1.5, 3) * [1, 1, 0])
    src, tgt = (prepare_cloud(c.points, c.normals, prep) for c in clouds)
    ov = superpoint_overlaps(src, tgt, raw.T_source_to_target, loss.overlap_radius_factor * prep.voxel_size)
    return Example(src, tgt, np.asarray(raw.T_source_to_target, dtype=np.float64), ov.astype(np.float32), raw.family, raw.seed)


def save_example(path: Path, ex: Example) -> None:
    """Write an Example as npz."""
    arrays = {f"src_{k}": v for k, v in ex.src.to_dict().items()} | {f"tgt_{k}": v for k, v in ex.tgt.to_dict().items()}
    np.savez(path, T=ex.T, overlaps=ex.overlaps, family=np.array(ex.family), seed=np.array(ex.seed), **arrays)


def load_example(path: Path) -> Example:
    """Read an Example written by save_example."""
    with np.load(path) as d:
        data = {k: d[k] for k in d.files}
    return Example(
        prepared_from_dict(data, "src_"), prepared_from_dict(data, "tgt_"), data["T"], data["overlaps"],
        str(data["family"]), int(data["seed"]),
    )


def ensure_fpfh(paths: list[Path], prep: PrepareConfig, progress: bool = True) -> None:
    """Give cached Examples the FPFH inputs of prep (computing only the radii a cached cloud lacks)."""
    if not prep.fpfh:
        return
    factors = prep.fpfh_radius_factors
    for path in tqdm(paths, desc="fpfh", disable=not progress, leave=False):
        ex = load_example(path)
        if all(c.fpfh.shape[1] == 33 * len(factors) for c in (ex.src, ex.tgt)):
            continue
        for c in (ex.src, ex.tgt):
            have = min(c.fpfh.shape[1] // 33, len(factors)) if c.fpfh.shape[1] % 33 == 0 else 0  # leading radii kept
            c.fpfh = np.hstack([c.fpfh[:, : 33 * have], point_fpfh(c.points, c.normals, prep, factors[have:])])
        tmp = path.with_suffix(".tmp.npz")
        save_example(tmp, ex)
        tmp.rename(path)


def build_cache(
    cache_dir: Path, seeds: list[int], factory: PairFactory, prep: PrepareConfig, loss: LossConfig,
    progress: bool = True,
) -> list[Path]:
    """Make sure every seed has a cached Example under cache_dir; returns their paths (failed seeds skipped)."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in tqdm(seeds, desc=f"cache {cache_dir.name}", disable=not progress, leave=False):
        check_seed(seed, TRAINING_SEEDS)
        path = cache_dir / f"pair_{seed:06d}.npz"
        bad = cache_dir / f"pair_{seed:06d}.skip"
        if bad.exists():
            continue
        if not path.exists():
            try:
                ex = build_example(factory(seed), prep, loss)
            except ValueError as exc:  # degenerate pair (e.g. empty view): remember and skip
                log.warning("seed %d skipped: %s", seed, exc)
                bad.write_text(str(exc))
                continue
            if (ex.overlaps > loss.positive_overlap).sum() < 3:
                bad.write_text("fewer than 3 overlapping superpoint pairs")
                continue
            tmp = path.with_suffix(".tmp.npz")
            save_example(tmp, ex)
            tmp.rename(path)
        paths.append(path)
    ensure_fpfh(paths, prep, progress)
    return paths
