#!/usr/bin/env bash
# Checks and times the GPU pipeline on a CUDA machine whose asset cache was copied to .device-cache.
#
#   bash scripts/gpu_bench.sh OUT PHASE...
#
# Phases, run in the order given:
#   check   the CUDA test of host synchronisation in a step (CHECK_TESTS adds more, e.g.
#           tests/test_mujoco_backend.py::test_backends_agree for MuJoCo Warp on CUDA against MuJoCo C)
#   warm    compiles MuJoCo Warp's kernels for each physics setting of VARIANTS, all at once in parallel
#           processes on a tiny batch, so that later phases load them instead of compiling one setting after
#           another. VARIANTS is a ';'-separated list of NAME:FLAGS, FLAGS being `myodex bench` physics flags
#           (default: "preset:" followed by PRESET, the gpu preset's physics flags below; a caller's VARIANTS
#           spells its flags out), e.g. VARIANTS="ccd16:--ccd-iterations 16;bd128:--ccd-iterations 16
#           --ccd-block-dim 128;ccd16:--ccd-iterations 16";
#           WARM_VARIANTS, when set, replaces VARIANTS here (to compile as well what only a parity check runs,
#           e.g. "model:" for the model's own physics)
#   physics grouped worlds and the gpu preset's buffers (64 / 480) at PHYSICS_ENVS worlds (default 32768,
#           episode resets, env and raw physics) under each setting of VARIANTS in turn; name the baseline
#           first and last to see the drift of the machine between runs
#   sweep   pretrain14 at 8192 worlds, env and raw physics: interleaved or grouped worlds, ccd_iterations 35 or CCD
#   table   the performance table: 1024-16384 worlds, pretrain14 and airplane-fly1, training, rollout baseline
#   mixed   pretrain14 against each of its 14 tasks as a batch of its own, at MIXED_ENVS worlds (default 8192),
#           env and raw physics under the gpu preset's physics and buffers (`myodex bench --single-tasks`; a
#           task whose batch overflows them is timed again with doubled buffers); MIXED_ARGS adds flags, e.g.
#           --concurrent-groups, and MIXED_NAME suffixes the JSON file's name
#   train   the gpu preset on pretrain14 for TRAIN_SAMPLES samples (default 25.6 M) at TRAIN_ENVS worlds
#           (TRAIN_ARGS adds flags; TRAIN_TIMEOUT stops it after so many seconds, and a later call with
#           TRAIN_ARGS="--resume TRAIN_ROOT/prior" continues it, TRAIN_ROOT being a folder of the checkout that
#           keeps the checkpoints on the machine), then the physics parity check of the trained policy
#   parity  the physics parity check of the checkpoint PARITY_CKPT: the model's own physics against
#           PARITY_ARGS (default --ccd-iterations CCD; e.g. "--ccd-iterations 12 --no-multiccd")
#   profile where the gpu preset's PPO iterations spend their time at PROFILE_ENVS worlds (default 32768;
#           PROFILE_ARGS adds flags of `myodex profile-train`, e.g. --kernel-profile-steps 5; PROFILE_NAME
#           suffixes the JSON file's name)
#   bench   one `myodex bench` run with BENCH_ARGS, written to bench_BENCH_NAME.json
#   ppo     the PPO machinery alone on synthetic rollouts (scripts/ppo_update_bench.py at PPO_ENVS worlds); it
#           compiles nothing, so it can run first
# Of the training run only its latest.pt comes back with the metrics, not the numbered checkpoints.
# Every JSON file and log lands in OUT/results (tarred to OUT/results.tgz after each phase, so a run cut short
# still returns what it finished). The kernel cache is kept in .warp-cache, so later calls on the same machine
# skip the compilation.
set -uo pipefail
out=${1:?usage: gpu_bench.sh OUT PHASE...}
shift
res=$out/results
mkdir -p "$res"
export MYODEX_WARP_CACHE=$PWD/.device-cache PYTHONUNBUFFERED=1 WARP_CACHE_PATH=$PWD/.warp-cache
CCD=${CCD:-16}
# The gpu preset's physics (myodex_warp/training/config.py) as `myodex bench` flags.
PRESET="--ccd-iterations 16 --njmax 480 --no-multiccd --multiccd-objects wineglass scissors --multiccd-njmax 960"
PARITY_ARGS=${PARITY_ARGS:---ccd-iterations $CCD}
IFS=';' read -ra variants <<< "${VARIANTS:-preset:$PRESET}"
IFS=';' read -ra warm_variants <<< "${WARM_VARIANTS:-${VARIANTS:-preset:$PRESET}}"
B="python -m myodex_warp bench --device cuda"
log() { echo "== $(date -u +%H:%M:%S) $*" | tee -a "$res/log.txt"; }
pack() { tar czf "$out/results.tgz" -C "$res" .; }
parity() {
  python -m myodex_warp parity --checkpoint "$1" --device cuda $PARITY_ARGS --episodes "${PARITY_EPISODES:-64}" \
    --seeds 0 1 2 3 4 5 --out "$res/parity.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt"
}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > "$res/gpu.txt"
for phase in "$@"; do
  log "phase $phase"
  case $phase in
    check)
      python -m pytest -q -x -p no:cacheprovider tests/test_cuda.py ${CHECK_TESTS:-} -s \
        2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    warm)
      # Warp's kernel cache takes concurrent writers (each build lands by an atomic rename).
      for v in "${warm_variants[@]}"; do
        name=warm_${v%%:*}
        [ -e "$res/$name.log" ] && continue
        $B --sizes 64 --task-sets pretrain14 --steps 1 --warmup 1 --no-rollout-baseline --world-order grouped \
          ${v#*:} --out "$res/$name.json" > "$res/$name.log" 2>&1 &
      done
      wait
      tail -n 2 "$res"/warm_*.log | grep -v "^Module" | tee -a "$res/log.txt" ;;
    physics)
      k=0
      for v in "${variants[@]}"; do
        k=$((k + 1))
        log "physics ${v%%:*}: ${v#*:}"
        $B --sizes "${PHYSICS_ENVS:-32768}" --task-sets pretrain14 --steps 10 --repeats 2 --no-rollout-baseline \
          --episode-resets --world-order grouped --nconmax 64 --njmax 480 ${v#*:} \
          --out "$res/physics_${k}_${v%%:*}.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt"
      done ;;
    sweep)
      for setting in "base:" "grouped:--world-order grouped" "ccd$CCD:--ccd-iterations $CCD" \
        "grouped_ccd$CCD:--world-order grouped --ccd-iterations $CCD"; do
        name=${setting%%:*}
        log "sweep $name"
        $B --sizes 8192 --task-sets pretrain14 --steps 20 --repeats 2 --no-rollout-baseline ${setting#*:} \
          --out "$res/sweep_$name.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt"
      done ;;
    table)
      $B --sizes 1024 4096 8192 16384 --task-sets pretrain14 airplane-fly1 --steps 20 --train-iterations 2 \
        ${TABLE_ARGS:-} --out "$res/table.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    mixed)
      $B --sizes "${MIXED_ENVS:-8192}" --task-sets pretrain14 --single-tasks --steps 20 --repeats 2 --no-rollout-baseline \
        --world-order grouped --nconmax 64 $PRESET ${MIXED_ARGS:-} --out "$res/mixed_${MIXED_ENVS:-8192}${MIXED_NAME:+_$MIXED_NAME}.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    train)
      samples=${TRAIN_SAMPLES:-25600000}
      root=${TRAIN_ROOT:-$res/runs}
      start=$(date +%s)
      timeout "${TRAIN_TIMEOUT:-0}" python train/multitask.py --device cuda --preset gpu --env.num-envs "${TRAIN_ENVS:-16384}" \
        --runner.max-samples "$samples" --runner.log-root "$root" --runner.run-name prior ${TRAIN_ARGS:-} \
        2>&1 | grep -v "^Module" | tee -a "$res/train.log" | tail -n 40 | tee -a "$res/log.txt"
      log "training process: $(($(date +%s) - start)) s of wall-clock"
      python -m myodex_warp run-stats "$root/prior" --json "$res/run_stats.json" 2>&1 | tee -a "$res/log.txt"
      ckpt=$root/prior/latest.pt
      [ -f "$ckpt" ] && [ -z "${TRAIN_TIMEOUT:-}" ] && parity "$ckpt"
      # The metrics, the resolved config and the latest checkpoint travel back (the policy outlives the machine);
      # a TRAIN_ROOT in the checkout keeps every checkpoint on the machine, for a later call to resume.
      [ "$root" != "$res/runs" ] && mkdir -p "$res/runs" && cp -r "$root/prior" "$res/runs/"
      find "$res/runs" -name "model_*.pt" -delete 2>/dev/null ;;
    parity)
      parity "${PARITY_CKPT:?set PARITY_CKPT}" ;;
    profile)
      envs=${PROFILE_ENVS:-32768}
      python -m myodex_warp profile-train --train.env.num-envs "$envs" ${PROFILE_ARGS:-} \
        --out "$res/profile_$envs${PROFILE_NAME:+_$PROFILE_NAME}.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    bench)
      $B ${BENCH_ARGS:?set BENCH_ARGS} --out "$res/bench_${BENCH_NAME:-run}.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    ppo)
      python scripts/ppo_update_bench.py ${PPO_ENVS:-8192 16384 32768 65536} --out "$res/ppo_update.json" 2>&1 \
        | grep -v "^ \|^Actor\|^Critic\|^)" | tee -a "$res/log.txt" ;;
    *) log "unknown phase $phase; accepted: check warm physics sweep table train parity profile bench ppo" ;;
  esac
  pack
done
log "done"
pack
