"""GraphGrasp's ablation in the manner of the paper's Table 3: each variant trained alike, side by side.

    python -m models.graphgrasp.ablation --train data/graphgrasp/n1024/train.npz \\
        --test data/graphgrasp/n1024/held_out.npz --out runs/graphgrasp/ablation --epochs 12 \\
        [--variants full,no_local_global,no_graph_transformer,no_multi_metric] [--seed 0] [--threads 1]

Variants (``VARIANTS``): the network as shipped (L, G and E), without the local-global embedding
(``GraphGraspConfig.local_global``), without the graph transformer (``graph_transformer``), and
without the multi-metric labels (``TrainConfig.score_labels = "graspable"``: S learns whether a
point's best grasp is a positive, the paper's "classification module"). Every variant gets the
same scenes, epochs, seed and optimiser (``train.train``); each trains into ``--out/<variant>``
and resumes there, so variants can be trained by separate invocations side by side (one
``--variants`` each) and a last run over all of them only reads what they left and writes the
table: ``ablation.json`` and ``ablation.md`` in ``--out``.

The table gives the last epoch's held-out metrics and, because one epoch's executed-point AUC
moves by several points from the next (~750 executed points on the held-out blobs), the mean and
standard deviation of the last ``--tail`` epochs' values too: a difference between variants
inside that spread is not one.
"""

from __future__ import annotations

import json
import shlex
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.graphgrasp.dataset import command_line, network_config
from models.graphgrasp.network import GraphGraspConfig
from models.graphgrasp.train import TrainConfig, train


@dataclass(frozen=True)
class Variant:
    """One row of the table: which of Table 3's L, G and E it keeps."""

    local_global: bool  # L
    graph_transformer: bool  # G
    multi_metric: bool  # E

    def configs(self, net: GraphGraspConfig, training: TrainConfig) -> tuple[GraphGraspConfig, TrainConfig]:
        return (
            replace(net, local_global=self.local_global, graph_transformer=self.graph_transformer),
            replace(training, score_labels="multi_metric" if self.multi_metric else "graspable"),
        )


VARIANTS = {
    "full": Variant(True, True, True),
    "no_local_global": Variant(False, True, True),
    "no_graph_transformer": Variant(True, False, True),
    "no_multi_metric": Variant(True, True, False),
}
TAIL_METRICS = ("score_auc_executed", "score_auc_graspable", "top1_executed_success")


def tail_spread(history: list[dict[str, Any]], metric: str, tail: int) -> tuple[float | None, float | None]:
    """Mean and sample sd of ``metric`` over the last ``tail`` epochs (None where absent; sd None for one epoch)."""
    values = [h["held_out"][metric] for h in history[-tail:] if h["held_out"].get(metric) is not None]
    if not values:
        return None, None
    return float(np.mean(values)), (float(np.std(values, ddof=1)) if len(values) > 1 else None)


def summarise(name: str, log: dict[str, Any], tail: int) -> dict[str, Any]:
    """A variant's row: what it keeps, its size and cost, and the held-out metrics."""
    history = log["history"]
    variant = VARIANTS[name]
    row: dict[str, Any] = {
        "variant": name,
        "L": variant.local_global,
        "G": variant.graph_transformer,
        "E": variant.multi_metric,
        "parameters": log["parameters"],
        "epochs": len(history),
        "train_cpu_seconds": sum(h["train_cpu_seconds"] for h in history),
        "held_out": log["held_out"],
        "tail_epochs": min(tail, len(history)),
    }
    for metric in TAIL_METRICS:
        mean, sd = tail_spread(history, metric, tail)
        row[f"{metric}_tail_mean"], row[f"{metric}_tail_sd"] = mean, sd
    return row


