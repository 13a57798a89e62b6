"""Start-up errors users can act on: each bad parameter, params file or ROS argument exits 2 with one line naming
the parameter and what is allowed, and no traceback."""
from __future__ import annotations

from pathlib import Path

import pytest

from fflogo_ros import node as node_mod
from fflogo_ros.params import NODE_NAME

from test_ros_node import room_map


@pytest.fixture(scope="module")
def map_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small valid map."""
    return room_map(tmp_path_factory.mktemp("startup") / "room.pcd")


def _params(tmp_path: Path, map_path: Path, body: str) -> Path:
    """A params file for the node with map_path and the given extra YAML lines (under ros__parameters)."""
    path = tmp_path / "params.yaml"
    path.write_text(f"{NODE_NAME}:\n  ros__parameters:\n    map_path: {map_path}\n{body}")
    return path


def _run(capfd: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    """Exit code of main(argv) and what it wrote (both streams, file-descriptor level: rcutils logs from C)."""
    code = node_mod.main(["localizer", *argv])
    out, err = capfd.readouterr()
    return code, out + err


CASES = {
    "list for a float": ("    localizer:\n      frame_voxel: [0.1, 0.2]\n",
                         ["'localizer.frame_voxel' must be a finite number", "[0.1, 0.2]"]),
    "bool for a float": ("    localizer:\n      frame_voxel: true\n", ["'localizer.frame_voxel' must be a finite number", "True"]),
    "string for a float": ("    localizer:\n      frame_voxel: \"abc\"\n", ["'localizer.frame_voxel' must be a finite number", "'abc'"]),
    "unknown choice": ("    localizer:\n      tracking_refiner: \"gicp\"\n",
                       ["'localizer.tracking_refiner' must be one of ['ff_logo', 'icp', 'logo']", "'gicp'"]),
    "typo in a group": ("    localizer_typo:\n      frame_voxle: 0.1\n",
                        ["unknown parameter 'localizer_typo.frame_voxle'", "did you mean 'localizer.frame_voxel'"]),
    "typo in a name": ("    localizer:\n      frame_voxle: 0.1\n", ["'localizer.frame_voxle'", "did you mean 'localizer.frame_voxel'"]),
    "float for an int": ("    localizer:\n      min_frame_points: 80.5\n", ["'localizer.min_frame_points' must be an integer"]),
    "short vector": ("    extrinsic:\n      xyz: [0.1, 0.2]\n", ["'extrinsic.xyz' must be a list of 3 numbers"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_parameter_values_exit_2_naming_the_parameter(case: str, tmp_path: Path, map_path: Path,
                                                         capfd: pytest.CaptureFixture[str]) -> None:
    """Each bad value in a params file: exit 2, one line naming the parameter, the value and what is allowed."""
    body, expected = CASES[case]
    code, text = _run(capfd, ["--ros-args", "--params-file", str(_params(tmp_path, map_path, body))])
    assert code == node_mod.EXIT_PARAMS, text
    for fragment in expected:
        assert fragment in text, (fragment, text)
    assert "Traceback" not in text


def test_params_file_errors_exit_2_before_ros_starts(tmp_path: Path, map_path: Path,
                                                     capfd: pytest.CaptureFixture[str]) -> None:
    """A missing params file and a YAML syntax error are reported in one line each (rclpy.init would raise)."""
    code, text = _run(capfd, ["--ros-args", "--params-file", str(tmp_path / "missing.yaml")])
    assert code == node_mod.EXIT_PARAMS and "missing.yaml" in text and "No such file" in text, text
    assert "Traceback" not in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"{NODE_NAME}:\n  ros__parameters:\n    map_path: [unclosed\n")
    code, text = _run(capfd, ["--ros-args", "--params-file", str(bad)])
    assert code == node_mod.EXIT_PARAMS and "YAML syntax error at line" in text, text
    assert "Traceback" not in text
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("just a string\n")
    code, text = _run(capfd, ["--ros-args", "--params-file", str(scalar)])
    assert code == node_mod.EXIT_PARAMS and "expected a mapping" in text, text


def test_bad_ros_arguments_exit_2(capfd: pytest.CaptureFixture[str]) -> None:
    """A malformed -p argument fails in rclpy.init: exit 2 with one line, no traceback."""
    code, text = _run(capfd, ["--ros-args", "-p", "no_equals_sign"])
    assert code == node_mod.EXIT_PARAMS, text
    assert "Traceback" not in text


def test_other_nodes_in_the_params_file_are_fine(tmp_path: Path, map_path: Path) -> None:
    """A shared params file (nav2 style) may hold other nodes' parameters: only this node's names are checked.
    The node then starts; a bad map later in the same file would still exit 1 (checked: nonexistent map)."""
    path = tmp_path / "shared.yaml"
    path.write_text(f"amcl:\n  ros__parameters:\n    frame_voxle: 1\n{NODE_NAME}:\n  ros__parameters:\n"
                    f"    map_path: {tmp_path / 'none.pcd'}\n")
    assert node_mod.main(["localizer", "--ros-args", "--params-file", str(path)]) == node_mod.EXIT_MAP


class _Plain(node_mod.Node):
    """A node with the close() run() calls, and nothing else."""

    def __init__(self) -> None:
        """A bare node."""
        super().__init__("fflogo_run_probe")

    def close(self) -> None:
        """Nothing to release."""


class _ShutdownRace:
    """An executor whose spin() meets a context shut down under it (the Ctrl-C race), or an RCLError without one."""

    shut_down = True

    def add_node(self, node: node_mod.Node) -> None:
        """Accept the node."""

    def spin(self) -> None:
        """Shut the context down (when shut_down) and fail as rclpy's wait set does then."""
        if self.shut_down:
            node_mod.rclpy.shutdown()
        raise node_mod._rclpy.RCLError("failed to initialize wait set: the given context is not valid")


def test_ctrl_c_while_the_executor_builds_its_wait_set_is_a_clean_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    """The RCLError of a context shut down by Ctrl-C mid-spin exits 0; the same error with the context alive is raised."""
    monkeypatch.setattr(node_mod, "SingleThreadedExecutor", _ShutdownRace)
    assert node_mod.run(_Plain, ["localizer"]) == node_mod.EXIT_OK
    monkeypatch.setattr(_ShutdownRace, "shut_down", False)
    with pytest.raises(node_mod._rclpy.RCLError):
        node_mod.run(_Plain, ["localizer"])
