"""Learned FF backend: the geometric-transformer network of fflogo_core.nn with the package's weights."""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch

from ..nn.model import FFNet
from ..nn.prepare import prepare_cloud
from ..nn.weights import DEFAULT_WEIGHTS, load_model
from .base import Cloud, Features

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=4)
def _shared_model(path: str, device: str, mtime_ns: int) -> FFNet:
    """The network of a weights file, loaded once per (file, device, modification time): register() makes a backend
    per call, and the backend only runs the network in inference mode, so one instance serves every call."""
    return load_model(path, device)


@dataclass
class LearnedBackend:
    """Describes a pair jointly (self- and cross-attention); fine-point or superpoint features."""

    weights_path: str | None = None  # None: fflogo_core/weights/ff_geotr.pt
    device: str = "cpu"
    level: Literal["fine", "superpoint"] = "fine"
    threads: int | None = None
    scale: float = 1.0  # clouds are multiplied by this before the network (trained grid / the FF grid it runs on)
    name: str = "learned"
    net: FFNet = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Load the network (clear error naming the file when missing or corrupt)."""
        path = Path(self.weights_path or DEFAULT_WEIGHTS)
        stamp = path.stat().st_mtime_ns if path.is_file() else -1  # a missing file still fails in load_model
        self.net = _shared_model(str(path.resolve()), self.device, stamp)

    @classmethod
    def from_config(cls, config: "RegistrationConfig") -> "LearnedBackend":  # noqa: F821
        """Backend with the weights path and device of a RegistrationConfig."""
        level = config.extra.get("learned_level", "fine") if config.extra else "fine"
        backend = cls(weights_path=config.weights_path, device=config.device, level=level)
        trained = backend.net.prep.voxel_size
        if abs(config.voxel_size - trained) > 1e-9:  # the network is metric: bring the clouds to its training scale
            backend.scale = trained / config.voxel_size
            log.debug("learned features: %g m FF grid scaled by %.3f to the %g m training grid", config.voxel_size,
                      backend.scale, trained)
        return backend

    def describe_pair(self, source: Cloud, target: Cloud) -> tuple[Features, Features]:
        """Return (source features, target features) of the pair."""
        if self.threads:
            torch.set_num_threads(self.threads)
        prep = [prepare_cloud(c.points * self.scale, c.normals, self.net.prep) for c in (source, target)]
        with torch.inference_mode():
            out = self.net(prep[0].tensors(self.device), prep[1].tensors(self.device))
        if self.level == "superpoint":
            descs = (out.sp_src, out.sp_tgt)
            pts = (prep[0].superpoints / self.scale, prep[1].superpoints / self.scale)
        else:
            descs = (out.fine_src, out.fine_tgt)
            pts = (source.points, target.points)
        return tuple(Features(points=p, descriptors=d.cpu().numpy()) for p, d in zip(pts, descs))  # type: ignore[return-value]
