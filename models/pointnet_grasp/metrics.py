"""Classification metrics on quality classes 1..5 (numpy; shared by training, ablation, export)."""

from __future__ import annotations

from typing import Any

import numpy as np

from service.core.grasp import LEARNED_CLASSES

# The paper's quality classes 1..LEARNED_CLASSES; 5 = mu 0.1-0.2 (best), 1 = mu 0.9-1.0 or worse.
CLASSES: tuple[int, ...] = tuple(range(1, LEARNED_CLASSES + 1))


def confusion_matrix(true: np.ndarray, pred: np.ndarray, classes: tuple[int, ...] = CLASSES) -> np.ndarray:
    """(K, K) int64 counts, rows = true class, columns = predicted class, in ``classes`` order."""
    index = {c: i for i, c in enumerate(classes)}
    cm = np.zeros((len(classes), len(classes)), dtype=np.int64)
    np.add.at(cm, (np.vectorize(index.__getitem__)(true), np.vectorize(index.__getitem__)(pred)), 1)
    return cm


def classification_report(
    true: np.ndarray, pred: np.ndarray, hard_negative: np.ndarray | None = None
) -> dict[str, Any]:
    """Accuracy, per-class recall (None for a class with no sample), confusion matrix,
    within-one-class accuracy and, with ``hard_negative``, the accuracy on the other samples."""
    true = np.asarray(true)
    pred = np.asarray(pred)
    cm = confusion_matrix(true, pred) if len(true) else np.zeros((len(CLASSES),) * 2, dtype=np.int64)
    support = cm.sum(axis=1)
    report: dict[str, Any] = {
        "n": len(true),
        "accuracy": float((true == pred).mean()) if len(true) else None,
        "within_one_accuracy": float((np.abs(true - pred) <= 1).mean()) if len(true) else None,
        "per_class_recall": {
            str(c): (float(cm[i, i] / support[i]) if support[i] else None) for i, c in enumerate(CLASSES)
        },
        "support": {str(c): int(support[i]) for i, c in enumerate(CLASSES)},
        "confusion_matrix": cm.tolist(),
    }
    if hard_negative is not None:
        keep = ~np.asarray(hard_negative, dtype=bool)
        report["accuracy_without_hard_negatives"] = float((true[keep] == pred[keep]).mean()) if keep.any() else None
        report["n_without_hard_negatives"] = int(keep.sum())
    return report


def analytic_prediction(analytic_class: np.ndarray) -> np.ndarray:
    """The analytic score as a classifier: its class, with 0 (not force closure) read as class 1."""
    return np.where(np.asarray(analytic_class) == 0, 1, analytic_class).astype(np.int64)


def confusion_markdown(cm: list[list[int]] | np.ndarray) -> str:
    """A markdown table, rows = true class, columns = predicted class."""
    cm = np.asarray(cm)
    lines = [
        "| true \\ predicted | " + " | ".join(str(c) for c in CLASSES) + " | recall |",
        "|---|" + "---|" * (len(CLASSES) + 1),
    ]
    for i, c in enumerate(CLASSES):
        total = cm[i].sum()
        recall = f"{cm[i, i] / total:.1%}" if total else "-"
        lines.append(f"| **{c}** | " + " | ".join(str(int(v)) for v in cm[i]) + f" | {recall} |")
    return "\n".join(lines)
