#!/usr/bin/env bash
# The GPU runs behind docs/BENCHMARKS.md and docs/RESULTS.md, one stage per device call (each < 10 minutes).
#   bash scripts/gpu_suite.sh bench    # throughput on arch1: presets x batch sizes, pixels, CPU baselines; profile
#   bash scripts/gpu_suite.sh train    # ALGO x PHANTOMS x SEEDS training runs, one after another (PARALLEL=N: N at once)
#   bash scripts/gpu_suite.sh eval     # per phantom and env, every run in runs/ with a policy.npz evaluated in ONE
#                                      # batch (evaluate.py, EVAL_N episodes each, default 100; a run evaluated
#                                      # before is skipped unless EVAL_AGAIN=1; EVAL_MODE=both: PPO runs
#                                      # also with sampled actions, as eval_sampled.json); MEDIA=auto|RUN:
#                                      # pictures of a run (MEDIA_EPISODES, default 100)
#                                      # (auto: the run evaluated on this machine with success nearest 50 %;
#                                      # MEDIA_MODE=sampled: a PPO run's sampled actions)
#   bash scripts/gpu_suite.sh pack     # $OUT/* except log -> pack.tgz (15 MiB parts): few files come back
# Environment: OUT (default ./out), COMMIT (the commit being run; the device copy has no .git), DEADLINE (seconds
# this stage may take in all, default 570: jobs are cut so the stage ends before the call's limit; counted from
# T_START, epoch seconds, when set), MIN_JOB (seconds a job needs at least, else skipped; default 20), SIMS (bench
# presets), SIM (training preset, default: the package's training default), ALGO (ddpg | ppo), PHANTOMS, SEEDS,
# STEPS (env steps per run, default 600000), TAG (suffix of the run names, for runs with other EXTRA flags), EVAL_EPISODES (the trainer's, default 100; 0 = train without evaluating, then run
# `eval`: one batch for all runs of a phantom; a 2000-step evaluation is latency-bound, so 3 policies x 100
# episodes took 173 s on an H100 where one took 124-127 s), EXTRA (more mjxcath-train flags), FETCH_POLICIES=1 (copy policy.npz
# files to $OUT; they stay in runs/ on the machine for `eval` otherwise).
# A run cut by the deadline goes on from its last checkpoint (CKPT_EVERY env steps) when the stage meets it again
# while the machine is warm. Each job is logged to $OUT/<name>.log, the stage's summary to $OUT/log; a failing or cut job is logged and the
# stage goes on. XLA's persistent compilation cache (/tmp/jaxcache) lets later runs of one stage skip most of the
# compile time of the first; MuJoCo Warp caches its kernels on disk as well.
set -u
OUT=${OUT:-out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxcache} JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
log="$OUT/log"
t_start=${T_START:-$(date +%s)}  # T_START: share one deadline between several invocations in one device call
deadline=${DEADLINE:-570}
min_job=${MIN_JOB:-20}  # a job is skipped when less than this is left before the deadline
run() {  # run LIMIT_S NAME CMD...: time-limited job (cut to the stage deadline), warp's "Module" lines filtered out
  local limit=$1 name=$2; shift 2
  local left=$((deadline - ($(date +%s) - t_start) - 10))
  if [ "$left" -lt "$min_job" ]; then echo "=== $name skipped: ${left}s left before the stage deadline" | tee -a "$log"; return; fi
  [ "$limit" -gt "$left" ] && limit=$left
  echo "=== $name (limit ${limit}s): $* ($(date +%T))" | tee -a "$log"
  timeout "$limit" "$@" 2>&1 | grep -v -e '^Module ' -e 'NaN or Inf found' > "$OUT/$name.log"
  echo "=== $name exit ${PIPESTATUS[0]} ($(date +%T))" | tee -a "$log"
  tail -n 25 "$OUT/$name.log" >> "$log"
}
export MJXCATH_COMMIT=${COMMIT:-unknown}
echo "commit ${COMMIT:-unknown}; $(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader)" | tee -a "$log"
case "${1:-bench}" in
bench)
  B=(python scripts/bench_env.py --phantom arch1 --markdown "$OUT/BENCH.md")
  for sim in ${SIMS:-exact nofluid}; do
    run 150 "bench_$sim" "${B[@]}" --sim "$sim" --batch-sizes ${BATCHES:-1024 4096} --steps 10 --cpu-baseline --cpu-steps 150 --json "$OUT/bench_$sim.json"
  done
  fast=${SIM:-$(python -c 'import mjxcath.sim.presets as p; print(p.TRAINING_DEFAULT)')}
  run 90 "bench_${fast}_px" "${B[@]}" --sim "$fast" --obs pixels --batch-sizes 4096 --steps 10 --json "$OUT/bench_${fast}_px.json"
  [ -f scripts/profile_step.py ] && run 230 profile python scripts/profile_step.py --phantom arch1 --sim exact "$fast" --num-envs 4096 --steps 5 --warmup-steps 30 --json "$OUT/profile.json" --markdown "$OUT/PROFILE.md"
  ;;
