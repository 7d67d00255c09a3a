"""Forward + backward step time of the paper's widths against ours (the reason for the defaults).

    python -m models.pointnet_grasp.steptime [--batch 32] [--out runs/pointnet_grasp/steptime]

One thread; CPU time of this process (``time.process_time``), which other processes
on the machine inflate little; median of ``--repeats`` steps after one warm-up.
Writes ``steptime.json`` and ``steptime.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import torch
from torch.nn import functional as F

from models.pointnet_grasp.network import (
    PointNetConfig,
    PointNetGrasp,
    count_parameters,
    orthogonality_loss,
)

PAPER_WIDTHS = PointNetConfig(global_dim=1024, tnet_conv=(64, 128, 1024), tnet_fc=(512, 256), head_fc=(512, 256))
CANDIDATES = {
    "paper widths (1024), 256 points": replace(PAPER_WIDTHS, point_stride=1),
    "paper widths (1024), 128 points": replace(PAPER_WIDTHS, point_stride=2),
    "ours (256), 256 points": PointNetConfig(point_stride=1),
    "ours (256), 128 points (default)": PointNetConfig(),
    "ours, no T-Nets, 128 points": PointNetConfig(input_transform=False, feature_transform=False),
}


def step_seconds(config: PointNetConfig, batch: int, repeats: int) -> float:
    """Median CPU seconds of one Adam step (forward, CE + reg, backward, update)."""
    torch.manual_seed(0)
    net = PointNetGrasp(config)
    optimizer = torch.optim.Adam(net.parameters(), lr=0.005)
    x = torch.randn(batch, config.num_points, 3)
    y = torch.randint(0, config.num_classes, (batch,))
    times = []
    for _ in range(repeats + 1):
        started = time.process_time()
        logits, transform = net(x)
        loss = F.cross_entropy(logits, y) + (
            config.feature_transform_reg * orthogonality_loss(transform) if transform is not None else 0.0
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.process_time() - started)
    times = sorted(times[1:])
    return times[len(times) // 2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("runs/pointnet_grasp/steptime"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for name, config in CANDIDATES.items():
        seconds = step_seconds(config, args.batch, args.repeats)
        rows.append(
            {
                "name": name,
                "parameters": count_parameters(PointNetGrasp(config)),
                "step_ms": seconds * 1000,
                "per_sample_ms": seconds * 1000 / args.batch,
                "config": config.to_dict(),
            }
        )
        row = rows[-1]
        print(
            f"{name:36s} {row['parameters']:>9,} params  {row['step_ms']:7.1f} ms/step  "
            f"{row['per_sample_ms']:.2f} ms/sample",
            flush=True,
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "steptime.json").write_text(json.dumps({"batch": args.batch, "threads": 1, "rows": rows}, indent=2))
    lines = [
        f"Forward + backward + Adam step, batch {args.batch}, 1 thread, CPU time (median of {args.repeats}):",
        "",
        "| network | params | ms / step | ms / sample |",
        "|---|---|---|---|",
    ]
    lines += [f"| {r['name']} | {r['parameters']:,} | {r['step_ms']:.0f} | {r['per_sample_ms']:.2f} |" for r in rows]
    (args.out / "steptime.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
