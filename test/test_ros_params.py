"""Node parameters: config/localizer.yaml in sync with the declarations, demo extrinsic, conversions."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import Pose

from fflogo_core.localization import LocalizerConfig
from fflogo_ros import params as P
from fflogo_ros.convert import covariance_to_msg, matrix_to_pose_msg, pose_msg_to_matrix
from fflogo_ros.initial_pose import floor_height

YAML = Path(__file__).resolve().parents[1] / "config" / "localizer.yaml"


def _flatten(d: dict, prefix: str = "") -> dict:
    """Nested ROS params dict -> dotted names (as rcl reads them)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def yaml_values() -> dict:
    """The flat parameters of config/localizer.yaml."""
    return _flatten(yaml.safe_load(YAML.read_text())[P.NODE_NAME]["ros__parameters"])


def test_yaml_is_generated_from_declarations() -> None:
    """config/localizer.yaml == render_yaml(): regenerate with `python -m fflogo_ros.params > config/localizer.yaml`."""
    assert YAML.read_text() == P.render_yaml(), "config/localizer.yaml is stale: python -m fflogo_ros.params > config/localizer.yaml"


def test_yaml_keys_declared_and_typed() -> None:
    """Every YAML key is a declared parameter (rclpy ignores undeclared ones silently) of the same type."""
    declared = {p.name: p.default for p in P.all_params()}
    values = yaml_values()
    assert set(values) <= set(declared), sorted(set(values) - set(declared))
    for name, value in values.items():
        assert type(value) is type(declared[name]), name
    assert all(p.description for p in P.all_params())


def test_yaml_matches_demo_robot_and_core_config() -> None:
    """The YAML's extrinsic is the simulated robot's camera; localizer.* builds a LocalizerConfig."""
    from fflogo_core.sim.robot import CAMERA_EXTRINSIC, CAMERA_RPY, CAMERA_XYZ

    values = yaml_values()
    assert values["extrinsic.xyz"] == list(CAMERA_XYZ)
    assert values["extrinsic.rpy"] == pytest.approx(list(CAMERA_RPY), abs=1e-12)
    assert values["map_path"] == "bags/demo/map.pcd"
    cfg = P.Settings(values).localizer_config()
    np.testing.assert_allclose(cfg.T_base_sensor, CAMERA_EXTRINSIC, atol=1e-12)
    default = LocalizerConfig()
    assert cfg.crop_radius == default.crop_radius and cfg.max_translation_std == default.max_translation_std == 0.025
    assert cfg.planar_max_tilt_deg == default.planar_max_tilt_deg and cfg.registration.weights_path is None


def test_stand_ins_and_int_for_float() -> None:
    """0 disables an optional gate; -1 is None where 0 is a value of its own (a length's "off"); int for float ok."""
    values = {p.name: p.default for p in P.all_params()}
    values.update({"localizer.planar_max_tilt_deg": 0.0, "localizer.crop_radius": 7, "localizer.max_translation_std": 0.2})
    cfg = P.Settings(values).localizer_config()
    assert cfg.planar_max_tilt_deg is None and cfg.crop_radius == 7.0 and isinstance(cfg.crop_radius, float)
    assert cfg.max_translation_std == 0.2
    values.update({"registration.depth_bias_noise_range": 0.0, "registration.go_max_range": -1.0,
                   "registration.feature_voxel_size": 0.0, "registration.mutual_topk": 0,
                   "localizer.max_translation_std": 0.0})
    cfg = P.Settings(values).localizer_config()
    reg = cfg.registration
    assert reg.depth_bias_noise_range == 0.0 and reg.depth_bias_noise_range_m == 0.0  # 0 = off, not "follow voxel"
    assert reg.go_max_range is None and reg.feature_voxel_size == 0.0
    assert reg.mutual_topk is None and cfg.max_translation_std is None  # a k or a gate of 0 means nothing: None
    from fflogo_core import RegistrationConfig

    assert all(getattr(RegistrationConfig(), name) is None for name in P.ZERO_IS_A_VALUE)  # no stale names
    values["extrinsic.xyz"] = [0.0, float("nan"), 0.0]
    with pytest.raises(ValueError, match="extrinsic.xyz"):
        P.Settings(values).localizer_config()


def test_pose_conversions() -> None:
    """Pose <-> matrix round trip; NaN and zero quaternions rejected; covariance layout."""
    from fflogo_core.geometry import random_rigid

    T = random_rigid(np.random.default_rng(1), 180.0, 5.0)
    np.testing.assert_allclose(pose_msg_to_matrix(matrix_to_pose_msg(T)), T, atol=1e-12)
    bad = Pose()
    bad.orientation.w = 0.0
    with pytest.raises(ValueError):
        pose_msg_to_matrix(bad)
    bad.orientation.w, bad.position.x = 1.0, float("nan")
    with pytest.raises(ValueError):
        pose_msg_to_matrix(bad)
    cov = np.diag(np.arange(1.0, 7.0))
    assert covariance_to_msg(cov)[7] == 2.0 and covariance_to_msg(None)[0] == -1.0


def test_floor_height_ignores_walls_and_tables() -> None:
    """Floor z under (x, y) from the lowest band of nearby map points."""
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-1, 1, (500, 2)), rng.normal(1.2, 0.01, 500)]
    table = np.c_[rng.uniform(-0.5, 0.5, (800, 2)), np.full(800, 2.0)]
    wall = np.c_[np.full(300, 0.6), rng.uniform(-1, 1, 300), rng.uniform(1.2, 4.0, 300)]
    pts = np.concatenate([floor, table, wall])
    assert abs(floor_height(pts, 0.0, 0.0, 0.75) - 1.2) < 0.02
    assert floor_height(pts, 50.0, 50.0, 0.75) is None
