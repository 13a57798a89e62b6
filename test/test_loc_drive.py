"""Localizer on the simulator's bundled demo bag: accuracy targets on a drive, and a kidnap spliced from it."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fflogo_core.localization import LocalizerConfig
from fflogo_core.geometry import registration_errors
from fflogo_core.localization.bench import Drive, evaluate, read_drive, run_localizer, truth_fitness

DEMO = Path(__file__).resolve().parents[1] / "bags" / "demo" / "demo"
pytestmark = pytest.mark.skipif(not DEMO.is_dir(), reason="bundled demo bag missing")


@pytest.fixture(scope="module")
def demo() -> Drive:
    """The 200 frames (20 s) of the demo drive, with its map and extrinsic."""
    return read_drive(DEMO)


def test_short_drive_meets_the_accuracy_targets(demo: Drive) -> None:
    part = Drive(demo.frames[:40], demo.truth, demo.T_base_sensor, demo.map_points)
    figures = evaluate(part, run_localizer(part, LocalizerConfig(T_base_sensor=part.T_base_sensor)))
    assert figures["first_localized_frame"] is not None and figures["first_localized_frame"] < 3
    assert figures["pose_share_after_first"] == 1.0
    assert figures["te_m"]["median"] <= 0.02 and figures["te_m"]["p95"] <= 0.05
    assert figures["re_deg"]["median"] <= 0.5
    assert figures["unflagged_over_0.3m"] == 0
    assert figures["accepted"] >= 0.95 * (figures["frames"] - figures["first_localized_frame"])


def test_spliced_kidnap_is_detected_and_relocalized(demo: Drive) -> None:
    # frames 0-19, then the robot is carried to where the drive is 10 s later (frames 120-139)
    frames = demo.frames[:20] + [(demo.frames[20][0] + 0.1 * i, pts) for i, (_, pts) in enumerate(demo.frames[120:140])]
    truth = {round(s, 6): demo.truth[round(s0, 6)] for (s, _), (s0, _) in zip(frames, demo.frames[:20] + demo.frames[120:140])}
    jump = np.linalg.norm(demo.truth[round(demo.frames[120][0], 6)][:3, 3] - demo.truth[round(demo.frames[19][0], 6)][:3, 3])
    assert jump > 2.0
    spliced = Drive(frames, truth, demo.T_base_sensor, demo.map_points, kidnap_frame=20)
    estimates = run_localizer(spliced, LocalizerConfig(T_base_sensor=spliced.T_base_sensor))
    figures = evaluate(spliced, estimates)
    assert estimates[20].status in ("rejected", "lost")
    assert figures["kidnap"]["frames_to_relocalize"] is not None and figures["kidnap"]["frames_to_relocalize"] < 5
    assert figures["unflagged_over_0.3m"] == 0
    assert figures["pose_share_after_first"] == 1.0


def test_frames_that_fit_their_true_pose_poorly_stay_tracked(demo: Drive) -> None:
    # Frames 170-194 of the matcher-stereo demo: the true pose itself fits only 0.57-0.66 of the points in 175-194
    # (streaks, wall mismatches), below the old 0.65 floor, which lost such a stretch for 3 s in the demo before
    # (BENCHMARKS.md, "The gate on matcher stereo"). The relative tests, not the floor, must decide.
    from fflogo_core.localization import Localizer

    loc = Localizer(demo.map_points, LocalizerConfig(T_base_sensor=demo.T_base_sensor))
    part = demo.frames[160:195]  # localized from frame 160, where the truth fits 0.8
    true_fit = truth_fitness(Drive(part[15:], demo.truth, demo.T_base_sensor, demo.map_points), loc)
    # the premise: the truth fits this poorly
    assert true_fit["frames"] == 20 and true_fit["min"] < 0.62 and true_fit["median"] < 0.65
    assert true_fit["below_0.65"] > true_fit["below_min_fitness"]
    estimates = [loc.process(p, s) for s, p in part]
    # frame 0's global pose is confirmed by frame 1's search (global_confirm_frames)
    assert estimates[1].accepted, estimates[1].reason
    poor = estimates[10:]
    errors = [registration_errors(e.pose, demo.truth[round(e.stamp, 6)])[1] for e in poor if e.accepted]
    assert len(errors) >= 23, [e.reason for e in poor if not e.accepted]
    assert max(errors) < 0.1


def test_an_alias_after_a_jump_of_matcher_stereo_is_flagged(demo: Drive) -> None:
    # The input jumps 1.9 m at frames 7 and 21 (fflogo_core.localization.jumps, seed 0). On matcher stereo the 'ff'
    # fallback at frame 21 finds a look-alike 2.45 m off at 0.90 of the recent fitness, past fallback_fitness_ratio,
    # and tracking followed it (frames 21-23 here were accepted 2.4-2.6 m off with jump_check_radius 0). The
    # check finds the true pose fitting better (0.88 against 0.76) within 3 m and flags the frame as ambiguous.
    from fflogo_core.localization.jumps import run_jumps

    # A rigidly moved frame keeps the old camera's occlusions: the global search's free-space veto rejects its true
    # pose too (never a wrong one), so the relocalization below is checked with the veto off.
    part = Drive(demo.frames[:24], demo.truth, demo.T_base_sensor, demo.map_points)
    run = run_jumps(part, LocalizerConfig(T_base_sensor=part.T_base_sensor), seed=0)
    assert not run.wrong and run.worst < 0.3, run.wrong
    run = run_jumps(part, LocalizerConfig(T_base_sensor=part.T_base_sensor, global_max_free_space=None), seed=0)
    assert not run.wrong and run.worst < 0.3, run.wrong
    # the first jump (frame 7) is relocalized and tracked: frame 8's global pose waits for frame 13's search to agree
    # (9-12 are ambiguous, with that pose as their best), then 13-20 are accepted
    assert run.accepted_after_jump.get(0, 0) >= 8
