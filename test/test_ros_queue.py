"""The node's worker queue: bounded, oldest dropped (and handed back for a catch-up), oldest taken first."""
from __future__ import annotations

import threading
import time

from fflogo_ros.node import FrameQueue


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
