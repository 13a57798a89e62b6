"""Registration configuration: the paper's defaults, and every choice beyond the paper behind a flag."""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cache
from typing import Any, Literal, get_args, get_origin, get_type_hints

FeatureKind = Literal["auto", "fpfh", "learned", "hybrid"]
RefineKind = Literal["logo", "go", "none"]
CoarseKind = Literal["ransac", "lgr", "multi"]
ScoreKind = Literal["fitness", "structure"]
TargetSetKind = Literal["coupled", "all"]
PatchTargetKind = Literal["coupled", "all", "fallback"]
FallbackKind = Literal["go", "coarse"]
DegeneracyAction = Literal["drop", "weight"]
DepthBiasKind = Literal["auto", "disparity", "near", "off"]
PoolingKind = Literal["matches", "hypotheses", "each"]
FreeSpaceStages = Literal["refined", "both"]

# Paper, Sec. IV-A: mutual top-k with k=1 for 250/500/1000 correspondences, k=2 for 2500, k=3 for 5000.
TOPK_SCHEDULE: dict[int, int] = {250: 1, 500: 1, 1000: 1, 2500: 2, 5000: 3}


def mutual_topk_for(num_correspondences: int) -> int:
    """k of the paper's mutual top-k schedule for a correspondence budget (nearest scheduled budget at or above)."""
    for budget in sorted(TOPK_SCHEDULE):
        if num_correspondences <= budget:
            return TOPK_SCHEDULE[budget]
    return TOPK_SCHEDULE[max(TOPK_SCHEDULE)]


# Lengths that follow voxel_size unless set explicitly: value = factor x voxel_size (the factors reproduce the
# indoor defaults at the paper's 0.05 m voxel: 6 m source range, 0.1 m FF grid, 0.25 m divergence limit).
SCALED_LENGTHS: dict[str, float] = {"source_max_range": 120.0, "feature_voxel_size": 2.0,
                                    "divergence_max_translation": 5.0, "go_max_range": 80.0,
                                    "depth_bias_noise_range": 40.0}
# go_depth_bias "auto": the disparity fit at this voxel and above (street scale), the near pass below (BENCHMARKS.md,
# "The stereo's depth bias, fitted": it lost on the real indoor pair, a fused multi-view RGB-D fragment)
DEPTH_BIAS_AUTO_MIN_VOXEL = 0.15
# Named scales: RegistrationConfig.preset(name) (README lists them)
PRESETS: dict[str, float] = {"indoor": 0.05, "outdoor": 0.3}


@cache
def literal_choices(cls: type) -> dict[str, tuple[str, ...]]:
    """{field: allowed values} for the fields of the dataclass cls annotated with a Literal."""
    hints = get_type_hints(cls)
    return {f.name: get_args(hints[f.name]) for f in fields(cls) if get_origin(hints[f.name]) is Literal}


def check_choices(instance: Any) -> None:
    """Raise ValueError naming the first Literal field of the dataclass instance set to a value it does not allow."""
    for name, allowed in literal_choices(type(instance)).items():
        value = getattr(instance, name)
        if value not in allowed:
            raise ValueError(f"{type(instance).__name__}.{name} must be one of {list(allowed)}, got {value!r}")


def parse_value(text: str) -> Any:
    """A command-line field value: JSON (numbers, true/false, lists), True/False, or else the plain string."""
    if text in ("True", "False"):
        return text == "True"
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """{field: value} of FIELD=VALUE items (values as parse_value reads them)."""
    bad = [item for item in items if "=" not in item]
    if bad:
        raise ValueError(f"expected FIELD=VALUE, got {bad}")
    return {k.strip(): parse_value(v.strip()) for k, v in (item.split("=", 1) for item in items)}


def reject_unknown_keys(cls: type, data: dict[str, Any]) -> None:
    """Raise ValueError naming the keys of data that are not fields of the dataclass cls."""
    unknown = set(data) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown {cls.__name__} keys: {sorted(unknown)}")


