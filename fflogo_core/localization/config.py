"""Localizer parameters: every threshold of tracking, gating and global localization, with its reason."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from ..config import RegistrationConfig, check_choices, reject_unknown_keys

TrackingRefiner = Literal["ff_logo", "icp", "logo"]
GlobalMethod = Literal["ff_logo", "planar", "planar+ff"]
FallbackMethod = Literal["ff", "planar", "ff_logo", "none"]


def _eye() -> np.ndarray:
    """4x4 identity (dataclass default factory)."""
    return np.eye(4)


@dataclass
class LocalizerConfig:
    """Localizer thresholds; distances in metres, angles in degrees, times in seconds."""

    # Extrinsic: maps sensor (camera optical) points into base_link. Identity means points arrive in base_link.
    T_base_sensor: np.ndarray = field(default_factory=_eye)

    # --- frame preprocessing -------------------------------------------------------------------------------------
    # Stereo depth noise grows with range^2; beyond ~8 m a 12 cm-baseline camera is worse than 0.3 m, so cut there.
    frame_min_range: float = 0.3
    frame_max_range: float = 8.0
    # An organised frame (H, W) is decimated to every k-th row and column, the smallest k that leaves at most this
    # many pixels (a driver's decimation filter): VGA k=2, 720p k=4. A 0.1 m voxel at 8 m spans ~6 pixels of a VGA
    # camera (f ~525 px), 3 once decimated (720p, f ~700 px: ~9, then 2), so the voxel grid keeps its cells at a
    # quarter (720p: a sixteenth) of the reading cost. 0 = every pixel.
    frame_max_pixels: int = 80_000
    # Tracking voxel: 0.1 m keeps a 640x480 frame to a few thousand points, which bounds the ICP cost per iteration.
    frame_voxel: float = 0.1
    # Random (fixed-seed) subsample cap: ICP cost is linear in it; 2000 points pin a pose far below 1 cm.
    max_track_points: int = 2000
    # Stereo depth noise model sigma(z) = sigma0 + k z^2 (k = sigma_disparity / (f * baseline)); ICP weights 1/sigma^2.
    stereo_sigma0: float = 0.01
    stereo_sigma_range2: float = 0.0015  # sim: 0.1 px at f=674 px (1280 native), b=0.12 m -> 0.00124
    # Fewer points than this after voxelisation and the frame is "weak overlap": flagged, not registered.
    min_frame_points: int = 80

    # --- map ------------------------------------------------------------------------------------------------------
    # Tracking map voxel: point-to-plane ICP needs planes, not density; 0.1 m quarters the crop vs 0.05 m.
    # FF-LOGO (global, fallback) gets crops of a copy at registration.voxel_size (the paper's 0.05 m).
    map_voxel: float = 0.1
    map_tile: float = 2.0  # XY tile size of the crop index
    map_normal_radius: float = 0.3  # normals once at start-up (hybrid radius/KNN search)
    map_normal_max_nn: int = 30

    # --- tracking -------------------------------------------------------------------------------------------------
    # Local map: points within crop_radius of the predicted footprint's centre (at most frame_max_range + margin).
    crop_radius: float = 10.0
    crop_margin: float = 1.0
    # 'ff_logo' (default, the paper's method per frame): FF of the frame against the cached descriptors of the map
    # crop gives coarse poses; LOGO starts from the best-fitting of them and the motion prediction; then the gate.
    # 'logo': LOGO from the prediction only; 'icp': one weighted point-to-plane ICP from the prediction.
    tracking_refiner: TrackingRefiner = "ff_logo"
    # FF per frame (ff_engine.py): at most ff_max_points frame points on the FF grid, each matched among the
    # ff_search_max_nn map descriptors nearest its predicted place within ff_search_radius (the reach of FF beyond
    # the prediction: 0.8 m and 10 deg off at 3 m range is ~1.3 m), the best ff_correspondences matches,
    # ff_tracking_seeds consistency groups, and ff_hypotheses distinct coarse poses scored next to the prediction.
    # 300 (was 600): on six simulated drives, lockstep, the same or more frames accepted and tracking p50 5-22 ms
    # lower (BENCHMARKS.md, "The node's global search and fallback, cheaper")
    ff_max_points: int = 300
    # The node's FF grid (m; map descriptors and frame FPFH at radius fpfh_radius_factor x this); None: the
    # registration config's FF grid (2 x voxel_size). 0.2 m: FPFH over 1 m describes a room corner or a shelf, not a
    # patch of wall; measured on the synthetic room it reaches 0.8 m / 10 deg off the prediction (0.1 m grid:
    # 0.8 m / 0 deg) and costs 25 ms less per VGA frame (BENCHMARKS.md).
    ff_voxel: float | None = 0.2
    ff_search_radius: float = 1.5
    ff_search_max_nn: int = 64
    ff_correspondences: int = 300
    ff_tracking_seeds: int = 32
    ff_hypotheses: int = 8
    # An FF pose replaces the prediction as LOGO's start only when its fitness is this much higher: where fitness is
    # flat (a corridor, one wall) a noise-level gain let a pose 0.24 m off win on the kidnap drive, and LOGO held it.
    ff_min_gain: float = 0.05
    # The last pose competes as a start too (with the same gain): after a gap in a turn that slows down (a spin in
    # place), constant velocity overshoots the next frame by 10 deg and more, beyond ICP's reach.
    still_start: bool = True
    # LOGO per frame: each key-region patch's ICP runs on at most this many of its points (0: all). A patch pose
    # needs a few hundred points; the fused pose is then polished on the whole frame (registration.logo_polish).
    logo_patch_points: int = 150
    # Point-to-plane ICP: correspondences within icp_max_distance; a constant-velocity prediction is a few cm off,
    # so 0.3 m captures it with margin. 6 iterations: on matcher stereo the steps rarely fall below icp_min_step (the
    # noise keeps them jittering), so every ICP ran its full count; 6 against 10 cost nothing in accuracy on either
    # demo and cut the frame time (BENCHMARKS.md, "The gate on matcher stereo").
    icp_max_distance: float = 0.3
    icp_max_iterations: int = 6
    icp_min_step: float = 3e-4  # stop when a Gauss-Newton step moves < 0.3 mm / 0.3 mrad
    # The coarse-to-fine ICP polish of global, fallback and check hypotheses (each of its two stages): they start a
    # voxel to a metre off, so they get more than tracking (20 as before tracking went to 6: with 12, a global pose
    # on the analytic demo stopped 0.32 m off).
    polish_icp_iterations: int = 20
    # The polish's first (wide) stage runs on at most this many frame points, evenly thinned (the second on all): the
    # polish of a global search's 12 hypotheses was 93 % of its time, most of it in nearest-neighbour queries; 0 = all
    polish_coarse_points: int = 500
    # A search's (whole map, near an initial pose, reacquire) fine polish stage on at most this many frame points,
    # evenly thinned; the score is on the whole frame either way, and the fallback and the jump check polish on the
    # whole frame. 0 = all. 1000: 35-45 % cheaper searches, the same verdict on 100 of 100 (BENCHMARKS.md, "A kidnap
    # placed sooner")
    search_fine_points: int = 1000
    # A search's polish stages (wide, fine) run this many ICP iterations (0: polish_icp_iterations); the fallback and
    # the jump check keep theirs. On 200 whole-map searches of 8 matcher drives (every 8th frame), 10 / 8 against
    # 20 / 20: median search 0.40 -> 0.23 s, 122 poses accepted against 124, none wrong, the same verdict on 192
    # (BENCHMARKS.md, "A decisive global pose, a quicker search").
    search_wide_iterations: int = 10
    search_fine_iterations: int = 8
    # Tukey robust kernel scale (m): stereo outliers (mismatches, edges) beyond ~3 sigma get zero weight.
    icp_kernel_scale: float = 0.1

    # --- gating ---------------------------------------------------------------------------------------------------
    # fitness/inlier RMSE are evaluated on the final pose at eval_distance (same definition in every mode).
    eval_distance: float = 0.1
    # A floor only: the relative tests (fitness_drop_ratio, fallback_fitness_ratio against the recent median) catch
    # a slide. On clean (analytic) stereo a correct pose scores 0.86-0.99 and an ICP slide 0.3-0.56; on matcher stereo
    # (the bundled demo) the true pose itself scores 0.57-0.92 with the scene, and 0.65 lost 30 of its 200 frames
    # (BENCHMARKS.md, "The gate on matcher stereo"); in the warehouse drive vga_ware it dips to 0.49 for 2 s, which
    # 0.5 lost (0.45 since 2026-12-23: real time 85.5-87 -> 97.5-99.5 % posed, BENCHMARKS.md "The tracking floor").
    min_fitness: float = 0.45
    # The floors (min_fitness, global_min_fitness) judge the inlier share with each frame point counted by its stereo
    # weight (1 / (stereo_sigma0 + stereo_sigma_range2 z^2)^2) to this power: 0.5 counts a point by its precision
    # 1/sigma, so a view of far, noisy stereo is judged by what the camera sees well. On the warehouse drive
    # vga_s3100034 (frames 131-147, median range 6.3-7.4 m) the truth fits 0.39-0.51 of its points, 0.61-0.67 so
    # weighted, and the plain share refused 32 frames; the relative tests (fitness_consistency, fitness_drop_ratio, ...)
    # keep the plain share (BENCHMARKS.md, "The fitness floors count each point by its precision"). 0: the plain share.
    floor_weight_power: float = 0.5
    # Inlier RMSE of a correct pose is ~ the stereo noise (4-5 cm) at eval_distance 0.1 m; 0.07 m means "smeared".
    max_inlier_rmse: float = 0.07
    # Jump between refined and predicted pose while tracking. Translation: a wheeled robot cannot change its speed
    # by 2.5 m/s within one 10 Hz frame, so 0.25 m is far above a prediction error and far below a kidnap.
    # Rotation: robots spin up fast (the demo bag's yaw rate jumps 10 deg/frame in one frame), so 15 deg.
    max_jump_translation: float = 0.25
    max_jump_rotation_deg: float = 15.0
    # The jump limits grow with the time since the last accepted pose: a robot at max_speed / max_yaw_rate_deg covers
    # more than 0.25 m / 15 deg after a dropped frame or a global search. At 10 Hz (0.2 m, 12 deg) they do not bind.
    max_speed: float = 2.0
    max_yaw_rate_deg: float = 120.0
    # Fallback when the refinement from the prediction is rejected: 'ff' (default) = FF of the frame against the
    # cached descriptors of the whole crop under the predicted footprint (any rotation: a spin the constant-velocity
    # model missed), the best fallback_max_hypotheses polished by ICP; 'planar' = the correlative search within
    # fallback_radius of the prediction (all yaws), polished by ICP; 'ff_logo' = the full FF-LOGO pipeline on the
    # crop (seconds per frame); 'none'. The fallback may correct more than the tracking gate allows.
    fallback: FallbackMethod = "ff"
    # A tracking result that passes the gate but scores below this share of the median fitness of the last 10
    # accepted frames also runs the fallback; the better-scoring of the two is kept (ICP slides in fast turns). When
    # tracking's own pose wins, its fitness becomes the new baseline (the scene fits less there).
    fitness_consistency: float = 0.95
    # Whatever wins must still score this share of that median, else the frame is rejected: after a kidnap the
    # fallback finds "something" near the old place at fitness ~0.6 while the demo's frames score 0.86-0.99.
    fitness_drop_ratio: float = 0.8
    # A fallback pose (a correction beyond the tracking gate) must score this share: the right pose after a spin fits
    # as well as the frames before it, while an alias (a rotated or shifted look-alike near the prediction, as after
    # a sudden 1.9 m jump of the input) fits 0.72-0.80 of them (BENCHMARKS.md, issue 13).
    fallback_fitness_ratio: float = 0.9
    # A fallback pose this close to tracking's own (which passed the gate) is no correction: tracking's ratio applies.
    same_pose_translation: float = 0.05
    same_pose_rotation_deg: float = 1.0
    # An accepted fallback pose keeps the velocity the track had (the correction is no motion of the robot).
    fallback_keeps_velocity: bool = True
    # A catch-up frame that ICP cannot place from the kept velocity is tried once more at the velocity of the
    # fallback's correction (MotionModel.predict_jump): in a turn in place the correction is the turn.
    catch_up_jump_velocity: bool = True
    # The fine stage of the fallback's polish runs this many iterations (0: polish_icp_iterations): a spin's candidate
    # converges slowly along an aisle under the Tukey kernel; on vga_ware in real time 20 stopped 0.35 m off the pose
    # that 30 reach (fitness 0.52 against 0.67), and that pose was accepted.
    fallback_polish_iterations: int = 40
    # The fallback's fine polish stage on at most this many frame points, evenly thinned (0 = all), and then the best
    # hypothesis by tracking's ICP on the whole frame. 700: 104 fallbacks of 8 drives 30 % cheaper, their poses 1.70
    # -> 1.79 cm off; in lockstep the same accepted frames on 8 drives (vga_ware's TE p95 5.8 -> 6.7 cm, the others
    # within 0.1 cm); in real time the kidnap's pose sooner in 5 of 5 rounds on two drives (BENCHMARKS.md, "A cheaper
    # fallback").
    fallback_polish_points: int = 700
    # Coarse seeds (the fallback's FF poses and spins, the FF global search's poses) are ranked for the polish by one
    # scoring pass on at most this many frame points, evenly thinned (0 = all). 500: the same poses on 104 of 104
    # fallbacks and in lockstep on 8 drives, each fallback 10 % cheaper (BENCHMARKS.md, "A cheaper fallback").
    seed_rank_points: int = 500
    # The published covariance also from the fitness profile (covariance.profile_inflated): the pose shifted along
    # base x and y by eval_distance, 2 x eval_distance, ... up to this (m), scored on 500 frame points; where a shift
    # fits >= covariance_profile_ratio of the pose, the variance along that axis is at least that shift squared.
    # 0 = off (the point-to-plane Hessian covariance alone, which reports centimetres on an aisle of look-alikes).
    covariance_profile_max_shift: float = 0.0
    covariance_profile_ratio: float = 0.95
    # A floor (std, added in quadrature to the diagonal) on the published covariance: the error every residual shares
    # (the stereo's systematic depth error, the map's sampling), which the point-to-plane Hessian cannot show. On
    # matcher stereo the Hessian says 3-4.5 mm where poses are 1.5-2 cm off, and 1.5-16 % of poses lie inside its 95 %
    # ellipse; these floors are the smallest (0.5 cm / 0.25 deg steps) that put >= 95 % of xy errors and yaw errors
    # inside on three calibration drives (BENCHMARKS.md, "An honest covariance"); z, roll and pitch get them too,
    # uncalibrated. Gates use the Hessian covariance.
    covariance_floor_translation: float = 0.02
    covariance_floor_rotation_deg: float = 0.5
    fallback_radius: float = 1.0
    fallback_max_hypotheses: int = 3
    # 'ff' also ranks the prediction turned in place by multiples of this (deg; 0: off) next to the FF poses.
    fallback_spin_step_deg: float = 45.0
    fallback_max_jump_translation: float = 1.0
    # Any rotation: a wheeled robot spins in place faster than the constant-velocity model follows (the simulated
    # drives turn 76 deg and 180 deg between two frames); the fitness gates still apply.
    fallback_max_jump_rotation_deg: float = 180.0
    # A pose that moved beyond max_jump_translation / max_jump_rotation_deg from the prediction (a fallback, or
    # tracking after a gap widened its limits) is checked against the global search within this radius of the
    # prediction: a distinct pose (> global_distinct_distance away) that fits better makes it ambiguous, and the
    # frame is flagged. On matcher stereo an alias after a 1.9 m jump of the input reaches 0.90 of the recent
    # fitness, past fallback_fitness_ratio, while the true pose 1.9 m away fits better still (BENCHMARKS.md, "The
    # gate on matcher stereo"). 0: off.
    jump_check_radius: float = 3.0
    # A frame that tracking cannot place reacquire_gap s or more after the last accepted pose (frames dropped during
    # a global search, an occlusion) runs the global search around the prediction, within max_speed x gap +
    # crop_margin (at most reacquire_max_radius): the track resumes on the newest frame, not on a stale one.
    reacquire_gap: float = 0.5
    reacquire_max_radius: float = 10.0
    # The node's catch-up tracks this many frames after a global pose by the full tracking path (FF-LOGO, the
    # fallback when doubtful) instead of ICP alone: from a search's pose 0.13 m off on the matcher rooms drive the
    # catch-up ICP slid to 0.53 m at fitness 0.57-0.62, past the gate and the drop ratio; with 3 such frames it
    # stayed within 0.11 m (BENCHMARKS.md, "The catch-up after a global pose"). 0: ICP alone.
    catch_up_full_frames: int = 3
    # N rejections in a row -> lost -> global relocalization on that same frame.
    max_consecutive_rejections: int = 2
    # A frame that neither tracking nor the fallback places, with a tracked fitness below this x the recent median,
    # is lost at once: the global search runs on it instead of on the next frame (a kidnap leaves no fit near the old
    # place, so the next frame's tracking and fallback, ~0.3 s at VGA, only delay the search). 0 = off. 0.5: the
    # kidnap's pose 2-3.5 frame periods sooner in real time (median 7.5 / 13.05 against 9.5 / 16.5 on two drives,
    # 9 rounds), the same poses in lockstep on 6 drives without a kidnap, none > 0.3 m off in the jumps bench
    # (BENCHMARKS.md, "A kidnap searched on its own frame")
    lost_fitness_ratio: float = 0.5
    # Such a frame at most this long (s) after the last accepted pose skips the fallback too: over a short gap the
    # prediction is close unless the robot was carried off (a turn the motion model missed needs a longer gap, and
    # the fallback still runs after one). 0 = off: the fallback runs first. 0.15 (1.5 frame periods at 10 Hz): the
    # kidnap's pose sooner in 6 of 6 real-time rounds on two drives (median 13.9 / 12.7 against 16.0 / 19.1 frame
    # periods), the same poses in lockstep on 8 drives and in the jumps bench (BENCHMARKS.md, "A kidnap searched on
    # its own frame")
    lost_skip_fallback_gap: float = 0.15
    # Degeneracy gate (tracking, fallback, catch-up): the largest translational std (m) of the point-to-plane
    # covariance at the pose, before the floors; None disables it. 0.025: a slide along a wall that fitted as well as
    # the truth (vga_s3100043's frames 187-190, 0.28-0.70 m off at fitness 0.97-0.98) scored 0.027-0.069 m, every
    # right pose (TE < 0.1 m) of 20 matcher drives in lockstep <= 0.018 m (BENCHMARKS.md, "The final defaults on
    # twelve new drives"). The Hessian is overconfident where map normals are noisy (a flat wall reads 7 mm), so it
    # catches the worst slides only
    max_translation_std: float | None = 0.025

    # --- motion model ---------------------------------------------------------------------------------------------
    max_prediction_dt: float = 1.0  # longer gaps: predict "no motion" rather than extrapolate a stale velocity
    # With wheel odometry: when its prediction and constant velocity's disagree by more than this (slip), LOGO also
    # runs from the constant-velocity one and the better-fitting result is kept.
    # Only for frames at most odometry_check_max_gap s after the last pose: over longer gaps constant velocity is
    # the worse guess, and the second LOGO only costs time (measured in real time, BENCHMARKS.md issue 13).
    odometry_check_translation: float = 0.05
    odometry_check_rotation_deg: float = 3.0
    odometry_check_max_gap: float = 0.25
    # Lost with wheel odometry: while the odometry has carried the robot at most this far (m, straight line in the
    # odometry frame) from the last accepted pose, each lost frame is tracked from the odometry's prediction first
    # (refine, fallback, jump check), gated with the base jump limits plus odometry_bridge_error per metre (and per
    # degree) the odometry moved; the whole-map search runs only when that fails. Odometry drifts 2-5 % (the
    # simulated drives' model), so 5 m keeps its prediction within ~0.25 m. On the matcher warehouse drive with
    # odometry, lockstep: 189 of 200 frames accepted instead of 157, none more than 0.3 m off (BENCHMARKS.md, "Lost,
    # with wheel odometry"). 0: off, lost frames search the whole map. Without odometry it changes nothing.
    odometry_bridge_max_distance: float = 5.0
    odometry_bridge_error: float = 0.05
    # Once the odometry bridged a loss, every accepted pose (until a whole-map search places the robot, or the odometry
    # moves beyond odometry_bridge_max_distance) must lie within this (m) + odometry_bridge_error per metre moved of
    # the odometry's dead reckoning from the last pose before the loss: tracking that slides along a degenerate aisle
    # drifts away from it.
    odometry_bridge_floor: float = 0.15

    # --- global localization --------------------------------------------------------------------------------------
    # Hypotheses: 'planar' (default) = gravity-aligned correlative search (wheeled-robot prior: roll = pitch = 0,
    # base_link planar_base_height above the floor); 'ff_logo' = FF of the frame against the cached descriptors of
    # each grid crop (no prior); 'planar+ff' = both sources' hypotheses, side by side. Either way ICP polishes each
    # hypothesis in all 6 DoF. 'planar' stays the default: measured on the demo drive, 'ff_logo' accepted poses 3.7 m
    # off and took 3 s per search; upright FF and 'planar+ff' are measured in BENCHMARKS.md.
    global_method: GlobalMethod = "planar"
    planar_base_height: float = 0.0
    # Stricter than tracking: a global pose has no prediction to agree with, so it must explain more of the frame.
    # On the analytic demo a correct pose scores 0.86-0.99 and the best wrong hypothesis <= 0.6; on the matcher demo
    # the true pose scores down to 0.57, so the ambiguity ratio below does the separating.
    global_min_fitness: float = 0.55
    # The best distinct runner-up (> global_distinct_distance away) scoring at least this share of the best's
    # fitness makes the place ambiguous: rejected. Correct poses on the demo and the synthetic room beat the
    # runner-up by a ratio of 0.55-0.66; a featureless blob of points fits many places almost equally.
    global_ambiguity_ratio: float = 0.85
    # Degeneracy: a global pose whose largest translational std (from the covariance) exceeds this is rejected
    # (a single wall or slab fits anywhere along itself). Correct poses on the demo: 1-3 mm.
    global_max_translation_std: float = 0.05
    global_distinct_distance: float = 0.5
    # Free space vetoes global poses: a hypothesis that puts more than this many map points (within frame_max_range of
    # the camera, per frame point) clearly in front of what the camera saw is never accepted; the camera saw nothing
    # along each ray up to its surface. Margins and bins are the registration's (free_space_margin_factor x
    # map_voxel, free_space_margin_ratio, free_space_bin_deg). A vetoed pose still counts as a rival in the ambiguity
    # test, so the veto only ever turns an acceptance into a rejection (a rigidly moved or fused cloud, whose view is
    # not its camera's, is not relocalized: its true pose is vetoed too). On matcher VGA drives the true pose has
    # 0-0.0017 (24 frames, 3 drives), the rooms drive's 90 deg alias, confirmed by two searches in a row without the
    # veto, 0.008-0.009; real KITTI stereo/LiDAR true poses 0.0005 median, 0.0056 max (BENCHMARKS.md, "Free space in
    # the node's global search"). None: off.
    global_max_free_space: float | None = 0.005
    # A global pose found without an initial pose (start-up, after being lost) is accepted only once the searches
    # of this many frames in a row (global_confirm_max_misses failed ones aside) agree on it: within
    # global_distinct_distance plus what max_speed / max_yaw_rate_deg allow between them; frames in between, as the
    # node's catch-up gets them, are tracked from it. Until then the frames are flagged. On the matcher rooms drive
    # one search accepted a 90 deg alias 3.7 m off that the searches of the frames before and after called
    # ambiguous (BENCHMARKS.md). 1: off.
    global_confirm_frames: int = 2
    # Failed searches (ambiguous, or none passing the gate) tolerated in a row between two that agree: on the matcher
    # warehouse drive every other search of the right pose was ambiguous for 18 frames.
    global_confirm_max_misses: int = 1
    # A decisive whole-map pose needs no confirmation: one whose best distinct rival (any hypothesis more than
    # global_distinct_distance away) fits below this share of its fitness is accepted at once. On 400 searches of 8
    # matcher drives (every 4th frame) every accepted pose was right, its rival at 0.53-0.85 of it (median 0.75, 33 %
    # below 0.7); every search whose best was wrong had a rival at >= 0.91 of it (ambiguous); the rooms drive's
    # alias, accepted once before the free-space veto, had 0.78 (BENCHMARKS.md, "A decisive global pose"). None: off.
    global_decisive_ratio: float | None = 0.7
    # Rivals for that test only among hypotheses the camera's free space does not contradict (global_max_free_space):
    # a place the camera saw through is no place the robot could be. They still make a search ambiguous (the veto
    # only ever rejects). Only rivals at >= global_decisive_ratio are checked (a check is a pass over the map points in
    # view). On 400 searches (today's search) 201 of 240 accepted poses were then decisive against 79 (BENCHMARKS.md,
    # "A decisive global pose").
    global_decisive_clear_rivals: bool = True
    # The frames tracked from a pending (unconfirmed) global pose: after this many rejected in a row it is dropped, so
    # that the next search comes sooner (a look-alike does not track: real-time runs tracked all or none of them)
    pending_track_max_failures: int = 3
    # 'ff_logo' grid: crops of this radius around XY positions every global_grid_stride metres, global_ff_hypotheses
    # coarse poses from each.
    global_crop_radius: float = 10.0
    global_grid_stride: float = 6.0
    global_min_crop_points: int = 500
    global_max_candidates: int = 64
    global_ff_hypotheses: int = 3
    # 'ff_logo' and 'planar+ff': the crops' coarse poses upright (yaw + translation voted by pairs of matches, upright.py: a wheeled
    # robot's base stays level with the map), instead of 6-DoF consistency groups
    global_ff_upright: bool = False
    global_polish_top: int = 8
    # Search radius around an initial pose (RViz "2D Pose Estimate" clicks are rarely better than 1-2 m).
    global_initial_pose_radius: float = 3.0
    # FF-LOGO on the crops under the best hypotheses (0 disables). Off by default: on a 10 m crop the pipeline
    # currently takes minutes (dense feature correlation), see the report; flip on when it is fast enough.
    global_top_k: int = 0
    # Wheeled-robot prior (optional): reject global hypotheses whose base z-axis tilts more than this from the
    # map's +z. None disables the prior.
    planar_max_tilt_deg: float | None = 10.0
    # Registration config handed to fflogo_core.register for global localization and the fallback.
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)

    def __post_init__(self) -> None:
        """Normalise the extrinsic to a float 4x4 array, validate it and the choice fields."""
        check_choices(self)
        T = np.asarray(self.T_base_sensor, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_base_sensor must be a finite 4x4 matrix, got shape {T.shape}")
        self.T_base_sensor = T
        if int(self.global_confirm_frames) < 1:
            raise ValueError(f"global_confirm_frames must be >= 1 (1: off), got {self.global_confirm_frames}")
        if not float(self.floor_weight_power) >= 0.0 or not np.isfinite(float(self.floor_weight_power)):
            raise ValueError(f"floor_weight_power must be a finite number >= 0 (0: the plain share), got {self.floor_weight_power!r}")
        if int(self.catch_up_full_frames) < 0:
            raise ValueError(f"catch_up_full_frames must be >= 0, got {self.catch_up_full_frames}")
        if not float(self.covariance_profile_max_shift) >= 0.0 or not 0.0 < float(self.covariance_profile_ratio) <= 1.0:
            raise ValueError(f"covariance_profile_max_shift must be >= 0 and covariance_profile_ratio in (0, 1], got "
                             f"{self.covariance_profile_max_shift}, {self.covariance_profile_ratio}")
        if not float(self.covariance_floor_translation) >= 0.0 or not float(self.covariance_floor_rotation_deg) >= 0.0:
            raise ValueError(f"covariance_floor_translation and covariance_floor_rotation_deg must be >= 0, got "
                             f"{self.covariance_floor_translation}, {self.covariance_floor_rotation_deg}")
        if int(self.fallback_polish_points) < 0 or int(self.seed_rank_points) < 0:
            raise ValueError("fallback_polish_points and seed_rank_points must be >= 0 (0: all frame points), got "
                             f"{self.fallback_polish_points}, {self.seed_rank_points}")
        if int(self.fallback_polish_iterations) < 0:
            raise ValueError(f"fallback_polish_iterations must be >= 0 (0: polish_icp_iterations), got "
                             f"{self.fallback_polish_iterations}")
        if int(self.pending_track_max_failures) < 1:
            raise ValueError(f"pending_track_max_failures must be >= 1, got {self.pending_track_max_failures}")
        if int(self.search_wide_iterations) < 0 or int(self.search_fine_iterations) < 0:
            raise ValueError("search_wide_iterations and search_fine_iterations must be >= 0 (0: polish_icp_iterations), "
                             f"got {self.search_wide_iterations}, {self.search_fine_iterations}")
        if self.global_decisive_ratio is not None and not 0.0 <= float(self.global_decisive_ratio) <= 1.0:
            raise ValueError(f"global_decisive_ratio must be in [0, 1] or None (off), got {self.global_decisive_ratio!r}")
        if int(self.global_confirm_max_misses) < 0:
            raise ValueError(f"global_confirm_max_misses must be >= 0, got {self.global_confirm_max_misses}")
        if self.global_max_free_space is not None and not float(self.global_max_free_space) >= 0.0:
            raise ValueError(f"global_max_free_space must be >= 0 or None (off), got {self.global_max_free_space!r}")
        if isinstance(self.registration, dict):
            self.registration = RegistrationConfig.from_dict(self.registration)

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict view (for JSON/YAML)."""
        data = asdict(self)
        data["T_base_sensor"] = self.T_base_sensor.tolist()
        data["registration"] = self.registration.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "LocalizerConfig":
        """Build from a dict, rejecting unknown keys with a clear error."""
        reject_unknown_keys(cls, data)
        return cls(**data)
