#!/usr/bin/env bash
# Regenerate what docs/RESULTS.md reports, stage by stage, with the commands of the repo's .venv:
#   bash tools/reproduce_results.sh data     # the dataset splits, train, test and val (deterministic)
#   bash tools/reproduce_results.sh data tests   # the test splits and val only
#   bash tools/reproduce_results.sh train    # the grasp networks at the study budget, and the segmenter
#   BUDGET=4160 bash tools/reproduce_results.sh train erf-cpu gsnet-cpu   # the paper's 13 epochs (train-240 continues them)
#   bash tools/reproduce_results.sh eval [anchors|gbs|segmenters|CONFIG ...]  # the reports -> reports/
#   BUDGET=4160 bash tools/reproduce_results.sh val   # inference settings (collision, seeds) on data/val
#   BUDGET=4160 bash tools/reproduce_results.sh fit   # erf-cpu, gsnet-cpu and the oracle on 48 training frames
#   bash tools/reproduce_results.sh tables   # the RESULTS.md tables from reports/
#   bash tools/reproduce_results.sh data-240       # data/train-240: 240 objects, 5000 frames
#   bash tools/reproduce_results.sh train-240      # the 4160-step pair continued on it (1750 steps), with snapshots
#   bash tools/reproduce_results.sh select-240     # each snapshot on data/val; the best -> selected/
#   BUDGET=t240 bash tools/reproduce_results.sh eval erf-cpu gsnet-cpu gbs   # its reports
#   bash tools/reproduce_results.sh balance-240    # from those: erf-cpu plain vs scale-balanced, gsnet-cpu balanced
#   bash tools/reproduce_results.sh longer-240     # the scale-balanced pair continued on 128 scenes
#   bash tools/reproduce_results.sh prior-256      # that pair continued on 256 scenes, class weights from the data
#   bash tools/reproduce_results.sh data-shaped    # data/train-shaped: train-240's objects plus 80 shaped ones
#   bash tools/reproduce_results.sh shaped-320     # prior-256's erf-cpu continued on it, against train-240 alone
#   bash tools/reproduce_results.sh anneal-320     # the shipped pair, 1500 steps more on 320 scenes, lr annealed to 0
#   bash tools/reproduce_results.sh anneal-625     # that pair, 3000 steps more on all 625 scenes, annealed again
#   bash tools/reproduce_results.sh grasps-per-seed [val|test]  # the shipped pair decoding 1-4 grasps a seed
#   bash tools/reproduce_results.sh seeds-1024 [val|test]  # seed counts on data/val; the test splits at 1024
#   bash tools/reproduce_results.sh data-480       # data/train-480: 479 objects, 160 scenes x 4 views
#   bash tools/reproduce_results.sh objects-480    # the shipped pair continued on it (1000 steps), with snapshots
#   bash tools/reproduce_results.sh data-household # data/train-household (household objects mixed in), data/similar-household
#   bash tools/reproduce_results.sh data-large     # data/train-large (generated large objects mixed in)
#   bash tools/reproduce_results.sh household [CONFIG:LOSS ...]  # the shipped pair continued on it (400 steps)
# BUDGET (steps, default 480: the four-network study) picks the runs and reports: 480 uses
# runs/CONFIG and reports/; another budget uses runs/CONFIG-BUDGET, which starts from the
# last.pt of the longest shorter run (runs/CONFIG-B, B < BUDGET, else the study's: a longer
# run continues a shorter one; with none, it starts afresh), and reports/budget-BUDGET/.
# Stages resume: datagen skips finished scenes, training resumes from last.pt.
# BUDGET=t240 names the pair continued on data/train-240 (the train-240 stage): runs/CONFIG-t240,
# reports in reports/train-240/; BUDGET=b240-LOSS, l240-LOSS and p256-LOSS the runs of
# balance-240, longer-240 and prior-256 (runs/CONFIG-b240-LOSS, ...). A run that snapshots is scored from the snapshot
# chosen on data/val (runs/.../selected/CONFIG.pt), another from its last weights.
# The study was scored with GSNet's collision threshold, 0.01; other budgets with the detector's
# default (0, chosen on data/val). COLLISION_THRESH=T overrides it, into $REPORTS/collision-T/;
# NUM_SEEDS=M scores with M seed points instead of the model's, into $REPORTS/seeds-M/.
# A grasp config without trained weights in runs/ is scored from its committed ones
# (models/checkpoints/budget-480/NAME.pt for the study; at the shipped budget, a625-prior,
# models/checkpoints/NAME.pt, else models/checkpoints/budget-BUDGET/NAME.pt).
set -euo pipefail
cd "$(dirname "$0")/.."
[[ -d .venv/bin ]] && PATH=$PWD/.venv/bin:$PATH

