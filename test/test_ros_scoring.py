"""Replay scoring: summary metrics, CSV, TUM lines and the plot on hand-made rows."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fflogo_core.geometry import make_transform
from fflogo_ros import scoring


def _rows() -> list[scoring.FrameRow]:
    """Ten frames: the first not localized, one published 0.5 m off, the others 1 cm off."""
    rows = []
    for i in range(10):
        gt = make_transform(np.eye(3), [i * 0.1, 0.0, 0.0])
        r = scoring.FrameRow(index=i, stamp_ns=1_700_000_000_000_000_000 + i * 100_000_001, gt=gt,
                             status="tracking", mode="tracking" if i else "global", alignment_ms=20.0 + i)
        if i:
            r.est = make_transform(np.eye(3), gt[:3, 3] + [0.01 if i != 5 else 0.5, 0.0, 0.0])
            r.published = True
        else:
            r.status, r.alignment_ms = "initializing", 900.0
        rows.append(r)
    return rows


def test_summary_metrics() -> None:
    """Localized %, first localized frame, error percentiles, gross errors, latencies by mode."""
    s = scoring.summarize(_rows())
    assert s["frames"] == 10 and s["published"] == 9 and s["first_localized_frame"] == 1
    assert s["localized_pct"] == 90.0 and s["localized_pct_after_first"] == 100.0
    assert abs(s["te_median_m"] - 0.01) < 1e-9 and abs(s["te_max_m"] - 0.5) < 1e-9 and s["gross_errors"] == 1
    assert s["global_p50_ms"] == 900.0 and s["tracking_p50_ms"] == 25.0
    assert "localized_pct" in scoring.format_summary(s)


def test_outputs(tmp_path: Path) -> None:
    """CSV has one row per frame; TUM lines are `stamp tx ty tz qx qy qz qw` with exact stamps; PNG written."""
    rows = _rows()
    scoring.write_csv(tmp_path / "f.csv", rows)
    assert len((tmp_path / "f.csv").read_text().splitlines()) == 11
    scoring.write_tum(tmp_path / "e.tum", [(r.stamp_ns, r.est) for r in rows if r.published])
    lines = (tmp_path / "e.tum").read_text().splitlines()
    assert len(lines) == 9 and all(len(line.split()) == 8 for line in lines)
    assert lines[0].split()[0] == "1700000000.100000001" and lines[0].split()[-1] == "1.000000000"
    scoring.plot_trajectory(tmp_path / "t.png", rows, np.random.default_rng(0).uniform(0, 1, (100, 2)), "x")
    assert (tmp_path / "t.png").stat().st_size > 10_000


def test_recovery_after_a_jump_counts_when_the_good_pose_arrived() -> None:
    """The first pose within 0.3 m from the jump frame on, timed from the jump frame's publication (10 Hz)."""
    rows = _rows()
    for r in rows:
        r.sent_s = 100.0 + 0.1 * r.index
        r.delay_ms = 50.0
    rows[6].delay_ms = 900.0  # frame 6 placed right but published 0.9 s after it was sent (a late confirmation)
    for r in rows[3:6]:
        r.est, r.published = None, False  # frames 3-5 not posed; frame 5 would be 0.5 m off anyway
    got = scoring.recovery(rows, 3, 0.1)
    assert got["recovered_frame"] == 6 and abs(got["recovered_after_frames"] - 12.0) < 1e-6  # 0.3 s + 0.9 s
    rows[5].est, rows[5].published = rows[6].gt.copy(), True  # frame 5 posed, but 0.5 m off: not a recovery
    rows[5].est[0, 3] += 0.5
    assert scoring.recovery(rows, 3, 0.1)["recovered_frame"] == 6
    none = scoring.recovery([r for r in rows if r.index < 6], 3, 0.1)
    assert none["recovered_frame"] == -1 and none["recovered_after_frames"] == -1
    s = scoring.summarize(rows)
    assert s["pose_delay_p50_ms"] == 50.0
