"""Hostile-input fuzzing of the running localizer node: malformed, hostile and huge clouds and abusive commands.

The node runs as a subprocess (as in the replay harness) on a drive's map and extrinsic; a probe node publishes the
drive's clouds (raw CDR, re-stamped on an increasing clock, the drive played forwards and backwards) with hostile
messages in between, and reads the node's counters from /diagnostics. Every cloud category has the outcome the node
must report: a MalformedCloud category (counted in the diagnostics' malformed_categories), VALID (parsed and handed to
the localizer, which may reject it) or NOT_RECEIVED (the middleware cannot deserialize it, so the node never sees it).

Single messages go out in lockstep (the next one once the node's counters show the previous one handled) and are
checked one by one; bursts at a high rate are checked in aggregate (received = processed + malformed + dropped, each
malformed category no more often than it was sent) and, where the node's per-frame diagnostics name a burst frame's
stamp, one by one. /initialpose attacks must all be rejected, every relocalize call of a burst answered. The node's
RSS is measured after the coverage round (each category once: the warm-up) and at the end; the good frames at the
end must be localized (accepted and near the ground truth).
"""
from __future__ import annotations

import array
import copy
import json
import logging
import os
import random
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2, PointField
from std_srvs.srv import Trigger

from fflogo_core.geometry import transform_points

from . import bagio
from . import pointcloud as pc
from .convert import stamp_to_ns
from .diagnostics import INTERNAL, values_of
from .malformed import KINDS, corrupt
from .replay import Recorder, node_values, stop_node

log = logging.getLogger(__name__)

REPO_PARAMS = Path(__file__).resolve().parents[1] / "config" / "localizer.yaml"
VALID = "valid"  # parsed and processed by the localizer (possibly rejected by its gate)
NOT_RECEIVED = "not_received"  # undeserializable CDR: the middleware drops it before the node's callback
REJECTED = "rejected"  # expected outcome of an /initialpose attack: a warning, no pose set
GOOD = "good"  # the plain drive frame
GOOD_SLOT, EXTRA = "good_slot", "extra"  # a category stands for the next drive frame, or comes in addition
RELOCALIZE_BURST = 50  # relocalize calls sent at once
CATCH_UP_FRAMES, CATCH_UP_RATE = 45, 15.0  # the stream after a relocalize burst: frames, Hz
HUGE_W, HUGE_H = 1280, 720  # the huge valid cloud: 1280 x 720 x (x, y, z, rgb float32) = 14.7 MB
NS = 1_000_000_000
MIN_FINAL_TE_M = 0.5  # a final frame counts as localized when accepted and this near the ground truth


@dataclass
class FuzzConfig:
    """What to send, to which node, and the pass criteria."""

    messages: int = 300  # hostile-phase messages (coverage round + random part; clouds, /initialpose and relocalize calls)
    seed: int = 0
    bag: Path = Path("bags/demo")
    out: Path = Path("out/fuzz")
    rate: float = 200.0  # publish rate of the bursts (Hz); 0 = as fast as possible
    huge_share: float = 0.01  # share of the hostile-phase messages that are 1280x720 clouds (14.7 MB)
    good_share: float = 0.4  # share of the single (lockstep) messages that are plain good frames
    burst_share: float = 0.15  # share of the hostile-phase messages sent in bursts
    relocalize_share: float = 0.02  # share that are relocalize calls (in bursts of RELOCALIZE_BURST)
    initialpose_share: float = 0.01  # share that are /initialpose attacks
    warmup_frames: int = 10  # good frames before the hostile phase (the first one localizes globally)
    final_frames: int = 30  # good frames at the end, which must be localized
    params: Path | None = None  # None: config/localizer.yaml of this checkout, else the installed share copy
    overrides: dict[str, str] = field(default_factory=dict)  # extra node `-p name:=value`
    node_cmd: list[str] | None = None  # default: this Python running fflogo_ros.node
    domain_id: int | None = None  # None: $ROS_DOMAIN_ID, else a random one
    startup_timeout: float = 180.0
    frame_timeout: float = 60.0  # longest wait for the node's answer to one lockstep message
    absent_wait: float = 1.0  # seconds that show a NOT_RECEIVED message never reached the node
    max_rss_growth: float = 0.10  # pass: RSS(end) / RSS(after the warm-up) - 1 below this (None-like: < 0 skips)
    min_final_localized: float = 0.8  # pass: share of the final good frames accepted near the ground truth
    max_drive_frames: int = 400  # clouds of the bag kept in memory


