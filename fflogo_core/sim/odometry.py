"""Simulated wheel odometry of a drive: the true body increments with a per-drive scale error on distance and on
heading (drift), per-step noise, and occasional wheel slip; a kidnapping (the robot carried) is invisible to it."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import invert, make_transform


@dataclass
class OdometryConfig:
    """Wheel odometry errors: drift 2-5 % in distance and heading by default, slip about once per 10 s."""

    rate: float = 50.0  # samples per second (between frames the true path is interpolated)
    scale_error: tuple[float, float] = (0.02, 0.05)  # |distance scale error| drawn per drive in this range, random sign
    yaw_scale_error: tuple[float, float] = (0.02, 0.05)  # |heading scale error| per drive, random sign
    noise_translation: float = 0.01  # noise std per metre driven
    noise_yaw_deg: float = 0.5  # noise std (deg) per radian turned, plus noise_yaw_floor_deg per sample
    noise_yaw_floor_deg: float = 0.01
    slip_rate: float = 0.1  # slip events per second
    slip_duration: tuple[float, float] = (0.3, 1.0)  # s
    slip_gain: tuple[float, float] = (1.5, 3.0)  # odometry over-reports the distance by this factor while slipping
    slip_yaw_rate_deg: float = 10.0  # spurious heading rate (deg/s, random sign) while slipping


def _interpolate(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    """Pose a of the way from T0 to T1 (slerp, linear translation)."""
    rel = Rotation.from_matrix(T0[:3, :3].T @ T1[:3, :3]).as_rotvec()
    rot = T0[:3, :3] @ Rotation.from_rotvec(a * rel).as_matrix()
    return make_transform(rot, (1.0 - a) * T0[:3, 3] + a * T1[:3, 3])


def simulate_odometry(frames: list[tuple[float, np.ndarray]], rng: np.random.Generator, cfg: OdometryConfig | None = None,
                      jumps: tuple[int, ...] = ()) -> tuple[list[tuple[float, np.ndarray]], dict]:
    """Odometry samples (stamp, T_odom_base) over the drive's frames (stamp, T_map_base), odom = the first pose's
    frame; frames listed in jumps (kidnappings) add no odometry motion. Returns the samples and the drawn errors."""
    cfg = cfg or OdometryConfig()
    scale = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.scale_error)
    yaw_scale = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.yaw_scale_error)
    # true path at the odometry rate: (stamp, T_map_base, carried) with carried = the step is a kidnapping
    truth: list[tuple[float, np.ndarray, bool]] = [(frames[0][0], frames[0][1], False)]
    for i in range(1, len(frames)):
        (t0, T0), (t1, T1) = frames[i - 1], frames[i]
        steps = max(int(round((t1 - t0) * cfg.rate)), 1)
        for k in range(1, steps + 1):
            carried = i in jumps
            truth.append((t0 + (t1 - t0) * k / steps, T1 if carried else _interpolate(T0, T1, k / steps), carried))
    odom, T = [(truth[0][0], np.eye(4))], np.eye(4)
    slip_until, slip_gain, slip_yaw, slips = -1.0, 1.0, 0.0, 0
    for (ta, Ta, _), (tb, Tb, carried) in zip(truth[:-1], truth[1:]):
        dt = tb - ta
        inc = np.eye(4) if carried else invert(Ta) @ Tb
        if ta >= slip_until and rng.random() < cfg.slip_rate * dt:
            slip_until = ta + rng.uniform(*cfg.slip_duration)
            slip_gain, slip_yaw = rng.uniform(*cfg.slip_gain), rng.choice([-1.0, 1.0]) * np.radians(cfg.slip_yaw_rate_deg)
            slips += 1
        slipping = ta < slip_until
        dist = float(np.linalg.norm(inc[:3, 3]))
        rv = Rotation.from_matrix(inc[:3, :3]).as_rotvec()
        trans = inc[:3, 3] * scale * (slip_gain if slipping else 1.0) + rng.normal(0.0, cfg.noise_translation * dist, 3)
        yaw_noise = np.radians(cfg.noise_yaw_deg * abs(rv[2]) + cfg.noise_yaw_floor_deg) * rng.normal()
        rv = np.array([rv[0], rv[1], rv[2] * yaw_scale + yaw_noise + (slip_yaw * dt if slipping else 0.0)])
        T = T @ make_transform(Rotation.from_rotvec(rv).as_matrix(), trans)
        odom.append((tb, T.copy()))
    return odom, {"scale": float(scale), "yaw_scale": float(yaw_scale), "slips": slips, "rate_hz": cfg.rate}