train)
  sim=${SIM:-$(python -c 'import mjxcath.sim.presets as p; print(p.TRAINING_DEFAULT)')}
  algo=${ALGO:-ddpg}
  # DDPG: the package default of 8 updates per iteration (DDPGConfig), the setting of every reported run
  train_job() {  # train_job NAME PHANTOM SEED: one training run, then what came back of it so far
    local name=$1 phantom=$2 seed=$3
    if ls runs/"$name"/checkpoints 2> /dev/null | grep -qx '[0-9]*'; then  # cut in an earlier call: resume
      run "${RUN_LIMIT:-400}" "$name" python scripts/train_mjx.py --resume "runs/$name" --no-progress-bar
    else
      # cut before any checkpoint: start afresh in an empty folder (progress.csv would append to the old rows)
      [ -d "runs/$name" ] && { echo "=== $name: removing the cut run without a checkpoint" | tee -a "$log"; rm -rf "runs/$name"; }
      run "${RUN_LIMIT:-400}" "$name" python scripts/train_mjx.py "$algo" --env.phantom "$phantom" --env.target bca \
        --env.obs-type pixels --num-envs 1024 --total-steps "${STEPS:-600000}" --env.sim "$sim" --seed "$seed" \
        --no-progress-bar --eval-every "${EVAL_EVERY:-0}" --eval-episodes "${EVAL_EPISODES:-100}" \
        --checkpoint-every "${CKPT_EVERY:-300000}" --name "$name" ${EXTRA:-}
    fi
    # policy.npz is ~20 MB: only with FETCH_POLICIES=1 (the 64 MiB a call brings back)
    [ -d "runs/$name" ] || return 0  # skipped (deadline): nothing to bring back
    mkdir -p "$OUT/runs/$name"
    cp runs/"$name"/{progress.csv,config.json} "$OUT/runs/$name/" 2>/dev/null
    [ "${FETCH_POLICIES:-0}" = 1 ] && [ -f "runs/$name/policy.npz" ] && cp "runs/$name/policy.npz" "$OUT/runs/$name/"
    return 0
  }
  # PARALLEL=N: up to N runs at once on the one GPU (their compilations overlap on the CPU; the GPU time-slices
  # between the processes). Default 1: one after another.
  parallel=${PARALLEL:-1}
  running=0
  for phantom in ${PHANTOMS:-arch1 arch2}; do
    for seed in ${SEEDS:-0 1 2}; do
      name="${algo}_${phantom}_bca_s${seed}"
      [ "${STEPS:-600000}" != 600000 ] && name="${name}_$((${STEPS} / 1000))k"  # another budget: its own run
      name="${name}${TAG:+_$TAG}"  # TAG: runs with other EXTRA settings get their own names
      [ -f "runs/$name/policy.npz" ] && { echo "=== $name skipped: runs/$name/policy.npz exists" | tee -a "$log"; continue; }
      if [ "$parallel" -le 1 ]; then train_job "$name" "$phantom" "$seed"; continue; fi
      [ "$running" -ge "$parallel" ] && { wait -n; running=$((running - 1)); }
      train_job "$name" "$phantom" "$seed" &
      running=$((running + 1))
      sleep 2  # staggered starts: distinct log lines, and the first claims the kernel caches
    done
  done
  wait
  ;;
