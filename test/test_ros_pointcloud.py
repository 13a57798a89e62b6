"""PointCloud2 parser: every layout seen in the wild, and each malformed category."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField

from fflogo_ros import pointcloud as pc


def _points(n: int = 50, seed: int = 0) -> np.ndarray:
    """Random finite non-zero points."""
    return np.random.default_rng(seed).uniform(0.5, 5.0, size=(n, 3))


def _raw(fields: list[tuple[str, int, int]], step: int, records: np.ndarray, width: int, height: int = 1,
         bigendian: bool = False) -> PointCloud2:
    """A PointCloud2 from hand-made fields (name, offset, datatype) and a raw uint8 record buffer."""
    msg = PointCloud2(height=height, width=width, point_step=step, row_step=width * step, is_bigendian=bigendian,
                      fields=[PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in fields])
    msg.data = records.astype(np.uint8).tobytes()
    return msg


def test_roundtrip_unorganised_step16_rgb() -> None:
    """ZED-like x,y,z,rgb float32 with point_step 16 reads back exactly (at float32 precision)."""
    pts = _points()
    msg = pc.xyz_to_cloud(pts, "camera_optical", 1.5, rgb=np.full((len(pts), 3), 128, np.uint8))
    assert msg.point_step == 16 and msg.height == 1 and [f.name for f in msg.fields] == ["x", "y", "z", "rgb"]
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 500_000_000
    np.testing.assert_allclose(pc.cloud_to_xyz(msg), pts.astype(np.float32), rtol=0, atol=0)


def test_organised_with_nan_and_inf_dropped() -> None:
    """Organised (H>1) cloud with NaN/Inf invalid pixels keeps only the valid ones, in row-major order."""
    grid = _points(4 * 6).reshape(4, 6, 3)
    grid[0, 0] = np.nan
    grid[1, 2, 1] = np.inf
    grid[3, 5] = -np.inf
    msg = pc.xyz_to_cloud(grid, rgb=np.zeros((4, 6, 3)))
    assert msg.height == 4 and msg.width == 6 and not msg.is_dense
    out = pc.cloud_to_xyz(msg)
    flat = grid.reshape(-1, 3)
    keep = np.isfinite(flat).all(1)
    np.testing.assert_allclose(out, flat[keep].astype(np.float32))
    assert pc.cloud_to_xyz(msg, drop_invalid=False).shape == (24, 3)


def test_realsense_zero_points_dropped() -> None:
    """Organised RealSense-style cloud marks invalid pixels (0,0,0): they are dropped."""
    grid = _points(3 * 5).reshape(3, 5, 3)
    grid[1] = 0.0
    out = pc.cloud_to_xyz(pc.xyz_to_cloud(grid))
    assert out.shape == (10, 3)


def test_pcl_xyzrgb_point_step_32() -> None:
    """PCL XYZRGB layout: x,y,z at 0/4/8, padding, rgb at 16, point_step 32."""
    pts = _points(20).astype(np.float32)
    rec = np.zeros((20, 32), np.uint8)
    rec[:, 0:12] = pts.view(np.uint8).reshape(20, 12)
    rec[:, 16:20] = 7
    msg = _raw([("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 7)], 32, rec, 20)
    np.testing.assert_array_equal(pc.cloud_to_xyz(msg), pts)
    msg2 = pc.xyz_to_cloud(pts, point_step=32)
    np.testing.assert_array_equal(pc.cloud_to_xyz(msg2), pts)


def test_extra_fields_any_order() -> None:
    """x/y/z found by name whatever comes first (intensity, ring, then z, x, y)."""
    pts = _points(10).astype(np.float32)
    rec = np.zeros((10, 24), np.uint8)
    rec[:, 0:4] = np.full(10, 0.3, np.float32).view(np.uint8).reshape(10, 4)  # intensity
    rec[:, 4:6] = 9  # ring uint16
    rec[:, 8:12] = pts[:, 2:3].copy().view(np.uint8)
    rec[:, 12:16] = pts[:, 0:1].copy().view(np.uint8)
    rec[:, 16:20] = pts[:, 1:2].copy().view(np.uint8)
    fields = [("intensity", 0, 7), ("ring", 4, 4), ("z", 8, 7), ("x", 12, 7), ("y", 16, 7)]
    np.testing.assert_array_equal(pc.cloud_to_xyz(_raw(fields, 24, rec, 10)), pts)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_big_endian(dtype: str) -> None:
    """is_bigendian honoured for FLOAT32 and FLOAT64."""
    pts = _points()
    msg = pc.xyz_to_cloud(pts, dtype=dtype, bigendian=True, rgb=np.ones((len(pts), 3)))
    assert msg.is_bigendian
    size = np.dtype(dtype).itemsize
    first = np.frombuffer(bytes(msg.data[:size]), dtype=np.dtype(dtype).newbyteorder(">"))[0]
    assert first == pts.astype(dtype)[0, 0]
    np.testing.assert_array_equal(pc.cloud_to_xyz(msg), pts.astype(dtype))


def test_float64_fields_and_row_padding() -> None:
    """FLOAT64 x/y/z, point_step 24, organised with row padding (row_step > width*point_step)."""
    grid = _points(3 * 4).reshape(3, 4, 3)
    msg = pc.xyz_to_cloud(grid, dtype="float64", row_padding=8)
    assert msg.point_step == 24 and msg.row_step == 4 * 24 + 8
    assert all(f.datatype == PointField.FLOAT64 for f in msg.fields)
    np.testing.assert_array_equal(pc.cloud_to_xyz(msg), grid.reshape(-1, 3))


def test_row_step_zero_means_packed() -> None:
    """row_step 0 (left unset by some drivers) is read as packed rows."""
    msg = pc.xyz_to_cloud(_points(8).reshape(2, 4, 3))
    msg.row_step = 0
    assert pc.cloud_to_xyz(msg).shape == (8, 3)


def test_cdr_roundtrip() -> None:
    """A cloud survives rclpy CDR serialization (how the bag replay hands it over)."""
    pts = _points(100)
    msg = deserialize_message(serialize_message(pc.xyz_to_cloud(pts, "camera_optical", rgb=np.zeros((100, 3)))),
                              PointCloud2)
    np.testing.assert_allclose(pc.cloud_to_xyz(msg), pts, atol=1e-6)


def _category(msg: PointCloud2) -> str:
    """The MalformedCloud category the parser raises for msg."""
    with pytest.raises(pc.MalformedCloud) as info:
        pc.cloud_to_xyz(msg)
    assert info.value.category in pc.CATEGORIES
    return info.value.category


def test_missing_xyz() -> None:
    """No z field."""
    msg = pc.xyz_to_cloud(_points())
    msg.fields = [f for f in msg.fields if f.name != "z"]
    assert _category(msg) == pc.MISSING_XYZ


def test_point_step_too_small() -> None:
    """point_step smaller than the fields' extent."""
    msg = pc.xyz_to_cloud(_points())
    msg.point_step = 8
    assert _category(msg) == pc.POINT_STEP_TOO_SMALL


