"""Motion prior: the wheel-odometry delta since the last accepted pose when odometry is given, else constant velocity
(body-frame twist, SE(3) log, between the last two accepted poses, extrapolated)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import invert, make_transform


def _hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of a 3-vector."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian V(w): the translation part of the SE(3) exponential is V v."""
    theta = float(np.linalg.norm(w))
    W = _hat(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * W
    return np.eye(3) + (1 - np.cos(theta)) / theta**2 * W + (theta - np.sin(theta)) / theta**3 * W @ W


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist (v, w) with se3_exp(twist) == T."""
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return np.concatenate([np.linalg.solve(_left_jacobian(w), T[:3, 3]), w])


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 transform of a twist (v, w): constant body velocity over unit time."""
    v, w = xi[:3], xi[3:]
    return make_transform(Rotation.from_rotvec(w).as_matrix(), _left_jacobian(w) @ v)


class MotionModel:
    """Predicts T_map_base at a new stamp from the last accepted pose: moved by the odometry delta (T_odom_base at
    that pose -> at the new stamp) when both odometry poses are known, else by the last body-frame velocity."""

    def __init__(self, max_dt: float = 1.0) -> None:
        """max_dt: gaps longer than this predict no motion (a stale velocity is worse than none)."""
        self.max_dt = max_dt
        self.reset()

    def reset(self) -> None:
        """Forget pose and velocity."""
        self.pose: np.ndarray | None = None
        self.stamp: float | None = None
        self.odom: np.ndarray | None = None  # T_odom_base at the last accepted pose, when odometry gave one
        self.twist = np.zeros(6)  # (v_xyz, w_rotvec) per second, in the body frame
        self.jump_twist: np.ndarray | None = None  # the increment a keep_velocity update did not take as velocity

    def update(self, pose: np.ndarray, stamp: float, odom: np.ndarray | None = None, keep_velocity: bool = False) -> None:
        """Record an accepted pose (and the odometry pose at its stamp, if any); the velocity is the body-frame
        increment from the previous pose over dt, or the one before when keep_velocity (the pose corrects an error of
        the previous one: the increment between them is that error, not motion)."""
        increment = None
        if self.pose is not None and self.stamp is not None and 0.0 < stamp - self.stamp <= self.max_dt:
            increment = se3_log(invert(self.pose) @ pose) / (stamp - self.stamp)
        self.jump_twist = increment if keep_velocity else None
        if self.pose is not None and self.stamp is not None and not keep_velocity:
            self.twist = increment if increment is not None else np.zeros(6)
        self.pose = np.array(pose, dtype=np.float64)
        self.stamp = float(stamp)
        self.odom = None if odom is None else np.array(odom, dtype=np.float64)

    def predict(self, stamp: float, odom: np.ndarray | None = None) -> np.ndarray | None:
        """Pose at stamp: the odometry delta applied when odom (T_odom_base at stamp) and the odometry pose of the
        last accepted pose are both known, else constant body-frame velocity; None before the first pose."""
        if self.pose is None or self.stamp is None:
            return None
        if odom is not None and self.odom is not None:
            return self.pose @ invert(self.odom) @ np.asarray(odom, dtype=np.float64)
        dt = stamp - self.stamp
        if not 0.0 < dt <= self.max_dt:
            return self.pose.copy()
        return self.pose @ se3_exp(self.twist * dt)

    def predict_jump(self, stamp: float) -> np.ndarray | None:
        """Pose at stamp at the velocity of the last update's increment when that update kept the old velocity (the
        increment may be motion after all: a turn the fallback caught up with); else None."""
        if self.jump_twist is None or self.pose is None or self.stamp is None:
            return None
        if not 0.0 < stamp - self.stamp <= self.max_dt:
            return None
        return self.pose @ se3_exp(self.jump_twist * (stamp - self.stamp))
