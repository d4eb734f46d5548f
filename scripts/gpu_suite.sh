#!/usr/bin/env bash
# The GPU runs behind docs/BENCHMARKS.md and docs/RESULTS.md, one stage per call (each stage < 10 minutes).
#   bash scripts/gpu_suite.sh bench   # env throughput (test phantom): presets x batch sizes, state vs pixels, CPU baselines
#   bash scripts/gpu_suite.sh train1  # DDPG + PPO, arch1 / BCA, paper budget (600k env steps, 1024 envs)
#   bash scripts/gpu_suite.sh train2  # the same on arch2
# Logs and results go to $OUT (default ./out). Each job has its own time limit; a failing job is logged and the
# stage goes on.
set -u
OUT=${OUT:-out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
log="$OUT/log"
run() {  # run LIMIT_S NAME CMD...: time-limited job, warp's per-kernel "Module" lines filtered out
  local limit=$1 name=$2; shift 2
  echo "=== $name: $* ($(date +%T))" | tee -a "$log"
  timeout "$limit" "$@" 2>&1 | grep -v -e '^Module ' -e 'NaN or Inf found' | tee -a "$OUT/$name.log" | tail -n 40 >> "$log"
  echo "=== $name exit ${PIPESTATUS[0]} ($(date +%T))" | tee -a "$log"
}
commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
echo "commit $commit; $(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader)" | tee -a "$log"
case "${1:-bench}" in
bench)
  B=(python scripts/bench_env.py --phantom tube --markdown "$OUT/BENCH.md" --cpu-baseline)
  run 170 bench_exact "${B[@]}" --sim exact --batch-sizes 1024 4096 --steps 10 --cpu-steps 150 --json "$OUT/exact.json"
  run 170 bench_fast "${B[@]}" --sim nofluid_dt12 --batch-sizes 1024 4096 16384 --steps 20 --cpu-steps 600 --json "$OUT/fast.json"
  run 120 bench_fast_px python scripts/bench_env.py --phantom tube --markdown "$OUT/BENCH.md" --sim nofluid_dt12 --obs pixels --batch-sizes 4096 --steps 20 --json "$OUT/fast_px.json"
  ;;
train*)
  phantom=arch${1#train}
  common=(--phantom "$phantom" --target bca --obs-type pixels --num-envs 1024 --total-steps 600000 --sim "${SIM:-nofluid_dt12}" --no-progress-bar --eval-every "${EVAL_EVERY:-200000}")
  run "${DDPG_LIMIT:-420}" "ddpg_$phantom" python scripts/train_mjx.py --algo ddpg "${common[@]}" --updates-per-iteration 8 --env-kw njmax=2000 --name "ddpg_${phantom}_bca_s0"
  # policy.npz is ~20 MB: split it to come back through the 16 MiB-per-file limit
  split -b 15M -d "runs/ddpg_${phantom}_bca_s0/policy.npz" "$OUT/ddpg_${phantom}_policy.npz.part" 2>/dev/null
  [ "${SKIP_PPO:-0}" = 1 ] || run 280 "ppo_$phantom" python scripts/train_mjx.py --algo ppo "${common[@]}" --name "ppo_${phantom}_bca_s0"
  tar czf "$OUT/runs_$phantom.tgz" --exclude=checkpoints --exclude=tb --exclude=policy.npz runs 2>/dev/null
  ;;
esac
ls -la "$OUT" >> "$log"
