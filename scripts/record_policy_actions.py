"""Record a trained policy's actions in the env, for open-loop replay by the fidelity harness.

    python scripts/record_policy_actions.py results/ddpg_arch1_bca_s0_h200_njmax2000/policy.npz \
        --phantom arch1 --sim nofluid_stiff --episodes 2 --steps 150 --out results/policy_actions_arch1.npz
    python scripts/fidelity.py --actions results/policy_actions_arch1.npz --phantoms arch1 --presets ...

Episodes start without insertion noise (``insertion_noise=0``: the fidelity harness starts every preset from
``mj_resetData``), so a deterministic policy would repeat one episode: episode 0 is the policy's own actions, the
others add Gaussian noise of std ``noise`` to them (clipped to [-1, 1]). Writes ``actions`` (E, T, 2) float32 and
the settings used (JSON).
"""

from __future__ import annotations

import argparse
import json
import time

from mjxcath.cli.process import set_cpu_xla_flags


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="an exported policy.npz")
    ap.add_argument("--phantom", default="arch1")
    ap.add_argument("--target", default="bca")
    ap.add_argument("--sim", default="nofluid_stiff", help="preset the policy acts in while recording")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument(
        "--noise", type=float, default=0.1, help="action noise std of episodes 1, 2, ... (0: none)"
    )
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.steps < 1:
        ap.error("--episodes and --steps must be >= 1")
    set_cpu_xla_flags()
    import jax
    import jax.numpy as jnp
    import numpy as np

    import mjxcath
    from mjxcath.algos.acting import batched_reset, batched_step
    from mjxcath.eval import load_policy, obs_type_of

    apply, params, meta = load_policy(a.policy)
    obs_type = obs_type_of(meta)
    env = mjxcath.make(
        "navigate",
        phantom=a.phantom,
        target=a.target,
        obs_type=obs_type,
        sim=a.sim,
        num_envs=a.episodes,
        insertion_noise=0.0,
    )
    noise_std = jnp.where(jnp.arange(a.episodes) == 0, 0.0, a.noise)[:, None]

    @jax.jit
    def run(state: object) -> object:
        def body(carry: tuple[object, jax.Array], t: jax.Array) -> tuple[tuple[object, jax.Array], jax.Array]:
            s, key = carry
            key, k = jax.random.split(key)
            act = apply(params, s.obs)
            act = jnp.clip(act + noise_std * jax.random.normal(k, act.shape), -1.0, 1.0)
            return (batched_step(env, s, act), key), act

        return jax.lax.scan(body, (state, jax.random.PRNGKey(1)), jnp.arange(a.steps))[1]

    t0 = time.time()
    state = jax.jit(lambda k: batched_reset(env, k, a.episodes))(jax.random.PRNGKey(0))
    actions = np.asarray(run(state), np.float32).transpose(1, 0, 2)  # (E, T, 2)
    settings = {
        "policy": a.policy,
        "phantom": a.phantom,
        "target": a.target,
        "sim": a.sim,
        "steps": a.steps,
        "noise": a.noise,
        "impl": env.impl,
        "wall_s": time.time() - t0,
    }
    np.savez(a.out, actions=actions, settings=json.dumps(settings))
    print(json.dumps(settings), actions.shape)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
