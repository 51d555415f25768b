#!/usr/bin/env bash
# The pybullet clutter-removal benchmark of docs/RESULTS.md (the paper's Table VI analogue):
#   bash tools/reproduce_sim.sh run      # every planner on every scene kind -> reports/sim/PLANNER-SCENES/
#   bash tools/reproduce_sim.sh tables   # the RESULTS tables from those reports (AGAINST=DIR: paired
#                                        # with the reports of other weights, e.g. docs/results/sim/budget-B/)
# ROUNDS (default 20) scenes per kind, seeds SEED..SEED+ROUNDS-1 (default 0), the same for
# every planner; JOBS (default 2) runs at a time, each with its own grasp-server on one torch
# thread; FLAGS: grasp-sim flags for every run (e.g. FLAGS="--shadow-depth 0 --no-ranking",
# the hand before the shadow and the ranking); KINDS: the scene kinds (default all but
# household, which needs graspd[household], and large, which docs/RESULTS.md runs at
# FLAGS="--object-friction 0.5"). A run whose report exists is skipped, so the
# stage resumes. The oracle's object labels are cached in $GRASPD_ORACLE_LABELS.
set -euo pipefail
cd "$(dirname "$0")/.."
[[ -d .venv/bin ]] && PATH=$PWD/.venv/bin:$PATH

YCB=${YCB:-../shared/ycb}
ROUNDS=${ROUNDS:-20}
SEED=${SEED:-0}
JOBS=${JOBS:-2}
FLAGS=${FLAGS:-}
KINDS=${KINDS:-small mixed pile packed}
OUT=${OUT:-reports/sim}
CKPT=models/checkpoints
# planner name -> grasp-sim flags
SERVER="--server-flag=--torch-threads=1"
declare -A PLANNERS=(
  [erf-cpu]="--checkpoint $CKPT/erf-cpu.pt $SERVER"
  [gsnet-cpu]="--checkpoint $CKPT/gsnet-cpu.pt $SERVER"
  [erf-cpu+GBS]="--checkpoint $CKPT/erf-cpu.pt --balanced $SERVER"
  [oracle]="--planner oracle"
)
ALL_RUNS=(  # planner:scenes, in the order they run
  oracle:small oracle:mixed
  erf-cpu:small gsnet-cpu:small erf-cpu+GBS:small
  erf-cpu:mixed gsnet-cpu:mixed erf-cpu+GBS:mixed
  erf-cpu:pile gsnet-cpu:pile erf-cpu:packed gsnet-cpu:packed
  erf-cpu:household gsnet-cpu:household
  oracle:large erf-cpu:large
)
RUNS=()
for run in "${ALL_RUNS[@]}"; do [[ " $KINDS " == *" ${run#*:} "* ]] && RUNS+=("$run"); done

one_run() {  # $1 = planner:scenes
  local planner=${1%%:*} scenes=${1#*:} out
  out=$OUT/$planner-$scenes
  [[ -f $out/report.json ]] && return 0
  mkdir -p "$out"
  # shellcheck disable=SC2086 - the flags are words
  OMP_NUM_THREADS=1 grasp-sim --scenes "$scenes" --rounds "$ROUNDS" --seed "$SEED" --ycb "$YCB" \
    --label "$planner" ${PLANNERS[$planner]} $FLAGS --out "$out" > "$out/log.txt" 2>&1
}

case ${1:-} in
  run)
    for run in "${RUNS[@]}"; do
      while (( $(jobs -rp | wc -l) >= JOBS )); do wait -n || true; done
      { one_run "$run" || echo "failed: $run (see $OUT/${run%%:*}-${run#*:}/log.txt)" >&2; } &
    done
    wait ;;
  tables) python tools/sim_tables.py "$OUT" ${AGAINST:+--against "$AGAINST"} ;;
  *) echo "usage: bash tools/reproduce_sim.sh run|tables" >&2; exit 2 ;;
esac
