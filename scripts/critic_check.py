"""The critic-calibration check along whole episodes: a run's value of its own policy (DDPG's first critic at
the policy's action, PPO's value network) against the Monte-Carlo discounted return-to-go of deterministic
evaluation episodes, step by step (``mjxcath.algos.evaluation.make_value_profile``).

``eval/critic_calibration`` in a run's ``progress.csv`` is this table's step-0 row. Where it is far off, the rows
after it say how: a value that lags the return by about the same amount everywhere is a critic that has not
caught up with an improving policy; one that is right near the target and wrong at the start has not carried
the success bonus back along the episode.

    python scripts/critic_check.py runs/ddpg_arch2_s0 --episodes 20 --max-steps 600 --every 20 \\
        --json runs/ddpg_arch2_s0/critic_check.json

The env is the run's evaluation env (no staggered starts, the evaluation episode cap); the episodes start from
the resets of ``--seed``; the checkpoint is the newest unless ``--step`` says which.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", help="a run folder with config.json and checkpoints/")
    p.add_argument("--episodes", type=int, default=20, help="parallel evaluation episodes (default 20)")
    p.add_argument("--max-steps", type=int, default=600, help="steps per episode at most (default 600)")
    p.add_argument("--every", type=int, default=20, help="a table row every this many steps (default 20)")
    p.add_argument("--step", type=int, default=None, help="the checkpoint's env step (default the newest)")
    p.add_argument("--seed", type=int, default=0, help="seed of the reset states (default 0)")
    p.add_argument("--json", default=None, help="also write the rows and the settings to this file")
    args = p.parse_args(argv)
    for name in ("episodes", "max_steps", "every"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    from mjxcath.cli import process

    process.setup()  # XLA flags on a CPU, quiet MuJoCo Warp
    import jax

    from mjxcath.algos import get_algo
    from mjxcath.algos.checkpoint import CheckpointError
    from mjxcath.algos.evaluation import make_value_profile, value_profile_table
    from mjxcath.algos.loop import make_policy_apply
    from mjxcath.cli.runs import make_env, read_run

    try:
        record = read_run(args.run_dir)
        nav = record.nav_config()
        algo = get_algo(record.algo)
        env = make_env(nav, record.probe, args.episodes)
        learner, ts = algo.restore_learner(args.run_dir, env, args.step)
    except (OSError, KeyError, TypeError, ValueError, CheckpointError) as exc:
        print(f"critic_check: cannot restore the run {args.run_dir}: {exc}", file=sys.stderr)
        return 2
    apply = make_policy_apply(learner.policy_network, learner.policy_output_size, env.action_size)
    profile = make_value_profile(env, apply, learner.value, args.episodes, args.max_steps, learner.discount)
    out = jax.device_get(profile(learner.policy_params(ts), jax.random.PRNGKey(args.seed), ts))
    rows = value_profile_table(out, args.every)
    ended = float((out["alive"][-1] == 0).mean())
    print(
        f"{args.run_dir}: {record.algo}, {args.episodes} episodes, {ended:.0%} ended within {args.max_steps} steps"
    )
    print(
        "| step | episodes running | value | return-to-go | value - return | calibration ± its standard error |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['step']:.0f} | {r['episodes']:.0f} | {r['value']:.3f} | {r['return_to_go']:.3f} "
            f"| {r['gap']:+.3f} | {r['calibration']:+.1%} ± {r['calibration_se']:.1%} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"run": args.run_dir, "settings": vars(args), "ended": ended, "rows": rows}, f, indent=1
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