YCB=${YCB:-../shared/ycb}
WORKERS=${WORKERS:-2}
GRASP_CONFIGS=(erf-cpu gsnet-cpu erf-no-pa-cpu erf-no-mrcg-cpu)
SPLITS=(seen similar novel)
# One budget for every network of a comparison (paper ablations compare at equal training).
STUDY_STEPS=480 PAPER_STEPS=4160 BATCH=4 EPOCHS=13 SEED=0
SHIPPED=a625-prior  # the budget whose weights models/checkpoints/ holds (the server's); each other one's are in budget-B/
BUDGET=${BUDGET:-$STUDY_STEPS}
SEG_STEPS=640
# The 240-object continuation: 1.4 passes over data/train-240 (5000 frames) from the lr where
# the paper's 13-epoch schedule ends (0.001 x 0.95^12), for both networks alike.
T240_STEPS=${T240_STEPS:-1750} T240_LR=0.0005 T240_SNAPSHOT=250 T240_CONFIGS=(erf-cpu gsnet-cpu)
# Scale-balanced learning against plain, erf-cpu from its t240 weights on the first 64 scenes of
# data/train-240 (512 frames; T240_DATA_SCENES=64 makes only those in an empty data/train-240),
# and gsnet-cpu scale-balanced, at equal budget; the lr decays x 0.95 per 128-step epoch there.
B240_STEPS=${B240_STEPS:-1000} B240_SNAPSHOT=250 B240_SCENES=64 T240_DATA_SCENES=${T240_DATA_SCENES:-625}
# The scale-balanced pair continued from there, 2000 steps more on the first 128 scenes (1024
# frames; T240_DATA_SCENES=128 extends a 64-scene data/train-240), snapshots as before.
L240_STEPS=${L240_STEPS:-2000} L240_SCENES=128
# And from there 2000 steps more on the first 256 scenes (2048 frames; T240_DATA_SCENES=256),
# the width classes' weights counted once on the training data (grasp-train --scale-counts data).
P256_STEPS=${P256_STEPS:-2000} P256_SCENES=256
# prior-256's erf-cpu continued on data/train-shaped (the 240 objects and 80 shaped ones:
# bottles, cups, bowls, arcs, rings; new scenes, seed 2), and continued on train-240's 256
# scenes as the control, at equal budget (S320_DATA_SCENES are made, the first S320_SCENES used).
S320_STEPS=${S320_STEPS:-750} S320_SCENES=${S320_SCENES:-128}
S320_DATA_SCENES=${S320_DATA_SCENES:-128}
# prior-256's pair continued on the first 320 scenes of data/train-240 (2560 frames;
# T240_DATA_SCENES=320 or more), the lr annealed from T240_LR to 0 by a cosine over the run.
A320_STEPS=${A320_STEPS:-1500} A320_SCENES=320
# And from there a second annealed run, twice as long, on all 625 scenes (5000 frames: the
# data-240 stage must have made them all; `grasp-datagen check data/train-240` says).
A625_STEPS=${A625_STEPS:-3000} A625_SCENES=625
# Twice the objects: data/train-480 draws from a 479-object pool (train-240's 239 plus 160 more
# random_urdfs and 80 more primitives; seed 3, new scenes, 4 views a scene for more scenes a frame),
# and the shipped pair continues on it, the lr annealed to 0 again.
O480_DATA_SCENES=${O480_DATA_SCENES:-160} O480_STEPS=${O480_STEPS:-1000}
# Real household objects (graspd[household]): data/train-household draws from 72 objects, the
# 24 held-in household ones, 12 primitives and 36 random_urdfs (seed 4, 4 views a scene);
# data/similar-household is the 5 held-out household objects alone, in 12 test scenes.
# The shipped pair continues on it for as many passes as objects-480 made (1000 steps of batch 4
# over 640 frames: 6.25; here 400 over 256), snapshots every 200 steps.
H_DATA_SCENES=${H_DATA_SCENES:-64} H_STEPS=${H_STEPS:-400} H_SNAPSHOT=200
# data/train-large: the household stage's pool with 24 generated large objects (bottles, boxes,
# cans of 8-25 cm; grasp-datagen --large, none of grasp-sim's large scenes) in the household
# objects' place: 64 scenes x 4 views.
L_DATA_SCENES=${L_DATA_SCENES:-64}
TRAIN_DATA=data/train-240  # what continue_on_240 trains on; the shaped-320 stage switches it
LR_SCHEDULE=exponential  # continue_on_240's grasp-train --lr-schedule; the anneal-* stages switch it

committed_dir() {  # the folder of budget $1's committed weights
  if [[ $1 == "$SHIPPED" ]]; then echo models/checkpoints; else echo "models/checkpoints/budget-$1"; fi
}
COMMITTED=("$(committed_dir "$BUDGET")")  # folders of committed weights at this budget
if [[ $BUDGET == "$STUDY_STEPS" ]]; then
  RUN_SUFFIX="" REPORTS=reports
elif [[ $BUDGET == t240 ]]; then
  RUN_SUFFIX=-t240 REPORTS=reports/train-240
else
  RUN_SUFFIX=-$BUDGET REPORTS=reports/budget-$BUDGET
fi
VAL_REPORTS=$REPORTS/val  # before the suffixes below: the val stage names its settings itself
STUDY_COLLISION_THRESH=0.01
BUDGET_THRESH=""  # the detector's default
[[ $BUDGET != "$STUDY_STEPS" ]] || BUDGET_THRESH=$STUDY_COLLISION_THRESH
COLLISION_THRESH=${COLLISION_THRESH:-$BUDGET_THRESH}
[[ $COLLISION_THRESH == "$BUDGET_THRESH" ]] || REPORTS+=/collision-$COLLISION_THRESH
DETECTOR_FLAGS=(${COLLISION_THRESH:+--collision-thresh "$COLLISION_THRESH"})
NUM_SEEDS=${NUM_SEEDS:-}
if [[ -n $NUM_SEEDS ]]; then
  REPORTS+=/seeds-$NUM_SEEDS DETECTOR_FLAGS+=(--num-seeds "$NUM_SEEDS")
