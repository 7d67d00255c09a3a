"""The success MLP, torch: a grasp's features (``service.pipeline.success_features``) ->
the probability that executing it succeeds.

``models.standardised_mlp`` (a fixed standardisation, so the exported graph takes
the raw features: heights are metres, metrics are in [0, 1]; two hidden layers with
ReLU) with one logit; the exported graph ends in a sigmoid. Small on purpose: a few
thousand executed trials, a dozen features, and the scoring stage runs it on every
force-closure candidate of a plan.

``decreasing`` features skip the MLP: each lowers the logit in proportion to its
standardised value, by a learned slope that cannot be negative (a softplus). That
is for a feature whose effect physics fixes the sign of and whose unseen objects
reach far beyond the training range: a ReLU network extrapolates a feature's
last slope, whichever way the few trials at the range's end tilted it, where the
weight's torque on the grip only ever makes a slip likelier.
"""

from __future__ import annotations

import torch
from torch import nn

from models.standardised_mlp import StandardisedMLP
from service.pipeline.success_features import FEATURE_NAMES

HIDDEN = 32


class SuccessMLP(StandardisedMLP):
    rest: torch.Tensor
    decreasing: torch.Tensor

    def __init__(
        self, n_features: int = len(FEATURE_NAMES), hidden: int = HIDDEN, decreasing: tuple[int, ...] = ()
    ) -> None:
        """``decreasing``: the columns that lower the logit outside the MLP (the module's
        docstring); the MLP reads the others."""
        super().__init__(n_features, 1, hidden)
        rest = [i for i in range(n_features) if i not in decreasing]
        self.register_buffer("rest", torch.tensor(rest, dtype=torch.long))
        self.register_buffer("decreasing", torch.tensor(sorted(decreasing), dtype=torch.long))
        self.raw_slopes = nn.Parameter(torch.zeros(len(decreasing)))
        self.any_decreasing = bool(decreasing)  # a constant of the graph, not a tensor to trace
        if decreasing:
            self.layers[0] = nn.Linear(len(rest), hidden)

    def slopes(self) -> torch.Tensor:
        """The decreasing features' slopes on the logit per standard deviation, >= 0."""
        return nn.functional.softplus(self.raw_slopes)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) -> (B,) logits."""
        if not self.any_decreasing:
            return self.standardised_outputs(features).squeeze(1)
        z = self.standardise(features)
        logits = self.layers(z.index_select(1, self.rest)).squeeze(1)
        return logits - (z.index_select(1, self.decreasing) * self.slopes()).sum(1)


class Probability(nn.Module):
    """The exported graph: (B, F) raw features -> (B, 1) p_success."""

    def __init__(self, net: SuccessMLP) -> None:
        super().__init__()
        self.net = net

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(features)).unsqueeze(1)
