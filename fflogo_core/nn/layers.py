"""Building blocks: sinusoidal embedding, geometric structure embedding, geometric self- and cross-attention."""
from __future__ import annotations

import math
from functools import partial
from typing import Callable

import torch
from torch import Tensor, nn


def sinusoid(x: Tensor, dim: int) -> Tensor:
    """Interleaved sin/cos embedding of x (any shape) with wavelengths 10000^(2k/dim): shape x.shape + (dim,)."""
    k = torch.arange(0, dim, 2, device=x.device, dtype=x.dtype)
    freq = torch.exp(-math.log(10000.0) * k / dim)
    ang = x.unsqueeze(-1) * freq
    return torch.stack([torch.sin(ang), torch.cos(ang)], dim=-1).flatten(-2)


class PointNorm(nn.Module):
    """Per-channel normalisation over all points of one cloud (GroupNorm-like; invariant inputs stay invariant)."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))
        self.eps = eps

    def forward(self, x: Tensor) -> Tensor:
        """Normalise x (..., C) over every leading dimension."""
        if not torch.is_grad_enabled():
            return self._forward_inference(x)
        dims = tuple(range(x.dim() - 1))
        var, mean = torch.var_mean(x, dim=dims, keepdim=True, unbiased=False)
        return (x - mean) * torch.rsqrt(var + self.eps) * self.weight + self.bias

    def _forward_inference(self, x: Tensor) -> Tensor:
        """The same normalisation without autograd: two-pass statistics on a flat view, one fused scale/shift.

        torch.var_mean over leading dimensions is slow on CPU; this computes the same biased variance of the
        centred values (equal to float32 rounding) and reuses the centred tensor for the output."""
        flat = x.reshape(-1, x.shape[-1])
        d = flat - flat.mean(0)
        scale = torch.rsqrt((d * d).mean(0) + self.eps) * self.weight
        return d.mul_(scale).add_(self.bias).view(x.shape)


def mlp(dims: list[int], last_act: bool = True, norm: bool = False) -> nn.Sequential:
    """Linear(/PointNorm)/ReLU stack."""
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or last_act:
            if norm:
                layers.append(PointNorm(dims[i + 1]))
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class GeometricStructureEmbedding(nn.Module):
    """e_ij = e^D_ij W^D + max_x e^A_ijx W^A over superpoints (distances and triplet angles, rigid-invariant)."""

    def __init__(self, embed_dim: int, hidden: int, sigma_d: float, sigma_a_deg: float) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.sigma_d = sigma_d
        self.sigma_a = math.radians(sigma_a_deg)
        self.proj_d = nn.Linear(embed_dim, hidden)
        self.proj_a = nn.Linear(embed_dim, hidden)

    def forward(self, sp: Tensor, sp_knn: Tensor) -> Tensor:
        """(M,M,hidden) embedding of superpoints sp (M,3) with angle neighbours sp_knn (M,a)."""
        if not torch.is_grad_enabled():
            return self._forward_inference(sp, sp_knn)
        diff = sp.unsqueeze(0) - sp.unsqueeze(1)  # [i,j] = p_j - p_i
        emb = self.proj_d(sinusoid(diff.norm(dim=-1) / self.sigma_d, self.embed_dim))
        if sp_knn.shape[1] == 0:
            return emb
        ref = sp[sp_knn] - sp.unsqueeze(1)  # (M,a,3) [i,x] = p_x - p_i
        return emb + self._angle_embedding(ref, diff, lambda x: self.proj_a(sinusoid(x, self.embed_dim)))

    def _angle_embedding(self, ref: Tensor, diff: Tensor, embed: Callable[[Tensor], Tensor]) -> Tensor:
        """(R,M,hidden) max over x of embed(angle(p_x - p_i, p_j - p_i) / sigma_a) for R rows i:
        ref (R,a,3) [i,x] = p_x - p_i, diff (R,M,3) [i,j] = p_j - p_i."""
        r = ref.unsqueeze(1)  # (R,1,a,3)
        d = diff.unsqueeze(2)  # (R,M,1,3)
        cross = torch.linalg.cross(r.expand(-1, d.shape[1], -1, -1), d.expand(-1, -1, r.shape[2], -1), dim=-1)
        angle = torch.atan2(cross.norm(dim=-1), (r * d).sum(-1))  # (R,M,a)
        return embed(angle / self.sigma_a).amax(dim=2)

    def _forward_inference(self, sp: Tensor, sp_knn: Tensor) -> Tensor:
        """forward without autograd: the projections of the sin and cos parts take the matching (even / odd)
        weight columns instead of an interleaved embedding, and the angle term runs over blocks of rows i into
        a reused buffer (same sums, float32 rounding)."""
        m, a = sp.shape[0], sp_knn.shape[1]
        diff = sp.unsqueeze(0) - sp.unsqueeze(1)  # [i,j] = p_j - p_i
        emb = self._embed_inference(diff.norm(dim=-1) / self.sigma_d, self.proj_d)
        if a == 0 or m == 0:
            return emb
        ref = sp[sp_knn] - sp.unsqueeze(1)  # (M,a,3) [i,x] = p_x - p_i
        block = max(1, _EMBED_TRIPLETS // (m * a))
        buf = sp.new_empty(block * m * a, self.proj_a.out_features)
        for lo in range(0, m, block):
            hi = min(m, lo + block)
            embed = partial(self._embed_inference, proj=self.proj_a, out=buf[: (hi - lo) * m * a])
            emb[lo:hi] += self._angle_embedding(ref[lo:hi], diff[lo:hi], embed)
        return emb

    def _embed_inference(self, x: Tensor, proj: nn.Linear, out: Tensor | None = None) -> Tensor:
        """proj(sinusoid(x)) without building the interleaved embedding: sin and cos parts times the matching
        (even / odd) weight columns, accumulated in one output (same sum, float32 rounding)."""
        k = torch.arange(0, self.embed_dim, 2, device=x.device, dtype=x.dtype)
        ang = (x.unsqueeze(-1) * torch.exp(-math.log(10000.0) * k / self.embed_dim)).reshape(-1, k.numel())
        out = torch.addmm(proj.bias, torch.sin(ang), proj.weight[:, 0::2].t(), out=out)
        out.addmm_(torch.cos(ang), proj.weight[:, 1::2].t())
        return out.view(*x.shape, -1)


_EMBED_TRIPLETS = 1 << 15  # (i, j, x) triplets per block of the angle embedding's inference path


class _Attention(nn.Module):
    """Multi-head attention with an optional geometric term q . W_p e_ij in the scores; post-norm + FFN."""

    def __init__(self, hidden: int, heads: int, geometric: bool) -> None:
        super().__init__()
        if hidden % heads:
            raise ValueError(f"hidden {hidden} not divisible by heads {heads}")
        self.heads, self.dh = heads, hidden // heads
        self.q, self.k, self.v = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)
        self.p = nn.Linear(hidden, hidden) if geometric else None
        self.out = nn.Linear(hidden, hidden)
        self.norm1, self.norm2 = nn.LayerNorm(hidden), nn.LayerNorm(hidden)
        self.ffn = nn.Sequential(nn.Linear(hidden, 2 * hidden), nn.ReLU(inplace=True), nn.Linear(2 * hidden, hidden))

    def _split(self, x: Tensor) -> Tensor:
        """(M,h) -> (H,M,dh)."""
        return x.view(x.shape[0], self.heads, self.dh).transpose(0, 1)

    def forward(self, x: Tensor, y: Tensor, emb: Tensor | None = None) -> Tensor:
        """Update x (M,h) attending to y (N,h); emb (M,N,h) adds the geometric term (self-attention)."""
        q, k, v = self._split(self.q(x)), self._split(self.k(y)), self._split(self.v(y))
        scores = q @ k.transpose(1, 2)
        if self.p is not None and emb is not None:
            if torch.is_grad_enabled():
                p = self.p(emb).view(emb.shape[0], emb.shape[1], self.heads, self.dh).permute(2, 0, 1, 3)
                scores = scores + torch.einsum("hmd,hmnd->hmn", q, p)
            else:
                scores += self._geometric_scores(q, emb)
        att = torch.softmax(scores / math.sqrt(self.dh), dim=-1)
        o = (att @ v).transpose(0, 1).reshape(x.shape[0], -1)
        x = self.norm1(x + self.out(o))
        return self.norm2(x + self.ffn(x))

    def _geometric_scores(self, q: Tensor, emb: Tensor) -> Tensor:
        """(H,M,N) q_hm . (W_p e_mn + b_p)_h reassociated as (W_p,h^T q_hm) . e_mn + q_hm . b_p,h.

        Same sum as projecting the (M,N,hidden) embedding per layer, at M x N x hidden x heads instead of
        M x N x hidden^2 multiplications (inference only; float32 rounding differs)."""
        h, dh = self.heads, self.dh
        w = self.p.weight.view(h, dh, -1)  # (H,dh,C)
        qw = torch.bmm(q, w)  # (H,M,C)
        qb = torch.bmm(q, self.p.bias.view(h, dh, 1))  # (H,M,1)
        geo = torch.bmm(emb, qw.permute(1, 2, 0))  # (M,N,H) = sum_c e_mnc qw_hmc
        return geo.permute(2, 0, 1) + qb


class GeometricSelfAttention(_Attention):
    """GeoTransformer's self-attention with the geometric structure embedding in its scores."""

    def __init__(self, hidden: int, heads: int) -> None:
        super().__init__(hidden, heads, geometric=True)


class CrossAttention(_Attention):
    """Plain multi-head cross-attention between the two clouds' superpoints."""

    def __init__(self, hidden: int, heads: int) -> None:
        super().__init__(hidden, heads, geometric=False)
