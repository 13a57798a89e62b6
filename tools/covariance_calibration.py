"""How honest the published covariance is: every frame of a drive in lockstep, for each covariance_profile_max_shift
given (0 = the point-to-plane Hessian alone), the share of accepted frames whose xy error lies inside the covariance's
95 % ellipse (Mahalanobis^2 <= 5.99; a calibrated covariance gives ~95 %), the median / p90 of its largest translation
std, and how many frames more than 0.1 m off carry a std of 0.1 m or more (a check, not a benchmark).

    python tools/covariance_calibration.py out/drives_b/vga_ware3/demo out/drives_b/vga_ware/demo bags/demo/demo --shifts 0 0.5
"""
from __future__ import annotations

import argparse

import numpy as np

from fflogo_core.localization.bench import read_drive, run_localizer
from fflogo_core.localization.config import LocalizerConfig


def main() -> None:
    """Print one line per drive and shift."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="+", help="drive bag folders (map.pcd and <bag>.json beside each)")
    ap.add_argument("--shifts", type=float, nargs="+", default=[0.0, 0.5], help="covariance_profile_max_shift values")
    args = ap.parse_args()
    for bag in args.bags:
        drive = read_drive(bag)
        for shift in args.shifts:
            cfg = LocalizerConfig(T_base_sensor=drive.T_base_sensor, covariance_profile_max_shift=shift)
            rows = []
            for (stamp, _), est in zip(drive.frames, run_localizer(drive, cfg)):
                truth = drive.truth.get(round(stamp, 6))
                if not est.accepted or truth is None:
                    continue
                err = est.pose[:3, 3] - truth[:3, 3]
                cov = est.covariance[:3, :3]
                inside = float(err[:2] @ np.linalg.solve(cov[:2, :2], err[:2])) <= 5.99
                rows.append((float(np.linalg.norm(err)), float(np.sqrt(np.linalg.eigvalsh(cov).max())), inside))
            a = np.array(rows, dtype=np.float64)
            far = a[:, 0] > 0.1
            print(f"{bag} max shift {shift}: {len(a)} accepted; inside the 95 % ellipse {a[:, 2].mean():.1%}; std median "
                  f"{np.median(a[:, 1]):.3f} / p90 {np.percentile(a[:, 1], 90):.3f} m; > 0.1 m off {int(far.sum())}, "
                  f"of them std >= 0.1 m {int((far & (a[:, 1] >= 0.1)).sum())}")


if __name__ == "__main__":
    main()
