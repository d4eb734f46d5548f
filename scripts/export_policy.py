"""Export the deterministic policy of a training run to ``policy.npz`` (for ``mjxcath.numpy_policy``).

    python scripts/export_policy.py runs/ddpg_navigate_arch1_bca_s0 [--step 300000] [--out policy.npz]

Rebuilds the run's env from ``run_args.json``, restores the checkpoint (newest by default) through the
algorithm module's ``restore_policy(run_dir, env, step)`` and writes the file. Check it with ``--check``:
the numpy policy's actions on the env's first observation are compared with the JAX policy's.
"""

from __future__ import annotations

import sys as _sys

_sys.path.insert(0, __import__("os").path.dirname(__file__))
import argparse
import json
import os
import sys

from _xla_env import set_cpu_xla_flags  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Parse options and write the policy file."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: newest)")
    p.add_argument("--out", default=None, help="output file (default RUN_DIR/policy.npz)")
    p.add_argument("--check", action="store_true", help="compare NumpyPolicy with the JAX policy")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    set_cpu_xla_flags()

    import jax
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from train_mjx import RUN_ARGS_FILE, build_env

    from mjxcath.algos import get_algo
    from mjxcath.algos.export import export_policy
    from mjxcath.algos.networks import PolicyNetwork, deterministic_action
    from mjxcath.numpy_policy import NumpyPolicy

    with open(os.path.join(args.run_dir, "config.json")) as f:
        algo = json.load(f)["algo"]
    with open(os.path.join(args.run_dir, RUN_ARGS_FILE)) as f:
        run_args = json.load(f)
    module = get_algo(algo)
    if not hasattr(module, "restore_policy"):
        raise SystemExit(f"mjxcath.algos.{algo} has no restore_policy(run_dir, env, step); cannot export")
    env = build_env(run_args, 1)
    network, params, output_size = module.restore_policy(args.run_dir, env, args.step)
    obs = jax.tree.map(np.asarray, env.reset(jax.random.PRNGKey(0)).obs)
    out = export_policy(args.out or args.run_dir, network, params, env.action_size, obs, output_size)
    print(f"wrote {out}")
    if args.check:
        batch = jax.tree.map(lambda x: x[None], obs)
        ref = np.asarray(
            deterministic_action(PolicyNetwork(network, output_size).apply(params, batch), env.action_size)
        )
        got = NumpyPolicy(out)(batch)
        err = float(np.abs(ref - got).max())
        print(f"max |numpy - jax| = {err:.2e}")
        if err > 1e-5:
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