fi

# The stages before seeds-1024 scored the networks at 512 seeds, the detector's default until
# 2026-12-24 (1024 since): a run of a network without its own --num-seeds keeps 512 there;
# later stages set STAGE_SEEDS empty and score at the detector's default.
STAGE_SEEDS=512
grasp-eval() {
  local arg
  [[ -n $STAGE_SEEDS ]] || { command grasp-eval "$@"; return; }
  for arg; do
    [[ $arg != --num-seeds && $arg != --oracle && $arg != --random ]] || { command grasp-eval "$@"; return; }
  done
  command grasp-eval --num-seeds "$STAGE_SEEDS" "$@"
}

run_dir() {  # the training folder of config $1 at this budget
  echo "runs/$1$RUN_SUFFIX"
}

checkpoint() {  # the trained weights of config $1 at this budget: the snapshot chosen on data/val,
  local path run=$(run_dir "$1")  # else the run's last, else the committed ones
  for path in "$run/selected/$1.pt" "$run/$1.pt" ${COMMITTED[@]+"${COMMITTED[@]/%//$1.pt}"}; do
    if [[ -f $path ]]; then echo "$path"; return; fi
  done
  echo "reproduce_results.sh: no weights for $1 at $BUDGET steps (train it first)" >&2
  return 1
}

stage_data() {  # $1 = tests: the test splits and val, not data/train
  [[ ${1:-} == tests ]] ||
    grasp-datagen --out data/train --split train --scenes 160 --views 8 --objects 40 --seed 0 --workers "$WORKERS"
  reuse_object_labels data/seen data/train data/train-household  # the same seen objects' labels
  grasp-datagen --out data/seen --split seen --scenes 12 --views 4 --objects 40 --seed 0 --workers "$WORKERS"
  grasp-datagen --out data/similar --split similar --scenes 12 --views 4 --objects 20 --seed 0 --workers "$WORKERS"
  grasp-datagen --out data/novel --split novel --scenes 12 --views 4 --seed 0 --workers "$WORKERS" --ycb "$YCB"
  # Validation: the seen objects in other scenes (seed 1), for inference settings only.
  reuse_object_labels data/val data/seen
  grasp-datagen --out data/val --split seen --scenes 12 --views 4 --objects 40 --seed 1 --workers "$WORKERS"
}

