"""PointNet grasp-quality classifier with point-cloud attention (torch; training only).

The network of the PointNet grasp-quality paper (Sections 3-4, Figs. 6, 10, 11,
12-16): the points inside the gripper's closing region, (B, N, 3) in the gripper
frame (x approach, y closing), go through

    input T-Net (3x3) -> conv 64 -> conv 64 -> feature T-Net (64x64)
    -> conv 64 -> conv 128 -> conv G (skip: its input is the concatenation of the
       64-, 64- and 128-wide features, Fig. 11) -> max pool over points
    -> FC -> FC (dropout) -> 5 logits (quality classes 1..5).

Every per-point layer is a shared linear layer (the paper's 1x1 conv) + BatchNorm +
ReLU. Features are kept channels-last, (B, N, C), and the layer is an
``nn.Linear`` on them: on one CPU thread that is 1.6x faster than
``Conv1d(kernel_size=1)`` on (B, C, N) for the same arithmetic (measured:
136 vs 86 ms forward+backward at B=64, N=256, 256 -> 256).
An attention block (A_c, A_c*, A_n, A_n*, A_cn, A_nc; Sec. 4.2) sits after one
of the paper's positions I..VI (Table 3): after the layer of width 3 (the
input-transformed points), 64, 64, 64, 128 or G (the last per-point layer,
before the max pool).

Everything is set by one frozen ``PointNetConfig``; ``forward`` returns logits
and, for the feature T-Net regulariser, the 64x64 transform.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

import torch
from torch import nn

from service.core.grasp import LEARNED_CLASSES

AttentionKind = Literal["none", "c", "c*", "n", "n*", "cn", "nc"]
# Table 3's positions: the width of the layer the attention block follows.
POSITIONS = ("I", "II", "III", "IV", "V", "VI")


@dataclass(frozen=True)
class PointNetConfig:
    """Architecture. Widths are channels; the paper's values are noted where ours differ.

    The paper (and PointNet) use a 1024-wide last layer and 1024-wide T-Nets with
    FC 512-256; trained on CPU, one thread, that is too slow for the ablation
    (MODEL_CARD.md has the measured step times), so the defaults are narrower.
    """

    num_points: int = 256  # points per grasp crop: the input's N (the dataset's and the server's crop)
    # The network sees every k-th input point (PointNetGrasp.forward): 128 of 256, for CPU time (MODEL_CARD.md).
    point_stride: int = 2
    num_classes: int = LEARNED_CLASSES  # quality classes 1..5 (Sec. 5.2); the server reads this many
    input_transform: bool = True  # 3x3 input T-Net (Fig. 5a)
    feature_transform: bool = True  # 64x64 feature T-Net (Fig. 5b)
    feature_transform_reg: float = 0.001  # weight of ||I - A A^T||_F^2 (Eq. 6); PointNet's 0.001; 0 = none
    mlp1: tuple[int, ...] = (64, 64)  # before the feature T-Net (positions II, III)
    mlp2: tuple[int, ...] = (64, 128)  # after it (positions IV, V)
    global_dim: int = 256  # last per-point layer = global feature width (position VI); paper 1024
    skip: bool = True  # Fig. 11: the last layer sees the concatenated lower-level features
    tnet_conv: tuple[int, ...] = (64, 128, 256)  # T-Net per-point layers (Fig. 10: 64, 128, 1024)
    tnet_fc: tuple[int, ...] = (128, 64)  # T-Net FC layers (Fig. 10: 512, 256)
    head_fc: tuple[int, ...] = (128, 64)  # classifier FC layers (PointNet: 512, 256)
    dropout: float = 0.3  # before the last FC (PointNet: keep probability 0.7)
    attention: AttentionKind = "c"  # Table 2's best: A_c
    attention_position: str = "II"  # Table 3's best
    attention_hidden: int = 8  # A_c / A_c*: hidden width of the per-point single-hidden-layer MLP
    attention_reduction: int = 16  # A_n / A_n*: channel reduction r (CBAM's 16)
    # A second head beside the 5 classes: the logit of an executed grasp holding
    # (models/pointnet_grasp/train_success.py); it shares the classifier's FC layers.
    success_head: bool = False

    def __post_init__(self) -> None:
        if self.attention_position not in POSITIONS:
            raise ValueError(f"attention_position must be one of {POSITIONS}, not {self.attention_position!r}")
        if self.attention not in ("none", "c", "c*", "n", "n*", "cn", "nc"):
            raise ValueError(f"unknown attention {self.attention!r}")
        if len(self.mlp1) != 2 or len(self.mlp2) != 2:
            raise ValueError("mlp1 and mlp2 have two layers each (positions II-III and IV-V)")
        if self.num_points < 1 or self.num_classes < 2 or self.point_stride < 1:
            raise ValueError("num_points >= 1, num_classes >= 2, point_stride >= 1")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PointNetConfig:
        """Inverse of ``to_dict``; unknown keys are an error (a typo must not pass silently)."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown PointNetConfig fields: {sorted(unknown)}")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)

    def replace(self, **changes: Any) -> PointNetConfig:
        return PointNetConfig.from_dict({**self.to_dict(), **changes})


