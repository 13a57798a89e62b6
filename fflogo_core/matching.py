"""FF matching: unit-sphere features, Gaussian correlation s_ij = exp(-||h_i - h_j||^2), mutual top-k."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

_CHUNK = 2048  # rows of the correlation matrix computed at once (bounds memory on large clouds)
_CHUNK_ELEMENTS = 1 << 25  # ... and at most this many scores in one chunk (128 MB of float32), however wide


@dataclass
class Correspondences:
    """Putative matches: indices into the source / target feature points and their correlation scores."""

    source_idx: np.ndarray  # (C,) int64
    target_idx: np.ndarray  # (C,) int64
    scores: np.ndarray  # (C,) float64, s_ij in (0, 1]

    def __len__(self) -> int:
        """Number of correspondences."""
        return len(self.source_idx)


def normalize_features(desc: np.ndarray) -> np.ndarray:
    """Project descriptors onto the unit hypersphere (zero rows stay zero)."""
    desc = np.asarray(desc, dtype=np.float64)
    norm = np.linalg.norm(desc, axis=1, keepdims=True)
    return desc / np.maximum(norm, 1e-12)


def gaussian_correlation(h_src: np.ndarray, h_tgt: np.ndarray) -> np.ndarray:
    """Dense S with s_ij = exp(-||h_i - h_j||^2) for unit-sphere features (use for small sets)."""
    d2 = np.maximum(2.0 - 2.0 * (h_src @ h_tgt.T), 0.0)
    return np.exp(-d2)


def _topk_rows(a: np.ndarray, b: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """For each row of a, indices (descending score) and scores of the k best rows of b under s = exp(-||.||^2)."""
    k = min(k, len(b))
    idx = np.empty((len(a), k), dtype=np.int64)
    val = np.empty((len(a), k), dtype=np.float64)
    a32, bt = a.astype(np.float32), np.ascontiguousarray(b.T, dtype=np.float32)
    rows = int(np.clip(_CHUNK_ELEMENTS // max(len(b), 1), 64, _CHUNK))
    for start in range(0, len(a), rows):
        sims = a32[start : start + rows] @ bt  # cosine; s is monotone in it
        if k == 1:
            part = np.argmax(sims, axis=1)[:, None]
        elif k < sims.shape[1]:
            part = np.argpartition(-sims, k - 1, axis=1)[:, :k]
        else:
            part = np.argsort(-sims, axis=1)
        ps = np.take_along_axis(sims, part, axis=1)
        order = np.argsort(-ps, axis=1, kind="stable")
        idx[start : start + rows] = np.take_along_axis(part, order, axis=1)
        val[start : start + rows] = np.take_along_axis(ps, order, axis=1)
    return idx, np.exp(-np.maximum(2.0 - 2.0 * val, 0.0))


def mutual_topk(
    desc_src: np.ndarray, desc_tgt: np.ndarray, k: int = 1, max_correspondences: int = 1000, min_mutual: int = 0,
    k_source: int | None = None,
) -> Correspondences:
    """Pairs (i, j) where j is in i's top-k and i in j's top-k, best max_correspondences by s_ij.

    With k_source > k, pairs where j is only in i's top-k_source (and i in j's top-k) come after all of those, best
    first, up to max_correspondences. When fewer than min_mutual pairs are mutual, the best one-sided (source ->
    target top-1) matches top the set up.
    """
    if len(desc_src) == 0 or len(desc_tgt) == 0:
        raise ValueError("cannot match empty feature sets")
    if desc_src.shape[1] != desc_tgt.shape[1]:
        raise ValueError(f"descriptor sizes differ: {desc_src.shape[1]} vs {desc_tgt.shape[1]}")
    h_s, h_t = normalize_features(desc_src), normalize_features(desc_tgt)
    row_idx, row_val = _topk_rows(h_s, h_t, k if k_source is None else max(k_source, 1))
    col_idx, _ = _topk_rows(h_t, h_s, k)
    src = np.repeat(np.arange(len(h_s)), row_idx.shape[1])
    tgt = row_idx.ravel()
    val = row_val.ravel()
    mutual = (col_idx[tgt] == src[:, None]).any(axis=1)
    rank = np.tile(np.arange(row_idx.shape[1]), len(h_s))  # place of j in i's list
    keep_src, keep_tgt, keep_val = src[mutual], tgt[mutual], val[mutual]
    keep_late = rank[mutual] >= k  # only in the longer source list: ranked after the symmetric pairs
    if len(keep_src) < min_mutual:
        extra = ~mutual & (rank == 0)
        order = np.argsort(-val[extra], kind="stable")[: min_mutual - len(keep_src)]
        keep_src = np.concatenate([keep_src, src[extra][order]])
        keep_tgt = np.concatenate([keep_tgt, tgt[extra][order]])
        keep_val = np.concatenate([keep_val, val[extra][order]])
        keep_late = np.concatenate([keep_late, np.zeros(len(order), dtype=bool)])
        log.debug("only %d mutual matches; topped up to %d with one-sided matches", int(mutual.sum()), len(keep_src))
    order = np.lexsort((-keep_val, keep_late))[:max_correspondences]
    return Correspondences(keep_src[order], keep_tgt[order], keep_val[order])
