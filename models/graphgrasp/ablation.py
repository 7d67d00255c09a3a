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

The table gives the last epoch's held-out metrics with 95% intervals from resampling the
held-out scenes (``--bootstrap`` rounds, the same resampled scenes for every variant, so each
variant's difference from ``full`` has its own paired interval), and, because one epoch's
executed-point AUC moves by several points from the next (~750 executed points on the held-out
blobs), the mean and standard deviation of the last ``--tail`` epochs' values too.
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
from models.graphgrasp.train import (
    SceneScores,
    TrainConfig,
    add_training_arguments,
    evaluate,
    load_scenes,
    ranking_metrics,
    train,
)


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
INTERVAL = (2.5, 97.5)  # percentiles of the bootstrap: a 95% interval


def scene_bootstrap(
    scenes_by_variant: dict[str, list[SceneScores]], rounds: int, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """95% intervals of ``TAIL_METRICS`` per variant, resampling the held-out scenes with
    replacement (``rounds`` draws, one draw shared by every variant), and of each variant's
    difference from ``full`` on the same draws (where ``full`` is among them)."""
    names = list(scenes_by_variant)
    count = len(next(iter(scenes_by_variant.values())))
    if any(len(v) != count for v in scenes_by_variant.values()):
        raise ValueError("every variant must be evaluated on the same held-out scenes")
    rng = np.random.default_rng(seed)
    values: dict[str, dict[str, list[float]]] = {n: {m: [] for m in TAIL_METRICS} for n in names}
    deltas: dict[str, dict[str, list[float]]] = {n: {m: [] for m in TAIL_METRICS} for n in names}
    for _ in range(rounds):
        draw = rng.integers(0, count, count)
        metrics = {n: ranking_metrics([scenes_by_variant[n][i] for i in draw]) for n in names}
        for n in names:
            for m in TAIL_METRICS:
                if metrics[n][m] is None:
                    continue
                values[n][m].append(metrics[n][m])
                if "full" in metrics and n != "full" and metrics["full"][m] is not None:
                    deltas[n][m].append(metrics[n][m] - metrics["full"][m])

    def interval(samples: list[float]) -> list[float] | None:
        return [float(v) for v in np.percentile(samples, INTERVAL)] if samples else None

    return {
        n: {
            "rounds": rounds,
            **{f"{m}_ci": interval(values[n][m]) for m in TAIL_METRICS},
            **{f"{m}_minus_full_ci": interval(deltas[n][m]) for m in TAIL_METRICS},
        }
        for n in names
    }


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

    def ci(row: dict[str, Any], key: str, scale: float = 1.0, digits: int = 3) -> str:
        bounds = row.get("intervals", {}).get(key)
        return "" if bounds is None else f" [{scale * bounds[0]:.{digits}f}, {scale * bounds[1]:.{digits}f}]"

    def spread(row: dict[str, Any], metric: str) -> str:
        mean, sd = row[f"{metric}_tail_mean"], row[f"{metric}_tail_sd"]
        return "-" if mean is None else f"{mean:.3f}" + ("" if sd is None else f" ± {sd:.3f}")

    tick = {True: "✓", False: ""}
    lines = [
        "| variant | L | G | E | parameters | CPU-s | mask IoU | AUC of S, graspable nodes | - full | "
        "AUC of S, executed points | - full | top-1 executed success (base) | last-epochs AUC executed |",
        "|---|:-:|:-:|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        h = r["held_out"]
        lines.append(
            f"| {r['variant']} | {tick[r['L']]} | {tick[r['G']]} | {tick[r['E']]} | {r['parameters']:,} | "
            f"{r['train_cpu_seconds']:.0f} | {num(h['mask_iou'])} | "
            f"{num(h.get('score_auc_graspable'))}{ci(r, 'score_auc_graspable_ci')} | "
            f"{ci(r, 'score_auc_graspable_minus_full_ci').strip() or '-'} | "
            f"{num(h['score_auc_executed'])}{ci(r, 'score_auc_executed_ci')} | "
            f"{ci(r, 'score_auc_executed_minus_full_ci').strip() or '-'} | "
            f"{pct(h['top1_executed_success'])}{ci(r, 'top1_executed_success_ci', 100, 1)} "
            f"({pct(h['executed_success_rate'])}) | {spread(r, 'score_auc_executed')} |"
        )
    held = rows[0]["held_out"] if rows else {}
    return (
        "# GraphGrasp ablation (the paper's Table 3)\n\n"
        f"`{settings['command']}`\n\n"
        f"{settings['epochs']} epochs each, seed {settings['seed']}, the same scenes: "
        f"{settings['train_scenes']} training piles, {settings['held_out_scenes']} held-out piles "
        f"({held.get('executed_points', '-')} executed points, {held.get('graspable_node_points', '-')} "
        "labelled object nodes in the first variant's evaluation). L: the local-global embedding; "
        "G: the graph transformer; E: the multi-metric labels (without: S learns graspable or not).\n"
        "The metrics are the last epoch's on the held-out family, with 95% intervals from "
        f"{settings['bootstrap']} resamplings of its scenes; '- full' is the variant's difference from "
        "full on the same resamplings (an interval that holds 0 is no difference); the last column is "
        f"the mean ± sd over the last {settings['tail']} epochs.\n\n" + "\n".join(lines) + "\n"
    )


def main(argv: list[str] | None = None) -> int:
    parser = command_line("python -m models.graphgrasp.ablation", __doc__)
    parser.add_argument("--train", type=Path, required=True, help="training-family scenes (.npz)")
    parser.add_argument("--test", type=Path, required=True, help="held-out-family scenes (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="folder of the variants' runs and the table")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    add_training_arguments(parser)  # --config-json is what every variant starts from
    parser.add_argument("--tail", type=int, default=3, help="epochs the spread column averages")
    parser.add_argument("--bootstrap", type=int, default=1000, help="resamplings of the held-out scenes")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.variants.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        parser.error(f"--variants: unknown {unknown}, known {list(VARIANTS)}")
    if args.tail < 1 or args.bootstrap < 1:
        parser.error("--tail and --bootstrap must be >= 1")
    torch.set_num_threads(args.threads)
    base_net = network_config(args.config_json)
    base_train = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed)
    command = "python -m models.graphgrasp.ablation " + shlex.join(sys.argv[1:] if argv is None else argv)
    rows: list[dict[str, Any]] = []
    log: dict[str, Any] = {}
    scenes: dict[str, list[SceneScores]] = {}
    # the switches change no label field, so one read of the held-out file serves every variant
    held_out = load_scenes(args.test, base_net, "held_out")
    for name in names:
        net_config, train_config = VARIANTS[name].configs(base_net, base_train)
        net, log = train(
            args.train,
            args.test,
            args.out / name,
            net_config,
            train_config,
            progress=not args.quiet,
            command=f"{command}  # variant {name}",
        )
        rows.append(summarise(name, log, args.tail))
        # the last epoch's network once more, keeping each scene's scores for the intervals
        scenes[name] = []
        evaluate(net, held_out, per_scene=scenes[name])
    intervals = scene_bootstrap(scenes, args.bootstrap, args.seed)
    for row in rows:
        row["intervals"] = intervals[row["variant"]]
    settings = {
        "command": command,
        "epochs": args.epochs,
        "seed": args.seed,
        "tail": args.tail,
        "bootstrap": args.bootstrap,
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
