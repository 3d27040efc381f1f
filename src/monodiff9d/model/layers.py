"""Building blocks: the official code's channel attention, ViT/MLP blocks, the timestep embedding, MLPs.

Every token in this network is a single vector per object: the blocks take and return ``(B, C)``
tensors (the official code carries a length-1 token axis, ``(B, 1, C)``, which changes nothing).

Attention here is *not* softmax over tokens. The official ``Self_Attention``/``Cross_Attention``
permute the projected queries and keys to ``(B, heads, head_dim, N)`` before ``q @ k^T``, so the
``head_dim`` channels of a head play the role of the sequence and the single token is the contracted
axis. With ``N = 1`` the logits are the outer product ``q_i k_j / sqrt(d)`` (``d x d`` per head) and
softmax runs over the ``d`` key channels, not over one key; the output is then written back with the
heads interleaved (channel ``i * heads + h``). Hence the shortcut "attention over one token equals
its value projection" does not hold for this network; the golden outputs confirm the channel form
(``tests/model/test_official_parity.py``). It costs ``heads * d^2`` multiply-adds per object and
block, under 1% of the block's linear layers, but as many exponentials (124k per object and block in
the paper preset), which made the softmax a third of a block's time at batch 32; without autograd it
runs as :func:`_channel_softmax_fast` (:mod:`monodiff9d.model.fastpath`).
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F
from torch import nn

from monodiff9d.model import fastpath


class MLP(nn.Module):
    """Linear layers with ReLU between them: ``in_dim -> *hidden -> out_dim``.

    Used for the pose-part embedding (``final_activation=True``, as the official ``pose_*_mlp``) and
    for the output heads (``final_activation=False``, the official ``pose_*_decoder``).
    """

    def __init__(self, in_dim: int, hidden: tuple[int, ...], out_dim: int, final_activation: bool = False):
        super().__init__()
        dims = (in_dim, *hidden, out_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        self.final_activation = final_activation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last or self.final_activation:
                x = F.relu(x)
        return x


class FeedForward(nn.Module):
    """The transformer MLP: ``Linear(dim, hidden) -> GELU (erf) -> Linear(hidden, dim)``."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class ChannelAttention(nn.Module):
    """Multi-head attention of the official code on one token: attention across each head's channels.

    ``query (B, C)`` and ``context (B, C)`` -> ``(B, C)``. For head ``h`` with ``d = C / heads``
    channels, ``q, k, v in R^d``: ``out_i = sum_j softmax_j(q_i k_j / sqrt(d)) v_j``; the heads'
    outputs are interleaved (channel ``i * heads + h``) before the output projection, as the
    official ``(attn @ v).transpose(1, 2).reshape(B, N, C)`` does on ``(B, heads, d, 1)``.
    """

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"ChannelAttention: dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.scale = self.head_dim**-0.5
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(dim, dim)
        self.v = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        B, C = query.shape
        H, d = self.num_heads, self.head_dim
        q = self.q(query).view(B, H, d)
        k = self.k(context).view(B, H, d)
        v = self.v(context).view(B, H, d)
        return self.proj(channel_attention_core(q, k, v, self.scale).transpose(1, 2).reshape(B, C))


def channel_attention_core(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, scale: float) -> torch.Tensor:
    """``out_i = sum_j softmax_j(scale q_i k_j) v_j`` per head: ``q, k, v (B, H, d)`` -> ``(B, H, d)``."""
    B, H, d = q.shape
    if fastpath.active() and B * H * d * d >= FAST_SOFTMAX_MIN_LOGITS:
        a = q * scale
        rows = fastpath.chunk_rows(H * d * d, fastpath.SOFTMAX_CHUNK_ELEMENTS)  # a chunk's (rows, H, d, d) logits
        if rows >= B:
            return _channel_softmax_fast(a, k, v)
        parts = zip(a.split(rows), k.split(rows), v.split(rows), strict=True)
        return torch.cat([_channel_softmax_fast(*p) for p in parts])
    # logits[b, h, i, j] = q_i * k_j * scale: the outer product the official q @ k^T forms over N = 1.
    attn = (q.unsqueeze(-1) * k.unsqueeze(-2) * scale).softmax(dim=-1)
    return (attn @ v.unsqueeze(-1)).squeeze(-1)


#: Below this many logits (``B * heads * d * d``) the plain softmax-then-matmul, with fewer calls, is the faster.
FAST_SOFTMAX_MIN_LOGITS = 1 << 18


