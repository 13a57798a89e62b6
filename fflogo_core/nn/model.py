"""FF network: point-pair-feature local encoder, superpoint pooling, geometric transformer, fine/coarse heads."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .config import ModelConfig, PrepareConfig
from .layers import CrossAttention, GeometricSelfAttention, GeometricStructureEmbedding, PointNorm, mlp

Batch = dict[str, Tensor]


@dataclass
class NetOutput:
    """Unit-sphere features of fine points and superpoints of both clouds."""

    fine_src: Tensor
    fine_tgt: Tensor
    sp_src: Tensor
    sp_tgt: Tensor


def point_pair_features(points: Tensor, normals: Tensor, knn: Tensor, radius: float) -> Tensor:
    """(N,k,4) rotation- and normal-sign-invariant PPF: d/r, |n_i.u|, |n_j.u|, |n_i.n_j|."""
    d = points[knn] - points.unsqueeze(1)
    dist = d.norm(dim=-1, keepdim=True)
    u = d / dist.clamp_min(1e-9)
    ni, nj = normals.unsqueeze(1), normals[knn]
    c1 = (ni * u).sum(-1).abs()
    c2 = (nj * u).sum(-1).abs()
    c3 = (ni * nj).sum(-1).abs()
    return torch.cat([dist / radius, c1.unsqueeze(-1), c2.unsqueeze(-1), c3.unsqueeze(-1)], dim=-1)


def masked_max(x: Tensor, mask: Tensor) -> Tensor:
    """Max over dim 1 of (N,k,C) where mask (N,k) is true; rows without any get zeros."""
    x = x.masked_fill(~mask.unsqueeze(-1), float("-inf")).amax(dim=1)
    return torch.where(torch.isfinite(x), x, torch.zeros_like(x))


def masked_max_nonneg_(x: Tensor, keep: Tensor) -> Tensor:
    """masked_max for finite x >= 0 (after a ReLU), overwriting x: masked entries multiplied to 0 leave every max
    unchanged and give the same 0 to rows without neighbours. keep = mask as x's dtype, (N,k,1)."""
    return x.mul_(keep).amax(dim=1)


