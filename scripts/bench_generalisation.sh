#!/usr/bin/env bash
# The simulated generalisation figures the README and the model cards cite: every planner on
# the same seeds, on the held-out object family (blob, which no model trained on) and on the
# built-in held-out list. About 2 hours on 2 cores when run two at a time (the default);
# RUNS=1 runs them one after the other. Writes bench-out/generalisation/<scene>-<objects>/.
# PLAN_OPTIONS (JSON) goes to every planner's requests, e.g. '{"decline": {"min_p_success": 0.7}}'
# to compare the scorers at one decline threshold (each has its own default otherwise).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-bench-out/generalisation}
PLANNERS=${PLANNERS:-success,analytic,random}
PLAN_OPTIONS=${PLAN_OPTIONS:-}
RUNS=${RUNS:-2}
export OMP_NUM_THREADS=1
mkdir -p "$OUT"
bench() {  # name, then graspd bench sim arguments
  local name=$1
  shift
  local options=()
  if [ -n "$PLAN_OPTIONS" ]; then
    options=(--plan-options "$PLAN_OPTIONS")
  fi
  nice .venv/bin/graspd bench sim --seed 2026 --out "$OUT/$name" ${options[@]+"${options[@]}"} "$@" > "$OUT/$name.log" 2>&1
  echo "$name: done ($OUT/$name/summary.md)"
}
stream_a() {
  bench single-blob --scene single --rounds 100 --family held_out --planners "$PLANNERS"
  bench packed-blob --scene packed --rounds 50 --family held_out --planners "$PLANNERS"
  bench single-builtin --scene single --rounds 100 --planners "$PLANNERS"
}
stream_b() {
  bench pile-blob --scene pile --rounds 50 --family held_out --planners "$PLANNERS"
  bench pile-builtin --scene pile --rounds 50 --planners "$PLANNERS"
}
if [ "$RUNS" -ge 2 ]; then
  stream_a &
  stream_b &
  wait
else
  stream_a
  stream_b
fi
