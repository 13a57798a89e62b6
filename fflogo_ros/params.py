"""The node's ROS parameters: one table of names, defaults and descriptions, and their mapping onto LocalizerConfig."""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import yaml

from fflogo_core.config import RegistrationConfig, literal_choices
from fflogo_core.geometry import xyz_rpy_to_matrix
from fflogo_core.localization.config import LocalizerConfig

NODE_NAME = "fflogo_localizer"


@dataclass(frozen=True)
class Param:
    """One declared parameter: name, default (its type is the parameter's type) and description."""

    name: str
    default: Any
    description: str
    choices: tuple[str, ...] = ()  # allowed values of a string parameter (empty: any string)


class ParamError(ValueError):
    """A parameter value the node cannot use; the message names the parameter and what it allows."""


# Node-level parameters (names as in config/localizer.yaml).
NODE_PARAMS: tuple[Param, ...] = (
    Param("map_path", "", "prebuilt LiDAR map (.pcd or .ply); relative paths resolve against the working directory"),
    Param("map_frame", "map", "frame of the map and of every published pose"),
    Param("base_frame", "base_link", "robot body frame whose pose in map_frame is published"),
    Param("sensor_frame", "camera_optical",
          "expected header.frame_id of the input cloud (clouds in base_frame are accepted too; others are dropped "
          "as malformed 'unknown_frame')"),
    Param("extrinsic.xyz", [0.0, 0.0, 0.0], "sensor_frame origin in base_frame, metres (T_base_sensor translation)"),
    Param("extrinsic.rpy", [0.0, 0.0, 0.0],
          "sensor_frame orientation in base_frame, roll/pitch/yaw radians (URDF/ROS fixed-axis x-y-z)"),
    Param("topics.input", "/stereo/points", "input sensor_msgs/PointCloud2 (QoS: input_qos.*)"),
    Param("input_qos.reliability", "auto",
          "input QoS reliability: 'auto' (reliable when every publisher of topics.input offers it, as camera drivers "
          "do by default, else best effort; re-checked every second), 'reliable' or 'best_effort'. Large clouds "
          "(VGA, 720p) are lost over best effort; a reliable subscriber cannot hear a best-effort publisher",
          ("auto", "reliable", "best_effort")),
    Param("input_qos.depth", 3,
          "input queue depth (keep last): 3 holds the clouds that arrive while the executor is busy (1 lost 13-38 % "
          "of 720p clouds from a publisher with Fast DDS's default socket buffers); the worker queue takes it from there"),
    Param("worker_queue_depth", 2,
          "clouds waiting for the worker at most; the oldest is dropped beyond (counted). 2 absorbs one frame slower "
          "than the frame interval without a drop, at one frame of extra latency; 1 always takes the newest"),
    Param("catch_up_frames", 30,
          "dropped clouds kept (newest) to track through after a global search, so the track resumes on the newest "
          "frame (point-to-plane ICP from the prediction, oldest first); 0 disables the catch-up"),
    Param("catch_up_tracking_frames", 6,
          "while tracking, at most this many of the frames dropped while the last frame was registered are "
          "tracked before the next one (point-to-plane ICP from the prediction, oldest first, poses published); 0: "
          "they stay unposed. 6 covers a 0.3-0.4 s fallback at 10-15 Hz (3 left 52-72 % posed on a warehouse drive, 6 "
          "70.5-85.5 %)"),
    Param("catch_up_tracking_spread", True,
          "when more frames were dropped than catch_up_tracking_frames, those tracked are spread evenly between the "
          "last pose and the next frame, so each ICP step stays short; false: the newest ones (the first step from the "
          "last pose can then be seconds long)"),
    Param("confirm_next_dropped", True,
          "a whole-map search's pose that waits for confirmation is confirmed by searching the oldest frame dropped "
          "during that search, at once, before the track through the rest (a kidnap's pose is published about one "
          "search sooner); false: tracked through the dropped frames and confirmed by the newest frame's search"),
    Param("map_descriptor_cache", True,
          "cache the map's FF descriptors beside the map (<map_path>.ffdesc.npz, rebuilt when the map or the "
          "descriptor settings change); false computes them at every start"),
    Param("odom_frame", "odom", "odometry frame: the parent of base_frame in the robot's odometry (TF / nav_msgs/Odometry)"),
    Param("publish_tf", True,
          "publish map_frame -> odom_frame on topics.tf when odometry is there (so map -> odom -> base_link), else "
          "map_frame -> base_frame (odometry.source 'none', or 'auto' before any odometry arrived)"),
    Param("transform_tolerance", 0.1,
          "seconds the published transform is future-dated (as AMCL's transform_tolerance), so TF lookups at the "
          "newest sensor time succeed between frames"),
    Param("topics.tf", "/tf", "TF output (tf2_msgs/TFMessage), and the input of odom -> base_link when odometry.source is tf/auto"),
    Param("odometry.source", "auto",
          "motion prior from wheel odometry: 'topic' (nav_msgs/Odometry on topics.odom), 'tf' (odom_frame -> "
          "base_frame on topics.tf), 'auto' (the first of the two that arrives) or 'none' (constant velocity only)",
          ("auto", "topic", "tf", "none")),
    Param("topics.odom", "/odom", "input nav_msgs/Odometry (header.frame_id odom_frame, child_frame_id base_frame)"),
    Param("odometry.tolerance", 0.25,
          "a frame at most this many s newer than the newest odometry sample uses the odometry extrapolated at its "
          "last velocity; beyond, the frame is predicted at constant velocity (odometry stopped or lags)"),
    Param("odometry.wait", 0.0,
          "seconds the worker waits for an odometry sample at or after the frame's stamp (0: extrapolate at once; "
          "waiting cost real-time frames on 2 cores, BENCHMARKS.md)"),
    Param("stamps.max_future", 2.0,
          "clouds stamped more than this many s ahead of the node's clock are dropped ('future_stamp'); 0 disables"),
    Param("stamps.reset_after", 5.0,
          "a cloud stamped more than this many s before the last one restarts the localization (a replayed or "
          "restarted source); a smaller step back is dropped ('out_of_order')"),
    Param("topics.pose", "/fflogo/pose", "output geometry_msgs/PoseStamped: pose of base_frame in map_frame"),
    Param("topics.pose_with_covariance", "/fflogo/pose_with_covariance",
          "output geometry_msgs/PoseWithCovarianceStamped (covariance from the point-to-plane normal equations, plus "
          "localizer.covariance_floor_*)"),
    Param("topics.map", "/fflogo/map", "latched map sensor_msgs/PointCloud2 (reliable, transient local)"),
    Param("topics.diagnostics", "/diagnostics", "diagnostic_msgs/DiagnosticArray: status, scores, counters"),
    Param("topics.initialpose", "/initialpose", "input geometry_msgs/PoseWithCovarianceStamped (e.g. RViz)"),
    Param("services.relocalize", "/fflogo/relocalize", "std_srvs/Trigger: drop the track, localize globally"),
    Param("map_publish_voxel", 0.1, "voxel (m) of the map copy published for RViz; 0 publishes every map point"),
    Param("publish_rejected", False,
          "also publish poses the gate rejected (they are always reported in diagnostics); false withholds them"),
    Param("diagnostics_period", 1.0, "seconds between periodic diagnostics (one is also sent per handled frame)"),
    Param("malformed_log_period", 5.0, "seconds between log lines about malformed input (throttle)"),
    Param("overload_window", 20, "frames in the sliding window that decides 'overload' (share of dropped frames)"),
    Param("overload_ratio", 0.3, "share of dropped frames in the window above which the failure is 'overload'"),
    Param("initial_pose.enabled", False, "start from initial_pose.xyz/rpy instead of global localization"),
    Param("initial_pose.xyz", [0.0, 0.0, 0.0], "initial base_frame position in map_frame, metres"),
    Param("initial_pose.rpy", [0.0, 0.0, 0.0], "initial base_frame roll/pitch/yaw in map_frame, radians"),
    Param("initialpose.fit_z", True,
          "replace /initialpose z by floor height under (x,y) + initialpose.base_height (RViz sends z = 0)"),
    Param("initialpose.base_height", 0.0, "height of base_frame's origin above the floor, metres"),
    Param("initialpose.fit_radius", 0.75, "radius (m) around (x,y) of the map points used to find the floor"),
)