# --- drive frames ------------------------------------------------------------------------------------------------
def _time(ns: int) -> Time:
    """builtin_interfaces/Time of integer nanoseconds (any sign: seconds floor)."""
    return Time(sec=int(ns // NS), nanosec=int(ns % NS))


def restamp_raw(raw: bytes, sec: int, nanosec: int) -> bytes:
    """A little-endian CDR message whose first field is a std_msgs/Header, with header.stamp replaced."""
    if raw[:2] != b"\x00\x01":
        raise ValueError("expected little-endian CDR (encapsulation 0x0001)")
    buf = bytearray(raw)
    struct.pack_into("<iI", buf, 4, sec, nanosec)
    return bytes(buf)


def raw_stamp_ns(raw: bytes) -> int:
    """header.stamp (ns) of a little-endian CDR message starting with a Header."""
    sec, nanosec = struct.unpack_from("<iI", raw, 4)
    return sec * NS + nanosec


@dataclass
class GoodFrame:
    """One cloud of the drive: raw CDR, its ground-truth pose and (lazily) its organised points."""

    index: int
    raw: bytes
    gt: np.ndarray | None
    _xyz: np.ndarray | None = None

    def message(self) -> PointCloud2:
        """A fresh deserialized copy."""
        return deserialize_message(self.raw, PointCloud2)

    def xyz(self) -> np.ndarray:
        """(H, W, 3) float64 points, NaN kept (organised)."""
        if self._xyz is None:
            m = self.message()
            self._xyz = pc.cloud_to_xyz(m, drop_invalid=False).reshape(max(m.height, 1), m.width, 3)
        return self._xyz


class Drive:
    """The drive's clouds in memory, played forwards and backwards (no jump at the ends)."""

    def __init__(self, bag: Path, max_frames: int) -> None:
        """Read up to max_frames clouds and the ground truth of the drive at bag."""
        self.drive = bagio.find_drive(bag)
        gt = bagio.read_ground_truth(self.drive.bag)
        self.frames: list[GoodFrame] = []
        for i, (_t, raw) in enumerate(bagio.iter_raw(self.drive.bag, bagio.CLOUD_TOPIC)):
            if i >= max_frames:
                break
            self.frames.append(GoodFrame(i, raw, gt.get(raw_stamp_ns(raw))))
        if len(self.frames) < 2:
            raise ValueError(f"{bag}: the fuzz needs a drive with at least 2 clouds on {bagio.CLOUD_TOPIC}")
        self._pos, self._dir = -1, 1

    def next(self) -> GoodFrame:
        """The next frame of the ping-pong playback."""
        nxt = self._pos + self._dir
        if not 0 <= nxt < len(self.frames):
            self._dir = -self._dir
            nxt = self._pos + self._dir
        self._pos = nxt
        return self.frames[nxt]

    def current(self) -> GoodFrame:
        """The frame last returned by next() (the first one before any)."""
        return self.frames[max(self._pos, 0)]


class StampClock:
    """Increasing header stamps: 0.1 s per drive frame, 1 ms per extra message, all in the past of the wall clock."""

    def __init__(self, start_ns: int) -> None:
        """Start at start_ns."""
        self.last = start_ns
        self.last_good = start_ns - NS // 10

    def good(self) -> int:
        """Stamp of the next drive frame."""
        self.last = self.last_good = max(self.last_good + NS // 10, self.last + 1_000_000)
        return self.last

    def extra(self) -> int:
        """Stamp of an extra message between drive frames."""
        self.last += 1_000_000
        return self.last


# --- hostile clouds ----------------------------------------------------------------------------------------------
@dataclass
class Kit:
    """What the builders share: frame names, the sensor extrinsic and the huge cloud's template."""

    sensor_frame: str
    base_frame: str
    T_base_sensor: np.ndarray | None
    _huge: np.ndarray | None = None

    def huge_template(self) -> np.ndarray:
        """(HUGE_H * HUGE_W, 4) float32 records, all NaN (rgb 0)."""
        if self._huge is None:
            self._huge = np.full((HUGE_H * HUGE_W, 4), np.nan, dtype=np.float32)
            self._huge[:, 3] = 0.0
        return self._huge


@dataclass
class Ctx:
    """Inputs of one builder call."""

    frame: GoodFrame
    stamp_ns: int  # a fresh valid stamp
    last_ns: int | None  # stamp of the last frame the node parsed, when known
    now: float  # wall clock (s)
    rng: np.random.Generator
    kit: Kit

    def msg(self) -> PointCloud2:
        """The frame, deserialized, with the fresh stamp."""
        m = self.frame.message()
        m.header.stamp = _time(self.stamp_ns)
        return m

    def raw(self) -> bytes:
        """The frame's CDR with the fresh stamp."""
        t = _time(self.stamp_ns)
        return restamp_raw(self.frame.raw, t.sec, t.nanosec)

    def cloud(self, pts: np.ndarray, frame_id: str | None = None, **kw: Any) -> PointCloud2:
        """A new cloud of the (H, W, 3) points with the fresh stamp (gray rgb)."""
        rgb = np.full(pts.shape[:2] + (3,), 128, dtype=np.uint8)
        return pc.xyz_to_cloud(pts, frame_id or self.kit.sensor_frame, _time(self.stamp_ns), rgb=rgb, **kw)


Built = PointCloud2 | bytes
Builder = Callable[[Ctx], Built]


@dataclass(frozen=True)
class CloudCategory:
    """One kind of hostile cloud and the outcome the node must report for it."""

    name: str
    expected: str  # a pointcloud category, VALID or NOT_RECEIVED
    build: Builder
    slot: str = EXTRA  # GOOD_SLOT: valid content standing for the next drive frame; EXTRA: sent in addition
    needs_last: bool = False  # its stamp is relative to the node's last parsed frame
    resets: bool = False  # the node must count a clock reset (stamp_resets + 1)
    huge: bool = False
    burst: bool = True  # may go into a burst
    note: str = ""


def _set(**attrs: Any) -> Builder:
    """Builder: the frame with some attributes replaced."""
    def build(c: Ctx) -> PointCloud2:
        m = c.msg()
        for k, v in attrs.items():
            setattr(m, k, v)
        return m
    return build


def _fields(edit: Callable[[list[PointField]], list[PointField] | None]) -> Builder:
    """Builder: the frame with its fields edited in place (or replaced by edit's result)."""
    def build(c: Ctx) -> PointCloud2:
        m = c.msg()
        fields = [copy.copy(f) for f in m.fields]
        out = edit(fields)
        m.fields = out if out is not None else fields
        return m
    return build


def _field(name: str, **attrs: Any) -> Callable[[list[PointField]], None]:
    """Field edit: set attributes of the field called name."""
    def edit(fields: list[PointField]) -> None:
        f = next(f for f in fields if f.name == name)
        for k, v in attrs.items():
            setattr(f, k, v)
    return edit


def _stamp(fn: Callable[[Ctx], tuple[int, int]]) -> Builder:
    """Builder: the frame with header.stamp (sec, nanosec) = fn(ctx), written raw (any int32/uint32 value)."""
    def build(c: Ctx) -> bytes:
        sec, nanosec = fn(c)
        return restamp_raw(c.frame.raw, sec, nanosec)
    return build


def _relative(offset_ns: int) -> Callable[[Ctx], tuple[int, int]]:
    """Stamp fn: the node's last parsed stamp + offset_ns."""
    def fn(c: Ctx) -> tuple[int, int]:
        assert c.last_ns is not None
        t = _time(c.last_ns + offset_ns)
        return t.sec, t.nanosec
    return fn


def _frame_id(frame_id: str) -> Builder:
    """Builder: the frame with another header.frame_id."""
    def build(c: Ctx) -> PointCloud2:
        m = c.msg()
        m.header.frame_id = frame_id
        return m
    return build


def _raw_frame_id(replace: Callable[[bytes], bytes]) -> Builder:
    """Builder: the raw CDR with the frame_id's bytes replaced by the same number of others (any bytes)."""
    def build(c: Ctx) -> bytes:
        raw = c.raw()
        (n,) = struct.unpack_from("<I", raw, 12)  # string length (with the terminating NUL) after the stamp
        old = raw[16:16 + n - 1]
        new = replace(old)
        assert len(new) == len(old)
        return raw[:16] + new + raw[16 + n - 1:]
    return build


def _nul_inside(b: bytes) -> bytes:
    """b with a NUL in the middle."""
    k = max(len(b) // 2, 1)
    return b[:k] + b"\x00" + b[k + 1:]


def _bad_utf8(b: bytes) -> bytes:
    """b starting with an invalid UTF-8 sequence (a lead byte without continuation)."""
    return b"\xc3\x28" + b[2:]


def _cdr_truncated(c: Ctx) -> bytes:
    """The raw CDR cut in half."""
    raw = c.raw()
    return raw[: len(raw) // 2]


def _cdr_data_length_lie(c: Ctx) -> bytes:
    """The raw CDR whose data[] length field claims ~4 GB."""
    raw = bytearray(c.raw())
    n = len(c.frame.message().data)
    off = len(raw) - 1 - n - 4  # ... uint32 len, data bytes, bool is_dense (last byte)
    if struct.unpack_from("<I", raw, off)[0] != n:
        raise ValueError("unexpected PointCloud2 CDR layout")
    struct.pack_into("<I", raw, off, 0xFFFFFFF0)
    return bytes(raw)


def _single_row(c: Ctx) -> PointCloud2:
    """The frame as one row with a row_step of 2^32-1 (valid: only one row is read)."""
    m = c.msg()
    m.width, m.height, m.row_step = m.width * max(m.height, 1), 1, 2**32 - 1
    return m


def _row_step_huge(c: Ctx) -> PointCloud2:
    """The frame in at least two rows (an unorganised cloud split in two) with a row_step of 2^32-1: truncated."""
    m = c.msg()
    if m.height <= 1 and m.width >= 2:
        m.width, m.height = m.width // 2, 2
    m.row_step = 2**32 - 1
    return m


def _dense_lie(c: Ctx) -> PointCloud2:
    """The frame (with NaN pixels) claiming is_dense."""
    m = c.msg()
    m.is_dense = True
    return m


def _duplicate_fields(c: Ctx) -> PointCloud2:
    """The frame with every field listed twice."""
    m = c.msg()
    m.fields = list(m.fields) + [copy.copy(f) for f in m.fields]
    return m


def _duplicate_bad_last(fields: list[PointField]) -> list[PointField]:
    """Fields plus a second 'z' far outside the point."""
    return fields + [PointField(name="z", offset=2**32 - 4, datatype=PointField.FLOAT32, count=1)]


def _counts(value: int) -> Callable[[list[PointField]], None]:
    """Field edit: every count set to value."""
    def edit(fields: list[PointField]) -> None:
        for f in fields:
            f.count = value
    return edit


def _upper(fields: list[PointField]) -> None:
    """Field edit: names upper-cased (X, Y, Z)."""
    for f in fields:
        f.name = f.name.upper()


def _float64(c: Ctx) -> PointCloud2:
    """The frame's points as float64 x, y, z."""
    return c.cloud(c.frame.xyz(), dtype="float64")


def _bigendian(c: Ctx) -> PointCloud2:
    """The frame's points big-endian."""
    return c.cloud(c.frame.xyz(), bigendian=True)


def _padded(c: Ctx) -> PointCloud2:
    """The frame's points with point_step 40 and 24 bytes of padding after each row."""
    return c.cloud(c.frame.xyz(), point_step=40, row_padding=24)


def _base_link(c: Ctx) -> PointCloud2:
    """The frame's points moved into base_frame (the node moves them back)."""
    xyz = c.frame.xyz()
    pts = transform_points(c.kit.T_base_sensor, xyz.reshape(-1, 3)).reshape(xyz.shape)
    return c.cloud(pts, c.kit.base_frame)


def _nan_inf(c: Ctx) -> PointCloud2:
    """Every coordinate NaN, +Inf or -Inf."""
    shape = c.frame.xyz().shape
    vals = np.array([np.nan, np.inf, -np.inf])
    return c.cloud(vals[c.rng.integers(0, 3, size=shape)])


def _origin(c: Ctx) -> PointCloud2:
    """Every point at the origin (+0.0 / -0.0)."""
    shape = c.frame.xyz().shape
    return c.cloud(np.where(c.rng.random(shape) < 0.5, 0.0, -0.0))


def _far(c: Ctx) -> PointCloud2:
    """The frame's points scaled to ~1e30 m (finite in float32)."""
    return c.cloud(c.frame.xyz() * 1e30)


def _random_short(c: Ctx) -> PointCloud2:
    """Random bytes of a random length shorter than the layout needs."""
    m = c.msg()
    n = int(c.rng.integers(0, len(m.data)))
    m.data = c.rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    return m


def _random_full(c: Ctx) -> PointCloud2:
    """Random bytes of exactly the layout's length (random floats: parsed, garbage points)."""
    m = c.msg()
    m.data = c.rng.integers(0, 256, len(m.data), dtype=np.uint8).tobytes()
    return m


def _many_fields(c: Ctx) -> PointCloud2:
    """The frame with 10,000 extra fields (random names, offsets inside the point)."""
    m = c.msg()
    extra = [PointField(name=f"f{i}_{int(c.rng.integers(1 << 30))}", offset=int(c.rng.integers(0, 13)),
                        datatype=PointField.FLOAT32, count=1) for i in range(10_000)]
    m.fields = list(m.fields) + extra
    return m


def _trailing_junk(c: Ctx) -> PointCloud2:
    """The frame with 1 MB of random bytes after the points (only the layout's bytes are read)."""
    m = c.msg()
    m.data = bytes(m.data) + c.rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    return m


def _huge(c: Ctx) -> PointCloud2:
    """The frame's points scattered into a 1280x720 x,y,z,rgb cloud (14.7 MB), the rest NaN; is_dense false."""
    m = c.frame.message()
    src = np.frombuffer(bytes(m.data), dtype=np.uint8)
    if m.point_step == 16 and m.row_step == m.width * 16:
        rec = src.view(np.float32).reshape(-1, 4)
    else:
        xyz = c.frame.xyz().reshape(-1, 3).astype(np.float32)
        rec = np.c_[xyz, np.zeros(len(xyz), np.float32)]
    rec = rec[np.isfinite(rec[:, :3]).all(axis=1)]
    body = c.kit.huge_template().copy()
    stride = len(body) // max(len(rec), 1)
    pos = np.arange(len(rec)) * stride + c.rng.integers(0, max(stride, 1), len(rec))
    body[pos] = rec
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate(("x", "y", "z", "rgb"))]
    out = PointCloud2(header=m.header, height=HUGE_H, width=HUGE_W, fields=fields, is_bigendian=False, point_step=16,
                      row_step=16 * HUGE_W, is_dense=False)
    out.header.stamp = _time(c.stamp_ns)
    data = array.array("B")
    data.frombytes(body.tobytes())
    out.data = data
    return out


def cloud_categories() -> dict[str, CloudCategory]:
    """Every cloud category the fuzzer sends, by name."""
    C = CloudCategory
    cats = [C(f"corrupt.{k}", k, lambda c, k=k: corrupt(c.msg(), k)) for k in KINDS]
    cats += [
        C("point_step_2g", pc.TRUNCATED, _set(point_step=2**31)),
        C("point_step_max", pc.TRUNCATED, _set(point_step=2**32 - 1)),
        C("point_step_2g_empty", pc.EMPTY, _set(point_step=2**31, width=0, height=0, row_step=0, data=b"")),
        C("point_step_zero", pc.POINT_STEP_TOO_SMALL, _set(point_step=0)),
        C("size_overflow", pc.TRUNCATED, _set(width=2**31 - 1, height=2**31 - 1, row_step=0, data=bytes(8)),
          note="width*height ~ 4.6e18 points, 8 B of data"),
        C("size_overflow_wrap", pc.BAD_ROW_STEP, _set(width=2**32 - 1, height=2**32 - 1, row_step=2**32 - 1, data=bytes(64)),
          note="row_step 2^32-1 < width*point_step: no 32-bit wrap-around"),
        C("row_step_huge", pc.TRUNCATED, _row_step_huge, note="unorganised frames split into two rows first"),
        C("row_step_huge_single_row", VALID, _single_row, slot=GOOD_SLOT, note="one row: row_step is never stepped"),
        C("fields_duplicate_names", VALID, _duplicate_fields, slot=GOOD_SLOT, note="the last of a name wins (same layout)"),
        C("fields_10k_extra", VALID, _many_fields, slot=GOOD_SLOT, note="10,000 extra fields"),
        C("data_trailing_junk", VALID, _trailing_junk, slot=GOOD_SLOT, note="1 MB after the points"),
        C("fields_duplicate_bad_last", pc.POINT_STEP_TOO_SMALL, _fields(_duplicate_bad_last)),
        C("field_offset_beyond_step", pc.POINT_STEP_TOO_SMALL, _fields(_field("z", offset=16))),
        C("field_offset_negative", pc.POINT_STEP_TOO_SMALL, _fields(_field("z", offset=2**32 - 4)), note="-4 as int32"),
        C("field_count_zero", VALID, _fields(_counts(0)), slot=GOOD_SLOT, note="count 0 read as 1"),
        C("field_count_huge", pc.POINT_STEP_TOO_SMALL, _fields(_field("x", count=2**32 - 1))),
        C("field_datatype_zero", pc.UNSUPPORTED_DATATYPE, _fields(_field("x", datatype=0))),
        C("field_names_uppercase", pc.MISSING_XYZ, _fields(_upper)),
        C("no_fields", pc.MISSING_XYZ, _fields(lambda f: [])),
        C("height_zero_width_huge", pc.EMPTY, _set(height=0, width=2**32 - 1)),
        C("float64_xyz", VALID, _float64, slot=GOOD_SLOT),
        C("big_endian", VALID, _bigendian, slot=GOOD_SLOT),
        C("point_step_padded", VALID, _padded, slot=GOOD_SLOT, note="point_step 40, 24 B row padding"),
        C("is_dense_lie", VALID, _dense_lie, slot=GOOD_SLOT, note="is_dense true over NaN pixels"),
        C("frame_base_link", VALID, _base_link, slot=GOOD_SLOT, note="points in base_frame"),
        C("nan_inf_everywhere", pc.NO_VALID_POINTS, _nan_inf),
        C("all_origin", pc.NO_VALID_POINTS, _origin),
        C("points_1e30", VALID, _far, note="parsed; the localizer rejects it (weak overlap)"),
        C("huge_sparse_720p", VALID, _huge, slot=GOOD_SLOT, huge=True, burst=False, note="1280x720, 14.7 MB"),
        C("frame_id_empty", pc.UNKNOWN_FRAME, _frame_id("")),
        C("frame_id_10k", pc.UNKNOWN_FRAME, _frame_id(("camera_optical/" * 700)[:10240])),
        C("frame_id_unicode", pc.UNKNOWN_FRAME, _frame_id("camera_optical\u0301\U0001F697\u202e\u4e2d")),
        C("frame_id_nul_suffix", VALID, _frame_id("camera_optical\x00evil"), slot=GOOD_SLOT,
          note="rclpy's publisher cuts a str at NUL: the node gets 'camera_optical'"),
        C("cdr_frame_id_embedded_nul", pc.UNKNOWN_FRAME, _raw_frame_id(_nul_inside), note="raw CDR; read up to the NUL"),
        C("cdr_frame_id_bad_utf8", pc.UNKNOWN_FRAME, _raw_frame_id(_bad_utf8),
          note="raw CDR; rclpy decodes it with U+FFFD"),
        C("cdr_truncated", NOT_RECEIVED, _cdr_truncated, burst=False, note="raw CDR cut in half"),
        C("cdr_data_length_lie", NOT_RECEIVED, _cdr_data_length_lie, burst=False, note="data[] length 2^32-16"),
        C("stamp_zero", pc.BAD_STAMP, _stamp(lambda c: (0, 0))),
        C("stamp_negative", pc.BAD_STAMP, _stamp(lambda c: (-5, 0))),
        C("stamp_int32_min", pc.BAD_STAMP, _stamp(lambda c: (-(2**31), 999_999_999))),
        C("stamp_nanosec_max", pc.BAD_STAMP, _stamp(lambda c: (_time(c.stamp_ns).sec, 2**32 - 1))),
        C("stamp_far_future", pc.FUTURE_STAMP, _stamp(lambda c: (int(c.now) + 86_400, 0))),
        C("stamp_near_future", pc.FUTURE_STAMP, _stamp(lambda c: (int(c.now) + 30, 0))),
        C("stamp_duplicate", pc.OUT_OF_ORDER, _stamp(_relative(0)), needs_last=True, burst=False),
        C("stamp_step_back", pc.OUT_OF_ORDER, _stamp(_relative(-NS)), needs_last=True, burst=False),
        C("stamp_1h_back", VALID, _stamp(_relative(-3600 * NS)), slot=GOOD_SLOT, needs_last=True, resets=True,
          burst=False, note="a restarted source: processed, localization restarts"),
        C("random_bytes_short", pc.TRUNCATED, _random_short),
        C("random_bytes_full", VALID, _random_full, note="random floats: parsed, garbage points"),
    ]
    return {c.name: c for c in cats}


# --- abusive commands --------------------------------------------------------------------------------------------
def _pose(x: float, y: float, q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0), frame: str = "map",
          z: float = 0.0) -> PoseWithCovarianceStamped:
    """An /initialpose message."""
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = x, y, z
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
    return msg


def initialpose_attacks(x: float, y: float) -> dict[str, PoseWithCovarianceStamped]:
    """/initialpose messages the node must reject ((x, y): a point on the map, for the attacks that need one)."""
    nan, inf = float("nan"), float("inf")
    return {
        "ip_nan_position": _pose(nan, y),
        "ip_inf_orientation": _pose(x, y, (0.0, 0.0, 0.0, inf)),
        "ip_huge_position": _pose(1e300, -1e300),
        "ip_zero_quaternion": _pose(x, y, (0.0, 0.0, 0.0, 0.0)),
        "ip_huge_quaternion": _pose(x, y, (1e200, 1e200, 0.0, 0.0)),
        "ip_subnormal_quaternion": _pose(x, y, (1e-300, 0.0, 0.0, 0.0)),
        "ip_wrong_frame": _pose(x, y, frame="odom"),
        "ip_frame_10k": _pose(x, y, frame="m" * 10_000),
        "ip_off_map": _pose(500.0, -500.0),
        "ip_nan_covariance_off_map": _pose(1e6, 1e6, z=nan),
    }


# --- the probe ---------------------------------------------------------------------------------------------------
COUNTERS = ("frames_received", "frames_processed", "frames_malformed", "frames_dropped", "frames_localized",
            "frames_rejected", "frames_caught_up", "stamp_resets", "initialpose_accepted", "initialpose_rejected")


@dataclass
class Snapshot:
    """The node's counters from one diagnostics message."""

    counts: dict[str, int]
    categories: Counter
    failure: str = ""
    reason: str = ""
    last_stamp: tuple[int, int] = (0, 0)
    last_outcome: str = ""
    input_reliability: str = ""
    mode: str = ""
    status: str = ""

    @classmethod
    def from_values(cls, v: dict[str, str]) -> Snapshot:
        """Parse the localizer's KeyValues."""
        cats: Counter = Counter()
        for item in filter(None, v.get("malformed_categories", "").split(",")):
            k, _, n = item.partition("=")
            cats[k] = int(n)
        sec, _, nsec = v.get("last_stamp", "0.0").partition(".")
        return cls({k: int(v.get(k, 0)) for k in COUNTERS}, cats, v.get("failure", ""), v.get("reason", ""),
                   (int(sec), int(nsec or 0)), v.get("last_outcome", ""), v.get("input_reliability", ""),
                   v.get("mode", ""), v.get("status", ""))

    @property
    def received(self) -> int:
        """frames_received."""
        return self.counts["frames_received"]

    @property
    def done(self) -> int:
        """processed + malformed + dropped (= received when the node is idle and consistent)."""
        c = self.counts
        return c["frames_processed"] + c["frames_malformed"] + c["frames_dropped"]

    def order(self) -> int:
        """Grows with every event (every counter is monotonic): the newest snapshot has the largest."""
        return sum(self.counts.values())

    def minus(self, before: Snapshot) -> dict[str, Any]:
        """Counter deltas since before (categories as a dict of non-zero deltas)."""
        d: dict[str, Any] = {k: self.counts[k] - before.counts[k] for k in COUNTERS}
        d["categories"] = {k: n - before.categories.get(k, 0) for k, n in self.categories.items()
                           if n != before.categories.get(k, 0)}
        return d


def _latched_qos() -> QoSProfile:
    """Reliable, transient local, keep last 1 (the node's latched map)."""
    return QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Probe(Node):
    """Publishes clouds and /initialpose, calls relocalize; keeps the node's newest counters, per-frame outcomes,
    internal errors and poses."""

    def __init__(self, context: rclpy.Context, topics: dict[str, str]) -> None:
        """Publishers, subscriptions and the relocalize client."""
        super().__init__("fflogo_fuzz", context=context)
        self.cond = threading.Condition()
        self.snapshot: Snapshot | None = None
        self.outcomes: dict[tuple[int, int], tuple[str, str, str]] = {}  # last_stamp -> (last_outcome, reason, mode)
        self.internal_errors: dict[tuple[int, int], str] = {}
        self.poses: dict[int, np.ndarray] = {}  # stamp ns -> position
        self.map_received = False
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.cloud_pub = self.create_publisher(PointCloud2, topics["input"], QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        self.initial_pub = self.create_publisher(PoseWithCovarianceStamped, topics["initialpose"], 10)
        self.relocalize = self.create_client(Trigger, topics["relocalize"], qos_profile=deep)
        self.create_subscription(DiagnosticArray, topics["diagnostics"], self._on_diag, deep)
        self.create_subscription(PoseStamped, topics["pose"], self._on_pose, deep)
        self.create_subscription(PointCloud2, topics["map"], self._on_map, _latched_qos())

    def _on_diag(self, msg: DiagnosticArray) -> None:
        """Keep the newest snapshot, the outcome of the frame it reports and any internal error."""
        values = values_of(msg)
        if values is None:
            return
        snap = Snapshot.from_values(values)
        with self.cond:
            if snap.failure == INTERNAL:
                self.internal_errors[snap.last_stamp] = snap.reason
            if snap.last_outcome:
                self.outcomes[snap.last_stamp] = (snap.last_outcome, snap.reason, f"{snap.status}/{snap.mode}")
            if self.snapshot is None or snap.order() >= self.snapshot.order():
                self.snapshot = snap
            self.cond.notify_all()

    def _on_pose(self, msg: PoseStamped) -> None:
        """Keep the pose's position by its stamp."""
        p = msg.pose.position
        with self.cond:
            self.poses[stamp_to_ns(msg.header.stamp)] = np.array([p.x, p.y, p.z])

    def _on_map(self, _msg: PointCloud2) -> None:
        """Note that the latched map arrived."""
        with self.cond:
            self.map_received = True
            self.cond.notify_all()

    wait_for = Recorder.wait_for  # on self.cond, as the replay's recorder

    def current(self) -> Snapshot:
        """The newest snapshot (the node must have published one)."""
        with self.cond:
            assert self.snapshot is not None
            return self.snapshot


# --- node process ------------------------------------------------------------------------------------------------
def params_file(params: Path | None) -> Path:
    """The parameters file to hand the node."""
    if params is not None:
        return Path(params)
    if REPO_PARAMS.is_file():
        return REPO_PARAMS
    from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415

    return Path(get_package_share_directory("fflogo_ros")) / "config" / "localizer.yaml"


def _flat_params(params: Path) -> dict[str, Any]:
    """The node's parameters in a params file, flattened to dotted names."""
    out: dict[str, Any] = {}

    def walk(prefix: str, d: dict[str, Any]) -> None:
        for k, v in d.items():
            if isinstance(v, dict):
                walk(f"{prefix}{k}.", v)
            else:
                out[f"{prefix}{k}"] = v
    walk("", node_values(params))
    return out


def node_settings(params: Path, overrides: dict[str, str]) -> dict[str, Any]:
    """Topics, frames and the input reliability setting the node will use (defaults, params file, overrides)."""
    from .params import NODE_PARAMS  # noqa: PLC0415

    values = {p.name: p.default for p in NODE_PARAMS}
    values.update(_flat_params(params))
    values.update({k: v.strip('"') for k, v in overrides.items()})
    topics = {k.split(".", 1)[1]: str(v) for k, v in values.items() if k.startswith("topics.")}
    topics["relocalize"] = str(values.get("services.relocalize", "/fflogo/relocalize"))
    return {"topics": topics, "sensor_frame": str(values.get("sensor_frame", "camera_optical")),
            "base_frame": str(values.get("base_frame", "base_link")),
            "reliability": str(values.get("input_qos.reliability", "auto"))}


def node_command(cfg: FuzzConfig, drive: bagio.Drive, params: Path) -> list[str]:
    """The node's command line: params file, the drive's map and extrinsic, overrides."""
    cmd = list(cfg.node_cmd or [sys.executable, "-m", "fflogo_ros.node"])
    sets: dict[str, str] = {}
    if drive.map_path is not None:
        sets["map_path"] = str(drive.map_path.resolve())
    if drive.extrinsic is not None:
        xyz, rpy = drive.extrinsic
        sets["extrinsic.xyz"] = json.dumps(xyz)
        sets["extrinsic.rpy"] = json.dumps(rpy)
    sets.update(cfg.overrides)
    args = ["--ros-args", "--params-file", str(params)]
    for k, v in sets.items():
        args += ["-p", f"{k}:={v}"]
    return cmd + args


def rss_bytes(pid: int) -> int:
    """Resident set size of a process (psutil when installed, else /proc/<pid>/status VmRSS)."""
    try:
        import psutil  # noqa: PLC0415

        return int(psutil.Process(pid).memory_info().rss)
    except ImportError:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"no RSS for pid {pid}")


def _extrinsic_matrix(drive: bagio.Drive) -> np.ndarray | None:
    """T_base_sensor of the drive (its JSON's matrix, else from xyz/rpy)."""
    ext = drive.meta.get("extrinsic") if isinstance(drive.meta.get("extrinsic"), dict) else {}
    if "T_base_camera" in ext:
        return np.asarray(ext["T_base_camera"], dtype=np.float64)
    if drive.extrinsic is None:
        return None
    from scipy.spatial.transform import Rotation  # noqa: PLC0415

    xyz, rpy = drive.extrinsic
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    T[:3, 3] = xyz
    return T


# --- the plan ----------------------------------------------------------------------------------------------------
@dataclass
class Step:
    """One unit of the plan: a lockstep cloud, a burst, an /initialpose attack or a relocalize burst."""

    kind: str  # "cloud", "burst", "initialpose", "relocalize"
    category: str = ""
    members: list[str] = field(default_factory=list)  # a burst's categories (GOOD = a plain drive frame)
    rate: float | None = None  # a burst's publish rate (Hz); None: FuzzConfig.rate

    @property
    def size(self) -> int:
        """Messages this step sends."""
        return {"burst": len(self.members), "relocalize": RELOCALIZE_BURST}.get(self.kind, 1)


def make_plan(cfg: FuzzConfig, cats: dict[str, CloudCategory], ip_names: list[str],
              rng: np.random.Generator) -> tuple[list[Step], list[Step]]:
    """(coverage round, random part): every category once (each hostile cloud followed by a good frame), every
    /initialpose attack, a relocalize burst followed by a sensor-rate stream (exercises the catch-up), a mixed burst,
    a burst of huge clouds and a catch-up stream with huge clouds (the peak working set, before the RSS baseline);
    then random steps until the hostile phase has cfg.messages messages."""
    single = [c for c in cats.values() if not c.huge]
    huge = [c for c in cats.values() if c.huge]
    bursty = [c.name for c in cats.values() if c.burst]

    def burst(catch_up: bool = False, huge_every: int = 0) -> Step:
        # catch_up: a sensor-rate stream (15 Hz, 3 s) right after a relocalize, so that frames keep arriving (and are
        # dropped, then tracked by the catch-up) while the global searches run
        size = CATCH_UP_FRAMES if catch_up else int(rng.integers(10, 41))
        members = [GOOD if rng.random() < 0.5 else bursty[int(rng.integers(len(bursty)))] for _ in range(size)]
        if catch_up:
            members[0] = GOOD
        if huge:  # drive frames as 1280x720 clouds: every huge_every-th member, else at the huge share
            members = [huge[0].name if m == GOOD and ((huge_every and i % huge_every == 1) or rng.random() < cfg.huge_share)
                       else m for i, m in enumerate(members)]
        return Step("burst", members=members, rate=CATCH_UP_RATE if catch_up else None)

    coverage: list[Step] = []
    for c in [single[i] for i in rng.permutation(len(single))] + huge:
        coverage += [Step("cloud", c.name), Step("cloud", GOOD)]
    coverage += [Step("initialpose", n) for n in ip_names]
    coverage += [Step("relocalize"), burst(catch_up=True), Step("cloud", GOOD), burst(), Step("cloud", GOOD)]
    if huge:  # the heaviest steps once before the RSS baseline: huge clouds in a burst and in the catch-up backlog
        coverage += [Step("burst", members=[huge[0].name if i % 4 == 0 else GOOD for i in range(20)]),
                     Step("cloud", GOOD), Step("relocalize"), burst(catch_up=True, huge_every=6), Step("cloud", GOOD)]
    left = cfg.messages - sum(s.size for s in coverage)
    # step kinds by probability, so that each gets its share of the messages (share / size per step)
    shares = {"burst": (cfg.burst_share, 25.0), "relocalize": (cfg.relocalize_share, RELOCALIZE_BURST),
              "initialpose": (cfg.initialpose_share, 1.0), "huge": (cfg.huge_share if huge else 0.0, 1.0)}
    rest = max(1.0 - sum(s for s, _ in shares.values()), 0.0)
    kinds = list(shares) + ["single"]
    weights = np.array([s / n for s, n in shares.values()] + [rest])
    weights = weights / weights.sum()
    hostile = [c.name for c in single]
    main: list[Step] = []
    while left > 0:
        kind = kinds[int(rng.choice(len(kinds), p=weights))]
        if kind == "burst":
            step = burst()
        elif kind == "relocalize":
            step = Step("relocalize")
        elif kind == "initialpose":
            step = Step("initialpose", ip_names[int(rng.integers(len(ip_names)))])
        elif kind == "huge":
            step = Step("cloud", huge[int(rng.integers(len(huge)))].name)
        elif rng.random() < cfg.good_share:
            step = Step("cloud", GOOD)
        else:
            step = Step("cloud", hostile[int(rng.integers(len(hostile)))])
        main.append(step)
        left -= step.size
        if kind == "relocalize" and rng.random() < 0.5:  # a burst while the global search runs: the catch-up
            main.append(burst(catch_up=True))
            left -= main[-1].size
    return coverage, main


# --- the run -----------------------------------------------------------------------------------------------------
@dataclass
class CategoryStats:
    """What happened to one category's messages."""

    expected: str
    sent: int = 0
    as_expected: int = 0
    other: Counter = field(default_factory=Counter)  # observed outcome -> count (lockstep)
    burst_sent: int = 0
    burst_attributed: int = 0  # burst frames whose own diagnostics showed the expected outcome
    burst_wrong: Counter = field(default_factory=Counter)  # burst frames whose diagnostics showed another outcome


class Fuzzer:
    """Runs one fuzz session against a node subprocess and returns the report (see run())."""

    def __init__(self, cfg: FuzzConfig, progress: Callable[[int], None] | None = None,
                 on_total: Callable[[int], None] | None = None) -> None:
        """Set up the categories; nothing starts until run(). progress(n): n more messages sent; on_total(n): the
        number of messages the session will send, once planned."""
        self.cfg = cfg
        self.progress = progress or (lambda n: None)
        self.on_total = on_total or (lambda n: None)
        self.rng = np.random.default_rng(cfg.seed)
        self.cats = cloud_categories()
        self.stats: dict[str, CategoryStats] = {k: CategoryStats(c.expected) for k, c in self.cats.items()}
        self.stats[GOOD] = CategoryStats(VALID)
        self.mismatches: list[str] = []
        self.mismatch_count = 0
        self.sent_stamps: Counter = Counter()
        self.burst_log: list[dict[str, Any]] = []
        self.ip_sent: Counter = Counter()
        self.reloc = {"bursts": 0, "calls": 0, "answered": 0, "succeeded": 0}
        self.rss: list[tuple[int, int]] = []  # (messages sent, RSS bytes)
        self.sent_total = 0
        self.clouds_sent = 0
        self.last_ns: int | None = None
        self.late_arrivals = 0  # burst frames that reached the node after the burst's idle wait (counted in lockstep)

    # --- helpers ---------------------------------------------------------------------------------------------------
    def _mismatch(self, text: str) -> None:
        """Record a mismatch (the first 200 verbatim)."""
        self.mismatch_count += 1
        if len(self.mismatches) < 200:
            self.mismatches.append(text)
        log.warning("mismatch: %s", text)

    def _build(self, name: str, stamp_ns: int) -> Built:
        """The message of category name (GOOD: the plain drive frame) for the current drive frame."""
        frame = self.drive.current()
        if name == GOOD:
            t = _time(stamp_ns)
            return restamp_raw(frame.raw, t.sec, t.nanosec)
        ctx = Ctx(frame, stamp_ns, self.last_ns, time.time(), self.rng, self.kit)
        return self.cats[name].build(ctx)

    def _next(self, name: str) -> tuple[Built, tuple[int, int]]:
        """Build the next message of category name (a drive frame for GOOD and good-slot categories); with its
        header stamp as sent (sec, nanosec: not normalised, as the node's diagnostics report it)."""
        slot = GOOD_SLOT if name == GOOD else self.cats[name].slot
        if slot == GOOD_SLOT:
            self.drive.next()
            stamp = self.clock.good()
        else:
            stamp = self.clock.extra()
        msg = self._build(name, stamp)
        if isinstance(msg, bytes):
            key = struct.unpack_from("<iI", msg, 4) if len(msg) >= 12 else (0, 0)
        else:
            key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        return msg, (int(key[0]), int(key[1]))

    def _publish(self, msg: Built) -> None:
        """Publish a message or raw CDR bytes on the input topic."""
        self.probe.cloud_pub.publish(msg)
        self.sent_total += 1
        self.clouds_sent += 1
        self.progress(1)

    def _alive(self) -> bool:
        """The node process is still running."""
        return self.proc.poll() is None

    def _sample_rss(self) -> None:
        """Record the node's RSS now."""
        try:
            self.rss.append((self.sent_total, rss_bytes(self.proc.pid)))
        except Exception as exc:  # noqa: BLE001 - a dead process has no RSS
            log.warning("RSS of pid %d: %s", self.proc.pid, exc)

    # --- steps -----------------------------------------------------------------------------------------------------
    def send_cloud(self, name: str) -> dict[str, Any]:
        """One cloud in lockstep; compare the node's counter deltas with the expected outcome."""
        cat = self.cats.get(name)
        if cat is not None and cat.needs_last and self.last_ns is None:
            self.send_cloud(GOOD)  # stamp attacks relative to the last parsed frame need it known
        expected = VALID if cat is None else cat.expected
        msg, key = self._next(name)
        stamp = key[0] * NS + key[1]
        self.sent_stamps[key] += 1
        st = self.stats[name]
        st.sent += 1
        before = self.probe.current()
        self._publish(msg)
        if expected == NOT_RECEIVED:
            time.sleep(self.cfg.absent_wait)
            answered = True
        else:
            fresh = self.sent_stamps[key] == 1  # no other message had this stamp: the node's diagnostics name it

            def handled() -> bool:  # received and handled (deltas, so that an earlier imbalance does not fool it)
                s = self.probe.snapshot
                d_received = s.received - before.received
                if d_received <= 0 or s.done - before.done < d_received:
                    return False
                # the node reports every handled frame by its stamp: wait for this one's report (a late frame of the
                # last burst, from a reliable repair, could otherwise pass for it)
                return not fresh or key in self.probe.outcomes

            answered = self.probe.wait_for(lambda: (not self._alive()) or handled(), self.cfg.frame_timeout)
        after = self.probe.current()
        d = after.minus(before)
        with self.probe.cond:
            internal = self.probe.internal_errors.get(key)
        if internal is not None:  # the node's diagnostics for this frame's stamp said 'internal error'
            observed = "internal_error"
        elif d["frames_received"] == 0:
            observed = NOT_RECEIVED if answered else "unanswered"
        elif d["frames_received"] == 1 and d["frames_malformed"] == 1 and d["frames_processed"] == 0 \
                and len(d["categories"]) == 1 and d["frames_dropped"] == 0:
            observed = next(iter(d["categories"]))
        elif d["frames_received"] == 1 and d["frames_processed"] == 1 and d["frames_malformed"] == 0 \
                and d["frames_dropped"] == 0:
            observed = VALID
        elif d["frames_received"] > 1 and self.sent_stamps[key] == 1 and key in self.probe.outcomes \
                and after.done - before.done == d["frames_received"]:
            outcome, reason, _ = self.probe.outcomes[key]  # this frame by its own diagnostics
            observed = reason if outcome == "malformed" else VALID if outcome == "processed" else outcome
            self.late_arrivals += d["frames_received"] - 1
            log.info("%d late frame(s) of the last burst arrived with %s", d["frames_received"] - 1, name)
        else:
            observed = "inconsistent"
        if observed == expected:
            st.as_expected += 1
        else:
            st.other[observed] += 1
            self._mismatch(f"{name}: expected {expected}, observed {observed} (stamp {key}, deltas "
                           f"{ {k: v for k, v in d.items() if v} }{', internal error: ' + internal if internal else ''})")
        if cat is not None and cat.resets and observed == VALID and d["stamp_resets"] != 1:
            self._mismatch(f"{name}: expected a clock reset (stamp_resets + 1), got {d['stamp_resets']:+d}")
        if observed == VALID:
            self.last_ns = stamp  # the node's last parsed frame now
        elif observed in ("internal_error", "inconsistent", "unanswered"):
            self.last_ns = None  # whether the node parsed it is not known
        return {"observed": observed, "deltas": d, "stamp": stamp}

    def send_burst(self, members: list[str], rate: float | None = None) -> None:
        """Clouds at rate (None: cfg.rate) without waiting; then wait until the node is idle and check the aggregate
        and, where the node's diagnostics name a frame, the frame."""
        before = self.probe.current()
        at_message = self.sent_total
        rate = self.cfg.rate if rate is None else rate
        period = 1.0 / rate if rate > 0 else 0.0
        sent: list[tuple[str, tuple[int, int]]] = []
        t_next = time.monotonic()
        for name in members:
            msg, key = self._next(name)
            self.sent_stamps[key] += 1
            sent.append((name, key))
            self.stats[name].sent += 1
            self.stats[name].burst_sent += 1
            if period:
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                t_next = max(t_next + period, time.monotonic() - period)
            self._publish(msg)
        after = self._wait_idle(before)
        self.last_ns = None  # which of the burst's frames the node parsed last is not known
        d = after.minus(before)
        expected = Counter(self.stats[n].expected for n, _ in sent)
        problems = []
        if d["frames_received"] > len(sent):
            problems.append(f"received {d['frames_received']} > sent {len(sent)}")
        done = d["frames_processed"] + d["frames_malformed"] + d["frames_dropped"]
        if done != d["frames_received"]:
            problems.append(f"processed {d['frames_processed']} + malformed {d['frames_malformed']} + dropped "
                            f"{d['frames_dropped']} != received {d['frames_received']}")
        for c, n in d["categories"].items():
            if n > expected.get(c, 0):
                problems.append(f"malformed {c} counted {n} > sent {expected.get(c, 0)}")
        if d["frames_processed"] > expected.get(VALID, 0):
            problems.append(f"processed {d['frames_processed']} > valid sent {expected.get(VALID, 0)}")
        # frame by frame, where the node's per-frame diagnostics name the frame's (unique) stamp
        with self.probe.cond:
            outcomes = {k: self.probe.outcomes.get(k) for _, k in sent}
            internal = {k: self.probe.internal_errors.get(k) for _, k in sent}
        for name, key in sent:
            st = self.stats[name]
            if internal[key] is not None:
                problems.append(f"{name} at {key}: internal error {internal[key]}")
                st.burst_wrong["internal_error"] += 1
                continue
            if outcomes[key] is None or self.sent_stamps[key] > 1:
                continue
            outcome, reason, _mode = outcomes[key]
            seen = reason if outcome == "malformed" else VALID if outcome == "processed" else outcome
            if outcome in ("caught_up", "confirm_search") and st.expected == VALID:
                seen = VALID  # dropped while a global search ran, tracked or searched afterwards
            if seen == st.expected:
                st.burst_attributed += 1
            else:
                st.burst_wrong[seen] += 1
                problems.append(f"{name} at {key}: expected {st.expected}, the node's diagnostics say {outcome} {reason!r}")
        trace = []  # what the node's per-frame diagnostics say of each frame ('-': none, i.e. dropped or lost)
        for name, key in sent:
            o = outcomes[key]
            trace.append(f"{name}:" + ("-" if o is None else o[0] + "/" + (o[1] if o[0] == "malformed" else o[2])))
        row = {"at_message": at_message, "sent": len(sent), **{k: v for k, v in d.items() if k != "categories"},
               "categories": d["categories"],
               "lost_before_node": len(sent) - d["frames_received"], "problems": problems, "frames": trace}
        self.burst_log.append(row)
        for p in problems:
            self._mismatch(f"burst {len(self.burst_log)}: {p}")

    def _wait_idle(self, before: Snapshot, settle: float = 1.0, timeout: float = 120.0) -> Snapshot:
        """Wait until every received frame is handled and nothing changed for settle seconds."""
        deadline = time.monotonic() + timeout
        last_order, since = -1, time.monotonic()
        while time.monotonic() < deadline and self._alive():
            s = self.probe.current()
            if s.order() != last_order:
                last_order, since = s.order(), time.monotonic()
            elif s.done >= s.received and time.monotonic() - since >= settle:
                return s
            time.sleep(0.05)
        return self.probe.current()

    def send_initialpose(self, name: str) -> None:
        """One /initialpose attack (its rejection is read from the node log at the end)."""
        self.probe.initial_pub.publish(self.initialposes[name])
        self.ip_sent[name] += 1
        self.sent_total += 1
        self.progress(1)
        time.sleep(0.01)

    def send_relocalize_burst(self) -> None:
        """RELOCALIZE_BURST relocalize calls at once; every one must be answered with success."""
        futures = [self.probe.relocalize.call_async(Trigger.Request()) for _ in range(RELOCALIZE_BURST)]
        self.sent_total += RELOCALIZE_BURST
        self.progress(RELOCALIZE_BURST)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not all(f.done() for f in futures):
            time.sleep(0.02)
        done = [f for f in futures if f.done()]
        ok = sum(1 for f in done if f.result() is not None and f.result().success)
        self.reloc["bursts"] += 1
        self.reloc["calls"] += RELOCALIZE_BURST
        self.reloc["answered"] += len(done)
        self.reloc["succeeded"] += ok
        if ok < RELOCALIZE_BURST:
            self._mismatch(f"relocalize burst {self.reloc['bursts']}: {len(done)} of {RELOCALIZE_BURST} answered, {ok} succeeded")
        for f in futures:
            if not f.done():
                f.cancel()

    def run_step(self, step: Step) -> None:
        """Send one step of the plan."""
        if step.kind == "cloud":
            self.send_cloud(step.category)
        elif step.kind == "burst":
            self.send_burst(step.members, step.rate)
        elif step.kind == "initialpose":
            self.send_initialpose(step.category)
        else:
            self.send_relocalize_burst()

    # --- session ---------------------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Start the node, send warm-up, hostile phase and final frames, stop it; return the report."""
        cfg = self.cfg
        t_start = time.monotonic()
        self.drive = Drive(cfg.bag, cfg.max_drive_frames)
        params = params_file(cfg.params)
        settings = node_settings(params, cfg.overrides)
        self.kit = Kit(settings["sensor_frame"], settings["base_frame"], _extrinsic_matrix(self.drive.drive))
        if self.kit.T_base_sensor is None:
            self.cats.pop("frame_base_link", None)
        gt0 = self.drive.frames[0].gt
        self.initialposes = initialpose_attacks(*(gt0[:2, 3] if gt0 is not None else (1.0, 1.0)))
        coverage, main = make_plan(cfg, self.cats, list(self.initialposes), self.rng)
        total_msgs = cfg.warmup_frames + sum(s.size for s in coverage + main) + cfg.final_frames
        self.on_total(total_msgs)
        total_msgs += 100  # + the good frames sent before stamp attacks that need the last parsed stamp known
        # every message advances the stamps by at most 0.1 s: starting that far back keeps them all in the past
        self.clock = StampClock(time.time_ns() - total_msgs * NS // 10 - 10 * NS)
        domain = cfg.domain_id if cfg.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID") or
                                                                     random.SystemRandom().randint(10, 100))
        env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        cfg.out.mkdir(parents=True, exist_ok=True)
        cmd = node_command(cfg, self.drive.drive, params)
        log.info("fuzz: %d hostile-phase messages (coverage %d, random %d), seed %d, domain %d; node: %s",
                 sum(s.size for s in coverage + main), sum(s.size for s in coverage), sum(s.size for s in main),
                 cfg.seed, domain, " ".join(cmd))
        ctx = rclpy.Context()
        # not sys.argv: the node's `-p NAME:=VALUE` overrides there would read as (deprecated) remap rules of this process
        rclpy.init(args=sys.argv[:1], context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.probe = Probe(ctx, settings["topics"])
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(self.probe)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        log_path = cfg.out / "node.log"
        phases: dict[str, float] = {}
        crash = ""
        final: dict[str, Any] = {}
        returncode: int | None = None
        with log_path.open("w") as node_log:
            self.proc = subprocess.Popen(cmd, env=env, stdout=node_log, stderr=subprocess.STDOUT)
            try:
                self._wait_ready(settings, log_path)
                phases["startup_s"] = time.monotonic() - t_start
                for _ in range(cfg.warmup_frames):
                    self.send_cloud(GOOD)
                for step in coverage:
                    self._guard()
                    self.run_step(step)
                self._sample_rss()  # the baseline: after every category (a huge cloud, bursts) went through once
                phases["coverage_s"] = time.monotonic() - t_start - phases["startup_s"]
                next_sample = self.sent_total + 500
                for step in main:
                    self._guard()
                    self.run_step(step)
                    if self.sent_total >= next_sample:
                        self._sample_rss()
                        next_sample = self.sent_total + 500
                        s = self.probe.current()
                        log.info("fuzz: %d sent; node received %d processed %d malformed %d dropped %d; RSS %.0f MB; "
                                 "%d mismatches", self.sent_total, s.received, s.counts["frames_processed"],
                                 s.counts["frames_malformed"], s.counts["frames_dropped"], self.rss[-1][1] / 2**20,
                                 self.mismatch_count)
                self._guard()
                final = self._final_frames()
                self._sample_rss()
                time.sleep(1.2)  # the periodic diagnostics after the last frame
            except NodeDied as exc:
                crash = str(exc)
                log.error("%s", crash)
            finally:
                alive = self._alive()
                if not alive and not crash:
                    crash = f"node exited with {self.proc.returncode} during the run"
                returncode = stop_node(self.proc)
                counters = self.probe.snapshot
                executor.shutdown(timeout_sec=2.0)
                spinner.join(timeout=5.0)
                self.probe.destroy_node()
                rclpy.shutdown(context=ctx)
        return self._report(log_path, counters, final, crash, returncode, phases, time.monotonic() - t_start,
                            coverage, main, cmd)

    def _guard(self) -> None:
        """NodeDied when the node process has exited."""
        if not self._alive():
            raise NodeDied(f"node exited with {self.proc.returncode} during the run (after {self.sent_total} messages)")

    def _wait_ready(self, settings: dict[str, Any], log_path: Path) -> None:
        """Wait for the node's diagnostics, latched map, input subscription and relocalize service."""
        wanted = "best_effort" if settings["reliability"] == "best_effort" else "reliable"
        p = self.probe
        ready = p.wait_for(lambda: (not self._alive()) or (
            p.snapshot is not None and p.map_received and p.cloud_pub.get_subscription_count() > 0
            and p.snapshot.input_reliability == wanted), self.cfg.startup_timeout)
        if not self._alive() or not ready or not p.relocalize.wait_for_service(timeout_sec=10.0):
            raise RuntimeError(f"localizer node {'exited with ' + str(self.proc.returncode) if not self._alive() else 'not ready'}"
                               f"; log {log_path}:\n{log_path.read_text()[-3000:]}")

    def _final_frames(self) -> dict[str, Any]:
        """Good frames in lockstep; how many were accepted, and how near the ground truth."""
        accepted, stamps = 0, []
        for _ in range(self.cfg.final_frames):
            r = self.send_cloud(GOOD)
            stamps.append((r["stamp"], self.drive.current()))
            accepted += int(r["deltas"]["frames_localized"] >= 1)
        time.sleep(0.5)  # the last poses in flight
        errors = []
        with self.probe.cond:
            for stamp, frame in stamps:
                pos = self.probe.poses.get(stamp)
                if pos is not None and frame.gt is not None:
                    errors.append(float(np.linalg.norm(pos - frame.gt[:3, 3])))
        near = sum(e < MIN_FINAL_TE_M for e in errors)
        return {"sent": len(stamps), "accepted": accepted, "posed_with_gt": len(errors), "near_gt": near,
                "te_median_m": float(np.median(errors)) if errors else None,
                "te_max_m": float(np.max(errors)) if errors else None,
                "localized_share": near / len(stamps) if stamps else 0.0}

    # --- report ----------------------------------------------------------------------------------------------------
    def _report(self, log_path: Path, counters: Snapshot | None, final: dict[str, Any], crash: str,
                returncode: int | None, phases: dict[str, float], duration: float, coverage: list[Step],
                main: list[Step], cmd: list[str]) -> dict[str, Any]:
        """The summary dict, with the pass/fail reasons."""
        cfg = self.cfg
        text = log_path.read_text(errors="replace")
        lines = text.splitlines()
        uncaught = [ln for ln in lines if "frame failed" in ln or "Traceback" in ln or "Exception in thread" in ln]
        # the node's own counters (its warnings about them are throttled)
        ip_rejected = counters.counts["initialpose_rejected"] if counters is not None else 0
        ip_accepted = counters.counts["initialpose_accepted"] if counters is not None else 0
        with self.probe.cond:
            internal = dict(self.probe.internal_errors)
        c = counters
        accounting: dict[str, Any] = {}
        if c is not None:
            accounting = {**c.counts, "malformed_categories": dict(sorted(c.categories.items())),
                          "balanced": c.received == c.done, "clouds_sent": self.clouds_sent}
        rss = {}
        if len(self.rss) >= 2:
            start, end = self.rss[0][1], self.rss[-1][1]
            rss = {"start_mb": start / 2**20, "end_mb": end / 2**20, "max_mb": max(r for _, r in self.rss) / 2**20,
                   "growth_pct": 100.0 * (end / start - 1.0), "samples": [(n, round(r / 2**20, 1)) for n, r in self.rss]}
        cats = {}
        for name, st in self.stats.items():
            cats[name] = {"expected": st.expected, "sent": st.sent, "as_expected": st.as_expected,
                          "other": dict(st.other), "burst_sent": st.burst_sent,
                          "burst_attributed": st.burst_attributed, "burst_wrong": dict(st.burst_wrong),
                          "note": self.cats[name].note if name in self.cats else ""}
        bursts = {"count": len(self.burst_log)}
        for k in ("sent", "frames_received", "frames_processed", "frames_malformed", "frames_dropped",
                  "frames_caught_up", "lost_before_node"):
            bursts[k] = sum(b[k] for b in self.burst_log)
        bursts["with_problems"] = sum(1 for b in self.burst_log if b["problems"])
        bursts["late_arrivals"] = self.late_arrivals
        ip_total = sum(self.ip_sent.values())
        failures = []
        if crash:
            failures.append(f"crash: {crash}")
        if returncode not in (0, None) and not crash:
            failures.append(f"node exit code {returncode} after SIGINT")
        if uncaught or internal:
            failures.append(f"uncaught exceptions: {len(uncaught)} log lines ('frame failed' / Traceback), "
                            f"{len(internal)} frames with failure 'internal error'")
        if self.mismatch_count:
            failures.append(f"{self.mismatch_count} messages not accounted as expected (see mismatches)")
        if c is not None and not accounting["balanced"]:
            failures.append(f"counters do not balance: received {c.received} != processed + malformed + dropped {c.done}")
        if c is not None and c.received > self.clouds_sent:
            failures.append(f"node received {c.received} clouds > {self.clouds_sent} sent")
        if ip_accepted or ip_rejected != ip_total:
            failures.append(f"/initialpose attacks: {ip_total} sent, {ip_rejected} rejected, {ip_accepted} accepted")
        if cfg.max_rss_growth >= 0 and rss and rss["growth_pct"] >= 100.0 * cfg.max_rss_growth:
            failures.append(f"RSS grew {rss['growth_pct']:.1f} % (>= {100 * cfg.max_rss_growth:.0f} %)")
        if not final or final["localized_share"] < cfg.min_final_localized:
            failures.append(f"final good frames: {final.get('near_gt', 0)} of {final.get('sent', cfg.final_frames)} "
                            f"localized (< {100 * cfg.min_final_localized:.0f} %)")
        return {
            "ok": not failures, "failures": failures,
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
            "node_command": cmd, "node_log": str(log_path), "node_returncode": returncode, "crash": crash,
            "duration_s": duration, "phases": phases,
            "messages": {"total_sent": self.sent_total, "clouds_sent": self.clouds_sent,
                         "hostile_phase": sum(s.size for s in coverage + main),
                         "coverage_round": sum(s.size for s in coverage), "warmup_frames": cfg.warmup_frames,
                         "final_frames": cfg.final_frames},
            "uncaught_exceptions": len(uncaught) + len(internal), "uncaught_lines": uncaught[:20],
            "internal_errors": {f"{k[0]}.{k[1]:09d}": v for k, v in list(internal.items())[:20]},
            "categories": cats, "bursts": bursts, "burst_rows": self.burst_log[:50],
            "commands": {"initialpose_sent": dict(self.ip_sent), "initialpose_rejected": ip_rejected,
                         "initialpose_accepted": ip_accepted, "relocalize": dict(self.reloc)},
            "counters": accounting, "rss": rss, "final_frames": final,
            "mismatch_count": self.mismatch_count, "mismatches": self.mismatches,
        }


class NodeDied(RuntimeError):
    """The node process exited during the fuzz."""


def run_fuzz(cfg: FuzzConfig, progress: Callable[[int], None] | None = None,
             on_total: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run one fuzz session; write cfg.out/fuzz_summary.json; return the report."""
    report = Fuzzer(cfg, progress, on_total).run()
    cfg.out.mkdir(parents=True, exist_ok=True)
    (cfg.out / "fuzz_summary.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    return report


def format_report(report: dict[str, Any]) -> str:
    """The report as a table per category, then bursts, commands, counters, RSS, final frames and the verdict."""
    rows = [f"{'category':<28} {'expected':<22} {'sent':>6} {'as exp.':>7} {'other':<26} {'burst':>5} {'b.attr':>6} {'b.wrong':<16}"]
    for name, c in sorted(report["categories"].items()):
        other = ",".join(f"{k}={v}" for k, v in c["other"].items()) or "-"
        wrong = ",".join(f"{k}={v}" for k, v in c["burst_wrong"].items()) or "-"
        rows.append(f"{name:<28} {c['expected']:<22} {c['sent']:>6} {c['as_expected']:>7} {other:<26} "
                    f"{c['burst_sent']:>5} {c['burst_attributed']:>6} {wrong:<16}")
    b = report["bursts"]
    rows.append("")
    rows.append(f"bursts: {b['count']}, {b['sent']} clouds sent, node received {b['frames_received']} "
                f"(lost before the node {b['lost_before_node']}), processed {b['frames_processed']}, malformed "
                f"{b['frames_malformed']}, dropped {b['frames_dropped']} (caught up {b['frames_caught_up']}); "
                f"{b['with_problems']} with problems; {b.get('late_arrivals', 0)} arrived after the burst's idle wait")
    cmd = report["commands"]
    rows.append(f"/initialpose attacks: {sum(cmd['initialpose_sent'].values())} sent, "
                f"{cmd['initialpose_rejected']} rejected, {cmd['initialpose_accepted']} accepted; "
                f"relocalize: {cmd['relocalize']['calls']} calls in {cmd['relocalize']['bursts']} bursts, "
                f"{cmd['relocalize']['answered']} answered, {cmd['relocalize']['succeeded']} succeeded")
    k = report["counters"]
    if k:
        rows.append(f"node counters: received {k['frames_received']} = processed {k['frames_processed']} + malformed "
                    f"{k['frames_malformed']} + dropped {k['frames_dropped']}: {'balanced' if k['balanced'] else 'NOT balanced'}"
                    f" (clouds sent {k['clouds_sent']}; localized {k['frames_localized']}, rejected {k['frames_rejected']}, "
                    f"caught up {k['frames_caught_up']}, clock resets {k['stamp_resets']})")
    r = report["rss"]
    if r:
        rows.append(f"node RSS: {r['start_mb']:.0f} MB after the warm-up -> {r['end_mb']:.0f} MB at the end "
                    f"({r['growth_pct']:+.1f} %), max {r['max_mb']:.0f} MB; samples (messages sent: MB) "
                    + " ".join(f"{n}:{mb:.0f}" for n, mb in r["samples"]))
    f = report["final_frames"]
    if f:
        te = f"TE median {f['te_median_m']:.3f} m, max {f['te_max_m']:.3f} m" if f["te_median_m"] is not None else "no poses"
        rows.append(f"final good frames: {f['accepted']}/{f['sent']} accepted, {f['near_gt']} within {MIN_FINAL_TE_M} m "
                    f"of the ground truth ({te})")
    m = report["messages"]
    rows.append(f"messages: {m['total_sent']} sent ({m['hostile_phase']} in the hostile phase, {m['clouds_sent']} "
                f"clouds); crashes {1 if report['crash'] else 0}, uncaught exceptions {report['uncaught_exceptions']}, "
                f"mismatches {report['mismatch_count']}; {report['duration_s']:.0f} s")
    rows.append("PASS" if report["ok"] else "FAIL: " + "; ".join(report["failures"]))
    return "\n".join(rows)
