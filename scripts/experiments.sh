#!/usr/bin/env bash
# The experiments behind docs/RESULTS.md and docs/BENCHMARKS.md, for a machine with a GPU.
#   bash scripts/experiments.sh bench     # env throughput and the mass-matrix comparison beside mujoco.rollout
#   bash scripts/experiments.sh train     # ALGOS x PHANTOMS x SEEDS runs with the current defaults, one after another
#   bash scripts/experiments.sh eval      # every run: 100 evaluation episodes from the same resets, then Table III
#   bash scripts/experiments.sh ladder    # rungs 3-4 of the learning ladder (arch2, pixels), three runs side by side
# Settings (environment): RUNS (run folder, default runs), ALGOS (default "ddpg ppo"), PHANTOMS (default "arch1 arch2"),
# SEEDS (default "0 1 2"), STEPS (env steps per run, default 600000), ENVS (default 1024), EXTRA (more
# mjxcath-train flags), OUT (bench output folder, default results/bench_local), LIMIT (ladder: each run's
# wall-clock allowance in s, --time-limit-s; a stopped run goes on from its checkpoint when the ladder is run again),
# SEED (ladder: default 0), RUNGS (ladder: which of ddpg_asym_arch2 ddpg_pixels_arch2 ppo_pixels_arch2, default all).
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
ladder)
  # docs/RESULTS.md "The learning ladder", rungs 3 and 4 on arch2 (random initial rotation): DDPG with the
  # asymmetric critic (actor: pixels + proprioception, critic: state + proprioception), DDPG from pixels +
  # proprioception, PPO from pixels + proprioception; the three processes share one GPU, each allocating as it
  # goes. Then one batch of 100 evaluation episodes of 2,000 steps for all three, from the same resets (the
  # asymmetric actor needs only the pixels env).
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  mkdir -p "$RUNS"
  ddpg=(ddpg --num-envs 256 --total-steps 400000 --replay-ratio 0.125 --noise-std 0.3 --replay-size 300000
    --warmup-steps 5000 --learning-starts 5000 --eval-every 50000)
  rung() {
    local name=$1 limit=()
    shift
    [ -n "${LIMIT:-}" ] && limit=(--time-limit-s "$LIMIT")
    if [ -d "$RUNS/$name/checkpoints" ]; then
      mjxcath-train --resume "$RUNS/$name" --no-progress-bar "${limit[@]}"
    else
      mjxcath-train "$@" --env.phantom arch2 --eval-episodes 20 --eval-max-steps 600 --seed "${SEED:-0}" \
        --runs-dir "$RUNS" --name "$name" --no-progress-bar "${limit[@]}"
    fi > "$RUNS/$name.log" 2>&1
  }
  rungs=${RUNGS:-ddpg_asym_arch2 ddpg_pixels_arch2 ppo_pixels_arch2}
  for r in $rungs; do
    case $r in
    ddpg_asym_arch2)
      rung "$r" "${ddpg[@]}" --env.obs-type both --critic-network.obs-keys state proprio \
        --actor-network.obs-keys pixels proprio &
      ;;
    ddpg_pixels_arch2) rung "$r" "${ddpg[@]}" & ;;
    ppo_pixels_arch2) rung "$r" ppo --num-envs 1024 --total-steps 3000000 --eval-every 500000 & ;;
    *) echo "unknown rung $r" >&2 && exit 2 ;;
    esac
  done
  wait
  srcs=()
  for r in $rungs; do srcs+=("$RUNS/$r"); done
  mjxcath-eval "${srcs[@]}" --env.obs-type pixels --episodes 100 --out "$RUNS/ladder"
  ;;
*)
  sed -n 2,10p "$0"
  exit 2
  ;;
esac
