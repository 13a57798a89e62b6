"""The node's worker queue: bounded, oldest dropped (and handed back for a catch-up), oldest taken first; the catch-up
of an unconfirmed global pose reaches the frames dropped while it ran."""
from __future__ import annotations

import threading
import time
from collections import deque
from types import SimpleNamespace

import numpy as np

from fflogo_core.localization.localizer import catch_up_subset
from fflogo_ros.diagnostics import FrameStats
from fflogo_ros.node import FrameQueue, LocalizerRuntime
from fflogo_ros.pointcloud import MalformedCloud


def test_queue_drops_and_returns_the_oldest_beyond_its_depth() -> None:
    q = FrameQueue(depth=2)
    assert q.put("a") is None and q.put("b") is None
    assert q.put("c") == "a"  # "a" pushed out: the caller counts it as dropped and keeps it for a catch-up
    assert q.take() == "b" and q.take() == "c"
    assert q.take(timeout=0.01) is None


def test_depth_one_always_takes_the_newest_and_close_wakes_the_worker() -> None:
    q = FrameQueue(depth=1)
    q.put(1)
    assert q.put(2) == 1 and q.take() == 2
    got = []
    worker = threading.Thread(target=lambda: got.append(q.take(timeout=5.0)))
    worker.start()
    time.sleep(0.05)
    t = time.monotonic()
    q.close()
    worker.join(2.0)
    assert not worker.is_alive() and got == [None] and time.monotonic() - t < 1.0


class _ConfirmingLocalizer:
    """Stands in for the Localizer while a global pose waits for confirmation: records the frames it tracks, and
    while it tracks the first batch more frames are 'dropped' into the node's backlog."""

    confirming = True

    def __init__(self, runtime, late: list) -> None:
        self.runtime, self.late, self.seen = runtime, late, []

    def catch_up(self, frames: list) -> list:
        self.seen.append([stamp for _, stamp, _ in frames])
        with self.runtime._backlog_lock:
            self.runtime._backlog.extend(self.late)
        self.late = []
        return []


def _cloud(sec: int):
    """A message with just the header the catch-up reads."""
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=0)))


def test_an_unconfirmed_pose_is_caught_up_through_frames_dropped_meanwhile() -> None:
    rt = object.__new__(LocalizerRuntime)  # the catch-up alone: no ROS node behind it
    rt._backlog, rt._backlog_lock, rt._held = deque(maxlen=30), threading.Lock(), {}
    rt._stamp_verdict = lambda stamp, last: "ok"
    rt._sensor_points = lambda msg: np.zeros((10, 3))
    rt._odometry_at = lambda t, wait=False: None
    rt._backlog.extend(_cloud(s) for s in (1, 2, 3))
    rt.localizer = _ConfirmingLocalizer(rt, [_cloud(4), _cloud(5)])
    rt._catch_up(0.5)
    assert rt.localizer.seen == [[1.0, 2.0, 3.0], [4.0, 5.0]]  # the second round reaches the newest frame
    assert sorted(rt._held) == [1.0, 2.0, 3.0, 4.0, 5.0]  # each published once the pose is confirmed


class _TrackingLocalizer:
    """Stands in for a tracking Localizer: every frame it is given is tracked (one estimate each)."""

    confirming = False

    def __init__(self) -> None:
        self.seen: list[list[float]] = []

    def catch_up(self, frames: list) -> list:
        self.seen.append([stamp for _, stamp, _ in frames])
        return [SimpleNamespace(fitness=0.9, latency=0.01, stamp=stamp) for _, stamp, _ in frames]


def _tracking_runtime(stamps: tuple[int, ...]):
    """A runtime whose backlog holds clouds at stamps, publishing into a list."""
    rt = object.__new__(LocalizerRuntime)
    rt._backlog, rt._backlog_lock, rt._held = deque(stamps and [_cloud(s) for s in stamps], maxlen=30), threading.Lock(), {}
    rt._stamp_verdict = lambda stamp, last: "ok"
    rt._sensor_points = lambda msg: np.zeros((10, 3))
    rt._odometry_at = lambda t, wait=False: None
    rt.published = []
    rt._publish_pose = lambda est, stamp: rt.published.append(stamp.sec)
    rt._publish_diagnostics = lambda: None
    rt.stats = SimpleNamespace(on_caught_up=lambda *a: None)
    rt.get_logger = lambda: SimpleNamespace(info=lambda *a, **k: None)
    rt.localizer = _TrackingLocalizer()
    return rt


def test_tracking_catches_up_the_frames_before_the_next_one_and_keeps_the_newer() -> None:
    rt = _tracking_runtime((1, 2, 3, 5, 6))  # 4 is the frame the worker took; 5, 6 were dropped after it arrived
    rt._catch_up(1.5, rounds=1, before=4.0, limit=3)
    assert rt.localizer.seen == [[2.0, 3.0]]  # newer than the last handled frame (1.5), older than this one
    assert rt.published == [2, 3] and rt._last_frame_stamp == 3.0
    assert [m.header.stamp.sec for m in rt._backlog] == [5, 6]  # for the frame after this one


