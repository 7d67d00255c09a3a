"""GraphGrasp's training loss (the GraphGrasp paper, Sec. 3.6; weights from Sec. 4.2).

    L = γ1 L_mask + γ2 L_grasp + γ3 L_lv + γ4 L_width + γ5 L_angle + γ6 L_v

- L_mask: binary cross-entropy of the object logit, mean over the labelled points
  (the paper's (1/N) Σ_i L_cls(m̂, m); one logit per point = two-class cross-entropy).
- L_grasp, L_lv: Huber losses of the grasp score S and the hop level S_h at the
  object-graph nodes. S_h is compared divided by H_S (``max_hop_level``), so both are
  in [0, 1] and γ2 = γ3 weigh them alike (in hop units L_lv would be up to 10x larger).
- L_width: Huber loss of the opening width over the gripper's range,
  (w - min_width) / (max_width - min_width): metres would make it ~1e-4 and weightless.
- L_angle: cross-entropy over the in-plane angle bins plus cross-entropy over the
  depth bins. The paper names a Huber loss for the angles, which fits GraspNet-style
  per-bin score regression; the heads here classify one labelled bin per point, so
  the classification loss is the one that fits, and the paper's sum has no depth term,
  so the depth bins, predicted from the same features as the angle (GraspNet's
  operation network predicts them together), are counted with it.
- L_v: cross-entropy over the approach views (GraspNet's view classification).

Table 3's row without the multi-metric evaluation (``score_labels = "graspable"``): the
paper replaces it by "a classification module to determine graspable points", so S is
trained by binary cross-entropy to say whether the point's best grasp is a positive (the
pose label's rule: executed and held, or not executed and force closure) and the hop
level S_h, part of that evaluation, is not trained (its term is 0).

Every term is a mean over the entries whose label is present (``*_valid``); a
missing label contributes nothing, not even through a NaN or an out-of-range class
index at its place (they are replaced before the arithmetic), and a term with no
labelled entry is 0. The pose terms are taken where the network put its pose
outputs (``GraphGraspOutput.pose_index``), the score terms at the object-graph nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from models.graphgrasp.network import GraphGraspConfig, GraphGraspOutput

HUBER_DELTA = 1.0  # torch's default; the targets of the Huber terms are all in [0, 1]
# What S learns: the paper's multi-metric score and hop level, or (Table 3's ablation) graspable or not
SCORE_LABELS = ("multi_metric", "graspable")
GRASPABLE_EPS = 1e-6  # keeps the cross-entropy of a saturated sigmoid finite


@dataclass(frozen=True)
class LossWeights:
    """γ1..γ6 of Sec. 3.6, the values of Sec. 4.2."""

    mask: float = 0.5  # γ1, L_mask
    grasp: float = 0.2  # γ2, L_grasp
    level: float = 0.2  # γ3, L_lv
    width: float = 0.2  # γ4, L_width
    angle: float = 0.2  # γ5, L_angle (angle and depth bins)
    view: float = 0.3  # γ6, L_v


@dataclass(frozen=True)
class GraphGraspLabels:
    """Per-point labels of one batch, every tensor (B, N) over the input's points.

    A ``*_valid`` mask is True where that label is known; elsewhere the value is ignored."""

    object_mask: torch.Tensor  # float, 1 = object, 0 = background
    object_valid: torch.Tensor  # bool
    grasp_score: torch.Tensor  # float, S in [0, 1] (Sec. 3.5's multi-metric score)
    hop_level: torch.Tensor  # float, S_h in {0, ..., max_hop_level}
    score_valid: torch.Tensor  # bool, for grasp_score and hop_level
    view: torch.Tensor  # int64, class of ``approach_views``
    angle: torch.Tensor  # int64, in-plane angle bin
    depth: torch.Tensor  # int64, depth bin
    width: torch.Tensor  # float, m
    pose_valid: torch.Tensor  # bool, for view, angle, depth and width


@dataclass
class LossTerms:
    """The weighted total and each unweighted term (scalars), for logging."""

    total: torch.Tensor
    mask: torch.Tensor
    grasp: torch.Tensor
    level: torch.Tensor
    width: torch.Tensor
    angle: torch.Tensor
    depth: torch.Tensor
    view: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {k: float(v.detach()) for k, v in vars(self).items()}


def masked_mean(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` where ``valid``; 0 (with a gradient path) where nothing is."""
    weight = valid.to(values.dtype)
    return (values * weight).sum() / weight.sum().clamp(min=1.0)


def _at(labels: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, N) labels at (B, M) point indices."""
    return torch.gather(labels, 1, index)


def _cross_entropy(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Masked mean cross-entropy, logits (B, P, C), target (B, P)."""
    safe = torch.where(valid, target, torch.zeros_like(target))  # a missing label may be any integer
    per_entry = F.cross_entropy(logits.flatten(0, 1), safe.flatten(), reduction="none")
    return masked_mean(per_entry, valid.flatten())


def _huber(prediction: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    safe = torch.where(valid, target, prediction.detach())  # a missing label may be NaN
    return masked_mean(F.huber_loss(prediction, safe, reduction="none", delta=HUBER_DELTA), valid)


def graphgrasp_loss(
    output: GraphGraspOutput,
    labels: GraphGraspLabels,
    config: GraphGraspConfig,
    weights: LossWeights | None = None,
    *,
    score_labels: str = "multi_metric",
) -> LossTerms:
    """Sec. 3.6's L for one batch; ``config`` is the network's (H_S and the width range);
    ``score_labels`` one of ``SCORE_LABELS`` (the module docstring)."""
    if score_labels not in SCORE_LABELS:
        raise ValueError(f"score_labels: {score_labels!r}, not one of {SCORE_LABELS}")
    weights = weights or LossWeights()
    object_target = torch.where(labels.object_valid, labels.object_mask, torch.zeros_like(labels.object_mask))
    mask = masked_mean(
        F.binary_cross_entropy_with_logits(output.object_logits, object_target, reduction="none"),
        labels.object_valid,
    )

    nodes = output.object_index
    score_valid = _at(labels.score_valid, nodes)
    if score_labels == "graspable":
        graspable = _at(labels.pose_valid, nodes).to(output.node_grasp_score.dtype)
        score = output.node_grasp_score.clamp(GRASPABLE_EPS, 1.0 - GRASPABLE_EPS)  # S is a sigmoid already
        grasp = masked_mean(F.binary_cross_entropy(score, graspable, reduction="none"), score_valid)
        level = output.node_hop_level.new_zeros(())  # not trained
    else:
        grasp = _huber(output.node_grasp_score, _at(labels.grasp_score, nodes), score_valid)
        level = _huber(
            output.node_hop_level / config.max_hop_level,
            _at(labels.hop_level, nodes) / config.max_hop_level,
            score_valid,
        )

    where = output.pose_index
    pose_valid = _at(labels.pose_valid, where)
    span = config.max_width - config.min_width
    width = _huber(
        (output.pose.width - config.min_width) / span, (_at(labels.width, where) - config.min_width) / span, pose_valid
    )
    angle = _cross_entropy(output.pose.angle_logits, _at(labels.angle, where), pose_valid)
    depth = _cross_entropy(output.pose.depth_logits, _at(labels.depth, where), pose_valid)
    view = _cross_entropy(output.pose.view_logits, _at(labels.view, where), pose_valid)

    total = (
        weights.mask * mask
        + weights.grasp * grasp
        + weights.level * level
        + weights.width * width
        + weights.angle * (angle + depth)
        + weights.view * view
    )
    return LossTerms(total=total, mask=mask, grasp=grasp, level=level, width=width, angle=angle, depth=depth, view=view)
