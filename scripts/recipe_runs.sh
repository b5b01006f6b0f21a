#!/usr/bin/env bash
# Trains several recipes side by side on one CUDA machine, then scores each checkpoint with `myodex eval`
# (deterministic actions from the pre-grasp, EVAL_EPISODES episodes a task, at the observation noise levels
# EVAL_NOISE_MM, default 0: MuJoCo C plays one episode each time, and "0,2" also scores episodes that differ).
# The asset cache is in .device-cache.
#
#   RUNS="NAME:FLAGS;NAME:FLAGS" STOP_AT=SECONDS bash scripts/recipe_runs.sh OUT
#
# RUNS   ';'-separated runs, each a name and the flags it adds to the gpu preset of train/multitask.py, e.g.
#        "base:;rsi:--env.reference-starts 0.5". A run whose flags name `--prior CHECKPOINT` starts from that
#        checkpoint's weights with train/finetune.py (one task, in a run of its own with its own config); one whose
#        flags name `--learners TASK...` trains a group of single-task learners side by side with
#        train/learners.py (a run directory per learner inside the run's). Flags that begin with a script name
#        it ("hs:train/multitask.py --prior S.pt --env.tasks hammer-use1 stamp-stamp1", a multi-task run from
#        a checkpoint). A run whose directory already holds latest.pt (a group: a learner's) resumes from it.
# STOP_AT  training stops this many seconds after the script started (default 420), leaving time to evaluate
#        (a group of 14 learners scored at two noise levels takes about 90 s); a checkpoint is written every
#        SAVE_INTERVAL iterations (default 5), so a stop loses at most that much.
# END_AT   the evaluations stop this many seconds after the script started (default 560), so that what they
#        scored is packed within a device call's 600 s; each checkpoint's documents are written as it is scored.
# EVAL_LAST  how many of the checkpoints this call wrote are scored, the last ones (default 6); the best of the
#        run's scored checkpoints travels back beside latest.pt, unless KEEP_BEST=0 (a group of many learners,
#        whose checkpoints would pass what a call brings back).
# WEIGHTS_ONLY=1  latest.pt and the best checkpoint travel back as weights only (the actor and critic with their
#        normalisers, a third of the size: `runner.write_weights`), so that a group's checkpoints fit the
#        repository; a later session starts fine-tunes from them (`--learners TASK=CHECKPOINT`), not resumes.
# RUN_ROOT keeps the run directories on the machine for a later call to resume (default runs/recipes).
# Every run's metrics.jsonl, config.json, versions.json, eval documents, latest.pt and best checkpoint land in
# OUT/results.tgz.part.*, pieces of 15 MB (a call brings back files of 16 MiB at most):
# `cat results.tgz.part.* | tar xzf -`, then `myodex study --runs DIR...` makes the study's table and curves.
set -uo pipefail
out=${1:?usage: recipe_runs.sh OUT}
res=$out/results
root=${RUN_ROOT:-runs/recipes}
mkdir -p "$res" "$root"
export MYODEX_WARP_CACHE=$PWD/.device-cache PYTHONUNBUFFERED=1 WARP_CACHE_PATH=$PWD/.warp-cache
IFS=';' read -ra runs <<< "${RUNS:?set RUNS}"
# The script of a run: the one its flags begin with (`train/multitask.py --prior S.pt ...`, a multi-task run
# from a checkpoint), else the learners' for a group, the fine-tuning one for a run that starts from a
# checkpoint, the multi-task one otherwise; `flags` are the run's flags without that script.
script() {
  local words=($1)
  case "${words[0]:-}" in
    train/*.py) echo "${words[0]}" ;;
    *) case " $1 " in *" --learners "*) echo train/learners.py ;; *" --prior "*) echo train/finetune.py ;; *) echo train/multitask.py ;; esac ;;
  esac
}
flags() { local words=($1); case "${words[0]:-}" in train/*.py) echo "${words[*]:1}" ;; *) echo "$1" ;; esac; }
# The run directories of a run: its own, or a group's learners'.
run_dirs() { if [ "$(script "$2")" = train/learners.py ]; then find "$root/$1" -mindepth 1 -maxdepth 1 -type d | sort; else echo "$root/$1"; fi; }
# The label of a run directory's eval documents and logs: its path under RUN_ROOT (`NAME`, `NAME/LEARNER`), flat.
label() { echo "${1#"$root"/}" | tr / _; }
log() { echo "== $(date -u +%H:%M:%S) $*" | tee -a "$res/log.txt"; }
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > "$res/gpu.txt"
# A fresh machine compiles MuJoCo Warp's kernels for minutes; one short run fills the kernel cache first, so
# that the runs load it instead of each compiling the same kernels beside the others. A cache compiled ahead on
# another machine (`myodex compile-kernels`, unpacked into .warp-cache) leaves it only what that one missed.
if [ ! -f .warp-cache/warmed ]; then
  first=${runs[0]}
  log "compiling the kernels ($(find .warp-cache -name '*.cubin' 2>/dev/null | wc -l) compiled ahead)"
  python "$(script "${first#*:}")" --device cuda --preset gpu --env.num-envs 512 --runner.num-steps-per-env 2 \
    --runner.max-samples 0 --runner.max-iterations 1 --runner.log-root /tmp/warm --runner.run-name warm $(flags "${first#*:}") \
    > "$res/warm.log" 2>&1 || { tail -n 20 "$res/warm.log"; exit 1; }
  touch .warp-cache/warmed
  log "kernels ready"
fi
budget=$(( ${STOP_AT:-420} - SECONDS ))
log "training ${#runs[@]} runs side by side for $budget s"
for r in "${runs[@]}"; do
  name=${r%%:*}
  resume=()
  compgen -G "$root/$name/latest.pt" > /dev/null || compgen -G "$root/$name/*/latest.pt" > /dev/null && resume=(--resume "$root/$name")
  timeout "$budget" python "$(script "${r#*:}")" --device cuda --preset gpu --runner.max-samples 1000000000 \
    --runner.save-interval "${SAVE_INTERVAL:-5}" --runner.log-root "$root" --runner.run-name "$name" $(flags "${r#*:}") "${resume[@]}" \
    > "$res/train_$name.log" 2>&1 &
done
wait
# `timeout 0` would not stop at all, so the evaluations get at least a second.
eval_budget=$(( ${END_AT:-560} - SECONDS )); [ "$eval_budget" -ge 1 ] || eval_budget=1
collected=()
for r in "${runs[@]}"; do
  name=${r%%:*}
  tail -n 3 "$res/train_$name.log" | tee -a "$res/log.txt"
  mapfile -t dirs < <(run_dirs "$name" "${r#*:}")
  collected+=("${dirs[@]}")
  for dir in "${dirs[@]}"; do
    label=$(label "$dir")
    # The last EVAL_LAST checkpoints this call wrote, scored in one environment; each keeps its documents under
    # eval/iter<N>, where `myodex study` finds every one. A deterministic policy can lose what its samples still
    # do between two checkpoints (docs/training.md), so the call's best is kept beside the latest.
    mapfile -t ckpts < <(find "$dir" -maxdepth 1 -name 'model_*.pt' -newer "$res/gpu.txt" | sort -V | tail -n "${EVAL_LAST:-6}")
    [ ${#ckpts[@]} -gt 0 ] || { log "$label: no checkpoint this call"; continue; }
    # A single checkpoint's documents would go to eval/ itself, so it is given its iter<N> directory.
    where=$dir/eval; [ ${#ckpts[@]} -eq 1 ] && n=$(basename "${ckpts[0]}" .pt) && where=$where/iter${n#model_}
    timeout "$eval_budget" python -m myodex_warp eval --checkpoint "${ckpts[@]}" --device cuda --episodes "${EVAL_EPISODES:-64}" --noise-mm "${EVAL_NOISE_MM:-0}" --label "$label" \
      --json "$where" > "$res/eval_$label.log" 2>&1 &
  done
done
wait
for dir in "${collected[@]}"; do grep -E "^\S.*samples|^  mean" "$res/eval_$(label "$dir").log" 2>/dev/null | tee -a "$res/log.txt"; done
# Every run's record, eval documents, latest.pt and (KEEP_BEST) best checkpoint, in one process: a start of
# Python per run directory costs seconds, minutes for a group of learners.
python -c "import sys; from myodex_warp.analysis.study import collect; collect(sys.argv[5:], sys.argv[1], sys.argv[2], sys.argv[3] == '1', sys.argv[4] == '1')" \
  "$root" "$res/runs" "${WEIGHTS_ONLY:-0}" "${KEEP_BEST:-1}" "${collected[@]}" | tee -a "$res/log.txt"
log "done"
# The pieces and the log alone are left under OUT, so that the few files a call brings back are these.
tar czf - -C "$res" . | split -b 15m - "$out/results.tgz.part." && cp "$res/log.txt" "$out/" && rm -rf "$res"
