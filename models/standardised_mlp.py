"""The small MLP two of the shipped models share: a fixed standardisation, two hidden ReLU layers.

The standardisation is the training set's mean and std, stored as buffers (saved with
the weights and in the exported graph, not trained), so an exported graph takes the
raw features whatever their units. Each model adds its own output on top of
``layers`` (``relation_mlp``: log-softmax over five relations; ``success_mlp``: one
logit).
"""

from __future__ import annotations

import torch
from torch import nn


class StandardisedMLP(nn.Module):
    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, n_features: int, n_outputs: int, hidden: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))
        self.layers = nn.Sequential(
            nn.Linear(n_features, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, n_outputs),
        )

    def standardise(self, features: torch.Tensor) -> torch.Tensor:
        """(B, n_features) raw -> the same standardised."""
        return (features - self.mean) / self.std

    def standardised_outputs(self, features: torch.Tensor) -> torch.Tensor:
        """(B, n_features) raw -> (B, n_outputs) of the last linear layer."""
        return self.layers(self.standardise(features))