def markdown(rows: list[dict[str, Any]], settings: dict[str, Any]) -> str:
    def num(v: float | None, digits: int = 3) -> str:
        return "-" if v is None else f"{v:.{digits}f}"

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}%"

    def spread(row: dict[str, Any], metric: str, scale: float = 1.0, digits: int = 3) -> str:
        mean, sd = row[f"{metric}_tail_mean"], row[f"{metric}_tail_sd"]
        if mean is None:
            return "-"
        return f"{scale * mean:.{digits}f}" + ("" if sd is None else f" ± {scale * sd:.{digits}f}")

    tick = {True: "✓", False: ""}
    lines = [
        "| variant | L | G | E | parameters | CPU-s | mask IoU | AUC of S: graspable nodes | AUC of S: executed "
        "points | top-1 executed success (base) | last-epochs AUC graspable | last-epochs AUC executed | "
        "last-epochs top-1 |",
        "|---|:-:|:-:|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        h = r["held_out"]
        lines.append(
            f"| {r['variant']} | {tick[r['L']]} | {tick[r['G']]} | {tick[r['E']]} | {r['parameters']:,} | "
            f"{r['train_cpu_seconds']:.0f} | {num(h['mask_iou'])} | {num(h.get('score_auc_graspable'))} | "
            f"{num(h['score_auc_executed'])} | {pct(h['top1_executed_success'])} "
            f"({pct(h['executed_success_rate'])}) | {spread(r, 'score_auc_graspable')} | "
            f"{spread(r, 'score_auc_executed')} | {spread(r, 'top1_executed_success', 100, 1)} |"
        )
    held = rows[0]["held_out"] if rows else {}
    return (
        "# GraphGrasp ablation (the paper's Table 3)\n\n"
        f"`{settings['command']}`\n\n"
        f"{settings['epochs']} epochs each, seed {settings['seed']}, the same scenes: "
        f"{settings['train_scenes']} training piles, {settings['held_out_scenes']} held-out piles "
        f"({held.get('executed_points', '-')} executed points, {held.get('graspable_node_points', '-')} "
        "labelled object nodes in the last variant's evaluation). L: the local-global embedding; "
        "G: the graph transformer; E: the multi-metric labels (without: S learns graspable or not).\n"
        "The metrics are the last epoch's on the held-out family; the last-epochs columns are "
        f"mean ± sd over the last {settings['tail']} epochs.\n\n" + "\n".join(lines) + "\n"
    )


def main(argv: list[str] | None = None) -> int:
    parser = command_line("python -m models.graphgrasp.ablation", __doc__)
    d = TrainConfig()
    parser.add_argument("--train", type=Path, required=True, help="training-family scenes (.npz)")
    parser.add_argument("--test", type=Path, required=True, help="held-out-family scenes (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="folder of the variants' runs and the table")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    parser.add_argument("--config-json", help="GraphGraspConfig overrides every variant starts from")
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--batch-size", type=int, default=d.batch_size)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--tail", type=int, default=3, help="epochs the spread columns average")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.variants.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        parser.error(f"--variants: unknown {unknown}, known {list(VARIANTS)}")
    if args.tail < 1:
        parser.error("--tail must be >= 1")
    torch.set_num_threads(args.threads)
    base_net = network_config(args.config_json)
    base_train = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed)
    command = "python -m models.graphgrasp.ablation " + shlex.join(sys.argv[1:] if argv is None else argv)
    rows: list[dict[str, Any]] = []
    log: dict[str, Any] = {}
    for name in names:
        net_config, train_config = VARIANTS[name].configs(base_net, base_train)
        _, log = train(
            args.train,
            args.test,
            args.out / name,
            net_config,
            train_config,
            progress=not args.quiet,
            command=f"{command}  # variant {name}",
        )
        rows.append(summarise(name, log, args.tail))
    settings = {
        "command": command,
        "epochs": args.epochs,
        "seed": args.seed,
        "tail": args.tail,
        "train_scenes": log["data"]["train"]["scenes"],
        "held_out_scenes": log["data"]["test"]["scenes"],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ablation.json").write_text(json.dumps({"settings": settings, "rows": rows}, indent=2) + "\n")
    text = markdown(rows, settings)
    (args.out / "ablation.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
