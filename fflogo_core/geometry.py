"""Rigid-transform helpers shared by every stage: conversions, Kabsch fits, error metrics."""
from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

ArrayLike = np.ndarray | o3d.geometry.PointCloud


def as_points(cloud: ArrayLike) -> np.ndarray:
    """Return an (N,3) float64 array from an array or an open3d PointCloud; raise ValueError on bad shapes."""
    if isinstance(cloud, o3d.geometry.PointCloud):
        pts = np.asarray(cloud.points, dtype=np.float64)
    else:
        pts = np.asarray(cloud, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"expected an (N,3) point array, got shape {pts.shape}")
    return pts


def finite_points(points: np.ndarray) -> np.ndarray:
    """Drop rows with NaN/Inf and exact (0,0,0) rows (the invalid markers stereo drivers use)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    keep = np.isfinite(pts).all(axis=1) & np.any(pts != 0.0, axis=1)
    return pts[keep]


def to_o3d(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """Wrap points (and optional normals) in an open3d PointCloud."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=np.float64))
    return pcd


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Compose a 4x4 homogeneous transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return T


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N,3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def invert(T: np.ndarray) -> np.ndarray:
    """Invert a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def xyz_rpy_to_matrix(xyz: tuple[float, float, float] | np.ndarray, rpy: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """4x4 transform from translation and roll/pitch/yaw (extrinsic x-y-z, as in ROS/URDF)."""
    return make_transform(Rotation.from_euler("xyz", rpy).as_matrix(), xyz)


def pose_to_matrix(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """4x4 transform from a position and an (x,y,z,w) quaternion."""
    return make_transform(Rotation.from_quat(quat_xyzw).as_matrix(), position)


def matrix_to_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and (x,y,z,w) quaternion of a 4x4 transform."""
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares rigid transform mapping src onto dst (Umeyama without scale)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.shape[0] < 3:
        raise ValueError(f"kabsch needs >= 3 matched points, got {src.shape} and {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / max(w.sum(), 1e-12)
    mu_s = (w[:, None] * src).sum(0)
    mu_d = (w[:, None] * dst).sum(0)
    H = ((src - mu_s) * w[:, None]).T @ (dst - mu_d)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return make_transform(R, mu_d - R @ mu_s)


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """RE = acos((tr(R_est^T R_gt) - 1) / 2) in degrees."""
    c = (np.trace(R_est.T @ R_gt) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def registration_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(RE degrees, TE metres) between an estimated and a ground-truth transform."""
    re = rotation_error_deg(T_est[:3, :3], T_gt[:3, :3])
    te = float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))
    return re, te


def random_rotation(rng: np.random.Generator, max_angle_deg: float = 180.0) -> np.ndarray:
    """Rotation about a uniformly random axis by an angle uniform in [0, max_angle_deg]."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_angle_deg))
    return Rotation.from_rotvec(axis * angle).as_matrix()


def random_rigid(rng: np.random.Generator, max_angle_deg: float = 180.0, max_translation: float = 1.0) -> np.ndarray:
    """Random rigid transform: rotation up to max_angle_deg, translation with norm up to max_translation."""
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    return make_transform(random_rotation(rng, max_angle_deg), direction * rng.uniform(0.0, max_translation))


class KnnIndex:
    """An Open3D nearest-neighbour index over fixed data points, built once and queried many times."""

    def __init__(self, data: np.ndarray) -> None:
        self.size = len(data)
        self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(data, dtype=np.float64)))
        self._nns.knn_index()

    def query(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Indices (int64) and distances of the k nearest data points of every query."""
        k = max(1, min(k, self.size))
        idx, d2 = self._nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(queries, dtype=np.float64)), k)
        return idx.numpy().astype(np.int64), np.sqrt(np.maximum(d2.numpy(), 0.0))


def knn_search(data: np.ndarray, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (int64) and distances of the k nearest data points of every query (a one-off KnnIndex)."""
    return KnnIndex(data).query(queries, k)
