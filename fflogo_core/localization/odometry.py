"""Wheel-odometry poses (T_odom_base) by stamp: a bounded buffer, interpolated at a frame's stamp."""
from __future__ import annotations

import bisect
import threading

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..geometry import invert, make_transform
from .motion import se3_exp, se3_log


class OdometryBuffer:
    """Thread-safe, time-ordered T_odom_base samples (the newest `capacity`); at() interpolates between the two
    samples around a stamp, or extrapolates the last two when the stamp is at most `tolerance` s past the newest."""

    def __init__(self, capacity: int = 2000, tolerance: float = 0.1) -> None:
        """Empty buffer."""
        self.capacity = max(int(capacity), 2)
        self.tolerance = float(tolerance)
        self._stamps: list[float] = []
        self._poses: list[np.ndarray] = []
        self._lock = threading.Lock()
        self.out_of_order = 0  # samples older than the newest one, dropped

    def add(self, stamp: float, T_odom_base: np.ndarray) -> bool:
        """Append a sample; False (counted) when it is not newer than the newest sample or not finite."""
        T = np.asarray(T_odom_base, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all() or not np.isfinite(stamp):
            return False
        with self._lock:
            if self._stamps and stamp <= self._stamps[-1]:
                if stamp < self._stamps[0] - 1.0:  # the clock went back (bag restarted): start over
                    self._stamps.clear()
                    self._poses.clear()
                else:
                    self.out_of_order += 1
                    return False
            self._stamps.append(float(stamp))
            self._poses.append(T)
            if len(self._stamps) > self.capacity:
                del self._stamps[0], self._poses[0]
        return True

    def clear(self) -> None:
        """Forget every sample."""
        with self._lock:
            self._stamps.clear()
            self._poses.clear()

    @property
    def newest_stamp(self) -> float | None:
        """Stamp of the newest sample, or None."""
        with self._lock:
            return self._stamps[-1] if self._stamps else None

    def at(self, stamp: float) -> np.ndarray | None:
        """T_odom_base at stamp, or None when stamp lies before the first sample or more than tolerance past the last
        (up to tolerance past it: extrapolated at the last two samples' velocity)."""
        with self._lock:
            if not self._stamps or stamp < self._stamps[0]:
                return None
            i = bisect.bisect_left(self._stamps, stamp)
            if i == len(self._stamps):
                if stamp - self._stamps[-1] > self.tolerance:
                    return None
                if len(self._stamps) < 2:
                    return self._poses[-1].copy()
                (t0, T0), (t1, T1) = (self._stamps[-2], self._poses[-2]), (self._stamps[-1], self._poses[-1])
                # past the newest sample (odometry still in flight): its last velocity, extrapolated
                return T1 @ se3_exp(se3_log(invert(T0) @ T1) * ((stamp - t1) / (t1 - t0)))
            if self._stamps[i] == stamp or i == 0:
                return self._poses[i].copy()
            (t0, T0), (t1, T1) = (self._stamps[i - 1], self._poses[i - 1]), (self._stamps[i], self._poses[i])
        a = (stamp - t0) / (t1 - t0)
        rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))(a).as_matrix()
        return make_transform(rot, (1.0 - a) * T0[:3, 3] + a * T1[:3, 3])
