"""Bag replay through the node on other simulated sites (no initial pose) and on a kidnapped-robot drive."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from fflogo_core.sim.stereo import StereoConfig
from fflogo_ros.replay import ReplayOptions, run_replay

SMALL = StereoConfig(model="analytic", width=120, height=90)  # node-behaviour drives: small frames, a short suite

# drive seeds (docs/ARCHITECTURE.md: 2_000_000..), one per scene family other than the demo's warehouse
SITES = [("corridors", 2_000_011), ("halls", 2_000_012), ("rooms", 2_000_013)]


def _drive(root: Path, family: str, seed: int, duration: float, kidnap_at: float | None = None) -> Path:
    """Simulate a short drive bag (map.pcd + rosbag2 + JSON) under root."""
    from fflogo_core.sim.bag import BagConfig, write_drive

    write_drive(root, seed, name=family, cfg=BagConfig(duration=duration, max_size=14.0, family=family,
                                                         kidnap_at=kidnap_at, compress=False, stereo=SMALL))
    return root / family


@pytest.mark.slow
@pytest.mark.parametrize("family,seed", SITES)
def test_replay_other_site_without_initial_pose(tmp_path: Path, family: str, seed: int) -> None:
    """Global localization within 3 frames, then a pose for every frame, cm-level errors, no gross error."""
    bag = _drive(tmp_path / "drive", family, seed, duration=2.0)
    res = run_replay(ReplayOptions(bag=bag, out=tmp_path / "out", rate=0.0))
    s = res.summary
    assert res.node_returncode == 0, res.files["node_log"].read_text()[-2000:]
    assert 0 <= s["first_localized_frame"] < 3, s
    assert s["localized_pct_after_first"] == 100.0, s
    assert s["te_median_m"] <= 0.02 and s["te_p95_m"] <= 0.05 and s["re_median_deg"] <= 0.5, s
    assert s["gross_errors"] == 0, s


@pytest.mark.slow
def test_replay_kidnapped_robot(tmp_path: Path) -> None:
    """The jump is caught, nothing published in between is off by > 0.3 m, relocalized within 5 frames."""
    bag = _drive(tmp_path / "drive", "warehouse", 2_000_014, duration=4.0, kidnap_at=2.0)
    kidnap = json.loads((tmp_path / "drive" / "warehouse.json").read_text())["kidnap"]["frame"]
    res = run_replay(ReplayOptions(bag=bag, out=tmp_path / "out", rate=0.0))
    assert res.node_returncode == 0, res.files["node_log"].read_text()[-2000:]
    assert res.summary["gross_errors"] == 0, res.summary
    back = next(r.index for r in res.rows if r.index >= kidnap and r.published)
    assert back - kidnap <= 5, [(r.index, r.status, r.published) for r in res.rows[kidnap:kidnap + 8]]
