"""How honest the published covariance is: every frame of a drive in lockstep, the share of accepted frames whose
xy error lies inside the covariance's 95 % ellipse (Mahalanobis^2 <= 5.99) and whose yaw error lies inside its 95 %
interval (<= 1.96 std); a calibrated covariance gives ~95 %. The localizer runs once per drive and
covariance_profile_max_shift (--shifts; 0 = the point-to-plane Hessian alone) with the floors off, and each floor of
--floors (m) / --rotation-floors (deg) is then added as the node adds covariance_floor_* (covariance.with_floor), so
the rows of one drive share their poses. Also the median largest translation std and how many frames more than 0.1 m
off carry a std of 0.1 m or more (a check, not a benchmark). The pooled line sums the drives.

    python tools/covariance_calibration.py bags/demo/demo out/drives_b/vga_halls/demo --floors 0 0.01 0.02 \\
        --rotation-floors 0 0.25 0.5 [--shifts 0 0.5]
"""
from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
from scipy.spatial.transform import Rotation

from fflogo_core.localization.bench import read_drive, run_localizer
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.covariance import with_floor


def errors(bag: str, shift: float) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """(xyz error, yaw error rad, raw covariance) of each accepted frame of the drive with a ground truth."""
    drive = read_drive(bag)
    cfg = LocalizerConfig(T_base_sensor=drive.T_base_sensor, covariance_profile_max_shift=shift,
                          covariance_floor_translation=0.0, covariance_floor_rotation_deg=0.0)
    out = []
    for (stamp, _), est in zip(drive.frames, run_localizer(drive, cfg)):
        truth = drive.truth.get(round(stamp, 6))
        if est.accepted and truth is not None:
            yaw = Rotation.from_matrix(est.pose[:3, :3] @ truth[:3, :3].T).as_rotvec()[2]  # about the map's z
            out.append((est.pose[:3, 3] - truth[:3, 3], float(yaw), est.covariance))
    return out


def coverage(rows: list[tuple[np.ndarray, float, np.ndarray]], floor_m: float, floor_deg: float) -> np.ndarray:
    """Per frame: inside the xy 95 % ellipse, inside the yaw 95 % interval, largest translation std, error norm."""
    out = []
    for err, yaw, raw in rows:
        cov = with_floor(raw, floor_m, np.radians(floor_deg))
        xy = float(err[:2] @ np.linalg.solve(cov[:2, :2], err[:2])) <= 5.99
        out.append((xy, yaw**2 <= 3.84 * cov[5, 5], np.sqrt(np.linalg.eigvalsh(cov[:3, :3]).max()), np.linalg.norm(err)))
    return np.array(out, dtype=np.float64).reshape(-1, 4)


def line(label: str, a: np.ndarray) -> str:
    """One printed row of coverage() figures."""
    if not len(a):
        return f"{label}: no accepted frame with a ground truth"
    far = a[:, 3] > 0.1
    return (f"{label}: {len(a)} accepted; xy inside 95 % {a[:, 0].mean():.1%}, yaw inside 95 % {a[:, 1].mean():.1%}; "
            f"std median {np.median(a[:, 2]):.4f} m; > 0.1 m off {int(far.sum())}, of them std >= 0.1 m "
            f"{int((far & (a[:, 2] >= 0.1)).sum())}")


def main() -> None:
    """Print one line per drive, shift and floor pair, then the pooled lines."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="+", help="drive bag folders (map.pcd and <bag>.json beside each)")
    ap.add_argument("--shifts", type=float, nargs="+", default=[0.0], help="covariance_profile_max_shift values")
    ap.add_argument("--floors", type=float, nargs="+", default=[0.0, 0.02], help="translation floors (m)")
    ap.add_argument("--rotation-floors", type=float, nargs="+", default=[0.0, 0.5], help="rotation floors (deg)")
    args = ap.parse_args()
    pooled: dict[tuple[float, float, float], list[np.ndarray]] = defaultdict(list)
    for bag in args.bags:
        for shift in args.shifts:
            rows = errors(bag, shift)
            for floor_m in args.floors:
                for floor_deg in args.rotation_floors:
                    a = coverage(rows, floor_m, floor_deg)
                    pooled[shift, floor_m, floor_deg].append(a)
                    print(line(f"{bag} shift {shift} floor {floor_m} m / {floor_deg} deg", a), flush=True)
    for (shift, floor_m, floor_deg), parts in pooled.items():
        print(line(f"pooled shift {shift} floor {floor_m} m / {floor_deg} deg", np.concatenate(parts)))


if __name__ == "__main__":
    main()