# Optional fields whose default is not None: their stand-in (0 / "") still means None (e.g. "no tilt prior").
OPTIONAL = ("planar_max_tilt_deg", "global_decisive_ratio", "max_translation_std")
# Optional fields where 0 is a value of its own ("off", or feature_voxel_size's "= voxel_size"): -1 stands for None
# (follow voxel_size) there. Elsewhere 0 stands for None: a gate or a count of 0 would mean nothing.
ZERO_IS_A_VALUE = ("source_max_range", "feature_voxel_size", "depth_bias_noise_range", "go_max_range")

# Descriptions of LocalizerConfig fields, declared as `localizer.<field>` (every scalar field is declared; the
# defaults come from LocalizerConfig(); fields missing here get a generic description).
LOCALIZER_PARAMS: dict[str, str] = {
    "frame_min_range": "stereo points closer than this (m, sensor frame) are dropped",
    "frame_max_range": "stereo points farther than this (m) are dropped (depth noise grows with range^2)",
    "frame_voxel": "voxel (m) of the input frame for tracking",
    "min_frame_points": "fewer points after voxelisation -> 'weak overlap', frame not registered",
    "map_voxel": "voxel (m) of the map, once at start-up",
    "map_normal_radius": "normal estimation radius (m) on the map",
    "crop_radius": "local map crop radius (m) around the predicted pose while tracking",
    "crop_margin": "extra crop margin (m)",
    "tracking_refiner": "tracking: 'ff_logo' (FF on the map crop + LOGO, default), 'logo' or 'icp' (from the prediction)",
    "ff_max_points": "FF per frame: most frame points matched",
    "ff_voxel": "FF grid (m) of the node: map descriptors and frame FPFH",
    "ff_search_radius": "FF per frame: each frame point is matched within this radius (m) of its predicted place",
    "ff_search_max_nn": "FF per frame: most map descriptors compared per frame point",
    "ff_correspondences": "FF per frame: mutual matches kept",
    "ff_hypotheses": "FF per frame: coarse poses scored next to the prediction",
    "ff_min_gain": "FF per frame: a coarse pose replaces the prediction only when it fits this much better",
    "logo_patch_points": "LOGO per frame: most points per key-region patch ICP (0 = all)",
    "max_speed": "jump limit grows by this speed (m/s) times the time since the last accepted pose",
    "max_yaw_rate_deg": "rotation jump limit grows by this rate (deg/s) times the time since the last accepted pose",
    "global_method": "global localization: 'planar' (correlative search), 'ff_logo' (FF on every map crop) or 'planar+ff' (both)",
    "fallback_spin_step_deg": "fallback 'ff' also tries the prediction turned in place by multiples of this (deg; 0 = off)",
    "lost_fitness_ratio": "a frame neither tracking nor the fallback places, tracked below this x the recent fitness, "
                          "is lost at once and searched (0 = off: lost after max_consecutive_rejections)",
    "lost_skip_fallback_gap": "such a frame at most this long (s) after the last pose skips the fallback too (0 = off)",
    "reacquire_gap": "a frame tracking cannot place this long (s) after the last pose runs the global search near the prediction",
    "reacquire_max_radius": "largest radius (m) of that search",
    "global_ff_hypotheses": "global localization: FF coarse poses per map crop",
    "global_confirm_frames": "a whole-map global pose is accepted once the searches of this many frames in a row agree (1 = off)",
    "global_confirm_max_misses": "failed searches tolerated in a row between two that agree on the global pose",
    "global_decisive_clear_rivals": "that test's rivals only among hypotheses the camera's free space does not contradict",
    "global_decisive_ratio": "a whole-map pose whose best rival (> global_distinct_distance away) fits below this share "
                             "of its fitness is accepted without confirmation (0 = off: every one waits)",
    "global_polish_top": "global localization: ICP-polish only this many best-ranked FF poses",
    "search_wide_iterations": "ICP iterations of a global search's wide polish stage (0 = polish_icp_iterations)",
    "search_fine_iterations": "ICP iterations of a global search's fine polish stage (0 = polish_icp_iterations)",
    "icp_max_distance": "tracking ICP correspondence distance (m)",
    "icp_max_iterations": "tracking ICP iterations",
    "icp_kernel_scale": "Tukey kernel scale (m) of tracking ICP",
    "polish_icp_iterations": "ICP iterations per stage of the coarse-to-fine polish of global and check hypotheses (and "
                             "the wide stage of the fallback's)",
    "fallback_polish_iterations": "ICP iterations of the fine stage of the fallback's polish (0: polish_icp_iterations)",
    "fallback_polish_points": "frame points (evenly thinned) of the fine stage of the fallback's polish, then the best by "
                              "tracking's ICP on all (0: all points, no ICP after)",
    "seed_rank_points": "frame points (evenly thinned) of the quick score that ranks coarse seeds for the polish (0: all)",
    "covariance_profile_max_shift": "published covariance: also raised along base x / y where the pose shifted by up to "
                                    "this (m) still fits covariance_profile_ratio of it (0: the Hessian alone)",
    "covariance_profile_ratio": "published covariance: the share of the pose's fitness a shifted pose must keep to count "
                                "as indistinguishable",
    "catch_up_jump_velocity": "after a fallback that kept the track's velocity, a catch-up frame ICP cannot place is "
                              "tried at the velocity of the fallback's correction too (a turn the model missed)",
    "covariance_floor_translation": "published covariance: std (m) added in quadrature to x, y, z (the stereo's "
                                    "systematic error, which the Hessian cannot show; 0: the Hessian alone)",
    "covariance_floor_rotation_deg": "published covariance: std (deg) added in quadrature to roll, pitch, yaw",
    "eval_distance": "inlier distance (m) of the fitness / inlier RMSE gate",
    "min_fitness": "gate: reject a result whose fitness (inlier share at eval_distance, counted as floor_weight_power "
                   "says) is below this",
    "floor_weight_power": "the fitness floors (min_fitness, global_min_fitness) count each frame point by its stereo "
                          "weight to this power (0.5: by its precision 1/sigma, so far noisy stereo counts less); the "
                          "relative fitness tests use the plain inlier share; 0: the plain share everywhere",
    "max_inlier_rmse": "gate: reject a result whose inlier RMSE (m) is above this",
    "max_jump_translation": "gate: reject a tracking result farther (m) from the prediction than this",
    "max_jump_rotation_deg": "gate: reject a tracking result rotated (deg) from the prediction more than this",
    "fallback_fitness_ratio": "a fallback pose must score this share of the recent median fitness (else flagged: an alias near the prediction)",
    "fallback_max_jump_translation": "gate for the FF-LOGO fallback on the crop: max jump (m)",
    "fallback_max_jump_rotation_deg": "gate for the FF-LOGO fallback on the crop: max jump (deg)",
    "jump_check_radius": "a pose beyond the tracking jump limits (max_jump_*) is flagged as ambiguous when the global search within this radius (m) of the prediction finds a distinct, better-fitting pose (0 = off)",
    "max_consecutive_rejections": "rejections in a row before the track is declared lost and relocalized",
    "max_translation_std": "gate on the largest translational std (m) of the covariance",
    "max_prediction_dt": "gaps longer than this (s) predict no motion instead of extrapolating",
    "odometry_check_translation": "odometry and constant velocity predictions further apart (m) than this (slip): LOGO runs from both, the better fit wins",
    "odometry_check_rotation_deg": "the same check on rotation (deg)",
    "odometry_check_max_gap": "that check only for frames at most this many s after the last pose",
    "global_crop_radius": "global localization: radius (m) of each candidate map crop",
    "global_grid_stride": "global localization: grid stride (m) of candidate crops",
    "global_max_candidates": "global localization: most candidate crops tried per frame",
    "global_early_accept_fitness": "global localization: stop at the first candidate reaching this fitness",
    "global_initial_pose_radius": "crop radius (m) around an initial pose",
    "global_top_k": "global localization: FF-LOGO on up to this many best-ranked crops",
    "global_min_crop_points": "global localization: skip candidate crops with fewer map points",
    "map_normal_max_nn": "normal estimation neighbours on the map",
    "icp_relative_change": "tracking ICP stops when the relative change is below this",
    "planar_max_tilt_deg": "reject global hypotheses tilted more than this (deg) from the map's +z",
}

