#!/usr/bin/env bash
# Checks and times the GPU pipeline on a CUDA machine whose asset cache was copied to .device-cache.
#
#   bash scripts/gpu_bench.sh OUT PHASE...
#
# Phases, run in the order given:
#   check   the CUDA test of host synchronisation in a step (CHECK_TESTS adds more, e.g.
#           tests/test_mujoco_backend.py::test_backends_agree for MuJoCo Warp on CUDA against MuJoCo C)
#   warm    compiles MuJoCo Warp's kernels for each WARM entry CCD_ITERATIONS:CCD_BLOCK_DIM (default the gpu
#           preset's 16:64), all at once in parallel processes on a tiny batch, so that later phases of other
#           settings load them instead of compiling one setting after another
#   ccdblock the gpu preset's physics at CCD_BLOCK_ENVS worlds (default 32768, episode resets, env and raw
#           physics) under each convex-collision block dimension of CCD_BLOCK_DIMS (default 64 128 64: the
#           default first and last, to see the drift of the machine between runs; 32 was 8 % slower)
#   sweep   pretrain14 at 8192 worlds, env and raw physics: interleaved or grouped worlds, ccd_iterations 35 or CCD
#   table   the performance table: 1024-16384 worlds, pretrain14 and airplane-fly1, training, rollout baseline
#   train   the gpu preset on pretrain14 for TRAIN_SAMPLES samples (default 25.6 M) at TRAIN_ENVS worlds, then
#           the physics parity check of the trained policy (baseline against --physics.ccd-iterations CCD)
#   parity  the physics parity check of the checkpoint PARITY_CKPT
#   profile where the gpu preset's PPO iterations spend their time at PROFILE_ENVS worlds (default 32768;
#           PROFILE_ARGS adds flags of `myodex profile-train`, e.g. --kernel-profile-steps 5; PROFILE_NAME
#           suffixes the JSON file's name)
#   bench   one `myodex bench` run with BENCH_ARGS, written to bench_BENCH_NAME.json
#   ppo     the PPO machinery alone on synthetic rollouts (scripts/ppo_update_bench.py at PPO_ENVS worlds); it
#           compiles nothing, so it can run first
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
B="python -m myodex_warp bench --device cuda"
log() { echo "== $(date -u +%H:%M:%S) $*" | tee -a "$res/log.txt"; }
pack() { tar czf "$out/results.tgz" -C "$res" .; }
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > "$res/gpu.txt"
for phase in "$@"; do
  log "phase $phase"
  case $phase in
    check)
      python -m pytest -q -x -p no:cacheprovider tests/test_cuda.py ${CHECK_TESTS:-} -s \
        2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    warm)
      # Warp's kernel cache takes concurrent writers (each build lands by an atomic rename).
      for v in ${WARM:-16:64}; do
        name=warm_${v/:/_}
        $B --sizes 64 --task-sets pretrain14 --steps 1 --warmup 1 --no-rollout-baseline --world-order grouped \
          --ccd-iterations "${v%%:*}" --ccd-block-dim "${v#*:}" --out "$res/$name.json" > "$res/$name.log" 2>&1 &
      done
      wait
      tail -n 2 "$res"/warm_*.log | grep -v "^Module" | tee -a "$res/log.txt" ;;
    ccdblock)
      k=0
      for bd in ${CCD_BLOCK_DIMS:-64 128 64}; do
        k=$((k + 1))
        log "ccdblock $bd"
        $B --sizes "${CCD_BLOCK_ENVS:-32768}" --task-sets pretrain14 --steps 10 --repeats 2 --no-rollout-baseline \
          --episode-resets --world-order grouped --ccd-iterations "$CCD" --nconmax 64 --njmax 480 --ccd-block-dim "$bd" \
          --out "$res/ccdblock_${k}_$bd.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt"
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
    train)
      samples=${TRAIN_SAMPLES:-25600000}
      python train/multitask.py --device cuda --preset gpu --env.num-envs "${TRAIN_ENVS:-16384}" \
        --runner.max-samples "$samples" --runner.log-root "$res/runs" --runner.run-name prior ${TRAIN_ARGS:-} \
        2>&1 | grep -v "^Module" | tail -n 40 | tee -a "$res/log.txt"
      ckpt=$res/runs/prior/latest.pt
      if [ -f "$ckpt" ]; then
        python -m myodex_warp parity --checkpoint "$ckpt" --device cuda --ccd-iterations "$CCD" \
          --out "$res/parity.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt"
      fi
      # Checkpoints stay behind: only the metrics and the resolved config travel back.
      find "$res/runs" -name "*.pt" -delete 2>/dev/null ;;
    parity)
      python -m myodex_warp parity --checkpoint "${PARITY_CKPT:?set PARITY_CKPT}" --device cuda --ccd-iterations "$CCD" \
        --episodes "${PARITY_EPISODES:-64}" --seeds 0 1 2 3 4 5 --out "$res/parity.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    profile)
      envs=${PROFILE_ENVS:-32768}
      python -m myodex_warp profile-train --train.env.num-envs "$envs" ${PROFILE_ARGS:-} \
        --out "$res/profile_$envs${PROFILE_NAME:+_$PROFILE_NAME}.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    bench)
      $B ${BENCH_ARGS:?set BENCH_ARGS} --out "$res/bench_${BENCH_NAME:-run}.json" 2>&1 | grep -v "^Module" | tee -a "$res/log.txt" ;;
    ppo)
      python scripts/ppo_update_bench.py ${PPO_ENVS:-8192 16384 32768 65536} --out "$res/ppo_update.json" 2>&1 \
        | grep -v "^ \|^Actor\|^Critic\|^)" | tee -a "$res/log.txt" ;;
    *) log "unknown phase $phase; accepted: check warm ccdblock sweep table train parity profile bench ppo" ;;
  esac
  pack
done
log "done"
pack
