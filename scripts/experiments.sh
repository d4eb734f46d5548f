#!/usr/bin/env bash
# The experiments behind docs/RESULTS.md and docs/BENCHMARKS.md, for a machine with a GPU.
#   bash scripts/experiments.sh bench     # env throughput and the mass-matrix comparison beside mujoco.rollout
#   bash scripts/experiments.sh train     # ALGOS x PHANTOMS x SEEDS runs with the current defaults, one after another
#   bash scripts/experiments.sh eval      # every run: 100 evaluation episodes from the same resets, then Table III
# Settings (environment): RUNS (run folder, default runs), ALGOS (default "ddpg ppo"), PHANTOMS (default "arch1 arch2"),
# SEEDS (default "0 1 2"), STEPS (env steps per run, default 600000), ENVS (default 1024), EXTRA (more
# mjxcath-train flags), OUT (bench output folder, default results/bench_local).
set -euo pipefail
RUNS=${RUNS:-runs}
export PYTHONUNBUFFERED=1
case "${1:-}" in
bench)
  out=${OUT:-results/bench_local}
  mkdir -p "$out"
  python scripts/bench_env.py --impl warp --batch-sizes 1024 4096 --obs pixels --steps 10 \
    --json "$out/bench_warp_pixels.json" --markdown "$out/BENCH_WARP.md"
  python scripts/bench_factor.py --out "$out" --sims nofluid_stiff stiff_euler links42 exact --batch-sizes 4096
  ;;
train)
  for algo in ${ALGOS:-ddpg ppo}; do
    for phantom in ${PHANTOMS:-arch1 arch2}; do
      for seed in ${SEEDS:-0 1 2}; do
        name="${algo}_${phantom}_s${seed}"
        if [ -f "$RUNS/$name/policy.npz" ]; then echo "$name: done"; continue; fi
        resume=()
        [ -d "$RUNS/$name/checkpoints" ] && resume=(--resume "$RUNS/$name")  # an interrupted run goes on
        if [ ${#resume[@]} -gt 0 ]; then
          mjxcath-train "${resume[@]}" --no-progress-bar
        else
          mjxcath-train "$algo" --env.phantom "$phantom" --num-envs "${ENVS:-1024}" --total-steps "${STEPS:-600000}" \
            --seed "$seed" --eval-episodes 0 --runs-dir "$RUNS" --name "$name" --no-progress-bar ${EXTRA:-}
        fi
      done
    done
  done
  ;;
eval)
  for phantom in ${PHANTOMS:-arch1 arch2}; do
    srcs=$(ls -d "$RUNS"/*_"$phantom"_s* 2> /dev/null || true)
    [ -n "$srcs" ] || continue
    # policies of one env in one batch, each from the same 100 reset keys
    mjxcath-eval $srcs --episodes 100  # each run's eval.json / eval.md
  done
  python scripts/table3.py "$RUNS"/*_s* --out "$RUNS/table3"
  ;;
*)
  sed -n 2,8p "$0"
  exit 2
  ;;
esac