class PointLayer(nn.Module):
    """Shared per-point layer on (B, N, C): linear (no bias: BN follows) + BatchNorm + ReLU.

    BatchNorm's statistics run over the batch and the points, as BatchNorm1d on
    (B, C, N) after a 1x1 conv.
    """

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.linear = nn.Linear(c_in, c_out, bias=False)
        self.bn = nn.BatchNorm1d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[1]
        y = self.bn(self.linear(x).reshape(-1, self.linear.out_features))
        return torch.relu(y).reshape(-1, n, self.linear.out_features)


def point_mlp(widths: tuple[int, ...]) -> nn.Sequential:
    return nn.Sequential(*(PointLayer(a, b) for a, b in zip(widths[:-1], widths[1:])))


def fc_bn_relu(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(c_in, c_out, bias=False), nn.BatchNorm1d(c_out), nn.ReLU(inplace=True))


class TNet(nn.Module):
    """k x k alignment transform (Fig. 10): per-point convs, max pool, FCs, k*k outputs.

    The last layer starts at zero and the identity is added, so an untrained T-Net
    is the identity transform (as PointNet).
    """

    def __init__(self, k: int, conv: tuple[int, ...], fc: tuple[int, ...]) -> None:
        super().__init__()
        self.k = k
        self.conv = point_mlp((k, *conv))
        fc_widths = (conv[-1], *fc)
        self.fc = nn.Sequential(*(fc_bn_relu(a, b) for a, b in zip(fc_widths[:-1], fc_widths[1:])))
        self.out = nn.Linear(fc_widths[-1], k * k)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("identity", torch.eye(k).reshape(1, k * k), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, k) -> (B, k, k)."""
        g = self.conv(x).amax(dim=1)
        return (self.out(self.fc(g)) + self.identity).reshape(-1, self.k, self.k)


class PointFeatureAttention(nn.Module):
    """A_c (Eq. 12, 14, Fig. 12) and, with ``fused``, A_c* (Fig. 14a).

    Average and max pooling ALONG THE CHANNELS give each point two descriptors,
    (B, N, 2). A_c: one shared single-hidden-layer MLP maps each descriptor to a
    weight, the two are summed, sigmoid -> (B, N, 1), multiplied onto every channel
    of that point. A_c*: the two descriptors are fused (stacked) first and one MLP
    (2 -> hidden -> 1) maps them. The MLP acts on each point alone, so
    the block stays permutation-equivariant: the crop's points carry no order, and
    an MLP across the N points would make the score depend on it.
    """

    def __init__(self, hidden: int, fused: bool) -> None:
        super().__init__()
        self.fused = fused
        self.mlp = nn.Sequential(nn.Linear(2 if fused else 1, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, C) -> (B, N, 1) in (0, 1)."""
        avg = x.mean(dim=2, keepdim=True)
        mx = x.amax(dim=2, keepdim=True)
        if self.fused:
            return torch.sigmoid(self.mlp(torch.cat([avg, mx], dim=2)))
        return torch.sigmoid(self.mlp(avg) + self.mlp(mx))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.weights(x)


