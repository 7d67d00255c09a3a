"""The success MLP, torch: a grasp's features (``service.pipeline.success_features``) ->
the probability that executing it succeeds.

``models.standardised_mlp`` (a fixed standardisation, so the exported graph takes
the raw features: heights are metres, metrics are in [0, 1]; two hidden layers with
ReLU) with one logit; the exported graph ends in a sigmoid. Small on purpose: a few
thousand executed trials, a dozen features, and the scoring stage runs it on every
force-closure candidate of a plan.
"""

from __future__ import annotations

import torch
from torch import nn

from models.standardised_mlp import StandardisedMLP
from service.pipeline.success_features import FEATURE_NAMES

HIDDEN = 32


class SuccessMLP(StandardisedMLP):
    def __init__(self, n_features: int = len(FEATURE_NAMES), hidden: int = HIDDEN) -> None:
        super().__init__(n_features, 1, hidden)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) -> (B,) logits."""
        return self.standardised_outputs(features).squeeze(1)


class Probability(nn.Module):
    """The exported graph: (B, F) raw features -> (B, 1) p_success."""

    def __init__(self, net: SuccessMLP) -> None:
        super().__init__()
        self.net = net

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(features)).unsqueeze(1)
