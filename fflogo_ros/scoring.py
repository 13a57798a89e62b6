"""Score a replay against ground truth: per-frame rows, summary metrics, CSV, TUM trajectories and a plot."""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fflogo_core.geometry import matrix_to_pose, registration_errors
from fflogo_core.localization.odometry import OdometryBuffer

# A published pose farther than this from ground truth counts as a gross error (the 0.3 m bound).
GROSS_ERROR_M = 0.3


@dataclass
class FrameRow:
    """What happened to one published input frame."""

    index: int
    stamp_ns: int
    status: str = "unanswered"  # from the node's diagnostics: tracking / rejected / lost / initializing / malformed
    mode: str = ""
    failure: str = ""
    fitness: float = float("nan")
    alignment_ms: float = float("nan")
    published: bool = False
    delay_ms: float = float("nan")  # wall time from the cloud's publication to its pose's arrival (late poses too)
    sent_s: float = float("nan")  # monotonic time the cloud was published
    est: np.ndarray | None = field(default=None, repr=False)
    gt: np.ndarray | None = field(default=None, repr=False)

    @property
    def errors(self) -> tuple[float, float]:
        """(translation m, rotation deg) of the published pose against ground truth, NaN when either is missing."""
        if self.est is None or self.gt is None:
            return float("nan"), float("nan")
        re, te = registration_errors(self.est, self.gt)
        return te, re


def stamp_str(stamp_ns: int) -> str:
    """Exact decimal seconds of an integer nanosecond stamp."""
    return f"{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d}"