class ChannelAttention(nn.Module):
    """A_n (Eq. 13, 15, Fig. 13) and, with ``fused``, A_n* (Fig. 14b).

    Average and max pooling ALONG THE POINTS give two (B, C) descriptors. A_n: a
    shared MLP C -> C/r -> C maps each, summed, sigmoid -> (B, 1, C) per-channel
    weights (CBAM's channel attention). A_n*: the descriptors are concatenated
    first, one MLP 2C -> C/r -> C.
    """

    def __init__(self, channels: int, reduction: int, fused: bool) -> None:
        super().__init__()
        self.fused = fused
        hidden = max(1, channels // reduction)
        self.mlp = nn.Sequential(
            nn.Linear(2 * channels if fused else channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, channels)
        )

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, C) -> (B, 1, C) in (0, 1)."""
        avg = x.mean(dim=1)
        mx = x.amax(dim=1)
        if self.fused:
            return torch.sigmoid(self.mlp(torch.cat([avg, mx], dim=1))).unsqueeze(1)
        return torch.sigmoid(self.mlp(avg) + self.mlp(mx)).unsqueeze(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.weights(x)


def attention_block(kind: AttentionKind, channels: int, config: PointNetConfig) -> nn.Module:
    """The block for ``kind`` on ``channels``-wide features; A_cn / A_nc chain the two (Fig. 15)."""

    def c(fused: bool) -> nn.Module:
        return PointFeatureAttention(config.attention_hidden, fused)

    def n(fused: bool) -> nn.Module:
        return ChannelAttention(channels, config.attention_reduction, fused)

    # Only the chosen block is built, so the seeded initial weights depend on it alone.
    match kind:
        case "none":
            return nn.Identity()
        case "c" | "c*":
            return c(kind == "c*")
        case "n" | "n*":
            return n(kind == "n*")
        case "cn":
            return nn.Sequential(c(False), n(False))
        case "nc":
            return nn.Sequential(n(False), c(False))
    raise ValueError(f"unknown attention {kind!r}")


class PointNetGrasp(nn.Module):
    """(B, N, 3) grasp crops -> (B, num_classes) logits (and the feature transform)."""

    def __init__(self, config: PointNetConfig = PointNetConfig()) -> None:
        super().__init__()
        self.config = config
        cfg = config
        a, b = cfg.mlp1
        c, d = cfg.mlp2
        widths = {"I": 3, "II": a, "III": b, "IV": c, "V": d, "VI": cfg.global_dim}
        self.input_tnet = TNet(3, cfg.tnet_conv, cfg.tnet_fc) if cfg.input_transform else None
        self.feature_tnet = TNet(b, cfg.tnet_conv, cfg.tnet_fc) if cfg.feature_transform else None
        self.conv1 = PointLayer(3, a)
        self.conv2 = PointLayer(a, b)
        self.conv3 = PointLayer(b, c)
        self.conv4 = PointLayer(c, d)
        self.conv5 = PointLayer(b + c + d if cfg.skip else d, cfg.global_dim)
        self.attention = nn.ModuleDict(
            {
                p: attention_block(cfg.attention, widths[p], cfg)
                for p in POSITIONS
                if p == cfg.attention_position and cfg.attention != "none"
            }
        )
        head = (cfg.global_dim, *cfg.head_fc)
        self.head = nn.Sequential(
            *(fc_bn_relu(x, y) for x, y in zip(head[:-1], head[1:])),
            nn.Dropout(cfg.dropout),
            nn.Linear(head[-1], cfg.num_classes),
        )
        self.success = nn.Linear(head[-1], 1) if cfg.success_head else None

    def _attend(self, position: str, x: torch.Tensor) -> torch.Tensor:
        return self.attention[position](x) if position in self.attention else x

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``points`` (B, N, 3) float32 -> (logits (B, classes), feature transform (B, 64, 64) or None).

        With ``point_stride`` k > 1 the network keeps every k-th point, inside the
        graph, so training, evaluation and the exported model thin alike. The
        service's crop is a uniform thinning in scene order (every (n/N)-th point,
        ``service.pipeline.learned_quality``), so every k-th of it is the same thinning to
        N/k points; a crop with fewer than N points inside repeats them cyclically,
        and the stride keeps at least half of them.
        """
        feature, transform = self.global_feature(points)
        return self.head(feature), transform

    def forward_with_success(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(class logits (B, classes), success logit (B,), feature transform): both heads on one trunk."""
        if self.success is None:
            raise ValueError("this network has no success head (PointNetConfig.success_head)")
        feature, transform = self.global_feature(points)
        hidden = self.head[:-1](feature)
        return self.head[-1](hidden), self.success(hidden)[:, 0], transform

    def global_feature(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The max-pooled per-point feature (B, global_dim) and the feature transform."""
        x = points[:, :: self.config.point_stride] if self.config.point_stride > 1 else points  # (B, N, C) throughout
        if self.input_tnet is not None:
            x = torch.bmm(x, self.input_tnet(x))  # points @ A, as PointNet
        x = self._attend("I", x)
        x = self._attend("II", self.conv1(x))
        x = self._attend("III", self.conv2(x))
        transform = None
        if self.feature_tnet is not None:
            transform = self.feature_tnet(x)
            x = torch.bmm(x, transform)
        f64 = x
        x = self._attend("IV", self.conv3(x))
        f_mid = x
        x = self._attend("V", self.conv4(x))
        x = torch.cat([f64, f_mid, x], dim=2) if self.config.skip else x
        x = self._attend("VI", self.conv5(x))
        return x.amax(dim=1), transform


def orthogonality_loss(transform: torch.Tensor) -> torch.Tensor:
    """Eq. 6, ||I - A A^T||_F^2, averaged over the batch."""
    eye = torch.eye(transform.shape[1], dtype=transform.dtype, device=transform.device)
    return ((eye - transform @ transform.transpose(1, 2)) ** 2).sum(dim=(1, 2)).mean()


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


class ProbabilityModel(nn.Module):
    """The exported graph: points (B, N, 3) -> softmax probabilities (B, classes)."""

    def __init__(self, net: PointNetGrasp) -> None:
        super().__init__()
        self.net = net

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.net(points)[0], dim=1)