# Descriptions of RegistrationConfig fields, declared as `registration.<field>` (FF-LOGO for global localization
# and the fallback; defaults from LocalizerConfig().registration).
REGISTRATION_PARAMS: dict[str, str] = {
    "voxel_size": "FF-LOGO isopycnic voxel (m)",
    "features": "feature backend: 'auto' (learned at indoor scale, FPFH outdoors), 'fpfh', 'learned' or 'hybrid'",
    "weights_path": "weights of the learned backend",
    "device": "torch device of the learned backend",
    "num_correspondences": "FF correspondences budget",
    "coarse_method": "coarse pose: 'multi' (verified hypotheses), 'ransac' or 'lgr' (one T_c)",
    "refine": "refinement: 'logo', 'go' or 'none'",
}



def _stand_in(annotation: str, name: str = "") -> Any:
    """The ROS value that stands for None in an optional field of this annotation: 0 / 0.0, -1 / -1.0 for the
    ZERO_IS_A_VALUE names, "" for strings."""
    none = -1 if name in ZERO_IS_A_VALUE else 0
    for kind, value in (("float", float(none)), ("int", none), ("str", "")):
        if kind in str(annotation):
            return value
    return None


def _ros_default(value: Any, annotation: str, name: str = "") -> Any:
    """A ROS-typed default for a dataclass field value, or None when the field is not a scalar."""
    if value is None:
        return _stand_in(annotation, name)
    if isinstance(value, np.generic):
        value = value.item()
    return value if isinstance(value, (bool, int, float, str)) else None


