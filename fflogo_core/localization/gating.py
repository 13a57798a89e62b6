"""Gating: accept a registration only when fitness, inlier RMSE and the jump from the prediction are plausible."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import invert, rotation_error_deg


@dataclass
class GateThresholds:
    """Limits a result must respect; max_jump_* None disables the jump check (no prediction)."""

    min_fitness: float
    max_inlier_rmse: float
    max_jump_translation: float | None = None
    max_jump_rotation_deg: float | None = None
    max_translation_std: float | None = None
    max_tilt_deg: float | None = None


@dataclass
class GateResult:
    """Verdict and the first reason for a rejection ('' when accepted)."""

    accepted: bool
    reason: str = ""


def pose_jump(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation deg) of the relative transform between two poses."""
    delta = invert(T_a) @ T_b
    return float(np.linalg.norm(delta[:3, 3])), rotation_error_deg(delta[:3, :3], np.eye(3))


def tilt_deg(T: np.ndarray) -> float:
    """Angle between the pose's body z-axis and the map's +z (0 for a level wheeled robot)."""
    return float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))


def gate(
    thresholds: GateThresholds,
    fitness: float,
    inlier_rmse: float,
    pose: np.ndarray,
    prediction: np.ndarray | None = None,
    covariance: np.ndarray | None = None,
) -> GateResult:
    """Check one result against the thresholds (fitness: what the floor judges, Alignment.floor); the reason names the
    failed test and its value."""
    if not np.isfinite(pose).all():
        return GateResult(False, "non-finite pose")
    if fitness < thresholds.min_fitness:
        return GateResult(False, f"fitness {fitness:.3f} < {thresholds.min_fitness:.3f}")
    if inlier_rmse > thresholds.max_inlier_rmse:
        return GateResult(False, f"inlier rmse {inlier_rmse:.4f} > {thresholds.max_inlier_rmse:.4f}")
    if prediction is not None and thresholds.max_jump_translation is not None:
        dt, dr = pose_jump(prediction, pose)
        if dt > thresholds.max_jump_translation:
            return GateResult(False, f"jump {dt:.3f} m > {thresholds.max_jump_translation:.3f} m")
        if thresholds.max_jump_rotation_deg is not None and dr > thresholds.max_jump_rotation_deg:
            return GateResult(False, f"jump {dr:.2f} deg > {thresholds.max_jump_rotation_deg:.2f} deg")
    if thresholds.max_tilt_deg is not None and tilt_deg(pose) > thresholds.max_tilt_deg:
        return GateResult(False, f"tilt {tilt_deg(pose):.1f} deg > {thresholds.max_tilt_deg:.1f} deg")
    if covariance is not None and thresholds.max_translation_std is not None:
        std = float(np.sqrt(max(np.linalg.eigvalsh(covariance[:3, :3]).max(), 0.0)))
        if std > thresholds.max_translation_std:
            return GateResult(False, f"degenerate: translation std {std:.3f} m > {thresholds.max_translation_std:.3f} m")
    return GateResult(True)
