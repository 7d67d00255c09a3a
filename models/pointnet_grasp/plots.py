"""Training curves and confusion-matrix figures (matplotlib, PNG).

Figures are made with ``matplotlib.figure.Figure`` directly, not pyplot: no GUI
backend is chosen or needed, and no global figure state is left behind.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from models.pointnet_grasp.metrics import CLASSES


def plot_curves(history: list[dict[str, Any]], path: Path, title: str = "") -> None:
    """Loss (left) and train / test accuracy (right) per epoch."""
    epochs = [h["epoch"] for h in history]
    nan = float("nan")  # epochs without a held-out evaluation (eval_every > 1) are gaps
    fig = Figure(figsize=(10, 4))
    ax_loss, ax_acc = fig.subplots(1, 2)
    ax_loss.plot(epochs, [h["train_loss"] for h in history], label="train loss (CE + reg)")
    ax_loss.plot(
        epochs, [nan if h["test_loss"] is None else h["test_loss"] for h in history], "o-", label="test loss (CE)"
    )
    ax_loss.set_xlabel("epoch")
    ax_loss.set_ylabel("loss")
    ax_loss.legend()
    ax_acc.plot(epochs, [h["train_accuracy"] for h in history], label="train accuracy")
    ax_acc.plot(
        epochs,
        [nan if h["test_accuracy"] is None else h["test_accuracy"] for h in history],
        "o-",
        label="test accuracy (held-out objects)",
    )
    ax_acc.set_xlabel("epoch")
    ax_acc.set_ylabel("accuracy")
    ax_acc.set_ylim(0, 1)
    ax_acc.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_confusion(cm: list[list[int]] | np.ndarray, path: Path, title: str = "") -> None:
    """Row-normalised confusion matrix with the counts written in the cells."""
    cm = np.asarray(cm)
    rows = cm.sum(axis=1, keepdims=True)
    share = np.divide(cm, rows, out=np.zeros(cm.shape), where=rows > 0)
    fig = Figure(figsize=(5.5, 4.5))
    ax = fig.subplots()
    image = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(
                j,
                i,
                f"{cm[i, j]}\n{share[i, j]:.0%}",
                ha="center",
                va="center",
                fontsize=8,
                color="white" if share[i, j] > 0.5 else "black",
            )
    ax.set_xticks(range(len(CLASSES)), [str(c) for c in CLASSES])
    ax.set_yticks(range(len(CLASSES)), [str(c) for c in CLASSES])
    ax.set_xlabel("predicted class")
    ax.set_ylabel("true class")
    ax.set_title(title, fontsize=9)
    fig.colorbar(image, ax=ax, label="share of the true class")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