eval)
  export MUJOCO_GL=${MUJOCO_GL:-egl}
  # a run is evaluated once: its eval.json stays in runs/ on the machine (EVAL_AGAIN=1: evaluate it again)
  todo() { [ -f "$1/policy.npz" ] && { [ "${EVAL_AGAIN:-0}" = 1 ] || [ ! -f "$1/eval.json" ]; }; }
  for phantom in ${PHANTOMS:-arch2 arch1}; do
    # one batch per distinct env (config.json's env): runs of another preset or budget setting get their own batch
    declare -A batch=()
    for d in runs/*_"${phantom}"_bca_s*; do
      todo "$d" && batch[$(python -c 'import json, sys; from mjxcath.cli.runs import read_run; print(json.dumps(read_run(sys.argv[1]).env_label, sort_keys=True))' "$d" | md5sum | cut -c1-8)]+="$d "
    done
    for h in $(printf '%s\n' "${!batch[@]}" | sort); do
      read -ra srcs <<< "${batch[$h]}"
      tag="${phantom}_$h"
      mode=${EVAL_MODE:-deterministic}  # deterministic | both (sampled copies of the PPO runs beside them)
      run "${RUN_LIMIT:-400}" "eval_$tag" python scripts/evaluate.py "${srcs[@]}" --episodes "${EVAL_N:-100}" --out "$OUT/eval_$tag" --policy-mode "$mode"
      for d in "${srcs[@]}"; do
        n=$(basename "$d"); mkdir -p "$OUT/runs/$n"
        e="$OUT/eval_${tag}_$n"; [ -f "$e.json" ] || e="$OUT/eval_$tag"  # one policy in the batch: OUT itself
        [ -f "$e.json" ] && cp "$e.json" "$OUT/runs/$n/eval.json" && cp "$e.md" "$OUT/runs/$n/eval.md" && cp "$e.json" "$d/eval.json"
        [ -f "${e}_sampled.json" ] && cp "${e}_sampled.json" "$OUT/runs/$n/eval_sampled.json" && cp "${e}_sampled.md" "$OUT/runs/$n/eval_sampled.md"
        cp "$d"/{progress.csv,config.json} "$OUT/runs/$n/" 2>/dev/null
      done
    done
  done
  media=${MEDIA:-}
  if [ "$media" = auto ]; then  # the run whose success rate is nearest 50 %: likeliest to show a success and a failure
    media=$(python - <<'PY'
import glob, json, os
rates = [(json.load(open(p))["summary"]["success_rate"], os.path.basename(os.path.dirname(p)))
         for p in glob.glob(os.path.join("runs", "*", "eval.json"))]  # every run evaluated on this machine
print(max(((min(r, 100 - r), n) for r, n in rates if r > 0), default=(0, ""))[1])
PY
)
  fi
  if [ -n "$media" ] && [ -f "runs/$media/policy.npz" ]; then
    mkdir -p "$OUT/img"
    run "${RUN_LIMIT:-400}" "media_$media" python scripts/evaluate.py "runs/$media" --episodes "${MEDIA_EPISODES:-100}" --out "$OUT/img/${media}_media_eval" --media "$OUT/img/$media" --policy-mode "${MEDIA_MODE:-deterministic}"
  fi
  ;;
pack)
  files=$(cd "$OUT" && ls -A | grep -vx log)
  if [ -n "$files" ]; then
    (cd "$OUT" && tar czf /tmp/pack.tgz $files && rm -rf $files) && split -b 15M -d /tmp/pack.tgz "$OUT/pack.tgz.part" && rm -f /tmp/pack.tgz
  fi
  ;;
esac
ls -la "$OUT" >> "$log"
