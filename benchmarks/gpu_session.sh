#!/usr/bin/env bash
# The GPU runs of one session, in parts that each fit the device tool's 10-minute command.
#
#   bash benchmarks/gpu_session.sh bench        # decoder speed, dataset generation, gm physics/render
#   bash benchmarks/gpu_session.sh bench_min    # the same without end-to-end, one batch size (short lease)
#   bash benchmarks/gpu_session.sh generation   # dataset generation (+ a compile probe), decoder, gm physics/render
#   bash benchmarks/gpu_session.sh latency      # one robot end to end: unroll variants, breakdown, command buffers
#   bash benchmarks/gpu_session.sh confirm      # one short lease: dataset, gm physics at 131072, decoder, e2e (64 robots)
#   bash benchmarks/gpu_session.sh recheck      # confirm without the physics step
#   bash benchmarks/gpu_session.sh solvers      # gm physics under other solver settings; kernel profiles
#   bash benchmarks/gpu_session.sh decoder2     # #5 after the reduction/gather rewrite: decoder, e2e, kernel profiles
#   bash benchmarks/gpu_session.sh stream       # 4/4 vs 2/2 at 65536 worlds, one robot's step now and at PREV_TREE's
#                                               # commit side by side, #5's kernel profiles
#   (session 9's e2e3 and decoder3 became e2e4 and decoder4: the same steps, outputs checked across flags)
#   bash benchmarks/gpu_session.sh e2e4         # one robot's step: E2E_VARIANTS now, PREV_TREE's (PREV_VARIANTS), then
#                                               # FLAG_VARIANTS under each of FLAG_SETS, outputs checked against the default's
#   bash benchmarks/gpu_session.sh decoder4     # decoder_speed's decoder part, then the kernel profiles (PROFILE_TARGETS,
#                                               # PROFILE_OUT)
#   bash benchmarks/gpu_session.sh train        # paper network on gm against the clock, CAR + HMM; then bundles
#   bash benchmarks/gpu_session.sh bundles      # the gm, wb and pb models to ship (sats_jax/assets/*_small)
#   bash benchmarks/gpu_session.sh throughput   # builder-scene physics; train step throughput (both configs, fp32/bf16)
#
# Every part writes its JSON where the scripts put it (benchmarks/results/, experiments/results/)
# and copies it to $OUT (the device tool brings $OUT back).  Each step has its own timeout so
# one that hangs cannot eat the others' time; a failed step is reported and the part goes on.
# On the device machine there is no .git: pass SATS_GIT_COMMIT=<hash> (sats_jax.provenance).
set -u
part="${1:?usage: gpu_session.sh bench|bench_min|generation|latency|confirm|recheck|decoder2|stream|e2e4|decoder4|pallas5|pallas5_lean|pallas5_min|solvers|train|bundles|throughput}"
OUT="${OUT:-out/gpu_session}"
mkdir -p "$OUT"
export PYTHONPATH="${PYTHONPATH:-}:$PWD"
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # several processes in a row; peak memory is reported per run

step() {   # step SECONDS NAME COMMAND...
  local limit="$1" name="$2"; shift 2
  echo "=== $name (limit ${limit}s): $*"
  local t0=$SECONDS
  timeout "$limit" "$@" > >(tee "$WORK/logs/$name.log") 2>&1
  local rc=$?
  echo "=== $name: exit $rc after $((SECONDS - t0)) s"
  collect
}

# The device tool brings back only a few files from $OUT: everything goes into one archive,
# $OUT/results.tgz (the results this session wrote, logs/ and bundle/ from $WORK), rebuilt after
# every step so that a later step that runs past the command's limit loses nothing.
WORK="$(mktemp -d)"
mkdir -p "$WORK/logs" "$WORK/npz"   # npz: outputs compared on the machine, too big to bring back
touch "$WORK/.start"
collect() {
  { find benchmarks/results experiments/results -type f -newer "$WORK/.start" 2>/dev/null
    (cd "$WORK" && find logs bundle -type f 2>/dev/null | sed "s|^|$WORK/|"); } > "$WORK/list.$BASHPID"
  # Own names per process (bundles() runs steps at once): each archive is whole when it is renamed.
  tar -czf "$OUT/results.tgz.$BASHPID" -T "$WORK/list.$BASHPID" 2>/dev/null && mv "$OUT/results.tgz.$BASHPID" "$OUT/results.tgz"
  return 0
}

slug() {   # the device as a file-name part (sats_jax.provenance.device_slug)
  python -c 'from sats_jax import provenance as p; print(p.device_slug())'
}

