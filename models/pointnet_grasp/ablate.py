"""The paper's ablations (Tables 1-3) on the dataset's held-out objects.

    python -m models.pointnet_grasp.ablate --data data/grasp_quality/full.npz \
        --out runs/pointnet_grasp/ablation --epochs E [--max-train-samples M] [--rows a,b,...]

Every row trains with the same epochs, seed, data and optimiser; only the
architecture changes. Table 1: T-Nets (no attention); Table 2: attention kinds
(both T-Nets); Table 3: A_c's position. Plus the analytic score alone as a
classifier (its class from the partial cloud, 0 read as 1) on the same test
crops. Writes ``<out>/<row>/`` (each row's run: checkpoint, log, curves) and
``<out>/ablation.json``, ``<out>/ablation.md`` and ``<out>/confusion_best.png``
(the best row's confusion matrix). A finished row is not trained again.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from models.pointnet_grasp.data import GraspQualityData, load_dataset
from models.pointnet_grasp.metrics import (
    CLASSES,
    analytic_prediction,
    classification_report,
    confusion_markdown,
)
from models.pointnet_grasp.network import PointNetConfig
from models.pointnet_grasp.plots import plot_confusion
from models.pointnet_grasp.train import TrainConfig, parse_config, train


@dataclass(frozen=True)
class Row:
    name: str
    table: str  # "1" T-Nets, "2" attention, "3" position
    label: str  # as the paper's table names it
    changes: dict[str, Any]


NO_ATTENTION = {"attention": "none"}
BOTH = {"input_transform": True, "feature_transform": True, "feature_transform_reg": 0.001}
ROWS = (
    Row("vanilla", "1", "none (vanilla)", {**NO_ATTENTION, "input_transform": False, "feature_transform": False}),
    Row("input", "1", "input", {**NO_ATTENTION, "input_transform": True, "feature_transform": False}),
    Row(
        "feature",
        "1",
        "feature",
        {**NO_ATTENTION, "input_transform": False, "feature_transform": True, "feature_transform_reg": 0.0},
    ),
    Row(
        "feature_reg",
        "1",
        "feature + reg.",
        {**NO_ATTENTION, "input_transform": False, "feature_transform": True, "feature_transform_reg": 0.001},
    ),
    Row("both", "1", "both", {**NO_ATTENTION, **BOTH}),
    Row("ac_II", "2", "A_c (II)", {**BOTH, "attention": "c", "attention_position": "II"}),
    Row("ac_star_II", "2", "A_c* (II)", {**BOTH, "attention": "c*", "attention_position": "II"}),
    Row("an_II", "2", "A_n (II)", {**BOTH, "attention": "n", "attention_position": "II"}),
    Row("an_star_II", "2", "A_n* (II)", {**BOTH, "attention": "n*", "attention_position": "II"}),
    Row("ac_I", "3", "A_c at I (3)", {**BOTH, "attention": "c", "attention_position": "I"}),
    Row("ac_III", "3", "A_c at III (64)", {**BOTH, "attention": "c", "attention_position": "III"}),
    Row("ac_V", "3", "A_c at V (128)", {**BOTH, "attention": "c", "attention_position": "V"}),
    Row("acn_II", "2", "A_cn (II)", {**BOTH, "attention": "cn", "attention_position": "II"}),
    Row("anc_II", "2", "A_nc (II)", {**BOTH, "attention": "nc", "attention_position": "II"}),
)
# The paper's required comparisons first, so a run cut short by the CPU budget still has them;
# A_cn / A_nc only when asked for (--rows).
DEFAULT_ROWS = (
    "vanilla",
    "input",
    "feature",
    "feature_reg",
    "both",
    "ac_II",
    "an_II",
    "ac_I",
    "ac_III",
    "ac_star_II",
    "an_star_II",
    "ac_V",
)


def analytic_row(data: GraspQualityData) -> dict[str, Any]:
    rows = data.test
    return classification_report(
        data.label[rows], analytic_prediction(data.analytic_class[rows]), data.hard_negative[rows]
    )


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.2%}"


def markdown(result: dict[str, Any]) -> str:
    """ablation.md: one table as the paper's Tables 1-3 plus per-class recall, params, time."""
    s = result["settings"]
    head = (
        "| table | model | accuracy | w/o hard neg. | within one | "
        + " | ".join(f"recall {c}" for c in CLASSES)
        + " | params | CPU s | wall s |",
        "|---|---|---|---|---|" + "---|" * len(CLASSES) + "---|---|---|",
    )
    lines = [
        "# PointNet grasp-quality ablation",
        "",
        f"Data: `{s['data']}`; test = the dataset's held-out objects ({result['test_samples']} crops, "
        f"{result['test_hard_negatives']} hard negatives); every row: {s['epochs']} epochs, seed {s['seed']}, "
        f"{s['train_samples_used']} training crops, base network `{json.dumps(s['base_config'])}`, "
        f"optimiser `{json.dumps(s['train_config'])}`.",
        "",
        f"Command: `{s['command']}` ({s['machine']}; load average at the start {s['load_at_start']}).",
        "",
        *head,
    ]
    for r in result["rows"]:
        t = r["test"]
        rec = t["per_class_recall"]
        lines.append(
            f"| {r['table']} | {r['label']} | {_pct(t['accuracy'])} | {_pct(t['accuracy_without_hard_negatives'])} "
            f"| {_pct(t['within_one_accuracy'])} | "
            + " | ".join(_pct(rec[str(c)]) for c in CLASSES)
            + f" | {r['parameters']:,} | {r['train_cpu_seconds']:.0f} | {r['train_seconds']:.0f} |"
        )
    a = result["analytic"]
    lines.append(
        f"| - | analytic score alone | {_pct(a['accuracy'])} | {_pct(a['accuracy_without_hard_negatives'])} "
        f"| {_pct(a['within_one_accuracy'])} | "
        + " | ".join(_pct(a["per_class_recall"][str(c)]) for c in CLASSES)
        + " | - | - | - |"
    )
    best = result["best"]
    lines += [
        "",
        f"Best row: **{best['label']}** ({_pct(best['accuracy'])}); its confusion matrix (`confusion_best.png`), "
        "rows true, columns predicted:",
        "",
        confusion_markdown(best["confusion_matrix"]),
        "",
        "The analytic score's confusion matrix on the same crops:",
        "",
        confusion_markdown(a["confusion_matrix"]),
        "",
        "Rows are chosen on the test split (the dataset has no validation split, as the paper's 4:1): "
        "the best row's accuracy is an optimistic estimate.",
        "",
    ]
    return "\n".join(lines)


