#!/usr/bin/env bash
# Plan latency of an earlier revision and of this checkout on this machine, run after
# run in turns (base, head, base, head, ...) so that the machine's noise hits both alike:
#
#   scripts/compare_latency.sh BASE_REVISION [ROUNDS]
#
# Each turn is one `graspd bench latency` (COMMON_ARGS, plus HEAD_ARGS for this checkout:
# options the base may not have). The base runs from a git worktree under $OUT/base-tree
# with this checkout's .venv. Writes $OUT/{base,head}-<round>/latency.{json,md} and
# $OUT/compare.md: per stage, the median over the rounds of each run's median, base
# against head, and their ratio.
set -euo pipefail
cd "$(dirname "$0")/.."
base=${1:?usage: scripts/compare_latency.sh BASE_REVISION [ROUNDS]}
rounds=${2:-2}
OUT=${OUT:-bench-out/compare-latency}
COMMON_ARGS=${COMMON_ARGS:---repeats 15 --sizes 20000,80000,320000,1200000 --scorers analytic,success --quiet}
HEAD_ARGS=${HEAD_ARGS:-}
# One OpenMP/OpenBLAS thread unless told otherwise; OMP_NUM_THREADS=unset runs both sides with no thread
# variable at all, as `make serve` and the images do (OpenBLAS then starts a thread per core).
if [ "${OMP_NUM_THREADS:-1}" = unset ]; then
  unset OMP_NUM_THREADS OPENBLAS_NUM_THREADS
else
  export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
fi
mkdir -p "$OUT"
OUT=$(realpath "$OUT")
tree="$OUT/base-tree"
if [ ! -d "$tree" ]; then
  git worktree add --detach "$tree" "$base" >/dev/null
fi
git -C "$tree" checkout --quiet --detach "$base"
for round in $(seq 1 "$rounds"); do
  # shellcheck disable=SC2086  # the argument lists are meant to split
  (cd "$tree" && "$OLDPWD/.venv/bin/python" -m client.cli bench latency --out "$OUT/base-$round" $COMMON_ARGS) >/dev/null
  # shellcheck disable=SC2086
  .venv/bin/graspd bench latency --out "$OUT/head-$round" $COMMON_ARGS $HEAD_ARGS >/dev/null
  echo "round $round of $rounds done"
done
.venv/bin/python - "$OUT" "$rounds" "$(git -C "$tree" rev-parse --short HEAD)" "$(git rev-parse --short HEAD)" <<'EOF'
import json, statistics, sys
from pathlib import Path

out, rounds, base_rev, head_rev = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
runs = {side: [json.loads((out / f"{side}-{r}" / "latency.json").read_text()) for r in range(1, rounds + 1)]
        for side in ("base", "head")}
lines = [f"# Plan latency, {base_rev} (base) against {head_rev} (head), {rounds} turns each", ""]
for scorer in runs["base"][0]["stages_by_scorer"]:
    lines += [f"## scorer={scorer}: median ms (median of the turns' medians; p90 of the last turn)", "",
              "| stage | base | head | head / base |", "|---|---:|---:|---:|"]
    for stage in runs["base"][0]["stages_by_scorer"][scorer]:
        if stage not in runs["head"][0]["stages_by_scorer"].get(scorer, {}):
            continue
        b = statistics.median(run["stages_by_scorer"][scorer][stage]["median_ms"] for run in runs["base"])
        h = statistics.median(run["stages_by_scorer"][scorer][stage]["median_ms"] for run in runs["head"])
        bp = runs["base"][-1]["stages_by_scorer"][scorer][stage]["p90_ms"]
        hp = runs["head"][-1]["stages_by_scorer"][scorer][stage]["p90_ms"]
        lines.append(f"| {stage} | {b:.1f} (p90 {bp:.1f}) | {h:.1f} (p90 {hp:.1f}) | {h / b:.2f} |")
    lines.append("")
lines += ["## Round trip by cloud size: median ms (median of the turns' medians)", "",
          "| points | transport | base | head | head / base |", "|---:|---|---:|---:|---:|"]
for size, row in runs["base"][0]["round_trips"].items():
    for transport in row:
        b = statistics.median(run["round_trips"][size][transport]["median_ms"] for run in runs["base"])
        h = statistics.median(run["round_trips"][size][transport]["median_ms"] for run in runs["head"])
        lines.append(f"| {int(size):,} | {transport} | {b:.1f} | {h:.1f} | {h / b:.2f} |")
lines += ["", f"Machine: {runs['head'][0]['machine']}"]
(out / "compare.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
EOF
