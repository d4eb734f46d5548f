"""Roll out a batch of navigation envs with a scripted push/rotate policy and print the metrics.

python scripts/rollout_demo.py                       # built-in test phantom, defaults for this machine
python scripts/rollout_demo.py --num-envs 1024 --catheter tiny --impl jax
"""

from __future__ import annotations

import argparse
import time

from mjxcath.cli.process import set_cpu_xla_flags


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=None, help="default: 1024 on GPU, 16 on CPU")
    p.add_argument("--steps", type=int, default=None, help="control steps (default: 200 on GPU, 30 on CPU)")
    p.add_argument("--phantom", default="tube")
    p.add_argument("--target", default=None)
    p.add_argument("--catheter", default=None, help="default: cathsim on GPU, tiny on CPU")
    p.add_argument("--physics", default=None, help="default: cathsim on GPU, cathsim_nofluid on CPU")
    p.add_argument("--impl", default=None, choices=[None, "jax", "warp"])
    args = p.parse_args()
    set_cpu_xla_flags()
    import jax
    import jax.numpy as jnp

    import mjxcath
    from mjxcath.algos.acting import batched_reset, batched_step

    gpu = jax.default_backend() == "gpu"
    if not gpu and (args.num_envs is None or args.catheter is None):
        print(
            "note: no GPU found; using a small CPU configuration (pass --num-envs/--catheter/--physics to change)"
        )
    n = args.num_envs or (1024 if gpu else 16)
    steps = args.steps or (200 if gpu else 30)
    env = mjxcath.make(
        "navigate",
        phantom=args.phantom,
        target=args.target,
        catheter=args.catheter or ("cathsim" if gpu else "tiny"),
        physics=args.physics or ("cathsim" if gpu else "cathsim_nofluid"),
        impl=args.impl,
        num_envs=n,
    )
    print(
        f"env: phantom={args.phantom} target={env.target_name} impl={env.impl} nv={env.mj_model.nv} envs={n}"
    )

    @jax.jit
    def rollout(state):
        def body(s, t):
            # push, then push while rotating back and forth: a fixed, non-learned probe policy
            rot = jnp.sin(0.05 * t)
            a = jnp.broadcast_to(jnp.array([0.5, 1.0]) * jnp.stack([1.0, rot]), (n, 2)).astype(jnp.float32)
            s = batched_step(env, s, a)
            return s, s.metrics

        return jax.lax.scan(body, state, jnp.arange(steps, dtype=jnp.float32))

    t0 = time.perf_counter()
    state = jax.jit(lambda k: batched_reset(env, k, n))(jax.random.PRNGKey(0))
    compiled = rollout.lower(state).compile()
    t1 = time.perf_counter()
    state, metrics = compiled(state)
    jax.block_until_ready(state.obs)
    t2 = time.perf_counter()
    print(
        f"compile {t1 - t0:.1f} s; {steps} steps x {n} envs in {t2 - t1:.2f} s = {steps * n / (t2 - t1):,.0f} control steps/s"
    )
    for k in sorted(metrics):
        v = metrics[k]
        print(
            f"  {k:20s} mean {float(v.mean()):10.4f}   last-step mean {float(v[-1].mean()):10.4f}   max {float(v.max()):10.4f}"
        )


if __name__ == "__main__":
    main()
