"""Saving and loading the network's weights with clear errors naming the file."""
from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from .config import ModelConfig, PrepareConfig
from .model import FFNet

log = logging.getLogger(__name__)

DEFAULT_WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "ff_geotr.pt"


class WeightsError(ValueError):
    """A weights file exists but cannot be used (corrupt, wrong format, mismatching model)."""


def model_state(net: FFNet) -> dict[str, Any]:
    """The shippable part of a checkpoint: configs and parameters."""
    return {"format": "fflogo-ff-geotr/1", "model_config": asdict(net.cfg), "prepare_config": asdict(net.prep),
            "state_dict": net.state_dict()}


def save_weights(path: str | Path, net: FFNet, **extra: Any) -> None:
    """Write weights (plus extra checkpoint entries) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(model_state(net) | extra, tmp)
    tmp.replace(path)


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint dict; FileNotFoundError / WeightsError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"learned-feature weights not found: {path} (train them with `fflogo train` or pass weights_path)"
        )
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types on a damaged file
        raise WeightsError(f"learned-feature weights file {path} is corrupt or unreadable: {exc}") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != "fflogo-ff-geotr/1" or "state_dict" not in ckpt:
        raise WeightsError(f"learned-feature weights file {path} is not an fflogo FF network checkpoint")
    return ckpt


def load_model(path: str | Path | None = None, device: str | torch.device = "cpu") -> FFNet:
    """The FF network with weights from path (default: the package's ff_geotr.pt), in eval mode."""
    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    ckpt = read_checkpoint(path, device)
    try:
        # files from before the multi-scale FPFH input: one radius, isopycnic training clouds cut to 3000 points
        prep = {"fpfh_extra_radius_factors": (), "frontend": False, "max_points": 3000, **ckpt["prepare_config"]}
        prep["fpfh_extra_radius_factors"] = tuple(prep["fpfh_extra_radius_factors"])
        net = FFNet(ModelConfig(**ckpt["model_config"]), PrepareConfig(**prep))
        net.load_state_dict(ckpt["state_dict"])
    except (TypeError, KeyError, RuntimeError) as exc:
        raise WeightsError(f"learned-feature weights file {path} does not match the FF network: {exc}") from exc
    log.debug("loaded FF network weights from %s", path)
    return net.to(device).eval()


def export_weights(checkpoint: str | Path, dest: str | Path) -> None:
    """Copy a checkpoint's shippable part (configs, parameters, epoch, metrics) to dest."""
    ckpt = read_checkpoint(checkpoint)
    keep = {k: ckpt[k] for k in ("format", "model_config", "prepare_config", "state_dict", "epoch", "metrics") if k in ckpt}
    Path(dest).parent.mkdir(parents=True, exist_ok=True)
    torch.save(keep, dest)