def _pct(values: list[float], q: float) -> float:
    """Percentile of finite values (NaN when none)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=np.float64)
    return float(np.percentile(v, q)) if len(v) else float("nan")


def recovery(rows: list[FrameRow], jump: int, frame_period_s: float) -> dict[str, float | int]:
    """After a jump (kidnap) at frame `jump`: the first frame from it whose published pose is within GROSS_ERROR_M,
    and when that pose arrived, in frame periods after the jump frame was published (by the clock: a frame placed
    at once but published late counts when its pose arrived); -1 when none."""
    sent = rows[jump].sent_s if jump < len(rows) else float("nan")
    for r in rows[jump:]:
        te = r.errors[0]
        if r.published and math.isfinite(te) and te <= GROSS_ERROR_M:
            after = (r.sent_s + r.delay_ms * 1e-3 - sent) / frame_period_s
            return {"jump_frame": jump, "recovered_frame": r.index,
                    "recovered_after_frames": round(after, 1) if math.isfinite(after) else -1}
    return {"jump_frame": jump, "recovered_frame": -1, "recovered_after_frames": -1}


def summarize(rows: list[FrameRow]) -> dict[str, float | int]:
    """Frames, localized %, errors (median/p95/max), latency (p50/p95, tracking and global; a pose's delay from
    its cloud's publication), gross errors."""
    te = [r.errors[0] for r in rows if r.published]
    re = [r.errors[1] for r in rows if r.published]
    first = next((i for i, r in enumerate(rows) if r.published), None)
    after = rows[first:] if first is not None else []
    lat = [r.alignment_ms for r in rows]
    track = [r.alignment_ms for r in rows if r.mode == "tracking"]
    glob = [r.alignment_ms for r in rows if r.mode == "global"]
    delay = [r.delay_ms for r in rows if r.published]
    n = len(rows)
    return {
        "frames": n,
        "published": len(te),
        "localized_pct": 100.0 * len(te) / n if n else 0.0,
        "first_localized_frame": -1 if first is None else first,
        "localized_pct_after_first": 100.0 * sum(r.published for r in after) / len(after) if after else 0.0,
        "te_median_m": _pct(te, 50), "te_p95_m": _pct(te, 95), "te_max_m": _pct(te, 100),
        "re_median_deg": _pct(re, 50), "re_p95_deg": _pct(re, 95), "re_max_deg": _pct(re, 100),
        "gross_errors": sum(1 for x in te if math.isfinite(x) and x > GROSS_ERROR_M),
        "latency_p50_ms": _pct(lat, 50), "latency_p95_ms": _pct(lat, 95),
        "tracking_p50_ms": _pct(track, 50), "tracking_p95_ms": _pct(track, 95),
        "global_p50_ms": _pct(glob, 50), "global_max_ms": _pct(glob, 100),
        "pose_delay_p50_ms": _pct(delay, 50), "pose_delay_p95_ms": _pct(delay, 95),
        "unanswered": sum(r.status == "unanswered" for r in rows),  # no answer from the node (lockstep: waited frame_timeout)
        "malformed": sum(r.status == "malformed" for r in rows),
        "flagged": sum(r.status in ("rejected", "lost") for r in rows),
    }


def format_summary(summary: dict[str, float | int]) -> str:
    """The summary as an aligned two-column text table."""
    width = max(len(k) for k in summary)
    lines = [f"{'metric':<{width}}  value", f"{'-' * width}  -----"]
    for k, v in summary.items():
        lines.append(f"{k:<{width}}  {v:.4g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    return "\n".join(lines)


def write_csv(path: Path, rows: list[FrameRow]) -> Path:
    """Per-frame CSV: stamp, node status, scores, estimate and ground-truth poses, errors."""
    pose_cols = ["tx", "ty", "tz", "qx", "qy", "qz", "qw"]
    header = ["index", "stamp", "status", "mode", "failure", "fitness", "alignment_ms", "published", "delay_ms",
              *[f"est_{c}" for c in pose_cols], *[f"gt_{c}" for c in pose_cols], "te_m", "re_deg"]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            base = [r.index, stamp_str(r.stamp_ns), r.status, r.mode, r.failure, r.fitness, r.alignment_ms,
                    int(r.published), r.delay_ms]
            w.writerow(base + _pose_cells(r.est) + _pose_cells(r.gt) + list(r.errors))
    return path


def _pose_cells(T: np.ndarray | None) -> list[float | str]:
    """tx ty tz qx qy qz qw of T, or empty cells."""
    if T is None:
        return [""] * 7
    t, q = matrix_to_pose(T)
    return [*t.tolist(), *q.tolist()]


def write_tum(path: Path, poses: list[tuple[int, np.ndarray]]) -> Path:
    """TUM trajectory: one `stamp tx ty tz qx qy qz qw` line per pose (stamp in seconds)."""
    with path.open("w") as f:
        for stamp_ns, T in poses:
            t, q = matrix_to_pose(T)
            f.write(f"{stamp_str(stamp_ns)} " + " ".join(f"{v:.9f}" for v in (*t, *q)) + "\n")
    return path


def plot_trajectory(path: Path, rows: list[FrameRow], map_xy: np.ndarray | None = None, title: str = "") -> Path:
    """Top view: map (grey), ground truth (black line), published estimates coloured by translation error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 - Agg must be selected first

    fig, ax = plt.subplots(figsize=(8, 7), dpi=110)
    if map_xy is not None and len(map_xy):
        ax.scatter(map_xy[:, 0], map_xy[:, 1], s=0.2, c="0.8", linewidths=0, rasterized=True)
    gt = np.array([r.gt[:2, 3] for r in rows if r.gt is not None])
    if len(gt):
        ax.plot(gt[:, 0], gt[:, 1], "k-", lw=1.2, label="ground truth")
    pub = [r for r in rows if r.published and r.est is not None]
    if pub:
        xy = np.array([r.est[:2, 3] for r in pub])
        err = np.array([r.errors[0] for r in pub])
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.nan_to_num(err, nan=GROSS_ERROR_M), cmap="viridis_r", s=10,
                        vmin=0.0, vmax=max(0.05, float(np.nanpercentile(err, 95)) if np.isfinite(err).any() else 0.05),
                        label="estimate", zorder=3)
        fig.colorbar(sc, ax=ax, label="translation error (m)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def tf_lookup_errors(tf_out: list[tuple[float, str, np.ndarray]], odometry: list[tuple[float, np.ndarray]],
                     gt: dict[int, np.ndarray], stamps: list[int], future_dating: float = 0.0,
                     base_frame: str = "base_link") -> dict[str, object]:
    """A TF listener's view of the localizer: map -> base_link looked up at each frame stamp through the transforms
    the node published (tf_out: stamp, child frame, T_map_child), chained with the odometry's odom -> base_link at
    that stamp when the child is not base_frame; errors against ground truth over the frames after the first
    transform. `tf_*`: as tf2 looks up (interpolated between the two transforms around the stamp, no extrapolation;
    with future-dated transforms this is the correction of an earlier frame, as with AMCL). `tf_own_*`: the
    transform published for that very frame (stamped stamp + future_dating)."""
    chain = "map->base_link" if all(child == base_frame for _, child, _ in tf_out) else "map->odom->base_link"
    published, odom = OdometryBuffer(len(tf_out) + 2, tolerance=0.0), OdometryBuffer(len(odometry) + 2, tolerance=0.0)
    own = {int(round((t - future_dating) * 1e6)): T for t, _child, T in tf_out}  # by frame stamp in microseconds
    for t, _child, T in sorted(tf_out, key=lambda x: x[0]):
        published.add(t, T)
    for t, T in odometry:
        odom.add(t, T)
    first = min((t for t, _, _ in tf_out), default=None)
    te, te_own, asked = [], [], 0
    for s in stamps:
        t = s * 1e-9
        if first is None or t < first - future_dating or s not in gt:
            continue
        asked += 1
        T_odom_base = np.eye(4) if chain == "map->base_link" else odom.at(t)
        if T_odom_base is None:
            continue
        for out, T in ((te, published.at(t)), (te_own, own.get(int(round(t * 1e6))))):
            if T is not None:
                out.append(registration_errors(T @ T_odom_base, gt[s])[1])
    return {"tf_chain": chain, "tf_transforms": len(tf_out), "tf_lookups": len(te),
            "tf_lookup_pct": 100.0 * len(te) / asked if asked else 0.0, "tf_te_median_m": _pct(te, 50),
            "tf_te_p95_m": _pct(te, 95), "tf_te_max_m": float(max(te)) if te else float("nan"),
            "tf_own_te_median_m": _pct(te_own, 50), "tf_own_te_max_m": float(max(te_own)) if te_own else float("nan")}
