"""Peer registration methods, each run from its own library with its documented settings.

Every peer has the signature `(source_pts, target_pts, seed, voxel) -> 4x4` mapping source onto target.
Settings (all lengths are factors of `voxel`, as in the Open3D global-registration tutorial, which uses voxel 0.05):
- Open3D tutorial preprocessing: voxel down-sample; normals radius 2 x voxel, max_nn 30; FPFH radius 5 x voxel,
  max_nn 100.
- FPFH + RANSAC: `registration_ransac_based_on_feature_matching`, mutual filter on, distance 1.5 x voxel,
  point-to-point without scaling, ransac_n 3, edge-length checker 0.9 + distance checker, 100000 iterations,
  confidence 0.999 (the tutorial's `execute_global_registration`).
- + ICP refinement (`icp_polish`, the "+ICP" rows of every global peer): the tutorial's `refine_registration`:
  point-to-plane ICP on the input clouds (normals radius 2 x voxel, max_nn 30), distance 0.4 x voxel, from the peer's
  estimate; Open3D's default convergence criteria.
- FGR: `registration_fgr_based_on_feature_matching`, maximum_correspondence_distance 0.5 x voxel.
- ICP from identity: point-to-point on the voxelised clouds; the ICP tutorial's 0.02 m threshold belongs to its
  3DMatch demo fragments, so we use 2 x voxel and the tutorial's longer run (max_iteration 2000).
- probreg (FilterReg, GMMReg, GMMTree, CPD): library defaults on the voxelised clouds (probreg's examples
  down-sample first); CPD rigid with `update_scale=False` since the benchmark is rigid.
- small_gicp: `small_gicp.align(target, source, registration_type="GICP", downsampling_resolution=voxel)`,
  other arguments at their defaults (max_correspondence_distance 1.0, 20 iterations, 1 thread).
- KISS-Matcher (kiss-matcher 1.0.2): its example's call `KISSMatcher(KISSMatcherConfig(voxel)).estimate(src, tgt)` on
  the input clouds, every other setting at its default (own voxel sampling on, Quatro off, thr_linearity 1.0,
  num_max_corr 5000, normal 3 x voxel, FasterPFH 5 x voxel, ROBIN noise bound 1 x voxel, GNC noise bound 0.75 x voxel,
  noise-bound clamping on). It takes no seed: it samples correspondences with `std::random_device` once more than
  num_max_corr survive and runs TBB/OpenMP-parallel stages, so repeated calls can differ; it is a randomised method.
  Guard (not a setting): a cloud with under 10 voxelised points that have 2 neighbours within its normal radius is
  refused with ValueError, since KISS-Matcher 1.0.2 segfaults when FasterPFH finds no features.

"+ICP" rows reuse the base peer's result when this process has just computed it (same peer, seed, voxel and clouds):
`run_base` stores every base run in a small bounded memo, `polish_peer` reads it and reports the base run's seconds.
"""
from __future__ import annotations

import hashlib
import logging
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from ..geometry import as_points, finite_points, make_transform, to_o3d

log = logging.getLogger(__name__)
reg = o3d.pipelines.registration

PeerFn = Callable[[np.ndarray, np.ndarray, int, float], np.ndarray]


@dataclass
class PeerConfig:
    """Peer settings as factors of the voxel size (defaults: the libraries' documented settings)."""

    normal_radius_factor: float = 2.0
    normal_max_nn: int = 30
    fpfh_radius_factor: float = 5.0
    fpfh_max_nn: int = 100
    ransac_distance_factor: float = 1.5
    ransac_n: int = 3
    ransac_edge_length: float = 0.9
    ransac_max_iteration: int = 100_000
    ransac_confidence: float = 0.999
    ransac_mutual_filter: bool = True
    refine_distance_factor: float = 0.4
    fgr_distance_factor: float = 0.5
    icp_distance_factor: float = 2.0
    icp_max_iteration: int = 2000
    gicp_num_threads: int = 1
    gmm_voxel_factor: float = 2.0  # GMMReg is O(N M): its clouds are voxelised at this x voxel (0.1 m at 0.05)


DEFAULT = PeerConfig()


def _clean(points: np.ndarray) -> np.ndarray:
    """Finite (N,3) float64 points."""
    return finite_points(as_points(points))


def _down(points: np.ndarray, voxel: float, cfg: PeerConfig,
          viewpoint: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """Voxel down-sample and estimate normals as in the Open3D tutorial's `preprocess_point_cloud` (which leaves
    their sign to the eigen solver); with a viewpoint, normals are then oriented towards it."""
    pcd = to_o3d(_clean(points)).voxel_down_sample(voxel)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * cfg.normal_radius_factor,
                                                              max_nn=cfg.normal_max_nn))
    if viewpoint is not None:
        pcd.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=np.float64).reshape(3, 1))
    return pcd


def _fpfh(pcd: o3d.geometry.PointCloud, voxel: float, cfg: PeerConfig) -> reg.Feature:
    """Open3D FPFH with the tutorial's radius and neighbour cap."""
    return reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * cfg.fpfh_radius_factor,
                                                                              max_nn=cfg.fpfh_max_nn))