class LocalEncoder(nn.Module):
    """Two rounds of PPF-conditioned max-pooled aggregation over fine neighbourhoods (plus local shape)."""

    def __init__(self, dim: int, radius: float, fpfh_dim: int = 0) -> None:
        super().__init__()
        self.radius = radius
        self.fpfh_dim = fpfh_dim
        self.edge1 = mlp([4, 32, 32], norm=True)
        self.fuse1 = mlp([32 + 3 + fpfh_dim, dim], norm=True)
        self.edge2_f = nn.Linear(dim, dim)  # W [f_j, ppf_ij] split as W_f f_j + W_p ppf_ij (cheap on CPU)
        self.edge2_p = nn.Linear(4, dim, bias=False)
        self.edge2_norm = PointNorm(dim)
        self.fuse2 = mlp([2 * dim, dim], norm=True)

    def _fpfh_input(self, b: Batch) -> list[Tensor]:
        """[the (N,fpfh_dim) FPFH input] when the network takes one, else []."""
        if not self.fpfh_dim:
            return []
        if b["fpfh"].shape[1] != self.fpfh_dim:
            raise ValueError(f"network expects {self.fpfh_dim}-d FPFH inputs, got {b['fpfh'].shape[1]}")
        return [b["fpfh"]]

    def forward(self, b: Batch) -> Tensor:
        """(N,dim) local features."""
        if not torch.is_grad_enabled():
            return self._forward_inference(b)
        ppf = point_pair_features(b["points"], b["normals"], b["knn"], self.radius)
        parts = [masked_max(self.edge1(ppf), b["knn_mask"]), b["shape"]]
        parts += self._fpfh_input(b)
        f1 = self.fuse1(torch.cat(parts, dim=-1))
        m = masked_max(torch.relu(self.edge2_norm(self.edge2_f(f1)[b["knn"]] + self.edge2_p(ppf))), b["knn_mask"])
        return self.fuse2(torch.cat([f1, m], dim=-1))

    def _forward_inference(self, b: Batch) -> Tensor:
        """forward's arithmetic without autograd (identical up to float rounding), in chunks of neighbour rows.

        Every PointNorm over the (N,k,C) neighbour activations is folded into the linear map before it: the one
        after the first PPF layer and the one of the second round get their statistics analytically (float64) from
        the PPF moments and per-point sums; the one after edge1's second layer from a first pass over the chunks
        (chunk means and squared deviations merged in float64). The (N,k,C) tensors then exist one chunk of
        _CHUNK_ROWS rows at a time, in cache, instead of as several fresh tensors of hundreds of MB."""
        knn, keep_all = b["knn"], b["knn_mask"]
        n, k = knn.shape
        ppf = point_pair_features(b["points"], b["normals"], knn, self.radius).view(n * k, -1)
        dt = ppf.dtype
        p64 = ppf.double()
        mu_p = p64.mean(0)
        m2_p = p64.t() @ p64 / (n * k)  # raw second moments of the PPF rows
        lin1, norm1, _, lin2, norm2 = list(self.edge1)[:5]  # edge1: Linear, PointNorm, ReLU, Linear, PointNorm, ReLU
        w1, c1 = _fold_norm(lin1.weight.double(), mu_p, m2_p - torch.outer(mu_p, mu_p), norm1)
        w1, c1 = w1.to(dt), c1.to(dt)
        step = max(1, _CHUNK_ROWS // k)
        chunks = [(lo, min(n, lo + step)) for lo in range(0, n, step)]
        rows = step * k  # buffers reused by every chunk (fresh large tensors cost page faults)
        hbuf, ybuf, tbuf = (ppf.new_empty(rows, lin2.out_features) for _ in range(3))

        def layer1(lo: int, hi: int) -> Tensor:
            return torch.addmm(c1, ppf[lo * k : hi * k], w1.t(), out=hbuf[: (hi - lo) * k]).relu_()

        stats = _RunningMoments()
        for lo, hi in chunks:
            r = (hi - lo) * k
            stats.add(torch.addmm(lin2.bias, layer1(lo, hi), lin2.weight.t(), out=ybuf[:r]), tbuf[:r])
        a2 = norm2.weight.double() * torch.rsqrt(stats.var() + norm2.eps)
        w2 = (a2[:, None] * lin2.weight.double()).to(dt)
        c2 = (norm2.bias.double() + a2 * (lin2.bias.double() - stats.mean)).to(dt)  # a2 (h W2^T + b2 - mean) + beta
        h_max = ppf.new_empty(n, lin2.out_features)  # edge1's masked max, edge1 ending in a ReLU
        for lo, hi in chunks:
            y = torch.addmm(c2, layer1(lo, hi), w2.t(), out=ybuf[: (hi - lo) * k]).relu_()
            h_max[lo:hi] = masked_max_nonneg_(y.view(hi - lo, k, -1), keep_all[lo:hi].unsqueeze(-1).to(dt))
        f1 = self.fuse1(torch.cat([h_max, b["shape"], *self._fpfh_input(b)], dim=-1))
        # z_ij = F_knn(ij) + W_p ppf_ij; its per-channel mean and variance over all (i, j) from per-point sums
        f = self.edge2_f(f1)
        f64, wp = f.double(), self.edge2_p.weight.double()
        flat = knn.reshape(-1)
        cnt = torch.bincount(flat, minlength=n).to(f64.dtype)  # how often each point is a neighbour
        s_p = f64.new_zeros(n, p64.shape[1]).index_add_(0, flat, p64)  # its PPF rows, summed
        mean = (cnt @ f64 + (s_p.sum(0) @ wp.t())) / (n * k)
        ez2 = (cnt @ (f64 * f64) + 2.0 * (f64 * (s_p @ wp.t())).sum(0)) / (n * k) + ((wp @ m2_p) * wp).sum(1)
        norm = self.edge2_norm
        a = norm.weight.double() * torch.rsqrt(ez2 - mean * mean + norm.eps)
        g = (f64 * a + (norm.bias.double() - mean * a)).to(dt)  # the normalisation folded into F
        wpf = (wp * a[:, None]).to(dt).t()
        m, ebuf = f.new_empty(n, f.shape[1]), f.new_empty(rows, f.shape[1])
        for lo, hi in chunks:
            e = torch.index_select(g, 0, flat[lo * k : hi * k], out=ebuf[: (hi - lo) * k])
            e.addmm_(ppf[lo * k : hi * k], wpf).relu_()
            m[lo:hi] = masked_max_nonneg_(e.view(hi - lo, k, -1), keep_all[lo:hi].unsqueeze(-1).to(dt))
        return self.fuse2(torch.cat([f1, m], dim=-1))


_CHUNK_ROWS = 1 << 15  # point-neighbour rows per chunk of LocalEncoder's inference path


def _fold_norm(w: Tensor, mu: Tensor, cov: Tensor, norm: nn.Module) -> tuple[Tensor, Tensor]:
    """(W', c) with norm(x W^T + b) = x W'^T + c over inputs x of mean mu and covariance cov (float64; b cancels)."""
    a = norm.weight.double() * torch.rsqrt(((w @ cov) * w).sum(1) + norm.eps)
    return a[:, None] * w, norm.bias.double() - a * (w @ mu)


class _RunningMoments:
    """Per-channel mean and biased variance of rows added chunk by chunk (Chan et al.'s merge, float64)."""

    def __init__(self) -> None:
        self.count, self.mean, self.m2 = 0, None, None

    def add(self, y: Tensor, work: Tensor) -> None:
        """Merge the rows of y (R,C); work is scratch space of y's shape."""
        r = y.shape[0]
        if r == 0:
            return
        mb = y.sum(0).double() / r  # torch's CPU sum is a cascade sum: float32 rounding ~1e-7 (sum(dtype=) copies)
        mt = mb.to(y.dtype)
        m2b = torch.sub(y, mt, out=work).square_().sum(0).double() - r * (mb - mt.double()).square()
        if self.mean is None:
            self.count, self.mean, self.m2 = r, mb, m2b
            return
        tot = self.count + r
        delta = mb - self.mean
        self.mean = self.mean + delta * (r / tot)
        self.m2 = self.m2 + m2b + delta.square() * (self.count * r / tot)
        self.count = tot

    def var(self) -> Tensor:
        """Biased variance over every row added."""
        return self.m2 / self.count


def pool_superpoints(feats: Tensor, assign: Tensor, count: int) -> Tensor:
    """(M,2C) max and mean of the point features assigned to each superpoint."""
    c = feats.shape[1]
    idx = assign.unsqueeze(1).expand(-1, c)
    mx = feats.new_full((count, c), float("-inf")).scatter_reduce(0, idx, feats, reduce="amax", include_self=True)
    mean = feats.new_zeros((count, c)).scatter_reduce(0, idx, feats, reduce="mean", include_self=False)
    return torch.cat([torch.nan_to_num(mx, neginf=0.0), mean], dim=1)


def unit_fpfh(fpfh: Tensor) -> Tensor:
    """(N,33 R) FPFH of R radii, each 33-bin block on the unit sphere, the whole row of unit length."""
    blocks = fpfh.shape[1] // 33
    unit = nn.functional.normalize(fpfh.view(len(fpfh), blocks, 33), dim=-1)
    return unit.view(len(fpfh), -1) / math.sqrt(blocks)


class FFNet(nn.Module):
    """The FF module's network; invariant to a rigid motion of either input by construction."""

    def __init__(self, cfg: ModelConfig | None = None, prep: PrepareConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or ModelConfig()
        self.prep = prep or PrepareConfig()
        c, h = self.cfg, self.cfg.hidden
        self.encoder = LocalEncoder(c.local_dim, self.prep.radius, c.fpfh_dim)
        self.sp_in = mlp([2 * c.local_dim, h, h], last_act=False, norm=True)
        self.embedding = GeometricStructureEmbedding(c.embed_dim, h, c.sigma_d, c.sigma_a_deg)
        self.self_layers = nn.ModuleList(GeometricSelfAttention(h, c.heads) for _ in range(c.blocks))
        self.cross_layers = nn.ModuleList(CrossAttention(h, c.heads) for _ in range(c.blocks))
        self.sp_out = nn.Linear(h, c.out_dim)
        self.fine_out = mlp([c.local_dim + h, h, c.out_dim], last_act=False, norm=True)
        self.skip_log_scale = nn.Parameter(torch.tensor(math.log(c.skip_scale_init))) if c.fpfh_skip and c.fpfh_dim else None

    def forward(self, src: Batch, tgt: Batch) -> NetOutput:
        """Features of both clouds (prepared tensors from PreparedCloud.tensors)."""
        local, sp, emb = [], [], []
        for b in (src, tgt):
            f = self.encoder(b)
            local.append(f)
            sp.append(self.sp_in(pool_superpoints(f, b["assign"], len(b["sp_index"]))))
            emb.append(self.embedding(b["points"][b["sp_index"]], b["sp_knn"]))
        x, y = sp
        for sa, ca in zip(self.self_layers, self.cross_layers):
            x, y = sa(x, x, emb[0]), sa(y, y, emb[1])
            x, y = ca(x, y), ca(y, x)
        fine = [self.fine_out(torch.cat([f, s[b["assign"]]], dim=-1)) for f, s, b in zip(local, (x, y), (src, tgt))]
        n = nn.functional.normalize
        if self.skip_log_scale is not None:
            scale = self.skip_log_scale.exp()
            fine = [torch.cat([unit_fpfh(b["fpfh"]), scale * n(f, dim=-1)], dim=-1) for f, b in zip(fine, (src, tgt))]
        return NetOutput(n(fine[0], dim=-1), n(fine[1], dim=-1), n(self.sp_out(x), dim=-1), n(self.sp_out(y), dim=-1))