def _channel_softmax_fast(a: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``out_i = sum_j softmax_j(a_i k_j) v_j`` for ``a, k, v (B, H, d)``, in fewer passes over the ``(B, H, d, d)``
    logits than softmax-then-matmul: the row maximum is known in advance (``a_i max_j k_j`` or ``a_i min_j k_j``,
    by the sign of ``a_i``: rounding is monotone, so it is exactly the largest rounded logit), the exponentials
    are taken in place, and one matrix product gives the weighted sum and the normaliser together."""
    a = a.unsqueeze(-1)  # (B, H, d, 1)
    k_max, k_min = k.amax(dim=-1, keepdim=True).unsqueeze(-1), k.amin(dim=-1, keepdim=True).unsqueeze(-1)
    row_max = torch.maximum(a * k_max, a * k_min)
    e = torch.mul(a, k.unsqueeze(-2)).sub_(row_max).exp_()  # (B, H, d, d), every entry in (0, 1]
    num_den = e @ torch.stack([v, torch.ones_like(v)], dim=-1)  # (B, H, d, 2)
    return num_den[..., 0] / num_den[..., 1]


class TransformerBlock(nn.Module):
    """Pre-norm ViT block on one token: ``x + Attn(LN(x)); x + MLP(LN(x))`` (the official ``FSAM``).

    The official block also builds ``norm_2``/``norm_3``, which its forward never uses; we omit them.
    """

    def __init__(self, dim: int, num_heads: int, mlp_hidden: int, eps: float = 1e-5):
        super().__init__()
        self.norm_attn = nn.LayerNorm(dim, eps=eps)
        self.attn = ChannelAttention(dim, num_heads)
        self.norm_mlp = nn.LayerNorm(dim, eps=eps)
        self.mlp = FeedForward(dim, mlp_hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.norm_attn(x)
        x = x + self.attn(h, h)
        return x + self.mlp(self.norm_mlp(x))


class CrossAttentionBlock(nn.Module):
    """``forward(other, x)``: ``x + Attn(q=LN(other), kv=LN(x))``, then ``+ MLP(LN(.))`` (official ``FCAM``).

    The residual stream is ``x``, which also supplies keys and values; the other modality only asks
    the queries. ``pts_to_rgb1(pts, rgb)`` is ``block(other=pts, x=rgb)``: its output is the fused RGB
    feature. The official block's unused ``norm_3`` is omitted.
    """

    def __init__(self, dim: int, num_heads: int, mlp_hidden: int, eps: float = 1e-5):
        super().__init__()
        self.norm_query = nn.LayerNorm(dim, eps=eps)
        self.norm_context = nn.LayerNorm(dim, eps=eps)
        self.attn = ChannelAttention(dim, num_heads)
        self.norm_mlp = nn.LayerNorm(dim, eps=eps)
        self.mlp = FeedForward(dim, mlp_hidden)

    def forward(self, other: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm_query(other), self.norm_context(x))
        return x + self.mlp(self.norm_mlp(x))


class MLPBlock(nn.Module):
    """Ablation T_b: the transformer block without its attention sublayer, ``x + MLP(LN(x))``."""

    def __init__(self, dim: int, mlp_hidden: int, eps: float = 1e-5):
        super().__init__()
        self.norm_mlp = nn.LayerNorm(dim, eps=eps)
        self.mlp = FeedForward(dim, mlp_hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.mlp(self.norm_mlp(x))


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """``t (B,)`` (diffusion steps, any real value) -> ``(B, dim)`` = ``[cos(t w_k), sin(t w_k)]``.

    ``w_k = max_period ** (-k / (dim / 2))``, k = 0..dim/2-1: cosines first, then sines, as the
    official ``PositionalEmbedding`` (frequencies computed in float32, like theirs, whatever ``t``'s
    dtype is: the arguments reach ~1000 rad, where float32 rounding is visible).
    """
    if not t.is_floating_point():
        t = t.float()
    half = dim // 2
    k = torch.arange(half, dtype=torch.float32, device=t.device) / half
    freqs = torch.pow(1.0 / max_period, k).to(t.dtype)
    args = t.unsqueeze(-1) * freqs
    return torch.cat([args.cos(), args.sin()], dim=-1)


class TimestepEmbedding(nn.Module):
    """c_timestep: sinusoidal embedding, then ``Linear(dim, dim) + SiLU``. ``t (B,)`` -> ``(B, dim)``."""

    def __init__(self, dim: int, max_period: float = 10000.0):
        super().__init__()
        if dim % 2:
            raise ValueError(f"TimestepEmbedding: dim must be even, got {dim}")
        self.dim = dim
        self.max_period = float(max_period)
        self.linear = nn.Linear(dim, dim)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        e = sinusoidal_embedding(t, self.dim, self.max_period)
        return F.silu(self.linear(e.to(self.linear.weight.dtype)))