def test_truncated() -> None:
    """Fewer bytes than width*height*point_step."""
    msg = pc.xyz_to_cloud(_points(10))
    msg.data = bytes(msg.data[:-5])
    assert _category(msg) == pc.TRUNCATED
    msg = pc.xyz_to_cloud(_points(10))
    msg.width, msg.row_step = 11, 11 * msg.point_step
    assert _category(msg) == pc.TRUNCATED
    msg = pc.xyz_to_cloud(_points(10))
    msg.point_step = 2**31 + 16  # numpy cannot build such a record dtype ("integer won't fit into a C int")
    assert _category(msg) == pc.TRUNCATED


def test_empty_and_all_invalid() -> None:
    """Zero points declared, empty default message, and a cloud where every point is NaN/zero."""
    assert _category(PointCloud2(fields=pc.xyz_to_cloud(_points(1)).fields, point_step=12)) == pc.EMPTY
    grid = np.full((2, 3, 3), np.nan)
    grid[0, 0] = 0.0
    assert _category(pc.xyz_to_cloud(grid)) == pc.NO_VALID_POINTS
    assert _category(PointCloud2()) == pc.MISSING_XYZ


def test_unsupported_datatype_and_bad_row_step() -> None:
    """Unknown datatype code and row_step smaller than a row."""
    msg = pc.xyz_to_cloud(_points())
    msg.fields[0].datatype = 42
    assert _category(msg) == pc.UNSUPPORTED_DATATYPE
    msg = pc.xyz_to_cloud(_points().reshape(5, 10, 3))
    msg.row_step = msg.point_step * 3
    assert _category(msg) == pc.BAD_ROW_STEP


def test_to_time() -> None:
    """Stamps from float seconds and integer nanoseconds."""
    t = pc.to_time(2_000_000_123)
    assert (t.sec, t.nanosec) == (2, 123)
    t = pc.to_time(3.25)
    assert (t.sec, t.nanosec) == (3, 250_000_000)


def test_organised_cloud_decimated_to_every_kth_row_and_column() -> None:
    """max_pixels picks k (VGA 2, 720p 4) and the parser reads only those pixels, row padding and NaN handled."""
    from fflogo_core.localization.localizer import decimation

    assert [decimation(h, w, 80_000) for h, w in ((480, 640), (720, 1280), (376, 672), (90, 120), (1, 10**6))] == [2, 4, 2, 1, 1]
    assert decimation(480, 640, 0) == 1
    rng = np.random.default_rng(3)
    pts = rng.uniform(1.0, 5.0, (9, 10, 3))
    pts[0, 2] = np.nan  # a kept pixel (row 0, column 2) that is invalid
    msg = pc.xyz_to_cloud(pts, "cam", row_padding=12)
    got = pc.cloud_to_xyz(msg, max_pixels=25)  # k = 2: 5 x 5 pixels
    want = pts[::2, ::2].reshape(-1, 3)
    want = want[np.isfinite(want).all(axis=1)]
    np.testing.assert_allclose(got, want.astype(np.float32).astype(np.float64))
    assert len(pc.cloud_to_xyz(msg)) == 89  # max_pixels 0: every valid pixel