profile_decoder() {   # #5's kernel profiles (one robot and batched); PROFILE_TARGETS picks them
  step 200 profile python benchmarks/profile_kernels.py \
    --targets "${PROFILE_TARGETS:-decoder_one,e2e_one,e2e_one_fast,decoder,decoder_select,decoder_segment}" \
    --out "benchmarks/results/${PROFILE_OUT:-profile_kernels_$(slug)}.json"
}

pallas_probe() {   # #5: the Pallas step alone against the XLA step at several tiles (plane_layout_probe)
  step 90 pallas_probe python benchmarks/plane_layout_probe.py --out "benchmarks/results/plane_layout_probe_$(slug)_pallas.json"
}

prev_e2e() {   # one robot's e2e step from PREV_TREE (an export of PREV_COMMIT, carried), if it is there
  [ -n "${PREV_TREE:-}" ] && [ -d "$PREV_TREE" ] || return 0
  local here="$PWD"
  (cd "$PREV_TREE" && PYTHONPATH="${PYTHONPATH}:$PWD" SATS_GIT_COMMIT="${PREV_COMMIT:-unknown}" \
    step 100 e2e_prev python benchmarks/decoder_speed.py --parts e2e --e2e-single-only \
    ${PREV_VARIANTS:+--e2e-variants "$PREV_VARIANTS"} --out "$here/benchmarks/results/decoder_e2e_$(slug)_prev.json")
  collect   # the subshell's archive listed PREV_TREE's files: list this tree's again
}

bundles() {   # one process per dataset on the one GPU (the small model leaves it mostly idle)
  local d
  for d in gm wb pb; do
    step $(( ${BUNDLE_SECONDS:-150} + 100 )) "bundle_$d" python experiments/train_bundled.py --dataset "$d" \
      --time-limit "${BUNDLE_SECONDS:-150}" --data "out/data/${d}32" --workdir "out/runs/${d}32" \
      --out "$WORK/bundle/${d}_small" &
  done
  wait
}

