"""The success MLP, torch: a grasp's features (``service.pipeline.success_features``) ->
the probability that executing it succeeds.

A fixed standardisation of the features (the training set's mean and std, buffers,
so the exported graph takes the raw features: heights are metres, metrics are in
[0, 1]), two hidden layers with ReLU, one logit; the exported graph ends in a
sigmoid. Small on purpose: a few thousand executed trials, a dozen features, and
the scoring stage runs it on every force-closure candidate of a plan.
"""

from __future__ import annotations

import torch
from torch import nn

from service.pipeline.success_features import FEATURE_NAMES

HIDDEN = 32


class SuccessMLP(nn.Module):
    mean: torch.Tensor  # buffers (saved with the weights and in the graph, not trained)
    std: torch.Tensor

    def __init__(self, n_features: int = len(FEATURE_NAMES), hidden: int = HIDDEN) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))
        self.layers = nn.Sequential(
            nn.Linear(n_features, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) -> (B,) logits."""
        return self.layers((features - self.mean) / self.std).squeeze(1)


class Probability(nn.Module):
    """The exported graph: (B, F) raw features -> (B, 1) p_success."""

    def __init__(self, net: SuccessMLP) -> None:
        super().__init__()
        self.net = net

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(features)).unsqueeze(1)