def _group_params(prefix: str, instance: Any, descriptions: dict[str, str]) -> list[Param]:
    """`prefix.<field>` for every scalar field of a config dataclass instance (its value is the default)."""
    out = []
    choices = literal_choices(type(instance))
    for f in fields(instance):
        default = _ros_default(getattr(instance, f.name), f.type, f.name)
        if default is not None:
            optional = getattr(instance, f.name) is None or f.name in OPTIONAL
            none_note = f" ({_stand_in(f.type, f.name)!r} = None)" if optional else ""
            generic = f"{type(instance).__name__}.{f.name} (see its comment in fflogo_core)"
            text = descriptions.get(f.name, generic) + none_note
            out.append(Param(f"{prefix}.{f.name}", default, text, choices.get(f.name, ())))
    return out


def all_params() -> list[Param]:
    """Every declared parameter: node, `localizer.*` and `registration.*` (all scalar config fields)."""
    loc = LocalizerConfig()
    return [*NODE_PARAMS, *_group_params("localizer", loc, LOCALIZER_PARAMS),
            *_group_params("registration", loc.registration, REGISTRATION_PARAMS)]


def _kind(value: Any) -> str:
    """A value's kind in the words of the error messages."""
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}.get(type(value), "a list")


def _number(value: Any) -> bool:
    """An int or float, not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_value(p: Param, value: Any) -> Any:
    """The value of parameter p in its declared type (int given for a float -> float); ParamError naming p, the
    value and what is allowed otherwise (a bool for a number, a list for a scalar, an unknown choice)."""
    want, got = p.default, f"{value!r} ({_kind(value)})"
    if isinstance(want, bool):
        if not isinstance(value, bool):
            raise ParamError(f"parameter {p.name!r} must be true or false, got {got}")
    elif isinstance(want, int):
        if not (isinstance(value, int) and not isinstance(value, bool)):
            raise ParamError(f"parameter {p.name!r} must be an integer, got {got}")
    elif isinstance(want, float):
        if not _number(value) or not math.isfinite(value):
            raise ParamError(f"parameter {p.name!r} must be a finite number, got {got}")
        value = float(value)
    elif isinstance(want, str):
        if not isinstance(value, str):
            raise ParamError(f"parameter {p.name!r} must be a string, got {got}")
        if p.choices and value not in p.choices:
            raise ParamError(f"parameter {p.name!r} must be one of {list(p.choices)}, got {value!r}")
    elif isinstance(want, list):
        if not isinstance(value, (list, tuple)) or len(value) != len(want) or not all(_number(v) for v in value):
            raise ParamError(f"parameter {p.name!r} must be a list of {len(want)} numbers, got {got}")
        value = [float(v) for v in value]
    return value


def unknown_names(given: list[str], declared: list[str]) -> str | None:
    """One line naming the given parameters that are not declared (with the closest declared name), or None."""
    unknown = sorted(set(given) - set(declared))
    if not unknown:
        return None
    parts = []
    for name in unknown:
        close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
        parts.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return (f"unknown parameter{'s' if len(parts) > 1 else ''} {', '.join(parts)} for node {NODE_NAME!r}; "
            f"`ros2 param list` on a running node, or config/localizer.yaml, lists the known ones")


@dataclass
class Settings:
    """Typed view of the declared parameters, as the node uses them."""

    values: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Any:
        """Value of a declared parameter."""
        return self.values[name]

    @property
    def T_base_sensor(self) -> np.ndarray:
        """Extrinsic: maps sensor_frame points into base_frame."""
        return xyz_rpy_to_matrix(_vec3(self, "extrinsic.xyz"), _vec3(self, "extrinsic.rpy"))

    @property
    def initial_pose(self) -> np.ndarray | None:
        """T_map_base from initial_pose.* parameters, or None when disabled."""
        if not self.values["initial_pose.enabled"]:
            return None
        return xyz_rpy_to_matrix(_vec3(self, "initial_pose.xyz"), _vec3(self, "initial_pose.rpy"))

    def localizer_config(self) -> LocalizerConfig:
        """LocalizerConfig from the `localizer.*` and `registration.*` parameters."""
        base = LocalizerConfig()
        reg = base.registration.to_dict()
        reg.update({k: _from_ros(k, v, base.registration) for k, v in self._group("registration").items()})
        loc = {k: _from_ros(k, v, base) for k, v in self._group("localizer").items()}
        return LocalizerConfig.from_dict({**loc, "T_base_sensor": self.T_base_sensor,
                                          "registration": RegistrationConfig.from_dict(reg)})

    def _group(self, prefix: str) -> dict[str, Any]:
        """Parameters `prefix.<name>` as {name: value}."""
        return {k.split(".", 1)[1]: v for k, v in self.values.items() if k.startswith(prefix + ".")}


def _vec3(settings: Settings, name: str) -> np.ndarray:
    """A finite 3-vector parameter, or ValueError naming it."""
    v = np.asarray(settings.values[name], dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ValueError(f"parameter {name!r} must be 3 finite numbers, got {settings.values[name]!r}")
    return v


def _from_ros(name: str, value: Any, defaults: Any) -> Any:
    """Parameter value -> dataclass value (stand-in of an optional field -> None, int given for a float -> float)."""
    default = getattr(defaults, name)
    annotation = next(f.type for f in fields(defaults) if f.name == name)
    if (default is None or name in OPTIONAL) and "None" in str(annotation) and value == _stand_in(annotation, name):
        return None
    if isinstance(default, float) or (default is None and isinstance(value, (int, float))):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"parameter {name!r} must be finite, got {value}")
    return value


def params_files(args: list[str]) -> list[str]:
    """The paths given with --params-file in a command line's ROS arguments."""
    return [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--params-file"]


def check_params_files(args: list[str]) -> None:
    """ParamError with one line when a --params-file is missing, unreadable, not YAML or not a mapping (rclpy.init
    would fail on it with a traceback)."""
    for path in params_files(args):
        try:
            with open(path, encoding="utf-8") as fh:
                data = yaml.safe_load(fh)
        except OSError as exc:
            raise ParamError(f"params file {path!r}: {exc.strerror or exc}") from exc
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
            raise ParamError(f"params file {path!r}: YAML syntax error{where}: "
                             f"{getattr(exc, 'problem', None) or exc}") from exc
        if not isinstance(data, dict):
            raise ParamError(f"params file {path!r}: expected a mapping of node names to "
                             f"{{ros__parameters: ...}}, got {type(data).__name__}")


# Values config/localizer.yaml sets beyond the declared defaults: the bundled demo drive (bags/demo) and its robot.
YAML_VALUES: dict[str, Any] = {
    "map_path": "bags/demo/map.pcd",
    "extrinsic.xyz": [0.25, 0.0, 0.55],  # fflogo_core.sim.robot.CAMERA_XYZ
    "extrinsic.rpy": [-1.7104226669544431, 0.0, -1.5707963267948963],  # CAMERA_RPY: optical axes, pitched 8 deg down
}
YAML_HEADER = """\
# fflogo_localizer parameters (ROS 2 params file), generated by `python -m fflogo_ros.params > config/localizer.yaml`
# from the declarations in fflogo_ros/params.py and the defaults of fflogo_core LocalizerConfig/RegistrationConfig
# (a test keeps this file in sync). Works with the bundled demo drive (bags/demo) as is:
#   fflogo replay bags/demo --out out/demo
#   ros2 run fflogo_ros localizer --ros-args --params-file config/localizer.yaml
# localizer.* and registration.* map one-to-one onto fflogo_core LocalizerConfig / RegistrationConfig fields;
# 0 (or "") stands for None where a field is optional; -1 where 0 is a value of its own (a length's "off").
"""


def _yaml_value(v: Any) -> str:
    """One YAML scalar or flow list (floats stay floats: ROS parameters are typed)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_yaml_value(float(x)) for x in v) + "]"
    text = repr(v)
    if isinstance(v, float) and "e" in text and "." not in text.split("e")[0]:
        text = text.replace("e", ".0e")  # 1e-06 would read back as a string in YAML 1.1
    return text


def render_yaml() -> str:
    """config/localizer.yaml: every declared parameter with its description as a comment."""
    lines = [YAML_HEADER.rstrip("\n"), f"{NODE_NAME}:", "  ros__parameters:"]
    group = None
    for p in all_params():
        value = _yaml_value(YAML_VALUES.get(p.name, p.default))
        head, dot, key = p.name.partition(".")
        if dot:
            if head != group:
                lines.append(f"    {head}:")
                group = head
            lines.append(f"      {key}: {value}  # {p.description}")
        else:
            group = None
            lines.append(f"    {p.name}: {value}  # {p.description}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(render_yaml(), end="")

