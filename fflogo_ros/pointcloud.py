"""sensor_msgs/PointCloud2 <-> numpy by field offsets and point_step (pure numpy, no sensor_msgs_py)."""
from __future__ import annotations

import array
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from fflogo_core.localization.localizer import decimation

# PointField datatype constant -> numpy scalar type (byte order applied from is_bigendian)
DATATYPES: dict[int, np.dtype] = {
    PointField.INT8: np.dtype(np.int8),
    PointField.UINT8: np.dtype(np.uint8),
    PointField.INT16: np.dtype(np.int16),
    PointField.UINT16: np.dtype(np.uint16),
    PointField.INT32: np.dtype(np.int32),
    PointField.UINT32: np.dtype(np.uint32),
    PointField.FLOAT32: np.dtype(np.float32),
    PointField.FLOAT64: np.dtype(np.float64),
}

# Categories of MalformedCloud, in the order the checks run.
MISSING_XYZ = "missing_xyz"
UNSUPPORTED_DATATYPE = "unsupported_datatype"
POINT_STEP_TOO_SMALL = "point_step_too_small"
BAD_ROW_STEP = "bad_row_step"
TRUNCATED = "truncated"
EMPTY = "empty"
NO_VALID_POINTS = "no_valid_points"
UNKNOWN_FRAME = "unknown_frame"
# header stamp checks of the node (fflogo_ros.stamps)
BAD_STAMP = "bad_stamp"
FUTURE_STAMP = "future_stamp"
OUT_OF_ORDER = "out_of_order"
CATEGORIES = (MISSING_XYZ, UNSUPPORTED_DATATYPE, POINT_STEP_TOO_SMALL, BAD_ROW_STEP, TRUNCATED, EMPTY,
              NO_VALID_POINTS, UNKNOWN_FRAME, BAD_STAMP, FUTURE_STAMP, OUT_OF_ORDER)


class MalformedCloud(ValueError):
    """A PointCloud2 that cannot be read; `category` is one of CATEGORIES."""

    def __init__(self, category: str, message: str) -> None:
        """Keep the category next to the human-readable message."""
        super().__init__(f"{category}: {message}")
        self.category = category


