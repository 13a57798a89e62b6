"""The free-space measurement behind the node's veto: true poses clear, wrong ones contradicted."""
from pathlib import Path

import numpy as np
import pytest

from fflogo_core.bench.free_space import main, measure, moved, rate
from fflogo_core.features.base import Cloud
from fflogo_core.verify import FreeSpaceView

KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "kitti_sl_dev"


def _wall(z: float, post: bool = False) -> np.ndarray:
    """A 6 x 4 m wall at depth z in a camera frame (x right, y down, z forward), 0.1 m grid; a post at 2 m optional."""
    x, y = np.meshgrid(np.arange(-3.0, 3.0, 0.1), np.arange(-2.0, 2.0, 0.1))
    pts = [np.c_[x.ravel(), y.ravel(), np.full(x.size, z)]]
    if post:
        py = np.arange(-1.0, 1.0, 0.1)
        pts.append(np.c_[np.full(py.size, 0.5), py, np.full(py.size, 2.0)])
    return np.vstack(pts)


def test_the_true_pose_is_clear_and_a_pose_that_sees_through_a_post_is_not() -> None:
    source = _wall(5.0)  # the camera saw the wall, nothing in front of it
    view = FreeSpaceView(Cloud(source, np.zeros_like(source)), 1.0)
    target = _wall(5.0, post=True)  # the map has a post in front of the wall: the camera would have seen it
    wall_only = _wall(5.0)
    assert rate(view, len(source), wall_only, np.eye(4), 0.1, 40.0) == 0.0
    assert rate(view, len(source), target, np.eye(4), 0.1, 40.0) > 0.005  # the post, in the camera's free space
    ahead = moved(np.eye(4), (0.0, 0.0, 1.0), 0.0)  # the camera placed 1 m nearer the wall than it was
    assert rate(view, len(source), wall_only, ahead, 0.1, 40.0) > 0.5  # the whole wall in front of what it saw
    assert rate(view, len(source), target, np.eye(4), 0.1, 1.0) == 0.0  # beyond --range nothing counts


@pytest.mark.skipif(not KITTI.is_dir(), reason="../shared/data/real/kitti_sl_dev absent")
def test_real_kitti_true_poses_are_mostly_clear_and_wrong_ones_contradicted(capsys: pytest.CaptureFixture[str]) -> None:
    rows = measure(str(KITTI), 0.3, 40.0)
    true = np.array([r.true for r in rows])
    wrong = np.array([r.wrong for r in rows])
    assert len(rows) == 17 and np.median(true) < 0.002 and np.median(wrong) > 0.01, (true, wrong)
    assert main([str(KITTI), "--voxel", "0.3"]) == 0 and "true pose: median" in capsys.readouterr().out


def test_a_missing_folder_is_one_clear_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main([str(tmp_path / "nowhere"), "--voxel", "0.3"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "no 3DCSR" in err and "Traceback" not in err
    (tmp_path / "kinect_lidar").mkdir()
    with pytest.raises(SystemExit) as e:
        main([str(tmp_path), "--voxel", "0.3"])
    assert e.value.code == 2 and "error:" in capsys.readouterr().err
