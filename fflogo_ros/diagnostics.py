"""Frame counters, status and failure categories of the node, as one diagnostic_msgs/DiagnosticArray."""
from __future__ import annotations

import threading
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

# Status values (DiagnosticStatus.message starts with one of them).
INITIALIZING, TRACKING, LOST, REJECTED = "initializing", "tracking", "lost", "rejected"
# Failure categories ("none" when the last frame was accepted and nothing else is wrong).
NONE, NO_MAP, WEAK_OVERLAP, BAD_MATCH, MALFORMED, OVERLOAD, INTERNAL = (
    "none", "no map", "weak overlap", "bad match", "malformed input", "overload", "internal error")
STATUS_NAME = "fflogo_localizer: localization"

# Words of the core's rejection reason -> failure category (everything else a rejection says is a bad match).
_WEAK_WORDS = ("overlap", "few", "points", "empty", "crop")


def failure_from_reason(reason: str) -> str:
    """Failure category of a core rejection reason: too little data -> weak overlap, else bad match."""
    text = reason.lower()
    return WEAK_OVERLAP if any(w in text for w in _WEAK_WORDS) else BAD_MATCH


@dataclass
class FrameStats:
    """Thread-safe counters of what happened to the input frames, and the latest outcome."""

    overload_window: int = 20
    overload_ratio: float = 0.3
    received: int = 0
    processed: int = 0
    dropped: int = 0
    rejected: int = 0
    malformed: int = 0
    localized: int = 0
    caught_up: int = 0  # dropped frames tracked after a global search (also in dropped)
    confirm_searches: int = 0  # dropped frames searched at once to confirm a global pose (also in dropped)
    confirmed: int = 0  # frames published late, once a later frame's search confirmed their global pose
    malformed_by_category: Counter = field(default_factory=Counter)
    status: str = INITIALIZING
    failure: str = NONE
    reason: str = ""
    mode: str = ""
    fitness: float = float("nan")
    alignment_ms: float = float("nan")
    last_stamp: Time = field(default_factory=Time)
    last_outcome: str = ""  # what happened to the frame at last_stamp: "malformed" or "processed"
    input_reliability: str = ""  # QoS reliability of the current input subscription
    odometry_source: str = "none"  # where the motion prior's odometry comes from: topic, tf or none
    frames_odometry: int = 0  # frames predicted from the odometry delta
    odometry_rejected: int = 0  # odometry samples dropped (wrong frames, NaN, out of order)
    stamp_resets: int = 0  # jumps of the input clock backwards that restarted the localization
    initialpose_accepted: int = 0  # /initialpose messages taken
    initialpose_rejected: int = 0  # /initialpose messages refused (wrong frame, NaN, no map under them)
    _recent: deque = field(default_factory=deque)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def on_received(self, dropped_previous: bool) -> None:
        """A frame arrived; `dropped_previous` when it replaced one the worker had not taken yet."""
        with self._lock:
            self.received += 1
            if dropped_previous:
                self.dropped += 1
            self._recent.append(dropped_previous)
            while len(self._recent) > max(self.overload_window, 1):
                self._recent.popleft()

    def on_malformed(self, category: str, stamp: Time) -> None:
        """A frame could not be read (the pose state is unchanged)."""
        with self._lock:
            self.malformed += 1
            self.malformed_by_category[category] += 1
            self.failure, self.reason, self.last_stamp = MALFORMED, category, stamp
            self.last_outcome = "malformed"

    def on_estimate(self, status: str, accepted: bool, reason: str, mode: str, fitness: float, latency_s: float,
                    stamp: Time, odometry: bool = False, confirm_search: bool = False) -> None:
        """The core handled a frame (predicted from odometry or not; confirm_search: a dropped frame searched at once
        to confirm a global pose, which stays counted as dropped, not processed or rejected)."""
        with self._lock:
            if confirm_search:
                self.confirm_searches += 1
            else:
                self.processed += 1
                self.rejected += int(not accepted)
            self.frames_odometry += int(odometry)
            self.localized += int(accepted)
            self.status, self.reason, self.mode = status, reason, mode
            self.failure = NONE if accepted else failure_from_reason(reason)
            self.fitness, self.alignment_ms, self.last_stamp = fitness, latency_s * 1e3, stamp
            self.last_outcome = "confirm_search" if confirm_search else "processed"

    def on_caught_up(self, fitness: float, latency_s: float, stamp: Time) -> None:
        """A frame dropped during a global search was tracked afterwards (it stays counted as dropped)."""
        with self._lock:
            self.caught_up += 1
            self.localized += 1
            self.status, self.reason, self.mode, self.failure = TRACKING, "", "catch_up", NONE
            self.fitness, self.alignment_ms, self.last_stamp = fitness, latency_s * 1e3, stamp
            self.last_outcome = "caught_up"

    def on_confirmed(self, count: int) -> None:
        """count earlier frames were published late: a later search confirmed the global pose they were placed from
        (they stay counted as rejected or dropped)."""
        with self._lock:
            self.confirmed += count

    def on_error(self, status: str, message: str, stamp: Time) -> None:
        """The core raised on a frame (counted as processed and rejected; the node goes on)."""
        with self._lock:
            self.processed += 1
            self.rejected += 1
            self.status, self.failure, self.reason, self.mode = status, INTERNAL, message, ""
            self.fitness, self.alignment_ms, self.last_stamp = float("nan"), float("nan"), stamp
            self.last_outcome = "processed"

    def overloaded(self) -> bool:
        """Share of dropped frames over the recent window exceeds the ratio."""
        return bool(self._recent) and sum(self._recent) / len(self._recent) > self.overload_ratio

    def to_msg(self, stamp: Time, hardware_id: str = "fflogo", map_loaded: bool = True) -> DiagnosticArray:
        """DiagnosticArray with one status: level, 'status: failure', and every counter as a KeyValue."""
        with self._lock:
            failure = NO_MAP if not map_loaded else self.failure
            if failure == NONE and self.overloaded():
                failure = OVERLOAD
            if not map_loaded or self.status == LOST:
                level = DiagnosticStatus.ERROR
            elif failure != NONE or self.status in (INITIALIZING, REJECTED):
                level = DiagnosticStatus.WARN
            else:
                level = DiagnosticStatus.OK
            values: dict[str, Any] = {
                "status": self.status, "failure": failure, "reason": self.reason, "mode": self.mode,
                "fitness": f"{self.fitness:.4f}", "alignment_ms": f"{self.alignment_ms:.2f}",
                "frames_received": self.received, "frames_processed": self.processed,
                "frames_dropped": self.dropped, "frames_rejected": self.rejected,
                "frames_malformed": self.malformed, "frames_localized": self.localized,
                "frames_caught_up": self.caught_up, "frames_confirmed": self.confirmed,
                "frames_confirm_searched": self.confirm_searches,
                "malformed_categories": ",".join(f"{k}={v}" for k, v in sorted(self.malformed_by_category.items())),
                "last_stamp": f"{self.last_stamp.sec}.{self.last_stamp.nanosec:09d}",
                "last_outcome": self.last_outcome,
                "input_reliability": self.input_reliability,
                "odometry_source": self.odometry_source, "frames_odometry": self.frames_odometry,
                "odometry_rejected": self.odometry_rejected, "stamp_resets": self.stamp_resets,
                "initialpose_accepted": self.initialpose_accepted, "initialpose_rejected": self.initialpose_rejected,
            }
            message = self.status if failure == NONE else f"{self.status}: {failure}"
        status = DiagnosticStatus(level=level, name=STATUS_NAME, message=message, hardware_id=hardware_id,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = stamp
        return msg


def values_of(msg: DiagnosticArray) -> dict[str, str] | None:
    """The KeyValues of the localizer's status in a DiagnosticArray, or None when it has none."""
    for status in msg.status:
        if status.name == STATUS_NAME:
            return {kv.key: kv.value for kv in status.values}
    return None
