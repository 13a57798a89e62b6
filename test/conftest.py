"""Shared test set-up: isolate ROS 2 DDS traffic of this test run (random domain, localhost only)."""
from __future__ import annotations

import os
import random

import pytest

from fflogo_ros.dds import profile_env

# Set before any test imports rclpy: several engineers' test runs share this machine's loopback.
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(10, 100)))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# fflogo's Fast DDS profile (4 MB socket buffers, for VGA / 720p clouds), as the replay tool applies it; Fast DDS
# reads it once per process, when the first participant is created
os.environ.update(profile_env("bundled", os.environ))


def pytest_configure(config: pytest.Config) -> None:
    """Register the markers the suite uses."""
    config.addinivalue_line("markers", "slow: builds or replays (each still < ~60 s on 2 cores)")


@pytest.fixture(scope="session")
def analytic_demo(tmp_path_factory: pytest.TempPathFactory):
    """The demo's site and drive through the analytic stereo model at 120x90 (the demo before issue 11), built once.

    Tests of node and localizer behaviour that were tuned on that clean stereo run on it; the bundled demo
    (matcher model) is harder for them, which BENCHMARKS.md reports.
    """
    from fflogo_core.sim.bag import BagConfig, write_drive
    from fflogo_core.sim.stereo import StereoConfig

    root = tmp_path_factory.mktemp("analytic_demo")
    write_drive(root, 2_000_000, "demo", BagConfig(family="warehouse", duration=20.0,
                                                   stereo=StereoConfig(model="analytic", width=120, height=90)))
    return root
