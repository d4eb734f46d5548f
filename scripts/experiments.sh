#!/usr/bin/env bash
# The experiments behind docs/RESULTS.md and docs/BENCHMARKS.md, for a machine with a GPU.
#   bash scripts/experiments.sh bench     # env throughput and the mass-matrix comparison beside mujoco.rollout
#   bash scripts/experiments.sh train     # ALGOS x PHANTOMS x SEEDS runs with the current defaults, one after another
#   bash scripts/experiments.sh eval      # every run: 100 evaluation episodes from the same resets, then Table III
#   bash scripts/experiments.sh ladder    # the pixel rungs of the learning ladder, side by side on one GPU
#   bash scripts/experiments.sh generalise  # DDPG and PPO on a pool of sampled arches, then held-out arches
# Settings (environment): RUNS (run folder, default runs), ALGOS (default "ddpg ppo"), PHANTOMS (default "arch1 arch2"),
# SEEDS (default "0 1 2"), STEPS (env steps per run, default 600000), ENVS (default 1024), EXTRA (more
# mjxcath-train flags; ladder: added to each new run, e.g. EXTRA="--tau 0.02" for DDPG rungs), OUT (bench output
# folder, default results/bench_local), LIMIT (ladder: each run's
# wall-clock allowance in s, --time-limit-s; a stopped run goes on from its checkpoint when the ladder is run again),
# SEED (ladder: default 0), RUNGS (ladder: NAME or NAME:SEED tokens, see below; default
# "ddpg_asym_arch2 ddpg_pixels_arch2 ppo_pixels_arch2"), ARCHES (pool rungs: sampled training arches, default 32),
# GEN_RUNS (generalise: more runs to evaluate on the held-out arches, e.g. the single-arch ladder runs), EVAL (ladder:
# 0 = train only, no 100-episode evaluation, table or critic check), TRAIN (ladder: 0 = evaluate and check the runs
# as they are, no training).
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
  # docs/RESULTS.md "The learning ladder": pixel runs side by side on one GPU, each allocating as it goes. RUNGS lists
  # NAME or NAME:SEED (run folder NAME, or NAME_sSEED), NAME one of ddpg_pixels_PHANTOM (DDPG from pixels +
  # proprioception, 256 envs; on the pool the built-in defaults, 1024 envs), ddpg_asym_PHANTOM (the same with the critic
  # on the state + proprioception), ppo_pixels_PHANTOM (PPO, 1024 envs), ddpg_demos_PHANTOM (ddpg_pixels_PHANTOM started
  # from the scripted expert's demonstrations and a behaviour-cloned actor: docs/RESULTS.md "Demonstrations and
  # behaviour cloning"), ppo_demos_PHANTOM (PPO from pixels, 256 envs, started from the same clone with a value warm-up:
  # docs/RESULTS.md rung 2f; PHANTOM may be pool: the expert follows each episode's arch) and main (the README's
  # main job: `mjxcath-train --num-envs 1024`, the built-in defaults) and ablate_WHAT_PHANTOM (ddpg_pixels_PHANTOM to
  # 100k env steps with one change WHAT of the recipe, below).
  # PHANTOM "pool": a pool of ARCHES procedural arches (seed 0, Types I and II), one drawn at every reset. Then, per
  # phantom, one batch of 100 evaluation episodes of 2,000 steps for its runs, from the same resets (each run's
  # eval.json / eval.md; the asymmetric actor needs only the pixels env; pool runs: `generalise` evaluates them),
  # their rows in RUNS/ladder_PHANTOM.md (scripts/table3.py), and scripts/critic_check.py on each run.
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  mkdir -p "$RUNS/demos"
  ddpg=(ddpg --num-envs 256 --total-steps 400000 --replay-ratio 0.125 --noise-std 0.3 --replay-size 300000
    --warmup-steps 5000 --learning-starts 5000 --eval-every 50000 --eval-episodes 20 --eval-max-steps 600)
  rung() {
    local name=$1 seed=$2 limit=()
    shift 2
    [ -n "${LIMIT:-}" ] && limit=(--time-limit-s "$LIMIT")
    if [ -d "$RUNS/$name/checkpoints" ]; then
      mjxcath-train --resume "$RUNS/$name" --no-progress-bar "${limit[@]}"
    else
      # shellcheck disable=SC2086
      mjxcath-train "$@" ${EXTRA:-} --seed "$seed" --runs-dir "$RUNS" --name "$name" --no-progress-bar "${limit[@]}"
    fi > "$RUNS/$name.log" 2>&1
  }
  envflags() {  # the env of a phantom name; "pool": the training pool
    if [ "$1" = pool ]; then echo "--env.arch-pool ${ARCHES:-32} --env.arch-pool-seed 0"; else echo "--env.phantom $1"; fi
  }
  declare -A groups=()
  for token in ${RUNGS:-ddpg_asym_arch2 ddpg_pixels_arch2 ppo_pixels_arch2}; do
    r=${token%%:*} seed=${SEED:-0} name=${token%%:*}
    [[ $token == *:* ]] && seed=${token#*:} name="${r}_s${token#*:}"
    phantom=${r##*_}
    [ "$r" = main ] && phantom=arch1  # the training default
    case $r in  # a misspelt rung is named as such, also where nothing is trained (TRAIN=0)
    main | ddpg_asym_* | ddpg_pixels_* | ablate_* | ddpg_demos_* | ppo_demos_* | ppo_pixels_*) ;;
    *) echo "unknown rung $r (main ddpg_asym_P ddpg_pixels_P ablate_WHAT_P ddpg_demos_P ppo_demos_P ppo_pixels_P)" >&2 && exit 2 ;;
    esac
    groups[$phantom]+=" $RUNS/$name"
    if [ "${TRAIN:-1}" = 0 ]; then  # TRAIN=0: evaluate the runs as they are
      [ -f "$RUNS/$name/policy.npz" ] || { echo "TRAIN=0: $RUNS/$name has no policy.npz to evaluate" >&2 && exit 2; }
      continue
    fi
    case $r in
    main) rung "$name" "$seed" ddpg --num-envs 1024 & ;;
    ddpg_asym_*)
      # shellcheck disable=SC2046
      rung "$name" "$seed" "${ddpg[@]}" $(envflags "$phantom") --env.obs-type both \
        --critic-network.obs-keys state proprio --actor-network.obs-keys pixels proprio &
      ;;
    # the pool: the built-in defaults (1024 envs, 300k env steps), as docs/RESULTS.md "Across arches" ran it
    # shellcheck disable=SC2046
    ddpg_pixels_pool) rung "$name" "$seed" ddpg --num-envs 1024 $(envflags pool) & ;;
    # shellcheck disable=SC2046
    ddpg_pixels_*) rung "$name" "$seed" "${ddpg[@]}" $(envflags "$phantom") & ;;
    ablate_*)
      # docs/RESULTS.md "Why each change matters": ddpg_pixels_PHANTOM to 100k env steps with one change of the
      # recipe, compared at the in-training evaluations (50k, 100k); "recipe" is the rung itself
      what=${r#ablate_} && what=${what%_*}
      case $what in
      recipe) change=() ;;
      noshaping) change=(--env.shaping 0) ;;                                   # eq. (1) alone as the training reward
      paperupdates) change=(--replay-ratio 0.0078125) ;;                       # the paper's 8 updates per 1024 env steps
      longepisodes) change=(--env.train-episode-steps 2000 --env.no-stagger-starts) ;;  # no cap, all start together
      notd3) change=(--target-noise 0 --no-twin-critics) ;;                    # neither TD3 piece
      noproprio) change=(--env.no-proprio) ;;                                  # the image alone
      noaugment) change=(--augment-shift 0) ;;                                 # no random-shift augmentation
      *) echo "unknown ablation $what (recipe noshaping paperupdates longepisodes notd3 noproprio noaugment)" >&2 && exit 2 ;;
      esac
      # shellcheck disable=SC2046
      rung "$name" "$seed" "${ddpg[@]}" $(envflags "$phantom") --total-steps 100000 "${change[@]}" &
      ;;
    ddpg_demos_* | ppo_demos_*)
      # the scripted expert's demonstrations (recorded once per phantom), behaviour cloning on them, then from
      # pixels DDPG started from both (its actor from the clone, its replay from the demonstrations) or PPO
      # started from the clone, its value learning alone for the first 100k env steps (docs/RESULTS.md rung 2f:
      # the same from the state)
      demo="$RUNS/demos/$phantom.npz" clone="$RUNS/bc_$phantom"
      (
        exec 9> "$RUNS/demos_$phantom.lock" && flock 9  # one recording and one clone per phantom, however many seeds
        # shellcheck disable=SC2046
        [ -f "$demo" ] || python scripts/record_demos.py $(envflags "$phantom") --num-envs 256 --num-steps 600 \
          --out "$demo" > "$RUNS/demos_$phantom.log" 2>&1
        [ -f "$clone/policy.npz" ] || python scripts/train_bc.py "$demo" --out "$clone" > "$clone.log" 2>&1
        flock -u 9
        # shellcheck disable=SC2046
        if [[ $r == ddpg_* ]]; then
          rung "$name" "$seed" "${ddpg[@]}" $(envflags "$phantom") --warmup-steps 0 \
            --init-actor "$clone/policy.npz" --demos "$demo"
        else
          rung "$name" "$seed" ppo $(envflags "$phantom") --num-envs 256 --total-steps 1000000 \
            --init-actor "$clone/policy.npz" --no-normalize-observations --init-noise-std 0.3 \
            --learning-rate 1e-4 --reward-normalization --value-network.init orthogonal \
            --value-network.head-init-scale 1.0 --value-warmup-steps 100000 --eval-every 200000 \
            --eval-episodes 20 --eval-max-steps 600
        fi
      ) &
      ;;
    ppo_pixels_*)
      # shellcheck disable=SC2046
      rung "$name" "$seed" ppo $(envflags "$phantom") --num-envs 1024 --total-steps 3000000 --eval-every 500000 \
        --eval-episodes 20 --eval-max-steps 600 &
      ;;
    esac
  done
  wait
  [ "${EVAL:-1}" = 0 ] && exit 0  # EVAL=0: training only (the ablations are read from their in-training evaluations)
  for phantom in "${!groups[@]}"; do
    [ "$phantom" = pool ] && continue  # `generalise` evaluates the pool runs
    # shellcheck disable=SC2086
    mjxcath-eval ${groups[$phantom]} --env.phantom "$phantom" --env.obs-type pixels --episodes 100 &  # RUN/eval.*
  done
  wait
  for phantom in "${!groups[@]}"; do  # the rows of this call's runs side by side, Table III's columns
    [ "$phantom" = pool ] && continue
    # shellcheck disable=SC2086
    python scripts/table3.py ${groups[$phantom]} --out "$RUNS/ladder_$phantom"
  done
  # the critic-calibration check along whole episodes, from each run's last checkpoint
  for phantom in "${!groups[@]}"; do
    for run in ${groups[$phantom]}; do
      python scripts/critic_check.py "$run" --episodes 100 --max-steps 600 --json "$run/critic_check.json" \
        > "$run/critic_check.md" 2> "$run/critic_check.log" &
    done
  done
  wait
  ;;
generalise)
  # docs/RESULTS.md "Across arches": DDPG (seeds 0 and 1) and PPO from pixels on a pool of ARCHES sampled arches
  # (the ladder's ddpg_pixels_pool and ppo_demos_pool rungs: PPO from the clone of the scripted expert's
  # demonstrations on the pool, as rung 4d on arch2; runs stopped earlier go on from their checkpoints),
  # then each of them and of GEN_RUNS on 20 held-out arches (seed 1000) and on arch1 / arch2
  # (scripts/generalisation.py: success per arch), beside the scripted expert on the same arches
  # (scripts/expert_reach.py's committed reach.json: the expert does not depend on the observation)
  RUNGS="ddpg_pixels_pool ddpg_pixels_pool:1 ppo_demos_pool" bash "$0" ladder
  # shellcheck disable=SC2086
  python scripts/generalisation.py "$RUNS/ddpg_pixels_pool" "$RUNS/ddpg_pixels_pool_s1" "$RUNS/ppo_demos_pool" \
    ${GEN_RUNS:-} --episodes 100 --reach results/generalisation_state_cpu/reach.json --out "$RUNS/generalisation"
  ;;
*)
  sed -n 2,13p "$0"
  exit 2
  ;;
esac