def _xyz_dtype(msg: Any) -> np.dtype:
    """Structured dtype that reads x, y, z at their offsets from one point_step-sized record."""
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise MalformedCloud(MISSING_XYZ, f"no field(s) {missing} in {sorted(fields)}")
    if int(msg.width) * int(msg.height) == 0:  # before any size arithmetic: point_step may be anything then
        raise MalformedCloud(EMPTY, f"cloud has {msg.width}x{msg.height} points")
    if int(msg.point_step) > len(msg.data):  # also keeps numpy's itemsize < 2^31
        raise MalformedCloud(TRUNCATED, f"point_step {msg.point_step} exceeds the {len(msg.data)} B of data")
    order = ">" if msg.is_bigendian else "<"
    formats, offsets = [], []
    for name in "xyz":
        f = fields[name]
        if f.datatype not in DATATYPES:
            raise MalformedCloud(UNSUPPORTED_DATATYPE, f"field {name!r} has datatype {f.datatype}")
        dt = DATATYPES[f.datatype].newbyteorder(order)
        if f.offset + dt.itemsize * max(int(f.count), 1) > msg.point_step:
            raise MalformedCloud(POINT_STEP_TOO_SMALL,
                                 f"field {name!r} at offset {f.offset} ({dt.itemsize} B) exceeds point_step {msg.point_step}")
        formats.append(dt)
        offsets.append(int(f.offset))
    return np.dtype({"names": list("xyz"), "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})


def _packed_records(msg: Any) -> np.ndarray:
    """The point records as one contiguous uint8 buffer of width*height*point_step bytes (row padding removed)."""
    width, height, step = int(msg.width), int(msg.height), int(msg.point_step)
    n = width * height
    if n == 0:
        raise MalformedCloud(EMPTY, f"cloud has {width}x{height} points")
    row_bytes = width * step
    row_step = int(msg.row_step) or row_bytes  # row_step 0: packed rows (some drivers leave it unset)
    if row_step < row_bytes:
        raise MalformedCloud(BAD_ROW_STEP, f"row_step {row_step} < width*point_step {row_bytes}")
    buf = np.frombuffer(msg.data, dtype=np.uint8) if len(msg.data) else np.zeros(0, np.uint8)
    needed = row_step * (height - 1) + row_bytes
    if buf.size < needed:
        raise MalformedCloud(TRUNCATED, f"data has {buf.size} B, layout needs {needed} B")
    if row_step == row_bytes:
        return buf[: n * step]
    rows = np.lib.stride_tricks.as_strided(buf, shape=(height, row_bytes), strides=(row_step, 1))
    return np.ascontiguousarray(rows).reshape(-1)


def cloud_to_xyz(msg: Any, drop_invalid: bool = True, max_pixels: int = 0) -> np.ndarray:
    """(N,3) float64 points of a PointCloud2; drop NaN/Inf/all-zero points; an organised cloud decimated to every k-th
    row and column first (localizer.decimation; max_pixels 0: all); raise MalformedCloud when unreadable."""
    dtype = _xyz_dtype(msg)
    records = _packed_records(msg).view(dtype)
    k = decimation(int(msg.height), int(msg.width), max_pixels)
    if k > 1:  # strided views of the wire records: only the kept pixels are read
        records = records.reshape(int(msg.height), int(msg.width))[::k, ::k].reshape(-1)
    cols = [records[name] for name in "xyz"]  # strided views in the wire type: no copy yet
    if drop_invalid:  # validity in the wire type, so that only the kept points are converted (35 % NaN at VGA)
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(cols[0]) & np.isfinite(cols[1]) & np.isfinite(cols[2])
            keep &= (cols[0] != 0) | (cols[1] != 0) | (cols[2] != 0)
        if not keep.any():
            raise MalformedCloud(NO_VALID_POINTS, f"all {len(records)} points are NaN/Inf/zero")
        cols = [c[keep] for c in cols]
    pts = np.empty((len(cols[0]), 3), dtype=np.float64)
    for i, c in enumerate(cols):
        pts[:, i] = c
    return pts


def to_time(stamp: Time | float | int | None) -> Time:
    """builtin_interfaces/Time from a Time, float seconds, integer nanoseconds or None (zero)."""
    if isinstance(stamp, Time):
        return stamp
    if stamp is None:
        return Time()
    if isinstance(stamp, (int, np.integer)):
        ns = int(stamp)
    else:
        ns = int(round(float(stamp) * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def xyz_to_cloud(points: np.ndarray, frame_id: str = "map", stamp: Time | float | int | None = None, *,
                 dtype: str = "float32", point_step: int | None = None, rgb: np.ndarray | None = None,
                 bigendian: bool = False, row_padding: int = 0) -> PointCloud2:
    """Build a PointCloud2 from (N,3) or organised (H,W,3) points: x,y,z (+ packed rgb float32), any point_step."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 2:
        pts = pts[None]
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise ValueError(f"expected (N,3) or (H,W,3) points, got {np.shape(points)}")
    height, width = pts.shape[:2]
    order = ">" if bigendian else "<"
    scalar = np.dtype(dtype).newbyteorder(order)
    datatype = {4: PointField.FLOAT32, 8: PointField.FLOAT64}[scalar.itemsize]
    names, formats, offsets = ["x", "y", "z"], [scalar] * 3, [0, scalar.itemsize, 2 * scalar.itemsize]
    used = 3 * scalar.itemsize
    fields = [PointField(name=n, offset=o, datatype=datatype, count=1) for n, o in zip(names, offsets)]
    if rgb is not None:
        names.append("rgb")
        formats.append(np.dtype(np.float32).newbyteorder(order))
        offsets.append(used)
        fields.append(PointField(name="rgb", offset=used, datatype=PointField.FLOAT32, count=1))
        used += 4
    step = point_step if point_step is not None else used + (-used % 4)
    if step < used:
        raise ValueError(f"point_step {step} smaller than the {used} B of fields")
    rec = np.zeros((height, width * step + row_padding), dtype=np.uint8)
    view = rec[:, : width * step].reshape(height, width, step)
    body = np.zeros((height, width), dtype=np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                                     "itemsize": step}))
    for i, n in enumerate("xyz"):
        body[n] = pts[..., i]
    if rgb is not None:
        body["rgb"] = pack_rgb(np.asarray(rgb).reshape(height, width, 3))
    view[:] = body.view(np.uint8).reshape(height, width, step)
    data = array.array("B")
    data.frombytes(rec.tobytes())
    msg = PointCloud2(header=Header(frame_id=frame_id, stamp=to_time(stamp)), height=height, width=width,
                      fields=fields, is_bigendian=bigendian, point_step=step, row_step=width * step + row_padding,
                      is_dense=bool(np.isfinite(pts).all()))
    msg.data = data  # array.array('B') takes the setter's fast path
    return msg


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """Pack 0-255 (or 0-1 float) RGB into the float32 bit pattern PCL and ZED use for the `rgb` field."""
    c = np.asarray(rgb)
    if c.dtype.kind == "f":
        c = np.clip(np.round(c * 255.0), 0, 255)
    c = c.astype(np.uint32)
    packed = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
    return packed.astype(np.uint32).view(np.float32)
