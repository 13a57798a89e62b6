"""Scene-seed ranges (ARCHITECTURE.md): training, benchmark and drive seeds never overlap."""
from __future__ import annotations

TRAINING_SEEDS = range(0, 100_000)
BENCHMARK_SEEDS = range(1_000_000, 1_100_000)
DRIVE_SEEDS = range(2_000_000, 3_000_000)
DEMO_SEED = 2_000_000


def check_seed(seed: int, allowed: range) -> int:
    """Return seed if it lies in the allowed range, else raise ValueError."""
    if int(seed) not in allowed:
        raise ValueError(f"seed {seed} outside the allowed range [{allowed.start}, {allowed.stop})")
    return int(seed)
CALIBRATION_SEEDS = range(4_000_000, 4_100_000)  # street scenes of the stereo realism check
