"""Feature-backend interface of the FF stage: two clouds in, descriptors per (super)point out."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Cloud:
    """A voxelised cloud with normals (output of isopycnic sampling)."""

    points: np.ndarray  # (N,3) float64
    normals: np.ndarray  # (N,3) float64, unit length, oriented towards viewpoint
    viewpoint: np.ndarray | None = None  # (3,) the sensor's position in the cloud's frame; None = the frame's origin

    def sensor(self) -> np.ndarray:
        """The viewpoint as a (3,) float64 array (the frame's origin when unset)."""
        return np.zeros(3) if self.viewpoint is None else np.asarray(self.viewpoint, dtype=np.float64).reshape(3)

    def subset(self, keep: np.ndarray) -> "Cloud":
        """The points (and normals) selected by keep, with the same viewpoint."""
        return Cloud(points=self.points[keep], normals=self.normals[keep], viewpoint=self.viewpoint)


@dataclass
class Features:
    """Descriptors attached to points; points may be the input points or pooled superpoints."""

    points: np.ndarray  # (M,3) float64
    descriptors: np.ndarray  # (M,D) float32 or float64


class FeatureBackend(Protocol):
    """Describes a source/target pair; pair-wise so that a cross-attending network fits the same slot."""

    name: str

    def describe_pair(self, source: Cloud, target: Cloud) -> tuple[Features, Features]:
        """Return (source features, target features)."""
        ...
