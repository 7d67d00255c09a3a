"""SOCN (the stacked-objects paper, Sec. 3.2) and its baselines, in torch.

Inputs are ``service.pipeline.shape_classes.prepare_classifier_input``'s tensors, batched:
``grouped_xyz`` (B, M, K, 3) neighbour - centroid over the ball radius,
``grouped_points`` (B, M, K, 3) the neighbours' unit-sphere coordinates,
``grouped_density`` (B, M, K, 1) PointConv's inverse density (KDE, over the
neighbourhood maximum), ``visible_volume`` (B, 1) V in m^3 (Eq. 4).

PointConvSSN (Eq. 3, 5), one set-abstraction level over the M neighbourhoods:
    F = MLP_f([xyz_rel, xyz])            per neighbour, the features
    W = MLP_w(xyz_rel)                   the weight function W(p)
    s = sigmoid(MLP_s([S(p), v]))        the density scale; v = log(V_ref / V), i.e.
                                         V(p)^-1 on a log scale (V spans two orders of
                                         magnitude); without ``use_volume`` MLP_s sees
                                         S(p) alone: plain PointConv (Eq. 3)
    q_m = Linear(vec(sum_k (s F)_k^T W_k))   PointConv's efficient form of
                                         sum_G S W F (Wu et al. 2019, Sec. 3.3)
Fig. 5 of the paper feeds the spatial scale with the inverse density into the MLP;
that is what ``MLP_s([S, v])`` does: the learned V(p)^-1 S(p) of Eq. 5.

TransformerSSN (Eq. 6-9): the M centroid features (ordered by height in the
preprocessing) are cut into N = M / ``patch_size`` patches, each embedded linearly
(M in Eq. 6), a class token prepended, a learned position embedding added; L
pre-LN blocks of multi-head self-attention and a ReLU MLP, each with a residual
(Eq. 7-8); LN of the class token (Eq. 9), then a linear head over the classes.

Baselines in the same code: ``use_volume=False`` (PointConv without the V term, the
rest identical: the ablation), ``head="pool"`` (PointConv's own classifier: max over
the neighbourhoods, then an MLP), and ``PointNet`` (Qi et al. 2017, no T-nets) on
the ``num_points`` normalised points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from service.pipeline.shape_classes import INPUT_NAMES, SHAPE_CLASSES

V_REF = 1e-5  # m^3: about a 2 cm cube's visible shell; v = log(V_REF / V) is O(1)


@dataclass(frozen=True)
class SOCNConfig:
    """Widths sized for training on one CPU thread (the times are in train.py's log)."""

    num_classes: int = len(SHAPE_CLASSES)
    num_centroids: int = 64  # M, as the preprocessing's
    feature_mlp: tuple[int, ...] = (16, 32)  # MLP_f widths, input 6
    weight_mlp: tuple[int, ...] = (8, 8)  # MLP_w widths, input 3; the last = C_w
    density_mlp: tuple[int, ...] = (8,)  # MLP_s hidden widths, output 1
    conv_out: int = 64  # q_m channels
    use_volume: bool = True  # Eq. 5's V(p)^-1 (False = plain PointConv, Eq. 3)
    head: Literal["transformer", "pool"] = "transformer"
    patch_size: int = 4  # centroids per patch: N = M / patch_size tokens
    embed_dim: int = 64
    depth: int = 2  # L
    heads: int = 4
    mlp_ratio: int = 2
    dropout: float = 0.1
    volume_ref: float = V_REF


def mlp(widths: tuple[int, ...], in_dim: int, *, last_activation: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, w in enumerate(widths):
        layers.append(nn.Linear(in_dim, w))
        if i < len(widths) - 1 or last_activation:
            layers.append(nn.ReLU())
        in_dim = w
    return nn.Sequential(*layers)


class PointConvSSN(nn.Module):
    def __init__(self, config: SOCNConfig) -> None:
        super().__init__()
        self.config = config
        self.feature = mlp(config.feature_mlp, 6)
        self.weight = mlp(config.weight_mlp, 3)
        self.density = nn.Sequential(
            mlp(config.density_mlp, 2 if config.use_volume else 1), nn.Linear(config.density_mlp[-1], 1), nn.Sigmoid()
        )
        self.linear = nn.Linear(config.feature_mlp[-1] * config.weight_mlp[-1], config.conv_out)
        self.norm = nn.LayerNorm(config.conv_out)

    def forward(
        self,
        grouped_xyz: torch.Tensor,
        grouped_points: torch.Tensor,
        grouped_density: torch.Tensor,
        visible_volume: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """-> (B, M, conv_out) neighbourhood features (``visible_volume`` needed only with ``use_volume``)."""
        features = self.feature(torch.cat([grouped_xyz, grouped_points], dim=-1))  # (B, M, K, Cf)
        weights = self.weight(grouped_xyz)  # (B, M, K, Cw)
        density_in = grouped_density
        if self.config.use_volume:
            if visible_volume is None:
                raise ValueError("this network reads the visible volume: pass visible_volume")
            v = torch.log(self.config.volume_ref / torch.clamp(visible_volume, min=1e-9))  # (B, 1)
            density_in = torch.cat([grouped_density, v[:, :, None, None].expand_as(grouped_density)], dim=-1)
        scaled = features * self.density(density_in)  # (B, M, K, Cf)
        conv = torch.matmul(scaled.transpose(2, 3), weights)  # (B, M, Cf, Cw): sum over the K neighbours
        return torch.relu(self.norm(self.linear(conv.flatten(2))))


class Block(nn.Module):
    """Pre-LN encoder block (Eq. 7-8). Attention written out (matmuls) so that the
    ONNX export is plain MatMul/Softmax."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, dropout: float) -> None:
        super().__init__()
        self.heads = heads
        self.scale = 1.0 / math.sqrt(dim // heads)  # a constant, not a traced shape
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv, self.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim, dim * mlp_ratio), nn.ReLU(), nn.Dropout(dropout), nn.Linear(dim * mlp_ratio, dim)
        )
        self.drop = nn.Dropout(dropout)

    def attention(self, x: torch.Tensor) -> torch.Tensor:
        B, T, D = x.shape
        qkv = self.qkv(x).reshape(B, T, 3, self.heads, D // self.heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]  # (B, H, T, D/H)
        attn = torch.softmax(torch.matmul(q, k.transpose(-2, -1)) * self.scale, dim=-1)
        return self.proj(torch.matmul(attn, v).transpose(1, 2).reshape(B, T, D))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.drop(self.attention(self.norm1(x)))
        return x + self.drop(self.mlp(self.norm2(x)))


class TransformerSSN(nn.Module):
    def __init__(self, config: SOCNConfig) -> None:
        super().__init__()
        if config.num_centroids % config.patch_size:
            raise ValueError(
                f"num_centroids {config.num_centroids} is not a multiple of patch_size {config.patch_size}"
            )
        self.config = config
        tokens = config.num_centroids // config.patch_size
        self.embed = nn.Linear(config.patch_size * config.conv_out, config.embed_dim)  # M of Eq. 6
        self.cls = nn.Parameter(torch.zeros(1, 1, config.embed_dim))
        self.pos = nn.Parameter(torch.randn(1, tokens + 1, config.embed_dim) * 0.02)  # M_pos
        self.blocks = nn.ModuleList(
            Block(config.embed_dim, config.heads, config.mlp_ratio, config.dropout) for _ in range(config.depth)
        )
        self.norm = nn.LayerNorm(config.embed_dim)
        self.head = nn.Linear(config.embed_dim, config.num_classes)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        B, M, C = q.shape
        patches = q.reshape(B, M // self.config.patch_size, self.config.patch_size * C)
        a = torch.cat([self.cls.expand(B, -1, -1), self.embed(patches)], dim=1) + self.pos
        for block in self.blocks:
            a = block(a)
        return self.head(self.norm(a[:, 0]))


class PoolHead(nn.Module):
    """PointConv's own classifier: max over the neighbourhood features, MLP."""

    def __init__(self, config: SOCNConfig) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(config.conv_out, 64), nn.ReLU(), nn.Dropout(config.dropout), nn.Linear(64, config.num_classes)
        )

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.mlp(q.max(dim=1).values)


class SOCN(nn.Module):
    """Logits (B, num_classes) from the four grouped inputs."""

    def __init__(self, config: SOCNConfig = SOCNConfig()) -> None:
        super().__init__()
        self.config = config
        self.pointconv = PointConvSSN(config)
        self.classifier = TransformerSSN(config) if config.head == "transformer" else PoolHead(config)

    def forward(
        self,
        grouped_xyz: torch.Tensor,
        grouped_points: torch.Tensor,
        grouped_density: torch.Tensor,
        visible_volume: torch.Tensor | None = None,
    ) -> torch.Tensor:
        return self.classifier(self.pointconv(grouped_xyz, grouped_points, grouped_density, visible_volume))


@dataclass(frozen=True)
class PointNetConfig:
    num_classes: int = len(SHAPE_CLASSES)
    point_mlp: tuple[int, ...] = (32, 64, 128)
    head_mlp: tuple[int, ...] = (64,)
    dropout: float = 0.1


class PointNet(nn.Module):
    """Logits (B, num_classes) from ``points`` (B, N, 3): shared MLP, max pool, MLP."""

    def __init__(self, config: PointNetConfig = PointNetConfig()) -> None:
        super().__init__()
        self.config = config
        self.point = mlp(config.point_mlp, 3)
        self.head = nn.Sequential(
            mlp(config.head_mlp, config.point_mlp[-1]),
            nn.Dropout(config.dropout),
            nn.Linear(config.head_mlp[-1], config.num_classes),
        )

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.head(self.point(points).max(dim=1).values)


def used_inputs(config: SOCNConfig) -> tuple[str, ...]:
    """The inputs (``shape_classes.INPUT_NAMES`` order) the network reads. Without the
    visible-volume term it reads no ``visible_volume`` (``SOCN`` takes it as optional), and
    an ONNX export keeps no input that nothing reads, so that graph (and its card) has the
    other three."""
    return INPUT_NAMES if config.use_volume else tuple(n for n in INPUT_NAMES if n != "visible_volume")


class WithSoftmax(nn.Module):
    """The exported graph: probabilities, not logits (docs/INTERFACES-learned.md), from
    the network's ``used_inputs``."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.net(*inputs), dim=-1)


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