def _prepare(source: np.ndarray, target: np.ndarray, voxel: float, cfg: PeerConfig,
             viewpoints: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[Any, Any, Any, Any]:
    """Voxelised clouds with normals (towards the (source, target) viewpoints when given) and their FPFH."""
    vs, vt = viewpoints if viewpoints is not None else (None, None)
    src, tgt = _down(source, voxel, cfg, vs), _down(target, voxel, cfg, vt)
    return src, tgt, _fpfh(src, voxel, cfg), _fpfh(tgt, voxel, cfg)


def icp(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """Open3D point-to-point ICP from the identity."""
    src, tgt = _down(source, voxel, cfg), _down(target, voxel, cfg)
    res = reg.registration_icp(src, tgt, voxel * cfg.icp_distance_factor, np.eye(4),
                               reg.TransformationEstimationPointToPoint(),
                               reg.ICPConvergenceCriteria(max_iteration=cfg.icp_max_iteration))
    return np.asarray(res.transformation, dtype=np.float64)


def _ransac(src: Any, tgt: Any, f_src: Any, f_tgt: Any, seed: int, voxel: float, cfg: PeerConfig) -> np.ndarray:
    """The tutorial's `execute_global_registration`, seeded."""
    o3d.utility.random.seed(int(seed))
    dist = voxel * cfg.ransac_distance_factor
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, f_src, f_tgt, cfg.ransac_mutual_filter, dist,
        reg.TransformationEstimationPointToPoint(False), cfg.ransac_n,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(cfg.ransac_edge_length),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(cfg.ransac_max_iteration, cfg.ransac_confidence))
    return np.asarray(res.transformation, dtype=np.float64)


def fpfh_ransac(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT,
                viewpoints: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """FPFH + RANSAC (Open3D global-registration tutorial); viewpoints orient the normals, as ours are."""
    return _ransac(*_prepare(source, target, voxel, cfg, viewpoints), seed, voxel, cfg)


def icp_polish(source: np.ndarray, target: np.ndarray, T0: np.ndarray, voxel: float,
               cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """The tutorial's `refine_registration`: point-to-plane ICP from T0 on the input clouds with normals."""
    src, tgt = to_o3d(_clean(source)), to_o3d(_clean(target))
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * cfg.normal_radius_factor, max_nn=cfg.normal_max_nn)
    src.estimate_normals(search)
    tgt.estimate_normals(search)
    res = reg.registration_icp(src, tgt, voxel * cfg.refine_distance_factor, np.asarray(T0, dtype=np.float64),
                               reg.TransformationEstimationPointToPlane())
    return np.asarray(res.transformation, dtype=np.float64)


def fpfh_ransac_icp(source: np.ndarray, target: np.ndarray, seed: int, voxel: float,
                    cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """FPFH + RANSAC, then the tutorial's point-to-plane ICP refinement on the input clouds."""
    return icp_polish(source, target, fpfh_ransac(source, target, seed, voxel, cfg), voxel, cfg)


def fgr(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """Open3D Fast Global Registration on FPFH matches (tutorial settings)."""
    src, tgt, f_src, f_tgt = _prepare(source, target, voxel, cfg)
    o3d.utility.random.seed(int(seed))
    opt = reg.FastGlobalRegistrationOption(maximum_correspondence_distance=voxel * cfg.fgr_distance_factor)
    res = reg.registration_fgr_based_on_feature_matching(src, tgt, f_src, f_tgt, opt)
    return np.asarray(res.transformation, dtype=np.float64)


def _probreg_matrix(result: Any) -> np.ndarray:
    """4x4 from a probreg result (MstepResult or RigidTransformation); rotation projected onto SO(3).

    probreg composes its incremental updates without re-orthonormalising (drift ~1e-6), so the nearest rotation
    (SVD) is taken; a scale other than 1 is dropped for the rigid benchmark.
    """
    tf = getattr(result, "transformation", result)
    if float(getattr(tf, "scale", 1.0)) != 1.0:
        log.debug("probreg returned scale %.4f; dropped for the rigid benchmark", float(tf.scale))
    U, _, Vt = np.linalg.svd(np.asarray(tf.rot, dtype=np.float64))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return make_transform(R, np.asarray(tf.t, dtype=np.float64))


def _voxel_points(points: np.ndarray, voxel: float) -> np.ndarray:
    """Voxel down-sampled points as an array."""
    return np.asarray(to_o3d(_clean(points)).voxel_down_sample(voxel).points, dtype=np.float64)


def filterreg(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """probreg FilterReg (rigid, point-to-point, sigma2 estimated), library defaults."""
    from probreg import filterreg as _filterreg

    res = _filterreg.registration_filterreg(_voxel_points(source, voxel), _voxel_points(target, voxel))
    return _probreg_matrix(res)


def gmmreg(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """probreg GMMReg (Jian and Vemuri, L2 distance between GMMs), rigid, library defaults, on a gmm_voxel_factor grid."""
    from probreg import l2dist_regs

    v = voxel * cfg.gmm_voxel_factor
    return _probreg_matrix(l2dist_regs.registration_gmmreg(_voxel_points(source, v), _voxel_points(target, v)))


def gmmtree(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """probreg GMMTree (hierarchical GMM), library defaults."""
    from probreg import gmmtree as _gmmtree

    return _probreg_matrix(_gmmtree.registration_gmmtree(_voxel_points(source, voxel), _voxel_points(target, voxel)))


def cpd(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """probreg rigid CPD without scale, otherwise library defaults."""
    from probreg import cpd as _cpd

    res = _cpd.registration_cpd(_voxel_points(source, voxel), _voxel_points(target, voxel), update_scale=False)
    return _probreg_matrix(res)


def gicp(source: np.ndarray, target: np.ndarray, seed: int, voxel: float, cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """small_gicp GICP from the identity (`small_gicp.align`, down-sampled at voxel)."""
    import small_gicp

    res = small_gicp.align(_clean(target), _clean(source), registration_type="GICP", downsampling_resolution=voxel,
                           num_threads=cfg.gicp_num_threads)
    return np.asarray(res.T_target_source, dtype=np.float64)


KISS_MIN_FEATURE_POINTS = 10  # fewer: refuse the cloud, as KISS-Matcher segfaults when FasterPFH finds no features


def _has_normals(points: np.ndarray, voxel: float, radius: float, need: int) -> bool:
    """Whether `need` voxelised points have 2 neighbours within `radius` (FasterPFH needs 3 points for a normal)."""
    pts = _voxel_points(points, voxel)
    if len(pts) < need:
        return False
    tree = cKDTree(pts)
    for query in (pts[::max(1, len(pts) // (20 * need))], pts):  # a strided sample settles a usual cloud
        dist, _ = tree.query(query, k=3, distance_upper_bound=radius)
        if np.isfinite(dist[:, 2]).sum() >= need:
            return True
    return False


def kiss_matcher(source: np.ndarray, target: np.ndarray, seed: int, voxel: float,
                 cfg: PeerConfig = DEFAULT) -> np.ndarray:
    """KISS-Matcher global registration with its example's settings (`KISSMatcherConfig(voxel)`); not seedable."""
    import kiss_matcher as _km

    config = _km.KISSMatcherConfig(float(voxel))
    src, tgt = _clean(source), _clean(target)
    for side, pts in (("source", src), ("target", tgt)):
        if not _has_normals(pts, voxel, config.normal_radius, KISS_MIN_FEATURE_POINTS):
            raise ValueError(f"{side} cloud too sparse for KISS-Matcher: under {KISS_MIN_FEATURE_POINTS} points with "
                             "a normal (the library would crash)")
    matcher = _km.KISSMatcher(config)
    sol = matcher.estimate(src, tgt)
    if not sol.valid:
        log.debug("KISS-Matcher: no valid solution (%d final inliers)", matcher.get_num_final_inliers())
    return make_transform(np.asarray(sol.rotation, dtype=np.float64), np.asarray(sol.translation, dtype=np.float64))


MEMO_SIZE = 64  # base results kept per process: a bench row set needs one per (peer, seed) of the current pair
_MEMO: OrderedDict[tuple, tuple[np.ndarray, float]] = OrderedDict()


def fingerprint(points: np.ndarray) -> tuple:
    """Cheap identity of an array: shape, dtype and a BLAKE2b digest of its bytes."""
    arr = np.ascontiguousarray(points)
    return arr.shape, arr.dtype.str, hashlib.blake2b(memoryview(arr).cast("B"), digest_size=16).hexdigest()


def _memo_key(name: str, source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> tuple:
    """Memo key of one base run."""
    return name, int(seed), float(voxel), fingerprint(source), fingerprint(target)


def run_base(name: str, fn: PeerFn, source: np.ndarray, target: np.ndarray, seed: int,
             voxel: float) -> tuple[np.ndarray, float]:
    """Run peer `fn` and remember (T, seconds) in this process's bounded memo; returns them."""
    t0 = time.perf_counter()
    T = np.asarray(fn(source, target, seed, voxel), dtype=np.float64)
    seconds = time.perf_counter() - t0
    key = _memo_key(name, source, target, seed, voxel)
    _MEMO[key] = (T.copy(), seconds)
    _MEMO.move_to_end(key)
    while len(_MEMO) > MEMO_SIZE:
        _MEMO.popitem(last=False)
    return T, seconds


def polish_peer(name: str, fn: PeerFn, source: np.ndarray, target: np.ndarray, seed: int, voxel: float,
                cfg: PeerConfig = DEFAULT) -> tuple[np.ndarray, dict[str, float], bool]:
    """Peer `name` (memoised result if any, else run now) + `icp_polish` -> (T, {base_s, polish_s}, reused)."""
    hit = _MEMO.get(_memo_key(name, source, target, seed, voxel))
    T0, base_s = (hit[0].copy(), hit[1]) if hit is not None else run_base(name, fn, source, target, seed, voxel)
    t0 = time.perf_counter()
    T = icp_polish(source, target, T0, voxel, cfg)
    return T, {"base_s": base_s, "polish_s": time.perf_counter() - t0}, hit is not None


def clear_memo() -> None:
    """Forget every memoised base result."""
    _MEMO.clear()