def ablate(
    data: GraspQualityData | Path,
    out: Path,
    train_config: TrainConfig,
    *,
    rows: tuple[str, ...] = DEFAULT_ROWS,
    base: PointNetConfig | None = None,
    command: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train each of ``rows`` (``ROWS`` names) on ``base`` (default ``PointNetConfig()``)
    with its changes; write and return the table (see the module docstring)."""
    base = base or PointNetConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not isinstance(data, GraspQualityData):
        data = load_dataset(Path(data))
    by_name = {r.name: r for r in ROWS}
    unknown = [r for r in rows if r not in by_name]
    if unknown:
        raise ValueError(f"unknown rows {unknown}; known: {list(by_name)}")
    settings = {
        "data": data.source,
        "epochs": train_config.epochs,
        "seed": train_config.seed,
        "train_config": asdict(train_config),
        "base_config": base.to_dict(),
        "command": command,
        "machine": f"{os.cpu_count()} CPUs, torch {torch.__version__}, {torch.get_num_threads()} thread(s)",
        "load_at_start": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    results = []
    for name in rows:
        row = by_name[name]
        config = base.replace(**row.changes)
        summary_path = out / name / "summary.json"
        if summary_path.exists():  # finished earlier: same settings or it is an error to mix them
            summary = json.loads(summary_path.read_text())
            if summary["net_config"] != config.to_dict() or summary["train_config"] != asdict(train_config):
                raise ValueError(f"{summary_path} was made with other settings; use another --out")
        else:
            summary = train(data, out / name, config, train_config, command=command, progress=progress)
        results.append(
            {
                "name": name,
                "table": row.table,
                "label": row.label,
                "changes": row.changes,
                "parameters": summary["parameters"],
                "epochs": summary["epochs"],
                "train_samples_used": summary["train_samples_used"],
                "train_seconds": summary["train_seconds"],
                "train_cpu_seconds": summary["train_cpu_seconds"],
                "final_train_accuracy": summary["final_train_accuracy"],
                "test": summary["test"],
                "test_accuracy_curve": [
                    h["test_accuracy"] for h in json.loads((out / name / "log.json").read_text())["history"]
                ],
            }
        )
    settings["train_samples_used"] = results[0]["train_samples_used"]
    best = max(results, key=lambda r: r["test"]["accuracy"])
    result = {
        "settings": settings,
        "test_samples": len(data.test),
        "test_hard_negatives": int(data.hard_negative[data.test].sum()),
        "rows": results,
        "analytic": analytic_row(data),
        "best": {
            "name": best["name"],
            "label": best["label"],
            "accuracy": best["test"]["accuracy"],
            "confusion_matrix": best["test"]["confusion_matrix"],
            "config": base.replace(**best["changes"]).to_dict(),
        },
        "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    (out / "ablation.json").write_text(json.dumps(result, indent=2))
    (out / "ablation.md").write_text(markdown(result))
    plot_confusion(
        best["test"]["confusion_matrix"],
        out / "confusion_best.png",
        title=f"best ablation row: {best['label']} ({best['test']['accuracy']:.1%})",
    )
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("runs/pointnet_grasp/ablation"))
    parser.add_argument("--epochs", type=int, required=True, help="the same for every row")
    parser.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    parser.add_argument("--lr-step-epochs", type=int, default=TrainConfig.lr_step_epochs)
    parser.add_argument("--seed", type=int, default=TrainConfig.seed)
    parser.add_argument(
        "--eval-every", type=int, default=1, help="epochs between held-out evaluations (the last always)"
    )
    parser.add_argument(
        "--max-train-samples",
        type=int,
        default=None,
        help="a fixed seeded subset of the training split, the same for every row",
    )
    parser.add_argument("--base-config", help="PointNetConfig overrides every row starts from (JSON text or file)")
    parser.add_argument("--rows", default=",".join(DEFAULT_ROWS), help=f"comma-separated, of {[r.name for r in ROWS]}")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    base = PointNetConfig.from_dict({**PointNetConfig().to_dict(), **parse_config(args.base_config)})
    train_config = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr_step_epochs=args.lr_step_epochs,
        seed=args.seed,
        max_train_samples=args.max_train_samples,
        eval_every=args.eval_every,
    )
    command = "python -m models.pointnet_grasp.ablate " + shlex.join(sys.argv[1:] if argv is None else argv)
    result = ablate(
        args.data, args.out, train_config, rows=tuple(r for r in args.rows.split(",") if r), base=base, command=command
    )
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
