"""How often the scripted expert reaches each arch's target: what a generalisation table can hope for, per arch.

    python scripts/expert_reach.py --out runs/reach                        # the 20 held-out arches, arch1, arch2
    python scripts/expert_reach.py --pool 32 --seed 0 --named --out runs/reach_train   # a training pool

For every arch (``--pool`` procedural arches drawn with ``--seed`` and ``--types``, as ``--env.arch-pool`` draws
them, then the registered ``--named`` arches) the scripted expert (``mjxcath.envs.expert``: it reads the
simulator and the arch's centerlines, which no policy sees) drives ``--episodes`` envs of that arch alone, from the
env's reset distribution, for one episode each of at most ``--max-steps`` control steps. An env of a pool, run on
arch k, is its own single-arch env (``tests/test_pool.py``), so these rates are the pool's per arch. An arch the
expert never reaches is not evidence that no policy can; one it reaches shows that its target can be reached.
Writes ``OUT/reach.json`` and ``OUT/reach.md``: per arch its type, success %, mean time to the target of the
successes and the wall time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

from mjxcath.cli import process


def first_episodes(env, expert, rng, num_envs: int, max_steps: int, chunk: int = 50):
    """``(success, steps)`` of each env's first episode under the expert (arrays of ``num_envs``): the success
    flag and the control steps it took (``max_steps`` if it never reached the target)."""
    import jax
    import jax.numpy as jnp

    from mjxcath.algos.acting import applied_action, batched_reset, batched_step

    act = jax.vmap(expert.act)

    @jax.jit
    def advance(carry):
        def body(c, _):
            state, memory, ended, won, steps = c
            wanted, memory = act(state, memory)
            nxt = batched_step(env, state, applied_action(env, wanted))
            live = ~ended
            won = won | (live & (nxt.metrics["success"] > 0))
            steps = steps + live.astype(jnp.int32)
            ended = ended | (nxt.done > 0)
            return (nxt, memory, ended, won, steps), None

        return jax.lax.scan(body, carry, None, length=chunk)[0]

    state = batched_reset(env, rng, num_envs)
    memory = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs, *jnp.shape(x))), expert.init())
    zeros = jnp.zeros(num_envs, bool)
    carry = (state, memory, zeros, zeros, jnp.zeros(num_envs, jnp.int32))
    for _ in range(-(-max_steps // chunk)):
        carry = advance(carry)
        if bool(jnp.all(carry[2])):
            break
    won, steps = np.asarray(carry[3]), np.asarray(carry[4])
    return won, np.minimum(steps, max_steps)


def table(rows: list[dict], episodes: int) -> str:
    lines = [
        f"| arch | type | success % ({episodes} episodes) | time to target (s), successes | wall (s) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        t = f"{r['time_to_target_s']:.2f}" if r["time_to_target_s"] is not None else "-"
        lines.append(f"| {r['arch']} | {r['type']} | {r['success_rate']:.0f} | {t} | {r['wall_s']:.0f} |")
    rates = np.array([r["success_rate"] for r in rows])
    lines.append(
        f"\nOver the {len(rows)} arches: mean {rates.mean():.0f} %, {(rates > 0).sum()} reached at least once, "
        f"{(rates >= 90).sum()} at >= 90 %."
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--pool", type=int, default=20, help="procedural arches (default 20; 0: none)")
    p.add_argument(
        "--seed", type=int, default=1000, help="seed of the arches (default 1000, the held-out pool)"
    )
    p.add_argument("--types", type=int, nargs="+", default=[1, 2], help="arch types (default 1 2)")
    p.add_argument(
        "--named", nargs="*", default=["arch1", "arch2"], help="registered arches after the pool's"
    )
    p.add_argument("--episodes", type=int, default=8, help="episodes per arch (default 8)")
    p.add_argument("--max-steps", type=int, default=2000, help="episode limit (default 2000, the paper's)")
    p.add_argument("--sim", default="nofluid_stiff", help="simulation preset (default nofluid_stiff)")
    p.add_argument("--reset-seed", type=int, default=0, help="seed of the resets (default 0)")
    args = p.parse_args(argv)
    if args.pool < 0 or args.episodes < 1 or args.max_steps < 1:
        raise SystemExit("expert_reach: --pool must be >= 0, --episodes and --max-steps >= 1")
    if not set(args.types) <= {1, 2, 3}:
        raise SystemExit(f"expert_reach: --types must be among 1 2 3, got {args.types}")
    if args.pool == 0 and not args.named:
        raise SystemExit("expert_reach: no arches (--pool 0 and no --named)")
    process.setup()

    import jax

    from mjxcath.envs.expert import ScriptedExpert
    from mjxcath.envs.navigation import CatheterNavigation, NavConfig
    from mjxcath.sim.phantoms import get_phantom
    from mjxcath.sim.phantoms.arch import arch_type
    from mjxcath.sim.pool import sample_arches, sample_pool_params

    arches = sample_arches(args.pool, args.seed, tuple(args.types)) if args.pool else []
    kinds = (
        [arch_type(x) for x in sample_pool_params(args.pool, args.seed, tuple(args.types))]
        if args.pool
        else []
    )
    arches += [get_phantom(name) for name in args.named]
    kinds += ["-"] * len(args.named)
    config = NavConfig(obs_type="state", sim=args.sim, max_episode_steps=args.max_steps)
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for i, arch in enumerate(arches):
        t0 = time.monotonic()
        env = CatheterNavigation(dataclasses.replace(config, num_envs=args.episodes), phantom=arch)
        won, steps = first_episodes(
            env, ScriptedExpert(env), jax.random.PRNGKey(args.reset_seed), args.episodes, args.max_steps
        )
        rate = 100.0 * won.mean()
        rows.append(
            {
                "arch": arch.name,
                "index": i,
                "type": kinds[i],
                "success_rate": rate,
                "time_to_target_s": float(steps[won].mean() * env.dt) if won.any() else None,
                "wall_s": time.monotonic() - t0,
            }
        )
        print(f"{arch.name}: {rate:.0f} % of {args.episodes} in {rows[-1]['wall_s']:.0f} s", flush=True)
    md = table(rows, args.episodes)
    command = "python scripts/expert_reach.py " + " ".join(argv if argv is not None else sys.argv[1:])
    with open(os.path.join(args.out, "reach.md"), "w") as f:
        f.write(md + f"\n\nCommand: `{command}`\n")
    with open(os.path.join(args.out, "reach.json"), "w") as f:
        json.dump({"command": command, "args": vars(args), "arches": rows}, f, indent=1)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