@dataclass
class RegistrationConfig:
    """FF-LOGO parameters; defaults follow the paper (voxel 0.05 m, n=8 key points, radius 1.5 x d(p,S)_max).

    voxel_size is the one scale knob: every length is a factor of it, and the four absolute lengths
    (SCALED_LENGTHS) are None = follow voxel_size; read them resolved through the *_m properties.
    """

    voxel_size: float = 0.05
    # auto: the learned network (MODEL.md) at indoor scale, FPFH at outdoor scale, where the network (trained on a
    # 0.1 m grid) lost to it on real KITTI stereo (BENCHMARKS.md); hybrid runs both backends
    features: FeatureKind = "auto"
    # hybrid: pool both backends' matches before the coarse stage ("matches"); draw coarse candidates from each
    # backend's matches and rank them together ("hypotheses"); or rank each backend's on its own and refine the best
    # refine_hypotheses of each ("each"); the last two need coarse_method "multi"
    hybrid_pooling: PoolingKind = "matches"
    refine: RefineKind = "logo"
    # isopycnic sampling
    normal_radius_factor: float = 2.0  # normal search radius = factor * voxel_size
    normal_max_nn: int = 30
    min_points: int = 10  # fewer valid points after sampling -> ValueError
    # FF: features, matching, coarse pose
    # beyond the paper, the cross-modality front end (each measured in BENCHMARKS.md; 0/False = the paper's pipeline;
    # on 16 simulated benchmark pairs FF recall went from 2/16 (paper) to 10/16 with all three on):
    # drop source points farther than this from the sensor (stereo sigma_z grows ~z^2); None: 120 x voxel (6 m indoors)
    source_max_range: float | None = None
    source_outlier_filter: bool = True  # statistical outlier removal on K^ (stereo flying pixels at depth edges)
    outlier_nb_neighbors: int = 20
    outlier_std_ratio: float = 2.0
    # the FF stage (features, matching, T_c) runs on this grid; None: 2 x voxel; 0 = voxel_size
    feature_voxel_size: float | None = None
    fpfh_radius_factor: float = 5.0
    fpfh_max_nn: int = 100
    fpfh_extra_radius_factors: tuple[float, ...] = ()  # beyond the paper: multi-scale FPFH, one block per radius
    num_correspondences: int = 3000  # paper: 250-5000 (mutual top-k schedule); 3000 chosen on real KITTI (BENCHMARKS)
    # beyond the paper: match at most this many (seeded random) points per cloud, 0 = all. It only bounds the cost on
    # huge clouds: a random 5000 of a LiDAR target's 9-17k FF-grid points lost KITTI-SL 5 pairs (BENCHMARKS.md)
    max_match_points: int = 50_000
    mutual_topk: int | None = None  # None: the paper's schedule for num_correspondences
    # beyond the paper: each source point's list of target matches is this long (None: mutual_topk, symmetric), the
    # target's lists stay mutual_topk long, and the pairs only the longer list finds come after the symmetric ones.
    # A stereo source has 1.8-200x (median 5x) fewer FF points than the LiDAR target on the simulated pairs, so its
    # true partner competes with far more look-alikes. With 10: more true matches, but KITTI-SL 65 -> 64 of 68 and
    # the simulated pairs 156 -> 152 (BENCHMARKS.md, "a longer match list on the stereo side")
    mutual_topk_source: int | None = None
    min_mutual_matches: int = 30  # fewer mutual matches -> top up with one-sided best matches
    coarse_method: CoarseKind = "multi"  # ransac: one T_c (the paper's estimator left open); multi: verified hypotheses
    coarse_inlier_factor: float = 1.5  # inlier distance = factor * voxel_size
    ransac_max_iterations: int = 100_000
    ransac_confidence: float = 0.999
    ransac_edge_ratio: float = 0.9
    lgr_num_seeds: int = 256  # local-to-global: groups seeded by the matches of highest compatibility degree
    lgr_group_size: int = 16  # correspondences per local hypothesis
    lgr_refine_iterations: int = 5
    # beyond the paper: several coarse hypotheses, verified (coarse_method "multi"; verify.py)
    coarse_hypotheses: int = 32  # distinct candidates scored: RANSAC's and the best local (lgr) ones
    # beyond those, this many more local groups chosen by a quick fitness of the source's structure on the target,
    # ranked after them: only the structure pick (structure_hypotheses) can refine one. 0 = off: with 16 (and 1024
    # seeds) the simulated pairs went 155 -> 160 of 200 and real KITTI-SL 66 -> 54 of 68 (BENCHMARKS.md)
    coarse_fitness_candidates: int = 0
    coarse_fitness_points: int = 300  # the quick fitness's source: this many FF-grid points, evenly thinned
    # Open3D's correspondence RANSAC's T_c as one more candidate. Off since 2026-12-24: KITTI-SL 65 -> 66 of 68 (57 -> 58
    # at the paper's 0.3 m), simulated 156 -> 157, 0.3-0.7 s less per pair; its parallel draws differ with the OpenMP
    # thread count, so with it a seeded result depends on the machine (BENCHMARKS.md, "Coarse candidates without RANSAC")
    coarse_ransac_candidate: bool = False
    distinct_rotation_deg: float = 5.0  # candidates closer than this and distinct_translation_factor x voxel merge
    distinct_translation_factor: float = 3.0
    # each candidate gets this many point-to-plane ICP iterations on the FF grid before it is scored (0 = off); 10
    # chosen on KITTI-SL once sources had their viewpoint: 76.5 -> 83.8 %, simulated pairs -1 / +0.5 points (BENCHMARKS)
    coarse_polish_iterations: int = 10
    coarse_polish_points: int = 2000  # the polish's source: at most this many FF-grid points, evenly thinned
    coarse_polish_max_shift: float = 1.0  # x the scoring distance: a candidate the polish slides farther stays as it was
    # candidates the polish (or the refit on inliers) brings within the distinct limits of a better-scored one are
    # dropped after scoring, so the refined slots go to different poses. Off: KITTI-SL 66 -> 63 of 68, simulated
    # 155 -> 156 of 200 (BENCHMARKS.md, "coarse candidates kept once")
    coarse_distinct_polished: bool = False
    coarse_score: ScoreKind = "fitness"  # coarse candidates scored on all of the FF-grid source, or its structure
    hypothesis_score: ScoreKind = "structure"  # refined candidates: the source off its dominant plane, or all of it
    hypothesis_distance_factor: float = 2.0  # a coarse candidate's score: source points within this x FF voxel
    plane_distance_factor: float = 1.0  # dominant-plane inliers lie within this x voxel of the plane
    # a scored inlier's normal (rotated) must lie within this angle of its target point's, signs included (both face
    # their sensors); 0 = off, distance only (verify.select_hypothesis)
    hypothesis_normal_angle_deg: float = 0.0
    # free space (verify.FreeSpace): a candidate loses this many inliers per target point it puts in front of what
    # the source saw along its camera rays (nearer than the source's nearest range in that direction, less a margin
    # of free_space_margin_factor x voxel + free_space_margin_ratio x range); 0 = off. "refined" applies it to the
    # refined candidates' choice, "both" to the coarse ranking too. 1.0 chosen on KITTI-SL: +1 pair with one bench
    # seed, +0 with another, none lost; the simulated pairs and the 3DMatch pair unchanged (BENCHMARKS.md)
    free_space_weight: float = 1.0
    free_space_stages: FreeSpaceStages = "refined"
    free_space_margin_factor: float = 2.0
    free_space_margin_ratio: float = 0.1
    free_space_bin_deg: float = 1.0  # the source's view in angular bins of this size
    refine_hypotheses: int = 3  # the best coarse candidates each refined (GO / LOGO), the best result kept
    # beyond those, the best this many of the other coarse candidates by the structure score with free space (the
    # refined candidates' own score) are refined too: a street pose that lays the road well but its cars and facades
    # badly can outrank the truth on plain fitness; 0 = off. Default 1 together with hypothesis_min_fitness_ratio
    # 0.5, chosen on KITTI-SL: 64 -> 66 of 68 (57 -> 59 at the paper's thresholds), none lost; the simulated pairs
    # 151 -> 153 of 200; +0.9 s per pair (BENCHMARKS.md). Alone (ratio 0) it won 2 pairs and lost 2
    structure_hypotheses: int = 1
    # a refined candidate whose plain fitness (all of the source) is below this x the best candidate's is not chosen,
    # however well its structure scores: it leaves the source's dominant plane (the road, the floor) off the map; 0 = off
    hypothesis_min_fitness_ratio: float = 0.5
    # the refined candidates' score (structure with free space) times their plain fitness of all of the source; true
    # chosen on the bench sets: simulated 155 -> 157 of 200, KITTI-SL the same 66 of 68 (and 64 on motions m4-m7);
    # false: the score alone (BENCHMARKS.md, "The final choice")
    hypothesis_times_fitness: bool = True
    select_after_bias: bool = False  # each refined candidate gets its depth-bias fit before the choice (else the winner)
    # feature-coupled target set L~ (see pipeline module docstring)
    target_set: TargetSetKind = "coupled"
    feature_coupled_factor: float = 3.0  # L~ radius around inlier target points, x voxel_size (pipeline docstring)
    min_coupled_inliers: int = 10  # fewer inlier correspondences under T_c -> L~ = all target points
    min_coupled_points: int = 200  # smaller L~ -> L~ = all target points
    # what LOGO's local patches register against: "coupled" L~ (GO's set), "all" of L^, or "fallback": L~, and L^
    # when fewer than 3 patches are usable against L~; GO (alone, LOGO's polish or fallback) stays on L~ either way.
    # Both pair for pair the same as coupled on KITTI-SL (66 / 58 at 0.3 m) and the simulated pairs (157), slower
    # (BENCHMARKS.md, "Tried: LOGO's patches against all of L^")
    logo_patch_target: PatchTargetKind = "coupled"
    # LOGO local
    num_keypoints: int = 8
    patch_radius_factor: float = 1.5
    min_patch_points: int = 30
    patch_max_points: int = 1500  # beyond the paper: evenly thin larger patches before their ICP (0 keeps all)
    # LOGO global / GO: point-to-plane ICP
    icp_max_distance_factor: float = 3.0  # x voxel_size
    icp_max_iterations: int = 30
    icp_relative_fitness: float = 1e-6
    icp_relative_rmse: float = 1e-6
    icp_kernel: str = "tukey"  # beyond the paper: robust loss (none = plain least squares as in the paper)
    icp_kernel_factor: float = 0.4  # final kernel scale x voxel_size
    icp_anneal_stages: int = 3  # kernel scale shrinks from the ICP max distance to the final scale over these stages
    # the stereo's depth bias (far stereo reads too far on real KITTI, BENCHMARKS.md): "disparity" refits the refined
    # pose against all of L^ with one more parameter, a range-proportional depth error (a disparity offset;
    # depth_bias.py); "near": GO re-runs its ICP on the near points (below); "off": the rigid pose only;
    # "auto": disparity at voxel_size >= DEPTH_BIAS_AUTO_MIN_VOXEL (outdoors), near below (read depth_bias_mode)
    go_depth_bias: DepthBiasKind = "auto"
    depth_bias_iterations: int = 15
    depth_bias_min_observability: float = 0.02  # kappa's information left once the pose is free; less: rigid pose
    depth_bias_max_error: float = 0.1  # a fitted error above this share of the farthest range is implausible: rigid
    # the fit weights each residual by the inverse of its expected variance: stereo depth noise grows ~ r^2 and is
    # one voxel at this range, seen along the target normal (depth_bias.range_noise_weight); None: 40 x voxel; 0 = off
    depth_bias_noise_range: float | None = None
    # "near": GO runs a second pass on the source points near the source's viewpoint,
    # where stereo depth (sigma_z ~ z^2) is still accurate: within the smallest of go_range_steps x go_max_range whose
    # matched points (>= go_min_points) leave no degree of freedom free (degeneracy_eig_ratio). Far stereo reads too
    # far on real KITTI (BENCHMARKS.md); None: 80 x voxel (24 m outdoors, 4 m indoors); 0 = off
    go_max_range: float | None = None
    go_range_steps: tuple[float, ...] = (0.5, 0.625, 0.75, 0.875, 1.0)
    # the near pass is kept only when the far points it leaves out read this much x voxel too far (or too near) along
    # their rays: a range-dependent depth bias (real KITTI stereo), not zero-mean noise (the analytic simulator);
    # "disparity": the fit is kept only when it moves the 90th-percentile-range point this much x voxel
    go_min_bias_factor: float = 0.25
    go_min_points: int = 300  # fewer matched near points at a step -> the next step (none left: no near pass)
    fitness_distance_factor: float = 1.5  # reported fitness / inlier_rmse: inlier distance x voxel_size
    # beyond the paper (each measured in the ablation)
    degeneracy_check: bool = True
    degeneracy_eig_ratio: float = 0.02
    degeneracy_action: DegeneracyAction = "drop"
    min_patch_check: bool = True
    min_patch_fitness: float = 0.2  # patch ICP fitness below this -> patch dropped (0 disables)
    patch_weighting: str = "fitness"  # fusion weight per patch: "fitness" (its ICP overlap) or "none" (paper)
    divergence_check: bool = True
    # key point moved farther than this from its T_c position -> diverged; None: 5 x voxel
    divergence_max_translation: float | None = None
    divergence_max_rotation_deg: float = 10.0
    logo_select: bool = True  # beyond the paper: T_f and each converged patch's T_key,n compete on global fitness on L^
    logo_polish: bool = True  # beyond the paper: one GO pass from LOGO's pose (local basin, then global accuracy)
    logo_fallback: FallbackKind = "go"  # fewer than 3 usable patches -> GO, or keep T_c
    # beyond the paper: a GO pass of LOGO (polish or fallback) whose plain fitness (all of K^ on L^) is below (1 - this)
    # x the pose it started from is undone: from a right start, point-to-plane ICP can slide along a weakly constrained direction (a corridor)
    # and lose the overlap that the features found; 0 = off
    logo_guard_loss: float = 0.2
    weights_path: str | None = None
    device: str = "cpu"
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Reject a choice field set to a value it does not allow, and free-space settings out of range."""
        check_choices(self)
        if not self.free_space_bin_deg > 0.0:
            raise ValueError(f"RegistrationConfig.free_space_bin_deg must be > 0, got {self.free_space_bin_deg!r}")
        for name in ("free_space_weight", "free_space_margin_factor", "free_space_margin_ratio"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"RegistrationConfig.{name} must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "RegistrationConfig":
        """Config at a named scale (PRESETS: indoor 0.05 m, outdoor 0.3 m), other fields from overrides."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; use one of {sorted(PRESETS)}")
        return cls(voxel_size=PRESETS[name], **overrides)

    def _length(self, name: str) -> float:
        """A SCALED_LENGTHS field: its explicit value, else factor x voxel_size."""
        value = getattr(self, name)
        return float(value) if value is not None else SCALED_LENGTHS[name] * self.voxel_size

    @property
    def source_max_range_m(self) -> float:
        """Source range cap (m); 0 = off."""
        return self._length("source_max_range")

    @property
    def go_max_range_m(self) -> float:
        """GO's source range from the viewpoint (m); 0 = all points."""
        return self._length("go_max_range")

    @property
    def depth_bias_noise_range_m(self) -> float:
        """Range (m) at which the disparity fit's stereo depth noise is one voxel; 0 = unweighted."""
        return self._length("depth_bias_noise_range")

    @property
    def depth_bias_mode(self) -> str:
        """go_depth_bias with "auto" resolved by scale: disparity, near or off."""
        if self.go_depth_bias != "auto":
            return self.go_depth_bias
        return "disparity" if self.voxel_size >= DEPTH_BIAS_AUTO_MIN_VOXEL else "near"

    @property
    def feature_voxel_m(self) -> float:
        """The FF stage's grid (m); at or below voxel_size the FF stage runs on K^ / L^."""
        return self._length("feature_voxel_size")

    @property
    def divergence_max_translation_m(self) -> float:
        """LOGO divergence limit on a key point's displacement (m)."""
        return self._length("divergence_max_translation")

    def at_feature_grid(self) -> "RegistrationConfig":
        """This config with voxel_size = the FF grid (for the FF stage's features, matching and T_c)."""
        if self.feature_voxel_m <= self.voxel_size:
            return self
        return replace(self, voxel_size=self.feature_voxel_m, feature_voxel_size=self.feature_voxel_m)

    @property
    def topk(self) -> int:
        """Effective mutual top-k."""
        return self.mutual_topk if self.mutual_topk is not None else mutual_topk_for(self.num_correspondences)

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict view (for JSON/YAML)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RegistrationConfig":
        """Build from a dict, rejecting unknown keys with a clear error."""
        reject_unknown_keys(cls, data)
        return cls(**data)