def test_tracking_catch_up_spreads_its_frames_over_the_gap_or_takes_the_newest() -> None:
    rt = _tracking_runtime(tuple(range(1, 12)))  # 11 dropped after the last pose (0.5), the next frame at 12
    rt._catch_up(0.5, rounds=1, before=12.0, limit=3)
    assert rt.localizer.seen == [[3.0, 6.0, 9.0]] and rt.published == [3, 6, 9] and len(rt._backlog) == 0
    assert catch_up_subset(10, 6) == [1, 2, 4, 5, 7, 8] and catch_up_subset(4, 6) == [0, 1, 2, 3]
    assert catch_up_subset(10, 1) == [5] and catch_up_subset(10, 0) == [] and catch_up_subset(0, 3) == []
    rt = _tracking_runtime(tuple(range(1, 12)))  # frame 3's stamp is bad: the 3 are spread over the 10 others

    def verdict(stamp, last):
        if stamp.sec == 3:
            raise MalformedCloud("out_of_order", "stamp 3 is older than the last frame")
        return "ok"

    rt._stamp_verdict = verdict
    rt._catch_up(0.5, rounds=1, before=12.0, limit=3)
    assert rt.localizer.seen == [[4.0, 7.0, 9.0]]
    rt = _tracking_runtime((1, 2, 3, 4))
    rt._catch_up(0.5, rounds=1, before=5.0, limit=2, spread=False)
    assert rt.localizer.seen == [[3.0, 4.0]] and len(rt._backlog) == 0
    rt = _tracking_runtime((1, 2))
    rt._catch_up(0.5, rounds=1, before=5.0, limit=0)
    assert rt.localizer.seen == [] and rt.published == []


class _SearchingLocalizer:
    """Stands in for a lost Localizer: each process() is a whole-map search with a scripted verdict (True: it agrees
    with the pending pose, which is then confirmed); the catch-up records the frames it is given."""

    def __init__(self, verdicts: list[bool]) -> None:
        self.verdicts, self.searched, self.tracked = list(verdicts), [], []
        self.confirming, self._pending, self._late = False, [], []

    def process(self, points, stamp: float, odom=None):
        self.searched.append(stamp)
        est = SimpleNamespace(stamp=stamp, pose=np.eye(4), accepted=False, status="lost", mode="global", reason="",
                              fitness=0.9, latency=0.5)
        if self.verdicts.pop(0) and self._pending:
            est.accepted, self._late, self._pending, self.confirming = True, self._pending, [], False
        else:
            self._pending, self.confirming = [SimpleNamespace(stamp=stamp, pose=np.eye(4))], True
        return est

    def take_confirmed(self) -> list:
        out, self._late = self._late, []
        return out

    def catch_up(self, frames: list) -> list:
        self.tracked.append([stamp for _, stamp, _ in frames])
        return [] if self.confirming else [SimpleNamespace(fitness=0.9, latency=0.01, stamp=s) for _, s, _ in frames]


def _searching_runtime(verdicts: list[bool], next_dropped: bool = True):
    """A runtime with frames 2-5 dropped while frame 1 was searched, publishing into a list."""
    rt = _tracking_runtime((2, 3, 4, 5))
    rt.settings = {"confirm_next_dropped": next_dropped, "publish_rejected": False, "catch_up_frames": 30}
    rt.localizer = _SearchingLocalizer(verdicts)
    rt.stats = FrameStats()
    rt._odometry_at = lambda t, wait=False: None
    return rt


def test_a_pending_global_pose_is_confirmed_by_the_oldest_dropped_frame_at_once() -> None:
    rt = _searching_runtime([False, True])
    rt._localize(_cloud(1), np.zeros((10, 3)), 1.0)
    assert rt.localizer.searched == [1.0, 2.0]  # frame 2, dropped during frame 1's search, searched next (not 5)
    assert (rt.stats.processed, rt.stats.confirm_searches, rt.stats.rejected, rt.stats.localized) == (1, 1, 1, 4)
    assert rt.stats.status == "tracking" and rt.stats.last_outcome == "caught_up"
    assert rt.published == [1, 2, 3, 4, 5]  # frame 1's pose late, once frame 2 confirmed it; then the track to 5
    assert rt.localizer.tracked == [[3.0, 4.0, 5.0]] and len(rt._backlog) == 0


def test_a_searched_frame_reports_its_own_outcome_before_the_frames_after_it() -> None:
    """/diagnostics carries each frame's outcome by its stamp (the replay scores frames by it): the searched frame's
    and the confirming frame's are published before the catch-up's newer frames overwrite the last stamp."""
    rt = _searching_runtime([False, True])
    reported = []
    rt._publish_diagnostics = lambda: reported.append(rt.stats.last_stamp.sec)
    rt._localize(_cloud(1), np.zeros((10, 3)), 1.0)
    assert reported[:2] == [1, 2]


def test_a_failed_confirming_search_tracks_the_rest_and_searches_no_more() -> None:
    rt = _searching_runtime([False, False])
    rt._localize(_cloud(1), np.zeros((10, 3)), 1.0)
    assert rt.localizer.searched == [1.0, 2.0]  # one confirming search only: the backlog does not become a queue
    assert rt.localizer.tracked == [[3.0, 4.0, 5.0]] and rt.published == []  # the pending pose tracked, held
    assert sorted(rt._held) == [1.0, 2.0, 3.0, 4.0, 5.0]  # held while a pose waits (the node's bookkeeping)


def test_without_confirm_next_dropped_the_pending_pose_is_tracked_through_every_dropped_frame() -> None:
    rt = _searching_runtime([False], next_dropped=False)
    rt._localize(_cloud(1), np.zeros((10, 3)), 1.0)
    assert rt.localizer.searched == [1.0] and rt.localizer.tracked == [[2.0, 3.0, 4.0, 5.0]] and rt.published == []
