"""Malformed PointCloud2 variants of a good cloud, one per MalformedCloud category (robustness tests, bags)."""
from __future__ import annotations

import copy

import numpy as np
from sensor_msgs.msg import PointCloud2

from . import pointcloud as pc

# Categories corrupt() can produce, in the order a malformed bag cycles through them.
# (OUT_OF_ORDER depends on the frame before: not a property of one message.)
KINDS = (pc.MISSING_XYZ, pc.POINT_STEP_TOO_SMALL, pc.TRUNCATED, pc.EMPTY, pc.NO_VALID_POINTS, pc.UNKNOWN_FRAME,
         pc.UNSUPPORTED_DATATYPE, pc.BAD_ROW_STEP, pc.BAD_STAMP, pc.FUTURE_STAMP)


def corrupt(msg: PointCloud2, kind: str) -> PointCloud2:
    """A copy of msg broken the way `kind` (a pointcloud category) names; header stamp kept."""
    m = copy.deepcopy(msg)
    if kind == pc.MISSING_XYZ:
        m.fields = [f for f in m.fields if f.name != "z"]
    elif kind == pc.POINT_STEP_TOO_SMALL:
        m.point_step = 8
    elif kind == pc.TRUNCATED:
        m.data = bytes(m.data[: len(m.data) // 3])
    elif kind == pc.EMPTY:
        m.width, m.height, m.row_step, m.data = 0, 0, 0, b""
    elif kind == pc.NO_VALID_POINTS:
        m = pc.xyz_to_cloud(np.full((max(m.height, 1), max(m.width, 1), 3), np.nan), m.header.frame_id, m.header.stamp)
    elif kind == pc.UNKNOWN_FRAME:
        m.header.frame_id = "not_a_known_frame"
    elif kind == pc.UNSUPPORTED_DATATYPE:
        next(f for f in m.fields if f.name == "y").datatype = 99
    elif kind == pc.BAD_ROW_STEP:
        m.row_step = max(m.point_step * m.width - 1, 1)
    elif kind == pc.BAD_STAMP:
        m.header.stamp.nanosec = 4_000_000_000  # not a normalised time
    elif kind == pc.FUTURE_STAMP:
        m.header.stamp.sec = 2**31 - 1  # 2038
    else:
        raise ValueError(f"unknown malformed kind {kind!r}; one of {KINDS}")
    return m
