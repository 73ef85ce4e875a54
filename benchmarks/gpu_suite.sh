#!/usr/bin/env bash
# The GPU measurements and trainings, one suite per question; each fits one 10-minute command.
#
#   bash benchmarks/gpu_suite.sh world        # MJX gm physics and rendering at 131072 worlds
#   bash benchmarks/gpu_suite.sh generation   # a paper-size gm dataset, then 11,000 sequences, generated on the device
#   bash benchmarks/gpu_suite.sh decoder      # the decoder against its reference (one robot, batched), then
#                                             # one robot's prediction + decode end to end
#   bash benchmarks/gpu_suite.sh profile      # where the device time of the batched decoder and of one robot's
#                                             # step goes, per kernel (the optimized HLO goes to $OUT/hlo/)
#   bash benchmarks/gpu_suite.sh train        # the paper network on gm against the clock, its CAR and the HMM
#   bash benchmarks/gpu_suite.sh bundles      # the shipped 64x64 models (gm, wb, pb), trained at once
#   bash benchmarks/gpu_suite.sh scaling      # what bounds accuracy: one data_scaling.py condition (SCALING_CONDITION)
#   bash benchmarks/gpu_suite.sh unseen       # the 64x64 gm model of experiments/unseen.py (yaws 0, 10, 20)
#   bash benchmarks/gpu_suite.sh scalability  # 3-DoF against 4-DoF: the operator network at 64x64 on each, timed
#
# Every step writes its JSON where its script puts it (benchmarks/results/, experiments/results/)
# and has its own time limit, so one that hangs cannot eat the others' time; a failed step is
# reported and the suite goes on.  What the steps wrote, with their logs, is archived after each
# step into $OUT/results.tgz (default out/gpu_suite/), and each trained bundle into
# $OUT/bundle_<dataset>.tgz.  Where the tree has no .git, set SATS_GIT_COMMIT=<hash>
# (sats_jax.provenance).  Knobs: TRAIN_SECONDS (train, default 450), BUNDLE_SECONDS (bundles,
# default 330), BUNDLE_DATASETS (bundles, default "gm wb pb"; on one 80 GB H100, gm at 64x64 runs out of
# memory beside the other two: run BUNDLE_DATASETS="wb pb", then BUNDLE_DATASETS=gm), SCALABILITY_SECONDS
# (scalability, per world, default 180; at most 190 within one 10-minute command), SCALING_CONDITION (scaling:
# fixed, 1x, 5x, 25x, stream or stream_fg5; default stream), SCALING_SECONDS (scaling, default 450: with the
# held-out set's generation it fits one 10-minute command), QUICK=1 (train, bundles, unseen, scalability and
# scaling as --quick CPU smoke runs: how the suite is tested).
set -u
suite="${1:?usage: gpu_suite.sh world|generation|decoder|profile|train|bundles|unseen|scalability|scaling}"
OUT="${OUT:-out/gpu_suite}"
mkdir -p "$OUT"
export PYTHONPATH="${PYTHONPATH:-}:$PWD"
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # bundles runs three processes on one GPU
export PYTHONUNBUFFERED=1
quick="${QUICK:+--quick}"

WORK="$(mktemp -d)"
mkdir -p "$WORK/logs"
touch "$WORK/.start"

collect() {   # one archive of what this suite wrote so far, renamed whole (steps may run at once)
  { find benchmarks/results experiments/results -type f -newer "$WORK/.start" 2>/dev/null
    find "$WORK/logs" -type f; } > "$WORK/list.$BASHPID"
  tar -czf "$OUT/results.tgz.$BASHPID" -T "$WORK/list.$BASHPID" 2>/dev/null \
    && mv "$OUT/results.tgz.$BASHPID" "$OUT/results.tgz"
  return 0
}

step() {   # step SECONDS NAME COMMAND...
  local limit="$1" name="$2"; shift 2
  echo "=== $name (limit ${limit}s): $*"
  local t0=$SECONDS
  timeout "$limit" "$@" > >(tee "$WORK/logs/$name.log") 2>&1
  local rc=$?
  echo "=== $name: exit $rc after $((SECONDS - t0)) s"
  collect
  return "$rc"
}