case "$part" in
  bench)
    step 150 dataset_generation python benchmarks/dataset_generation.py
    step 150 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    step 170 world_gm python benchmarks/world_throughput.py --parts physics,render --scenes gm \
      --batches 65536,131072 --render-impl aos --repeats 3 \
      --out benchmarks/results/world_throughput_gpu_gm.json
    step 190 decoder_e2e python benchmarks/decoder_speed.py --parts e2e --chunk 64 \
      --out benchmarks/results/decoder_e2e_gpu.json
    ;;
  bench_min)   # what a short lease can still measure: #3, #5 (decoder only), #2 at one batch size
    step 150 dataset_generation python benchmarks/dataset_generation.py
    step 150 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    step 110 world_gm python benchmarks/world_throughput.py --parts physics,render --scenes gm \
      --batches 131072 --render-impl aos --repeats 3 --out benchmarks/results/world_throughput_gpu_gm.json
    ;;
  generation)   # #3 (with the threaded writer), #5's decoder, #2 at the largest batch
    step 150 dataset_generation python benchmarks/dataset_generation.py
    step 150 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    step 120 world_gm_physics python benchmarks/world_throughput.py --parts physics --scenes gm \
      --batches 131072 --repeats 2 \
      --out "benchmarks/results/world_throughput_gm_physics_$(slug).json"
    # A compile probe: the same generation without XLA's GPU autotuning (a flag, not a default).
    XLA_FLAGS="--xla_gpu_autotune_level=0" step 80 dataset_generation_autotune0 python benchmarks/dataset_generation.py --no-cli \
      --out "benchmarks/results/dataset_generation_$(slug)_autotune0.json"
    ;;
  latency)   # #5: the e2e step's variants and breakdown, then the same step under other command-buffer settings
    step 300 decoder_e2e python benchmarks/decoder_speed.py --parts e2e --robots 64,1024 --chunk 256 \
      --out "benchmarks/results/decoder_e2e_$(slug).json"
    XLA_FLAGS="--xla_gpu_enable_command_buffer=" step 90 e2e_no_command_buffer python benchmarks/decoder_speed.py \
      --parts e2e --e2e-single-only --out "benchmarks/results/decoder_e2e_$(slug)_no_command_buffer.json"
    XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE --xla_gpu_graph_min_graph_size=1" \
      step 90 e2e_command_buffer_while python benchmarks/decoder_speed.py --parts e2e --e2e-single-only \
      --out "benchmarks/results/decoder_e2e_$(slug)_command_buffer_while.json"
    ;;
  confirm)   # what one short H100 lease can show, most important first (render at 131072 ran past 110 s)
    # Limits sum to 560 s, under the device tool's 600 s per command (s6: 89, 100, 37, 75 s).
    step 150 dataset_generation python benchmarks/dataset_generation.py
    step 120 world_gm_physics python benchmarks/world_throughput.py --parts physics --scenes gm \
      --batches 131072 --repeats 2 \
      --out "benchmarks/results/world_throughput_gm_physics_$(slug).json"
    step 110 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    step 180 decoder_e2e python benchmarks/decoder_speed.py --parts e2e --robots 64 \
      --out "benchmarks/results/decoder_e2e_$(slug).json"
    ;;
  recheck)   # confirm without the physics: generation (CLI, cache), decoder, e2e (64 robots)
    step 150 dataset_generation python benchmarks/dataset_generation.py
    step 150 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    step 220 decoder_e2e python benchmarks/decoder_speed.py --parts e2e --robots 64 \
      --out "benchmarks/results/decoder_e2e_$(slug).json"
    ;;
  decoder2)   # #2's gm physics at the default (65536 worlds); #5: the decoder (one robot, batched, both
    # rules), one robot end to end, and their kernels
    step 120 world_gm_physics python benchmarks/world_throughput.py --parts physics --scenes gm --batches 65536 \
      --repeats 3 --out "benchmarks/results/world_throughput_gm_65536_$(slug).json"
    step 300 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    step 300 decoder_e2e python benchmarks/decoder_speed.py --parts e2e --robots 64 \
      --out "benchmarks/results/decoder_e2e_$(slug).json"
    profile_decoder
    ;;
  stream)   # #2's solver side by side, one robot's e2e step of this tree beside the same benchmark run from PREV_TREE
    # (an export of an earlier commit, PREV_COMMIT: `git archive $PREV_COMMIT | tar -x -C out/prev`, carried)
    step 200 world_solvers python benchmarks/world_throughput.py --parts physics --scenes gm --batches 65536 \
      --solvers "${SOLVERS:-i4l4p,i2l2p}" --repeats 3 --out "benchmarks/results/world_solvers_$(slug).json"
    step 100 e2e_now python benchmarks/decoder_speed.py --parts e2e --e2e-single-only \
      --out "benchmarks/results/decoder_e2e_$(slug)_stream.json"
    prev_e2e
    profile_decoder
    ;;
  e2e4)   # #5: one robot's step, the variants (partial unrolls too), PREV_TREE's, then FLAG_VARIANTS under other
    # XLA flags, each run's outputs checked within tolerance against the default flags' (compare_outputs.py,
    # exit 1 when not within it). FLAG_SETS: "name:flags" entries separated by ';' (flags may hold spaces).
    step 300 e2e_now python benchmarks/decoder_speed.py --parts e2e --e2e-single-only \
      --e2e-variants "${E2E_VARIANTS:-bfloat16/unroll_1,float32/unroll_1,bfloat16/unroll_1_cast_slots,bfloat16/unroll_5_cast_slots,bfloat16/unroll_5_cast_slots_rows1}" \
      --e2e-outputs "$WORK/npz/e2e_now.npz" --out "benchmarks/results/decoder_e2e_$(slug)_single.json"
    prev_e2e
    cb="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE"
    IFS=';' read -ra flag_sets <<< "${FLAG_SETS:-pdl:--xla_gpu_enable_pdl=true;cb_while:$cb;cb_while_pdl:$cb --xla_gpu_enable_pdl=true}"
    for flags in "${flag_sets[@]}"; do
      name="${flags%%:*}"
      XLA_FLAGS="${flags#*:}" step 80 "e2e_$name" python benchmarks/decoder_speed.py --parts e2e --e2e-single-only \
        --e2e-variants "${FLAG_VARIANTS:-bfloat16/unroll_1_cast_slots,bfloat16/unroll_5_cast_slots}" \
        --e2e-outputs "$WORK/npz/e2e_$name.npz" --out "benchmarks/results/decoder_e2e_$(slug)_$name.json"
      [ -f "$WORK/npz/e2e_$name.npz" ] && step 30 "compare_$name" python benchmarks/compare_outputs.py \
        "$WORK/npz/e2e_now.npz" "$WORK/npz/e2e_$name.npz" --out "benchmarks/results/e2e_outputs_$(slug)_${name}_vs_default.json"
    done
    ;;
  decoder4)   # #5: the official decoder part (one robot; batched: the default onehot, the assistant's rules, take,
    # select, along, unroll=2), then where the batched decoders and the one-robot step spend their time
    step 300 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    PROFILE_TARGETS="${PROFILE_TARGETS:-decoder_onehot,decoder,e2e_one_fast}" profile_decoder
    ;;
  pallas5)   # #5, session 11: the decoder's step planes as one Pallas kernel (plane_gather=pallas). The decoder part
    # (its one-robot variants and batched rows include the pallas ones, each checked against take / the default),
    # then one robot's step with and without it (RobotStream's program first), then the kernel profiles if
    # PROFILE_TARGETS names any (e.g. decoder_pallas,decoder_one_pallas); first the kernel alone against the XLA
    # step at several tiles (plane_layout_probe)
    pallas_probe
    step 300 decoder_speed python benchmarks/decoder_speed.py --parts decoder
    step 200 e2e_pallas python benchmarks/decoder_speed.py --parts e2e --e2e-single-only \
      --e2e-variants "${E2E_VARIANTS:-bfloat16/unroll_5_cast_slots,bfloat16/unroll_5_cast_slots_pallas,bfloat16/unroll_1_cast_slots_pallas,bfloat16/unroll_5_decode_all_cast_slots_pallas,bfloat16/unroll_1_cast_slots}" \
      --out "benchmarks/results/decoder_e2e_$(slug)_single.json"
    [ -n "${PROFILE_TARGETS:-}" ] && profile_decoder
    ;;
  pallas5_lean|pallas5_min)   # pallas5 for a short device budget (steps capped at 90 + 240 + 150 s; not timed
    # yet): the kernel alone against the XLA step at several tiles (plane_layout_probe), 1,024 robots only, the rows
    # and variants that compare the kernel with what it replaces, RobotStream's program with and without it.
    # pallas5_min (240 + 150 s) for a budget too short for that: no probe; the default against pallas in each of the
    # three (batched, one robot, RobotStream's program)
    if [ "$part" = pallas5_lean ]; then
      pallas_probe
      rows=default,_assistant,_pallas,_assistant_pallas
      variants=centroid/unroll_1,segment/unroll_1,centroid/unroll_1_pallas,segment/unroll_1_pallas,segment/unroll_5_pallas
      e2e=bfloat16/unroll_5_cast_slots,bfloat16/unroll_5_cast_slots_pallas,bfloat16/unroll_1_cast_slots_pallas
    else
      rows=default,_pallas
      variants=centroid/unroll_1,centroid/unroll_1_pallas
      e2e=bfloat16/unroll_5_cast_slots,bfloat16/unroll_5_cast_slots_pallas
    fi
    step 240 decoder_speed python benchmarks/decoder_speed.py --parts decoder --robots 1024 --repeats 30 \
      --batched-rows "${ROWS:-$rows}" --decoder-variants "${DECODER_VARIANTS:-$variants}" \
      --out "benchmarks/results/decoder_speed_$(slug)_pallas.json"
    step 150 e2e_pallas python benchmarks/decoder_speed.py --parts e2e --e2e-single-only --repeats 30 \
      --e2e-variants "${E2E_VARIANTS:-$e2e}" --out "benchmarks/results/decoder_e2e_$(slug)_pallas.json"
    ;;
  solvers)   # #2: gm physics under cheaper solver settings side by side (what they change in physics:
    # benchmarks/solver_accuracy.py on the CPU), where the device time goes (#5's batched decoder, #2's step),
    # then the default and the cheapest accurate setting at the largest batch (one timed call each: about
    # 77 s per setting at 131072 on the H100, compile included)
    step 240 world_solvers python benchmarks/world_throughput.py --parts physics --scenes gm --batches 65536 \
      --solvers "${SOLVERS:-i4l4p,i2l2p,i2l4p,i4l2p}" --repeats 1 \
      --out "benchmarks/results/world_solvers_$(slug).json"
    step 120 profile python benchmarks/profile_kernels.py --targets decoder,decoder_segment,physics \
      --out "benchmarks/results/profile_kernels_$(slug).json"
    step 200 world_solvers_131072 python benchmarks/world_throughput.py --parts physics --scenes gm \
      --batches 131072 --solvers "${SOLVERS_BIG:-i4l4p,i2l2p}" --repeats 1 \
      --out "benchmarks/results/world_solvers_131072_$(slug).json"
    ;;
  train)
    step 450 train_gm_paper python experiments/train_gm_paper.py --bf16 --batch-size 64 \
      --learning-rate 3e-4 --time-limit "${TRAIN_SECONDS:-250}" --eval-every 500 --car-episodes 30
    bundles
    ;;
  bundles)   # the three shipped models (gm, wb, pb; 32x32 small) at once: ~4 min with BUNDLE_SECONDS=150
    bundles
    ;;
  throughput)
    step 120 world_builders python benchmarks/world_throughput.py --parts physics --scenes wb,pb \
      --batches 8192 --repeats 3 --out benchmarks/results/world_throughput_gpu_builders.json
    step 400 train_throughput python benchmarks/train_throughput.py
    ;;
  *)
    echo "unknown part $part" >&2; exit 2 ;;
esac
collect
nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv > "$WORK/logs/nvidia_smi.txt" 2>&1
collect
tar -tzf "$OUT/results.tgz"