shorter_run() {  # the run of config $1 a longer budget continues: runs/CONFIG-B, largest B < BUDGET
  local run best=runs/$1 steps best_steps=$STUDY_STEPS
  for run in runs/"$1"-*; do
    steps=${run##*-}
    if [[ $steps =~ ^[0-9]+$ && -f $run/last.pt ]] && ((steps < BUDGET && steps > best_steps)); then
      best=$run best_steps=$steps
    fi
  done
  echo "$best"
}

one_thread_in_background() {  # $1 = log, then a command: started on one torch thread; its pid
  local log=$1  # joins the caller's pids array (bash's dynamic scope), for wait_for_pids
  shift
  OMP_NUM_THREADS=1 "$@" > "$log" 2>&1 &
  pids+=($!)
}

wait_for_pids() {
  local pid
  for pid in "${pids[@]}"; do wait "$pid"; done
}

stage_train() {  # one thread each, all at once: they share the machine alike
  local pids=() configs=("$@") out from
  [[ ${#configs[@]} -gt 0 ]] || configs=("${GRASP_CONFIGS[@]}")
  for config in "${configs[@]}"; do
    out=$(run_dir "$config")
    if [[ -n $RUN_SUFFIX && ! -f $out/last.pt ]]; then  # continue a shorter run
      from=$(shorter_run "$config")
      if [[ -f $from/last.pt ]]; then
        mkdir -p "$out" && cp "$from/last.pt" "$from/curves.csv" "$out/"
      else
        echo "reproduce_results.sh: no shorter run of $config in runs/: $out starts from step 0" \
          "(the committed weights continued the shorter runs)" >&2
      fi
    fi
    one_thread_in_background "$out.log" grasp-train --data data/train --config "$config" --out "$out" \
      --epochs $EPOCHS --batch-size $BATCH --seed $SEED --checkpoint-every 20 --max-steps "$BUDGET" --resume
  done
  wait_for_pids
}

paper_schedule_weights() {  # config $1 after the paper's 13 epochs (4160 steps): the start of train-240
  local path=runs/$1-$PAPER_STEPS/$1.pt
  [[ -f $path ]] || path=models/checkpoints/budget-$PAPER_STEPS/$1.pt
  echo "$path"
}

continue_on_240() {  # config $1 into run $2 from weights $3: $4 steps, snapshots every $5, extra flags; in the background
  local config=$1 out=$2 init=$3 steps=$4 snapshot_every=$5
  shift 5
  mkdir -p "$out"
  one_thread_in_background "$out.log" grasp-train --data "$TRAIN_DATA" --config "$config" --out "$out" \
    --init "$init" --lr $T240_LR --max-steps "$steps" --batch-size $BATCH --seed $SEED --checkpoint-every 50 \
    --snapshot-every "$snapshot_every" --lr-schedule "$LR_SCHEDULE" --resume "$@"
}

step0_report() {  # weights $1 on data/val into $3: a copy of a report in $2 on the same bytes, else scored
  local version same
  version=$(python -c 'import sys; from graspd.models.checkpoint_io import file_version as v; print(v(sys.argv[1]))' "$1")
  same=$(grep -lF "\"checkpoint_version\": \"$version\"" "$2"/seen_*-step000000.json 2>/dev/null | head -n 1) || true
  if [[ -n $same ]]; then
    cp "$same" "$3"
  else
    grasp-eval --data data/val --split seen --checkpoint "$1" --out "$3"
  fi
}

select_snapshot() {  # config $1's run $2 (from weights $3): each snapshot on data/val as $4/seen_$5-stepN.json;
  local config=$1 run=$2 init=$3 out=$4 name=$5 snapshot step best  # the best AP -> $2/selected/
  mkdir -p "$out" "$run/selected"
  [[ -f $out/seen_$name-step000000.json ]] || step0_report "$init" "$out" "$out/seen_$name-step000000.json"
  for snapshot in "$run/snapshots/$config"-step*.pt; do
    [[ -f $snapshot ]] || continue  # none yet: the glob stays unexpanded
    step=${snapshot##*-step} && step=${step%.pt}
    [[ -f $out/seen_$name-step$step.json ]] || grasp-eval --data data/val --split seen \
      --checkpoint "$snapshot" --out "$out/seen_$name-step$step.json"
  done
  best=$(python tools/results_tables.py "$out" --best "$name")
  echo "$name: the best AP on data/val is at step $best of the continuation"
  if ((best == 0)); then
    cp "$init" "$run/selected/$config.pt"
  else
    cp "$run/snapshots/$config-step$(printf %06d "$best").pt" "$run/selected/$config.pt"
  fi
}

stage_train_240() {  # like stage_train: one thread each, at once; resumes
  local pids=() config
  for config in "${T240_CONFIGS[@]}"; do
    continue_on_240 "$config" "runs/$config-t240" "$(paper_schedule_weights "$config")" "$T240_STEPS" $T240_SNAPSHOT
  done
  wait_for_pids
}

stage_select_240() {  # the starting weights and every snapshot on data/val; the best AP -> selected/
  local config
  for config in "${T240_CONFIGS[@]}"; do
    select_snapshot "$config" "runs/$config-t240" "$(paper_schedule_weights "$config")" reports/train-240/val \
      "$config"
  done
}

chosen_weights() {  # config $1 of budget $2: its run's snapshot chosen on data/val, else the committed one
  local path=runs/$1-$2/selected/$1.pt
  [[ -f $path ]] || path=$(committed_dir "$2")/$1.pt
  echo "$path"
}

t240_weights() {  # config $1 as the train-240 stage left it
  chosen_weights "$1" t240
}

B240_RUNS=(erf-cpu:plain erf-cpu:balanced gsnet-cpu:balanced)  # config:loss, all at equal budget
L240_RUNS=(erf-cpu:balanced gsnet-cpu:balanced)
P256_RUNS=(erf-cpu:prior gsnet-cpu:prior)

b240_weights() {  # config $1 with loss $2 as the balance-240 stage left it
  chosen_weights "$1" "b240-$2"
}

l240_weights() {  # config $1 as shipped by the longer-240 stage (its scale-balanced runs; whatever loss $2
  echo "$(committed_dir l240-balanced)/$1.pt"  # follows): the committed file, the same on every machine
}

continuation_study() {  # $1 tag, $2 start-weights function (config, loss), $3 steps, $4 scenes, $5 reports,
  local tag=$1 start=$2 steps=$3 scenes=$4 out=$5 pids=() entry config variant flags gbs=""  # then config:loss
  shift 5  # runs: trained side by side into runs/CONFIG-TAG-LOSS, chosen on data/val, scored on the test
  for entry in "$@"; do  # splits; GBS on the first erf-cpu run that is not plain
    config=${entry%:*} variant=${entry#*:} flags=(--scenes "$scenes")
    case $variant in  # plain; balanced: class counts per batch; prior: counted on the data
      balanced) flags+=(--scale-balance) ;;
      prior) flags+=(--scale-balance --scale-counts data) ;;
      plain) ;;
      *) echo "reproduce_results.sh: unknown loss $variant in $entry" >&2; return 2 ;;
    esac
    [[ -n $gbs || $config != erf-cpu || $variant == plain ]] || gbs=$variant
    continue_on_240 "$config" "runs/$config-$tag-$variant" "$($start "$config" "$variant")" "$steps" \
      "${SNAPSHOT_EVERY:-$B240_SNAPSHOT}" "${flags[@]}"
  done
  wait_for_pids
  for entry in "$@"; do
    config=${entry%:*} variant=${entry#*:}
    select_snapshot "$config" "runs/$config-$tag-$variant" "$($start "$config" "$variant")" "$out/val" \
      "$config-$variant"
  done
  for split in "${SPLITS[@]}"; do
    [[ -f $out/${split}_oracle.json ]] || grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" \
      --oracle --out "$out/${split}_oracle.json"
    for entry in "$@"; do
      config=${entry%:*} variant=${entry#*:}
      grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" --checkpoint \
        "runs/$config-$tag-$variant/selected/$config.pt" --out "$out/${split}_$config-$variant.json"
    done
    [[ -z $gbs ]] || grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" --checkpoint \
      "runs/erf-cpu-$tag-$gbs/selected/erf-cpu.pt" --balanced --segmentation models/checkpoints/segmenter-cpu.pt \
      --out "$out/${split}_erf-cpu-$gbs-gbs.json"
  done
}

stage_balance_240() {  # erf-cpu (plain, scale-balanced) and gsnet-cpu (scale-balanced) from their t240 weights
  local split config out=reports/balance-240
  continuation_study b240 t240_weights "$B240_STEPS" "$B240_SCENES" "$out" "${B240_RUNS[@]}"
  for split in "${SPLITS[@]}"; do  # the starting weights, for the paired differences
    for config in erf-cpu gsnet-cpu; do
      [[ -f $out/${split}_$config.json ]] || grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" \
        --checkpoint "$(t240_weights "$config")" --out "$out/${split}_$config.json"
    done
  done
}

stage_longer_240() {  # the scale-balanced pair of balance-240 continued on twice its scenes; compared
  continuation_study l240 b240_weights "$L240_STEPS" "$L240_SCENES" reports/longer-240 "${L240_RUNS[@]}"
  python tools/results_tables.py reports/longer-240 --against docs/results/balance-240  # the same names there
}

stage_prior_256() {  # the pair of longer-240 continued on twice its scenes, class weights from the data
  local split config out=reports/prior-256
  continuation_study p256 l240_weights "$P256_STEPS" "$P256_SCENES" "$out" "${P256_RUNS[@]}"
  for split in "${SPLITS[@]}"; do  # the starting weights' reports (longer-240's), for the paired differences
    for config in erf-cpu gsnet-cpu; do
      cp "docs/results/longer-240/${split}_$config-balanced.json" "$out/"
    done
  done
  python tools/results_tables.py "$out"
}

p256_weights() {  # config $1 as prior-256 shipped it: the committed file
  echo "$(committed_dir p256-prior)/$1.pt"
}

last_snapshot_on_tests() {  # run $1 of config $2: its step-$3 snapshot on the test splits into $4 (a
  local split  # diagnostic, never a selection: the test splits choose nothing)
  mkdir -p "$4"
  for split in "${SPLITS[@]}"; do
    grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" --checkpoint \
      "runs/$1/snapshots/$2-step$(printf %06d "$3").pt" --out "$4/${split}_$2-prior.json"
  done
}

stage_shaped_320() {  # the shaped objects' run (s320) and its control on train-240 (c256), then their tables
  local out=reports/shaped-320 run
  TRAIN_DATA=data/train-shaped
  continuation_study s320 p256_weights "$S320_STEPS" "$S320_SCENES" "$out" erf-cpu:prior
  TRAIN_DATA=data/train-240
  continuation_study c256 p256_weights "$S320_STEPS" "$P256_SCENES" "$out/control" erf-cpu:prior
  python tools/results_tables.py "$out" --against "$out/control"
  for run in s320 c256; do  # a diagnostic, not a selection: both runs' last snapshots on the test splits
    last_snapshot_on_tests "erf-cpu-$run-prior" erf-cpu "$S320_STEPS" "$out/last-$run"
  done
  python tools/results_tables.py "$out/last-s320" --against "$out/last-c256"
  python tools/plot_curves.py runs/erf-cpu-s320-prior runs/erf-cpu-c256-prior --out "$out/loss_curves_s320.svg"
}

stage_anneal_320() {  # prior-256's pair, 1500 steps more on 320 scenes, the lr annealed to 0; compared
  local out=reports/anneal-320 LR_SCHEDULE=cosine  # continue_on_240 sees it (dynamic scope)
  continuation_study a320 p256_weights "$A320_STEPS" "$A320_SCENES" "$out" erf-cpu:prior gsnet-cpu:prior
  python tools/results_tables.py "$out" --against docs/results/prior-256  # the starting weights, same names
  python tools/plot_curves.py runs/erf-cpu-a320-prior runs/gsnet-cpu-a320-prior --val "$out/val" \
    --out "$out/loss_curves_a320.svg"
}

a320_weights() {  # config $1 as anneal-320 shipped it: the committed file
  echo "$(committed_dir a320-prior)/$1.pt"
}

stage_anneal_625() {  # anneal-320's pair, 3000 steps more on all 625 scenes, the lr annealed to 0 again
  local out=reports/anneal-625 LR_SCHEDULE=cosine
  continuation_study a625 a320_weights "$A625_STEPS" "$A625_SCENES" "$out" erf-cpu:prior gsnet-cpu:prior
  python tools/results_tables.py "$out" --against docs/results/anneal-320  # the starting weights, same names
  python tools/plot_curves.py runs/erf-cpu-a625-prior runs/gsnet-cpu-a625-prior --val "$out/val" \
    --out "$out/loss_curves_a625.svg"
}

a625_weights() {  # config $1 as anneal-625 shipped it: the committed file
  echo "$(committed_dir a625-prior)/$1.pt"
}

stage_objects_480() {  # the shipped pair, O480_STEPS more on data/train-480; paired with the shipped at 1024 seeds
  # continue_on_240 and grasp-eval see these (dynamic scope); scored at the detector's default
  local out=reports/objects-480 LR_SCHEDULE=cosine TRAIN_DATA=data/train-480 STAGE_SEEDS=
  continuation_study o480 a625_weights "$O480_STEPS" "$O480_DATA_SCENES" "$out" erf-cpu:prior gsnet-cpu:prior
  python tools/results_tables.py "$out" --against docs/results/seeds-1024  # the same weights' reports, same names
  python tools/plot_curves.py runs/erf-cpu-o480-prior runs/gsnet-cpu-o480-prior --val "$out/val" \
    --out "$out/loss_curves_o480.svg"
  last_snapshot_on_tests erf-cpu-o480-prior erf-cpu "$O480_STEPS" "$out/last"
  python tools/results_tables.py "$out/last" --against docs/results/seeds-1024
}

stage_household() {  # the shipped pair (or the CONFIG:LOSS runs named), H_STEPS more on data/train-household,
  local out=reports/household LR_SCHEDULE=cosine TRAIN_DATA=data/train-household STAGE_SEEDS= entry config
  local SNAPSHOT_EVERY=$H_SNAPSHOT hh=similar-household runs=("$@")  # as objects-480; each paired with the
  [[ ${#runs[@]} -gt 0 ]] || runs=(erf-cpu:prior gsnet-cpu:prior)  # shipped weights on every split
  continuation_study h256 a625_weights "$H_STEPS" "$H_DATA_SCENES" "$out" "${runs[@]}"
  for entry in "${runs[@]}"; do  # hh: the 5 held-out household objects alone, a similar split of their own
    config=${entry%:*} name=${entry%:*}-${entry#*:}
    for split in "${SPLITS[@]}"; do
      [[ -f $out/before/${split}_$name.json ]] || grasp-eval --data "data/$split" --split "$split" \
        --ycb "$YCB" --checkpoint "models/checkpoints/$config.pt" --out "$out/before/${split}_$name.json"
    done
    [[ -f $out/before/$hh/similar_$name.json ]] || grasp-eval --data data/$hh --split similar \
      --checkpoint "models/checkpoints/$config.pt" --out "$out/before/$hh/similar_$name.json"
    grasp-eval --data data/$hh --split similar --checkpoint "runs/$config-h256-${entry#*:}/selected/$config.pt" \
      --out "$out/$hh/similar_$name.json"
  done
  [[ -f $out/$hh/similar_oracle.json ]] || grasp-eval --data data/$hh --split similar --oracle \
    --out "$out/$hh/similar_oracle.json"
  household_tables "$out" "$out" "$hh"
  for entry in "${runs[@]}"; do  # as objects-480: the last snapshot on the test splits, a diagnostic
    config=${entry%:*}
    last_snapshot_on_tests "$config-h256-${entry#*:}" "$config" "$H_STEPS" "$out/last"
    grasp-eval --data data/$hh --split similar --checkpoint \
      "runs/$config-h256-${entry#*:}/snapshots/$config-step$(printf %06d "$H_STEPS").pt" \
      --out "$out/last/$hh/similar_$config-${entry#*:}.json"
  done
  household_tables "$out" "$out/last" "$hh"
}

household_tables() {  # OUT DIR HH: DIR's reports (and DIR/HH's) against OUT/before, the stage's oracle
  local out=$1 dir=$2 hh=$3 split target  # reports copied beside both, so that each table has its row
  for target in "$out/before" "$dir"; do
    [[ $target == "$out" ]] && continue  # where they were made
    cp "$out/$hh/similar_oracle.json" "$target/$hh/"
    for split in "${SPLITS[@]}"; do cp "$out/${split}_oracle.json" "$target/"; done
  done
  python tools/results_tables.py "$dir" --against "$out/before"
  python tools/results_tables.py "$dir/$hh" --against "$out/before/$hh"
}

stage_grasps_per_seed() {  # the shipped pair decoding 1-4 grasps a seed (grasp-eval --grasps-per-seed,
  local out=reports/grasps-per-seed setting base seeds g d flags split what=${1:-all}  # --rank-discount): swept
  local shipped=(erf-cpu-prior:erf-cpu gsnet-cpu-prior:gsnet-cpu) entry  # on data/val, then the test splits
  if [[ $what != test ]]; then  # at the default; reports named as anneal-625's, the same weights
    for setting in g1 g2-d1 g2-d0.5 g3-d1 g3-d0.5 g3-d0.01 g4-d1 g4-d0.5 seeds-1024/g1 seeds-1024/g3-d1 \
        seeds-1024/g3-d0.5; do
      base=${setting##*/} d=1 flags=()
      g=${base#g} g=${g%%-*}
      [[ $base != *-d* ]] || d=${base#*-d}
      seeds=${setting%%/*}
      [[ $setting != seeds-* ]] || flags=(--num-seeds "${seeds#seeds-}")
      for entry in "${shipped[@]}"; do  # gsnet-cpu at G=1 and the default only
        [[ ${entry%%:*} == erf-cpu-prior || $setting == g1 || $setting == g3-d0.5 ]] || continue
        grasp-eval --data data/val --split seen --checkpoint "models/checkpoints/${entry#*:}.pt" \
          --grasps-per-seed "$g" --rank-discount "$d" ${flags[@]+"${flags[@]}"} \
          --out "$out/val/$setting/seen_${entry%%:*}.json"
      done
    done
    for setting in g2-d1 g2-d0.5 g3-d1 g3-d0.5 g3-d0.01 g4-d1 g4-d0.5; do
      python tools/results_tables.py "$out/val/$setting" --against "$out/val/g1"
    done
    python tools/results_tables.py "$out/val/seeds-1024/g3-d0.5" --against "$out/val/g1"
  fi
  [[ $what == val ]] && return
  for split in "${SPLITS[@]}"; do
    [[ -f $out/${split}_oracle.json ]] || grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" \
      --oracle --out "$out/${split}_oracle.json"
    for entry in "${shipped[@]}"; do
      grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" \
        --checkpoint "models/checkpoints/${entry#*:}.pt" --out "$out/${split}_${entry%%:*}.json"
    done
    grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" --checkpoint models/checkpoints/erf-cpu.pt \
      --balanced --segmentation models/checkpoints/segmenter-cpu.pt --out "$out/${split}_erf-cpu-prior-gbs.json"
  done
  python tools/results_tables.py "$out" --against docs/results/anneal-625  # one grasp a seed there
}

stage_seeds_1024() {  # the shipped pair at 512-2048 seeds on data/val (erf-cpu), then the
  local out=reports/seeds-1024 m split entry what=${1:-all}  # test splits at the default, 1024
  local shipped=(erf-cpu-prior:erf-cpu gsnet-cpu-prior:gsnet-cpu)
  if [[ $what != test ]]; then
    for m in 512 768 1024 1536 2048; do
      grasp-eval --data data/val --split seen --checkpoint models/checkpoints/erf-cpu.pt --num-seeds "$m" \
        --out "$out/val/seeds-$m/seen_erf-cpu-prior.json"
    done
    for m in 512 1024; do
      grasp-eval --data data/val --split seen --checkpoint models/checkpoints/gsnet-cpu.pt --num-seeds "$m" \
        --out "$out/val/seeds-$m/seen_gsnet-cpu-prior.json"
    done
    for m in 768 1024 1536 2048; do
      python tools/results_tables.py "$out/val/seeds-$m" --against "$out/val/seeds-512"
    done
  fi
  [[ $what == val ]] && return
  for split in "${SPLITS[@]}"; do
    [[ -f $out/${split}_oracle.json ]] || grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" \
      --oracle --out "$out/${split}_oracle.json"
    for entry in "${shipped[@]}"; do
      grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" --num-seeds 1024 \
        --checkpoint "models/checkpoints/${entry#*:}.pt" --out "$out/${split}_${entry%%:*}.json"
    done
    grasp-eval --data "data/$split" --split "$split" --ycb "$YCB" --num-seeds 1024 \
      --checkpoint models/checkpoints/erf-cpu.pt --balanced --segmentation models/checkpoints/segmenter-cpu.pt \
      --out "$out/${split}_erf-cpu-prior-gbs.json"
  done
  python tools/results_tables.py "$out" --against docs/results/grasps-per-seed  # 512 seeds there
}

stage_train_segmenter() {
  OMP_NUM_THREADS=1 grasp-segtrain --data data/train --out runs/seg --epochs 10 --batch-size $BATCH \
    --checkpoint-every 25 --max-steps $SEG_STEPS --resume
}

stage_eval() {  # what to score: anchors, gbs, segmenters and/or grasp configs (default: all)
  local seg=${SEGMENTATION:-models/checkpoints/segmenter-cpu.pt}
  local what=("$@")
  [[ ${#what[@]} -gt 0 ]] || what=(anchors "${GRASP_CONFIGS[@]}" gbs segmenters)
  mkdir -p "$REPORTS"
  for split in "${SPLITS[@]}"; do
    local common=(--data "data/$split" --split "$split" --ycb "$YCB")
    local detector=("${common[@]}" ${DETECTOR_FLAGS[@]+"${DETECTOR_FLAGS[@]}"})  # the --checkpoint runs
    for item in "${what[@]}"; do
      case $item in
        anchors)
          grasp-eval "${common[@]}" --oracle --out "$REPORTS/${split}_oracle.json"
          grasp-eval "${common[@]}" --random --out "$REPORTS/${split}_random.json" ;;
        gbs)
          grasp-eval "${detector[@]}" --checkpoint "$(checkpoint erf-cpu)" --balanced --segmentation "$seg" \
            --out "$REPORTS/${split}_erf-cpu-gbs.json"
          grasp-eval "${detector[@]}" --checkpoint "$(checkpoint erf-cpu)" --balanced --segmentation ground-truth \
            --out "$REPORTS/${split}_erf-cpu-gbs-gt.json" ;;
        segmenters)
          grasp-segeval --data "data/$split" --segmentation "$seg" --out "$REPORTS/segmenter_${split}.json"
          grasp-segeval --data "data/$split" --segmentation plane-dbscan --out "$REPORTS/plane-dbscan_${split}.json" ;;
        *)
          grasp-eval "${detector[@]}" --checkpoint "$(checkpoint "$item")" --out "$REPORTS/${split}_${item}.json" ;;
      esac
    done
  done
}

stage_val() {  # erf-cpu on data/val: GSNet's collision threshold, the default, more seeds; the oracle
  local setting flags=()
  grasp-eval --data data/val --split seen --oracle --out "$VAL_REPORTS/seen_oracle.json"
  for setting in collision-$STUDY_COLLISION_THRESH default seeds-768 seeds-1024 seeds-2048; do
    case $setting in
      collision-*) flags=(--collision-thresh "${setting#collision-}") ;;
      seeds-*) flags=(--num-seeds "${setting#seeds-}") ;;
      default) flags=() ;;
    esac
    grasp-eval --data data/val --split seen --checkpoint "$(checkpoint erf-cpu)" ${flags[@]+"${flags[@]}"} \
      --out "$VAL_REPORTS/${flags:+$setting/}seen_erf-cpu.json"
  done
}

stage_fit() {  # how well the networks fit their training frames: the first 48 (6 scenes), like a test split
  local config fit=$REPORTS/train48 common=(--data data/train --split train --max-frames 48)
  grasp-eval "${common[@]}" --oracle --out "$fit/train_oracle.json"
  for config in erf-cpu gsnet-cpu; do
    grasp-eval "${common[@]}" ${DETECTOR_FLAGS[@]+"${DETECTOR_FLAGS[@]}"} --checkpoint "$(checkpoint "$config")" \
      --out "$fit/train_$config.json"
  done
}

reuse_object_labels() {  # data set $1 starts with the object labels of data sets $2...: a label is
  local dest=$1/objects from  # reused when its mesh's hash and settings match, so these are skipped
  shift
  mkdir -p "$dest"
  for from; do  # (newer coreutils make cp -n exit 1 when it skips a file: the files it skips are kept)
    [[ ! -d $from/objects ]] || cp -aln "$from/objects/." "$dest/" || true
  done
}

stage_tables() {
  python tools/results_tables.py "$REPORTS"
}

stage=${1:?usage: reproduce_results.sh data|data-240|train|train-240|select-240|balance-240|longer-240|prior-256|data-shaped|shaped-320|anneal-320|anneal-625|data-480|objects-480|data-household|household|data-large|grasps-per-seed|seeds-1024|train-segmenter|eval|val|fit|tables [CONFIG...]}
shift
case $stage in
  data) stage_data "$@" ;;
  data-240) grasp-datagen --out data/train-240 --split train --scenes "$T240_DATA_SCENES" --views 8 --objects 240 \
    --primitives 80 --seed 0 --workers "$WORKERS" ;;
  train-240) mkdir -p runs && stage_train_240 ;;
  select-240) stage_select_240 ;;
  balance-240) mkdir -p runs && stage_balance_240 ;;
  longer-240) mkdir -p runs && stage_longer_240 ;;
  prior-256) mkdir -p runs && stage_prior_256 ;;
  data-shaped) reuse_object_labels data/train-shaped data/train-240
    grasp-datagen --out data/train-shaped --split train --scenes "$S320_DATA_SCENES" --views 8 \
      --objects 320 --primitives 80 --shaped 80 --seed 2 --workers "$WORKERS" ;;
  shaped-320) mkdir -p runs && stage_shaped_320 ;;
  data-480) reuse_object_labels data/train-480 data/train-240 data/seen data/val
    grasp-datagen --out data/train-480 --split train --scenes "$O480_DATA_SCENES" --views 4 --objects 480 \
      --primitives 160 --seed 3 --workers "$WORKERS" ;;
  objects-480) mkdir -p runs && stage_objects_480 ;;
  household) mkdir -p runs && stage_household "$@" ;;
  data-large) reuse_object_labels data/train-large data/train-household data/train-480 data/train-240 data/seen \
      data/val
    grasp-datagen --out data/train-large --split train --scenes "$L_DATA_SCENES" --views 4 --objects 72 \
      --primitives 12 --large 24 --seed 5 --workers "$WORKERS" ;;
  data-household) reuse_object_labels data/train-household data/train-480 data/train-240 data/seen data/val
    grasp-datagen --out data/train-household --split train --scenes "$H_DATA_SCENES" --views 4 --objects 72 \
      --primitives 12 --household 24 --seed 4 --workers "$WORKERS"
    grasp-datagen --out data/similar-household --split similar --scenes 12 --views 4 --objects 5 \
      --household 5 --seed 0 --workers "$WORKERS" ;;
  anneal-320) mkdir -p runs && stage_anneal_320 ;;
  anneal-625) mkdir -p runs && stage_anneal_625 ;;
  grasps-per-seed) stage_grasps_per_seed "$@" ;;
  seeds-1024) stage_seeds_1024 "$@" ;;
  train) mkdir -p runs && stage_train "$@" ;;
  train-segmenter) stage_train_segmenter ;;
  eval) stage_eval "$@" ;;
  val) stage_val ;;
  fit) stage_fit ;;
  tables) stage_tables ;;
  *) echo "reproduce_results.sh: unknown stage $stage" >&2; exit 2 ;;
esac
