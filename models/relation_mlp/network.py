"""The relation exploration network (stacked-objects paper, Sec. 4.2, Fig. 6), torch.

Input u (10,): n_a (3), n_b (3), h_a, h_b, gamma_a, gamma_b
(``service.pipeline.relations.FEATURE_NAMES``); output: scores for UD, DU, LS, SL, NR.
An input layer, two hidden layers with ReLU, an output layer; softmax on top
(Eq. 17). Our addition: a fixed standardisation of u (the training set's mean
and std, stored as buffers, so the exported graph takes the raw features:
heights are centimetres while normals and gammas are of order 1).
"""

from __future__ import annotations

import torch
from torch import nn

from models.standardised_mlp import StandardisedMLP
from service.pipeline.relations import FEATURE_SIZE, RELATION_CLASSES

HIDDEN = 64


class RelationMLP(StandardisedMLP):
    def __init__(
        self, n_features: int = FEATURE_SIZE, n_classes: int = len(RELATION_CLASSES), hidden: int = HIDDEN
    ) -> None:
        super().__init__(n_features, n_classes, hidden)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        """(B, 10) -> (B, 5) log-probabilities (for NLLLoss, Eq. 18)."""
        return torch.log_softmax(self.standardised_outputs(u), dim=1)


class Probabilities(nn.Module):
    """The exported graph: softmax probabilities (Eq. 17)."""

    def __init__(self, net: RelationMLP) -> None:
        super().__init__()
        self.net = net

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.exp(self.net(features))
