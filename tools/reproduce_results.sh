#!/usr/bin/env bash
# Regenerate what docs/RESULTS.md reports, stage by stage, with the commands of the repo's .venv:
#   bash tools/reproduce_results.sh data     # the four dataset splits (deterministic)
#   bash tools/reproduce_results.sh train    # the grasp networks and the segmenter, equal budgets
#   bash tools/reproduce_results.sh eval [anchors|gbs|segmenters|CONFIG ...]  # the reports -> reports/
#   bash tools/reproduce_results.sh tables   # the RESULTS.md tables from reports/
# Stages resume: datagen skips finished scenes, training resumes from runs/*/last.pt.
# A grasp config with no runs/NAME/NAME.pt is scored from its committed weights
# (models/checkpoints/NAME.pt, or models/checkpoints/ablations/NAME.pt).
set -euo pipefail
cd "$(dirname "$0")/.."
[[ -d .venv/bin ]] && PATH=$PWD/.venv/bin:$PATH

YCB=${YCB:-../shared/ycb}
WORKERS=${WORKERS:-2}
GRASP_CONFIGS=(erf-cpu gsnet-cpu erf-no-pa-cpu erf-no-mrcg-cpu)
SPLITS=(seen similar novel)
# One budget for every grasp network (paper ablations compare at equal training).
STEPS=480 BATCH=4 EPOCHS=13 SEED=0
SEG_STEPS=640

checkpoint() {  # the trained weights of config $1
  local path
  for path in "runs/$1/$1.pt" "models/checkpoints/$1.pt" "models/checkpoints/ablations/$1.pt"; do
    if [[ -f $path ]]; then echo "$path"; return; fi
  done
  echo "reproduce_results.sh: no weights for $1 (train it first)" >&2
  return 1
}

stage_data() {
  grasp-datagen --out data/train --split train --scenes 160 --views 8 --objects 40 --seed 0 --workers "$WORKERS"
  grasp-datagen --out data/seen --split seen --scenes 12 --views 4 --objects 40 --seed 0 --workers "$WORKERS"
  grasp-datagen --out data/similar --split similar --scenes 12 --views 4 --objects 20 --seed 0 --workers "$WORKERS"
  grasp-datagen --out data/novel --split novel --scenes 12 --views 4 --seed 0 --workers "$WORKERS" --ycb "$YCB"
}

stage_train() {  # one thread each, all at once: they share the machine alike
  local pids=() configs=("$@")
  [[ ${#configs[@]} -gt 0 ]] || configs=("${GRASP_CONFIGS[@]}")
  for config in "${configs[@]}"; do
    OMP_NUM_THREADS=1 grasp-train --data data/train --config "$config" --out "runs/$config" --epochs $EPOCHS \
      --batch-size $BATCH --seed $SEED --checkpoint-every 20 --max-steps $STEPS --resume \
      > "runs/$config.log" 2>&1 &
    pids+=($!)
  done
  for pid in "${pids[@]}"; do wait "$pid"; done
}

stage_train_segmenter() {
  OMP_NUM_THREADS=1 grasp-segtrain --data data/train --out runs/seg --epochs 10 --batch-size $BATCH \
    --checkpoint-every 25 --max-steps $SEG_STEPS --resume
}

stage_eval() {  # what to score: anchors, gbs, segmenters and/or grasp configs (default: all)
  local seg=${SEGMENTATION:-models/checkpoints/segmenter-cpu.pt}
  local what=("$@")
  [[ ${#what[@]} -gt 0 ]] || what=(anchors "${GRASP_CONFIGS[@]}" gbs segmenters)
  mkdir -p reports
  for split in "${SPLITS[@]}"; do
    local common=(--data "data/$split" --split "$split" --ycb "$YCB")
    for item in "${what[@]}"; do
      case $item in
        anchors)
          grasp-eval "${common[@]}" --oracle --out "reports/${split}_oracle.json"
          grasp-eval "${common[@]}" --random --out "reports/${split}_random.json" ;;
        gbs)
          grasp-eval "${common[@]}" --checkpoint "$(checkpoint erf-cpu)" --balanced --segmentation "$seg" \
            --out "reports/${split}_erf-cpu-gbs.json"
          grasp-eval "${common[@]}" --checkpoint "$(checkpoint erf-cpu)" --balanced --segmentation ground-truth \
            --out "reports/${split}_erf-cpu-gbs-gt.json" ;;
        segmenters)
          grasp-segeval --data "data/$split" --segmentation "$seg" --out "reports/segmenter_${split}.json"
          grasp-segeval --data "data/$split" --segmentation plane-dbscan --out "reports/plane-dbscan_${split}.json" ;;
        *)
          grasp-eval "${common[@]}" --checkpoint "$(checkpoint "$item")" --out "reports/${split}_${item}.json" ;;
      esac
    done
  done
}

stage_tables() {
  python tools/results_tables.py reports
}

stage=${1:?usage: reproduce_results.sh data|train|train-segmenter|eval|tables [CONFIG...]}
shift
case $stage in
  data) stage_data ;;
  train) mkdir -p runs && stage_train "$@" ;;
  train-segmenter) stage_train_segmenter ;;
  eval) stage_eval "$@" ;;
  tables) stage_tables ;;
  *) echo "reproduce_results.sh: unknown stage $stage" >&2; exit 2 ;;
esac
