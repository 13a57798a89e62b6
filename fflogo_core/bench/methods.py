"""Method registry of the benchmark: the peers and ours (FF, FF+GO, FF+LOGO per feature backend), data-driven."""
from __future__ import annotations

import importlib
import logging
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, ClassVar

import numpy as np

from . import peers

log = logging.getLogger(__name__)

PeerFn = Callable[[np.ndarray, np.ndarray, int, float], np.ndarray]

# our refine modes and the paper's ablation names: FF (no refinement), FF+GO, FF+LOGO
GROUPS: dict[str, str] = {"peers": "peer", "ours": "ours"}
OURS_REFINE: dict[str, tuple[str, str]] = {"ff": ("none", "FF"), "ffgo": ("go", "FF+GO"), "fflogo": ("logo", "FF+LOGO")}


@dataclass
class MethodOutput:
    """A method's estimate and optional per-stage seconds and extra fields."""

    transformation: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Method:
    """A benchmark method: a name, a table label, whether it is randomised, and how to run it."""

    name: str
    label: str
    randomised: bool
    run: Callable[[np.ndarray, np.ndarray, int, float], MethodOutput]
    group: str = "peer"  # "peer" or "ours"
    optional: bool = False  # not in the default list


def _wrap(fn: PeerFn) -> Callable[[np.ndarray, np.ndarray, int, float], MethodOutput]:
    """Adapt a peer `(src, tgt, seed, voxel) -> 4x4` to MethodOutput."""

    def run(source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> MethodOutput:
        return MethodOutput(np.asarray(fn(source, target, seed, voxel), dtype=np.float64))

    run.__doc__ = fn.__doc__
    return run


@dataclass(frozen=True)
class OursRunner:
    """Picklable runner of `fflogo_core.register` for one feature backend and refine mode."""

    features: str
    refine: str
    overrides: tuple[tuple[str, Any], ...] = ()
    takes_viewpoint: ClassVar[bool] = True  # the runner passes the source's sensor position (register's viewpoint)

    def __call__(self, source: np.ndarray, target: np.ndarray, seed: int, voxel: float,
                 source_viewpoint: np.ndarray | None = None) -> MethodOutput:
        """Register with RegistrationConfig(voxel_size=voxel, features, refine, seed) and the overrides.

        Rows whose effective config is the same (e.g. the default 'auto' and the backend it picks) run once per
        pair: a repeat returns the remembered output with base_cached, and the runner charges its seconds."""
        from .. import RegistrationConfig, register
        from ..features import backend_kinds

        cfg = RegistrationConfig(voxel_size=voxel, features=self.features, refine=self.refine, seed=int(seed),
                                 **dict(self.overrides))
        kinds = backend_kinds(cfg)
        effective = replace(cfg, features=kinds[0]) if len(kinds) == 1 else cfg
        view = None if source_viewpoint is None else tuple(np.asarray(source_viewpoint, dtype=np.float64).ravel())
        key = (repr(effective), peers.fingerprint(source), peers.fingerprint(target), view)
        hit = _OURS_MEMO.get(key)
        if hit is not None:
            out, seconds = hit
            return MethodOutput(out.transformation.copy(), {**out.timings, "base_s": seconds},
                                {**out.extra, "base_cached": True})
        t0 = time.perf_counter()
        res = register(source, target, cfg, source_viewpoint=source_viewpoint)
        keys = ("fitness", "inlier_rmse", "num_correspondences", "num_inliers", "num_coupled_target", "refine_method",
                "hypothesis", "depth_bias")
        extra = {k: getattr(res, k) for k in keys if hasattr(res, k)}
        timings = {k: float(v) for k, v in (getattr(res, "timings", None) or {}).items()}
        out = MethodOutput(np.asarray(res.transformation, dtype=np.float64), timings, extra)
        _OURS_MEMO[key] = (out, time.perf_counter() - t0)
        while len(_OURS_MEMO) > peers.MEMO_SIZE:
            _OURS_MEMO.pop(next(iter(_OURS_MEMO)))
        return out


_OURS_MEMO: dict[tuple, tuple[MethodOutput, float]] = {}  # (effective config, clouds) -> (output, seconds)


def _learned_weights(mod: Any, weights_path: str | None) -> bool:
    """True when the learned backend has weights to load (an explicit path, or the module's default file)."""
    path = weights_path or getattr(mod, "DEFAULT_WEIGHTS", None)
    return path is not None and Path(path).is_file()


def feature_backends(weights_path: str | None = None) -> list[str]:
    """Feature backends `register` can use now: 'fpfh', plus 'learned' when importable and its weights exist."""
    names = ["fpfh"]
    try:
        mod = importlib.import_module("fflogo_core.features.learned")
    except Exception as exc:  # noqa: BLE001 - a backend under construction must not break the benchmark
        log.debug("learned backend unavailable: %s", exc)
        return names
    ready = getattr(mod, "is_available", None)
    try:
        ok = bool(ready()) if callable(ready) and weights_path is None else _learned_weights(mod, weights_path)
    except Exception as exc:  # noqa: BLE001
        log.debug("learned backend not ready: %s", exc)
        ok = False
    if ok:
        names.append("learned")
    return names


def _global_peer(name: str, label: str, randomised: bool, fn: PeerFn, icp_optional: bool = False) -> list[Method]:
    """A global peer (its runs memoised) and its '<name>-icp' row: the memoised result + `peers.icp_polish`."""

    def base(source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> MethodOutput:
        return MethodOutput(peers.run_base(name, fn, source, target, seed, voxel)[0])

    def polished(source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> MethodOutput:
        T, timings, reused = peers.polish_peer(name, fn, source, target, seed, voxel)
        return MethodOutput(T, timings, {"base_cached": reused})

    base.__doc__, polished.__doc__ = fn.__doc__, f"{fn.__doc__} Then peers.icp_polish."
    icp_label = f"{label.removesuffix(' (Open3D)')} + ICP (Open3D)"
    return [Method(name, label, randomised, base),
            Method(f"{name}-icp", icp_label, randomised, polished, optional=icp_optional)]


def _oriented_ransac() -> Method:
    """FPFH + RANSAC + ICP with every normal oriented towards its cloud's sensor, as register() orients ours: the
    tutorial leaves the sign to the eigen solver, so under the bench's rotations its FPFH disagrees between clouds."""

    def run(source: np.ndarray, target: np.ndarray, seed: int, voxel: float,
            source_viewpoint: np.ndarray | None = None) -> MethodOutput:
        view = np.zeros(3) if source_viewpoint is None else np.asarray(source_viewpoint, dtype=np.float64)
        T0 = peers.fpfh_ransac(source, target, seed, voxel, viewpoints=(view, np.zeros(3)))
        return MethodOutput(peers.icp_polish(source, target, T0, voxel))

    run.takes_viewpoint = True  # type: ignore[attr-defined]
    return Method("ransac-view-icp", "FPFH + RANSAC + ICP (Open3D), normals towards the sensors", True, run,
                  optional=True)


def _peer_methods() -> list[Method]:
    """The peers, in the table's order; each global peer is followed by its '+ICP' row."""
    return [
        Method("icp", "ICP (Open3D, point-to-point)", False, _wrap(peers.icp)),
        *_global_peer("ransac", "FPFH + RANSAC (Open3D)", True, peers.fpfh_ransac),
        _oriented_ransac(),
        *_global_peer("fgr", "FGR (Open3D)", True, peers.fgr),
        *_global_peer("kiss-matcher", "KISS-Matcher", True, peers.kiss_matcher),
        *_global_peer("filterreg", "FilterReg (probreg)", False, peers.filterreg, icp_optional=True),
        *_global_peer("gmmreg", "GMMReg (probreg)", False, peers.gmmreg, icp_optional=True),
        Method("gmmtree", "GMMTree (probreg)", False, _wrap(peers.gmmtree), optional=True),
        Method("cpd", "CPD rigid (probreg)", False, _wrap(peers.cpd), optional=True),
        *_global_peer("gicp", "GICP (small_gicp)", False, peers.gicp),
    ]


def _our_methods(backends: list[str], weights_path: str | None = None) -> list[Method]:
    """FF, FF+GO, FF+LOGO with the defaults ('ff', 'ffgo', 'fflogo': features 'auto'), then per backend
    ('fflogo-fpfh' listed, 'ff-fpfh' / 'ffgo-fpfh' optional)."""
    over = (("weights_path", weights_path),) if weights_path else ()
    out = [Method(prefix, f"{label} (default)", True, OursRunner("auto", refine, over), "ours")
           for prefix, (refine, label) in OURS_REFINE.items()]
    for backend in backends:
        b_over = over if backend == "learned" else ()
        for prefix, (refine, label) in OURS_REFINE.items():
            out.append(Method(f"{prefix}-{backend}", f"{label} ({backend})", True, OursRunner(backend, refine, b_over),
                              "ours", optional=prefix != "fflogo"))
    return out


# the coarse stage beyond the paper (RegistrationConfig flags), switched off one at a time from the defaults
COARSE_ABLATION: dict[str, tuple[str, str, tuple[tuple[str, Any], ...], bool]] = {
    "ff-ransac": ("none", "FF (default, one RANSAC T_c)", (("coarse_method", "ransac"),), False),
    "fflogo-ransac": ("logo", "FF+LOGO (default, one RANSAC T_c)", (("coarse_method", "ransac"),), False),
    "fflogo-fitness": ("logo", "FF+LOGO (default, plain-fitness verification)",
                       (("hypothesis_score", "fitness"), ("coarse_score", "fitness")), False),
    "fflogo-1hyp": ("logo", "FF+LOGO (default, LOGO from T_c only)",
                    (("refine_hypotheses", 1), ("structure_hypotheses", 0)), False),
    "fflogo-c1000": ("logo", "FF+LOGO (default, 1000 correspondences)", (("num_correspondences", 1000),), True),
}


def _coarse_ablation(weights_path: str | None = None) -> list[Method]:
    """Default FF / FF+LOGO with one coarse-stage choice off (COARSE_ABLATION)."""
    over = (("weights_path", weights_path),) if weights_path else ()
    return [Method(name, label, True, OursRunner("auto", refine, over + flags), "ours", optional=opt)
            for name, (refine, label, flags, opt) in COARSE_ABLATION.items()]


# the paper's FF front end (no source range cap / outlier removal, FF on the 0.05 m grid): ablates ours beyond the paper
PAPER_FRONT_END: tuple[tuple[str, Any], ...] = (("source_max_range", 0.0), ("source_outlier_filter", False),
                                                 ("feature_voxel_size", 0.0))


def _front_end_ablation() -> list[Method]:
    """Optional FF / FF+LOGO (fpfh) with the paper's front end, to measure what our front end buys."""
    return [Method(f"{prefix}-fpfh-paperfront", f"{OURS_REFINE[prefix][1]} (fpfh, paper front end)", True,
                   OursRunner("fpfh", OURS_REFINE[prefix][0], PAPER_FRONT_END), "ours", optional=True)
            for prefix in ("ff", "fflogo")]


# LOGO beyond the paper (RegistrationConfig.logo_select / logo_polish), switched off one at a time for the ablation
LOGO_ABLATION: dict[str, tuple[str, tuple[tuple[str, Any], ...]]] = {
    "paperlogo": ("paper LOGO: fusion only", (("logo_select", False), ("logo_polish", False))),
    "noselect": ("no hypothesis selection", (("logo_select", False),)),
    "nopolish": ("no GO polish", (("logo_polish", False),)),
}


def _logo_ablation() -> list[Method]:
    """Optional FF+LOGO (fpfh) variants with one beyond-the-paper LOGO choice off (or both: the paper's LOGO)."""
    return [Method(f"fflogo-fpfh-{key}", f"FF+LOGO (fpfh, {label})", True, OursRunner("fpfh", "logo", over), "ours",
                   optional=True) for key, (label, over) in LOGO_ABLATION.items()]


def variant_methods(specs: tuple[str, ...], weights_path: str | None = None) -> list[Method]:
    """Ours with RegistrationConfig overrides from `NAME:field=value,...` specs (refine / features fields pick the
    mode and backend; default logo / auto), named 'v-NAME'; unknown fields raise ValueError."""
    from ..config import RegistrationConfig, parse_overrides, reject_unknown_keys

    out = []
    for spec in specs:
        name, _, body = spec.partition(":")
        items = [item for item in re.split(r",(?![^\[]*\])", body) if item]  # a [list] keeps its commas
        if not name or any("=" not in item for item in items):
            raise ValueError(f"--variant expects NAME:field=value,..., got {spec!r}")
        values = parse_overrides(items)
        reject_unknown_keys(RegistrationConfig, values)
        refine, features = values.pop("refine", "logo"), values.pop("features", "auto")
        over = (("weights_path", weights_path),) if weights_path else ()
        mode = {r: label for r, label in OURS_REFINE.values()}.get(refine, refine)
        out.append(Method(f"v-{name}", f"{mode} ({features}, {body})",
                          True, OursRunner(features, refine, over + tuple(sorted(values.items()))), "ours"))
    return out


def all_methods(weights_path: str | None = None, variants: tuple[str, ...] = ()) -> dict[str, Method]:
    """Every method available now, by name, in table order (weights_path: learned-backend weights to use;
    variants: `--variant` specs, see variant_methods)."""
    ours = (_our_methods(feature_backends(weights_path), weights_path) + _coarse_ablation(weights_path)
            + _front_end_ablation() + _logo_ablation() + variant_methods(variants, weights_path))
    return {m.name: m for m in _peer_methods() + ours}


def resolve(names: list[str] | None, weights_path: str | None = None, variants: tuple[str, ...] = ()) -> list[Method]:
    """Methods for CLI names; groups 'default', 'all', 'peers', 'ours'; unknown names raise ValueError; every
    variant is added at the end."""
    available = all_methods(weights_path, variants)
    if not names:
        names = ["default"]
    chosen: list[Method] = []
    for name in names:
        if name == "default":
            group = [m for m in available.values() if not m.optional]
        elif name == "all":
            group = list(available.values())
        elif name in GROUPS:
            group = [m for m in available.values() if m.group == GROUPS[name]]
        elif name in available:
            group = [available[name]]
        else:
            raise ValueError(f"unknown method {name!r}; available: {', '.join(available)} "
                             "(groups: default, all, peers, ours)")
        chosen.extend(m for m in group if m not in chosen)
    chosen.extend(m for m in variant_methods(variants, weights_path) if m.name not in {c.name for c in chosen})
    return chosen
