"""FF-stage feature backends (FPFH now, the learned geometric transformer when its weights ship)."""
from __future__ import annotations

from .base import Cloud, FeatureBackend, Features
from .fpfh import FPFHBackend

__all__ = ["Cloud", "FeatureBackend", "Features", "FPFHBackend", "backend_kinds", "make_backend"]


# "auto" uses the learned backend where the FF grid is within this factor of the grid the network was trained on
# (0.1 m: indoor scale); beyond it (outdoor, 0.6 m at voxel 0.3) FPFH, which won there (BENCHMARKS.md)
AUTO_LEARNED_MAX_GRID_RATIO = 2.0


def backend_kinds(config: "RegistrationConfig") -> list[str]:  # noqa: F821
    """The backends config.features runs: itself; both for 'hybrid' (matches pooled); 'auto' picks by scale."""
    if config.features == "hybrid":
        return ["fpfh", "learned"]
    if config.features == "auto":
        from ..nn.config import PrepareConfig  # the shipped weights' grid (MODEL.md); torch-free module

        trained = PrepareConfig().voxel_size
        return ["learned" if config.feature_voxel_m <= AUTO_LEARNED_MAX_GRID_RATIO * trained else "fpfh"]
    return [config.features]


def make_backend(config: "RegistrationConfig") -> FeatureBackend:  # noqa: F821
    """The backend config.features names ('auto' resolved by scale); the learned one is
    `features.learned.LearnedBackend.from_config`. 'hybrid' is two backends: use backend_kinds."""
    kinds = backend_kinds(config)
    if len(kinds) != 1:
        raise ValueError(f"features {config.features!r} runs {kinds}: make one backend per kind (backend_kinds)")
    kind = kinds[0]
    if kind == "fpfh":
        return FPFHBackend.from_config(config)
    if kind == "learned":
        from . import learned  # imported lazily: torch is heavy

        cls = getattr(learned, "LearnedBackend")
        return cls.from_config(config) if hasattr(cls, "from_config") else cls(config)
    raise ValueError(f"unknown feature backend {config.features!r}; use 'fpfh' or 'learned'")