slug() {   # the device as a file-name part
  python -c 'from sats_jax import provenance as p; print(p.device_slug())'
}

bundle() {   # bundle NAME DATASET [ARGS...]: generate its 64x64 dataset, train, export, archive the bundle
  local name="$1" d="$2" s="${BUNDLE_SECONDS:-330}"; shift 2
  step $((s + 200)) "bundle_$name" python experiments/train_bundled.py --dataset "$d" --time-limit "$s" \
    --out "out/gpu_suite_bundles/$name" "$@" $quick \
    && tar -czf "$OUT/bundle_$name.tgz.tmp" -C out/gpu_suite_bundles "$name" \
    && mv "$OUT/bundle_$name.tgz.tmp" "$OUT/bundle_$name.tgz"
}

case "$suite" in
  world)
    step 240 world_gm python benchmarks/world_throughput.py --parts physics,render --scenes gm \
      --batches 131072 --render-impl aos --repeats 3 --out "benchmarks/results/world_throughput_$(slug).json"
    ;;
  generation)
    step 200 dataset_generation python benchmarks/dataset_generation.py \
      --out "benchmarks/results/dataset_generation_$(slug).json"
    step 300 dataset_generation_11000 python benchmarks/dataset_generation.py --instances 500 --no-cli \
      --out "benchmarks/results/dataset_generation_11000_$(slug).json"
    ;;
  decoder)
    step 300 decoder_speed python benchmarks/decoder_speed.py --parts decoder \
      --out "benchmarks/results/decoder_speed_$(slug).json"
    step 240 decoder_e2e python benchmarks/decoder_speed.py --parts e2e --e2e-single-only \
      --out "benchmarks/results/decoder_e2e_$(slug).json"
    ;;
  profile)
    step 300 profile_kernels python benchmarks/profile_kernels.py --targets decoder,decoder_one,e2e_one_fast \
      --out "benchmarks/results/profile_kernels_$(slug).json"
    mkdir -p "$OUT/hlo" && mv benchmarks/results/profile_kernels_*.hlo.txt "$OUT/hlo/" 2>/dev/null
    ;;
  train)
    step 570 train_gm_paper python experiments/train_gm_paper.py --bf16 --batch-size 64 \
      --learning-rate 3e-4 --time-limit "${TRAIN_SECONDS:-450}" --eval-every 500 --car-episodes 40 $quick
    ;;
  unseen)    # the 64x64 gm model of experiments/unseen.py: filmed from the training yaws 0, 10 and 20 only;
             # then on the CPU: python experiments/unseen.py --checkpoint <bundle_gm_yaws.tgz unpacked> --yaws=-5:25
    bundle gm_yaws gm --yaws 0,10,20
    ;;
  scalability)   # paper-size data (100 instances a type, MJX) for each world, trained one after the other;
                 # the JSON is written at the end, so the limit is both trainings plus generation and timing
    s="${SCALABILITY_SECONDS:-180}"
    step $((2 * s + 220)) scalability python experiments/scalability.py --config operator --image-size 64 \
      --backend mjx --instances 100 --batch-size 64 --train-seconds "$s" --eval-every 500 \
      --threshold 0.75 --repeats 50 $quick
    ;;
  scaling)   # one condition of experiments/data_scaling.py, merged into data_scaling.json (+ its figure); runs from
             # separate machines: python experiments/data_scaling.py --merge <each results.tgz's data_scaling.json>
    step 590 "scaling_${SCALING_CONDITION:-stream}" python experiments/data_scaling.py \
      --condition "${SCALING_CONDITION:-stream}" --time-limit "${SCALING_SECONDS:-450}" $quick
    ;;
  bundles)   # one process per dataset on the one GPU (the operator network leaves it mostly idle)
    for d in ${BUNDLE_DATASETS:-gm wb pb}; do bundle "$d" "$d" & done
    wait
    ;;
  *)
    echo "unknown suite $suite" >&2; exit 2 ;;
esac
nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv > "$WORK/logs/nvidia_smi.txt" 2>&1
collect
tar -tzf "$OUT/results.tgz"
ls -l "$OUT"
