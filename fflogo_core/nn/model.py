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
        """forward's arithmetic without autograd (identical up to float32 rounding).

        The two PointNorms that follow a linear map of the (N,k,4) point-pair features get their statistics
        analytically, in float64, from the PPF moments and the per-point features (instead of a pass over the
        (N,k,C) activations), and are folded into that linear map; the rest works in place."""
        knn = b["knn"]
        n, k = knn.shape
        ppf = point_pair_features(b["points"], b["normals"], knn, self.radius).view(n * k, -1)
        p64 = ppf.double()
        mu_p = p64.mean(0)
        m2_p = p64.t() @ p64 / (n * k)  # raw second moments of the PPF rows
        cov_p = m2_p - torch.outer(mu_p, mu_p)
        keep = b["knn_mask"].unsqueeze(-1).to(ppf.dtype)
        lin1, norm1 = self.edge1[0], self.edge1[1]  # edge1: Linear, PointNorm, ReLU, Linear, PointNorm, ReLU
        w1 = lin1.weight.double()
        a1 = norm1.weight.double() * torch.rsqrt(((w1 @ cov_p) * w1).sum(1) + norm1.eps)
        c1 = norm1.bias.double() - a1 * (w1 @ mu_p)  # a1 * (b1 - mean) + beta, mean = w1 mu_p + b1
        dt = ppf.dtype
        h = torch.addmm(c1.to(dt), ppf, (w1 * a1[:, None]).to(dt).t()).relu_()
        for layer in list(self.edge1)[3:]:
            h = layer(h)
        parts = [masked_max_nonneg_(h.view(n, k, -1), keep), b["shape"]]  # edge1 ends with a ReLU
        parts += self._fpfh_input(b)
        f1 = self.fuse1(torch.cat(parts, dim=-1))
        # z_ij = F_knn(ij) + W_p ppf_ij; its per-channel mean and variance over all (i, j) from per-point sums
        f = self.edge2_f(f1)
        f64, wp = f.double(), self.edge2_p.weight.double()
        flat = knn.reshape(-1)
        cnt = torch.bincount(flat, minlength=n).to(f64.dtype)  # how often each point is a neighbour
        s_p = f64.new_zeros(n, p64.shape[1]).index_add_(0, flat, p64)  # its PPF rows, summed
        mean = (cnt @ f64 + (s_p.sum(0) @ wp.t())) / (n * k)
        ez2 = (cnt @ (f64 * f64) + 2.0 * (f64 * (s_p @ wp.t())).sum(0)) / (n * k) + ((wp @ m2_p) * wp).sum(1)
        norm2 = self.edge2_norm
        a2 = norm2.weight.double() * torch.rsqrt(ez2 - mean * mean + norm2.eps)
        g = (f64 * a2 + (norm2.bias.double() - mean * a2)).to(dt)
        e = g[knn]  # (N,k,dim), a fresh tensor
        e.view(n * k, -1).addmm_(ppf, (wp * a2[:, None]).to(dt).t())
        m = masked_max_nonneg_(e.relu_(), keep)
        return self.fuse2(torch.cat([f1, m], dim=-1))


def pool_superpoints(feats: Tensor, assign: Tensor, count: int) -> Tensor:
    """(M,2C) max and mean of the point features assigned to each superpoint."""
    c = feats.shape[1]
    idx = assign.unsqueeze(1).expand(-1, c)
    mx = feats.new_full((count, c), float("-inf")).scatter_reduce(0, idx, feats, reduce="amax", include_self=True)
    mean = feats.new_zeros((count, c)).scatter_reduce(0, idx, feats, reduce="mean", include_self=False)
    return torch.cat([torch.nan_to_num(mx, neginf=0.0), mean], dim=1)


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
            fine = [torch.cat([n(b["fpfh"], dim=-1), scale * n(f, dim=-1)], dim=-1) for f, b in zip(fine, (src, tgt))]
        return NetOutput(n(fine[0], dim=-1), n(fine[1], dim=-1), n(self.sp_out(x), dim=-1), n(self.sp_out(y), dim=-1))
