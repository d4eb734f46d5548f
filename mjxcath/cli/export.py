"""``mjxcath-export``: write the deterministic policy of a training run to ``policy.npz`` (for
``mjxcath.numpy_policy``).

    mjxcath-export runs/ddpg_arch1_s0 [--step 300000] [--out policy.npz] [--check]

Rebuilds the run's env from its ``config.json``, restores the checkpoint (newest by default) through the
algorithm package's ``restore_policy(run_dir, env, step)`` and writes the file with the env's ``NavConfig`` in its
meta. ``--check`` compares the numpy policy's actions on the env's first observation with the JAX policy's. A run
without readable checkpoints, a missing ``--step`` or non-finite parameters end with one line saying so (the
newest checkpoint that cannot be read is skipped, with a message, for the one before it).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from typing import Annotated

import tyro

from mjxcath.cli import process
from mjxcath.cli.runs import make_env, read_run


@dataclasses.dataclass(frozen=True)
class ExportArgs:
    """Export the deterministic policy of a training run to policy.npz; see ``mjxcath.cli.export``."""

    run_dir: Annotated[tyro.conf.Positional[str], tyro.conf.arg(metavar="RUN_DIR")]
    """The run directory."""
    step: int | None = None
    """Checkpoint step (default: newest)."""
    out: str | None = None
    """Output file (default RUN_DIR/policy.npz)."""
    check: bool = False
    """Compare NumpyPolicy with the JAX policy on the env's first observation."""


def main(argv: Sequence[str] | None = None) -> int:
    """Parse options and write the policy file."""
    args = tyro.cli(ExportArgs, args=list(sys.argv[1:] if argv is None else argv))
    process.setup(gl="egl")

    import jax
    import numpy as np

    from mjxcath.algos import get_algo
    from mjxcath.algos.checkpoint import CheckpointError
    from mjxcath.algos.export import export_policy
    from mjxcath.algos.loop import env_record, make_policy_apply
    from mjxcath.numpy_policy import NumpyPolicy
    from mjxcath.policy_file import PolicyFileError

    try:
        record = read_run(args.run_dir)
        nav = record.nav_config()
        algo = get_algo(record.algo)
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"mjxcath-export: cannot read the run {args.run_dir}: {exc}") from None
    try:
        env = make_env(nav, record.probe, 1)
    except (KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"mjxcath-export: cannot build the env of {args.run_dir}: {exc}") from None
    try:
        network, params, output_size = algo.restore_policy(args.run_dir, env, args.step)
    except CheckpointError as exc:
        raise SystemExit(f"mjxcath-export: {exc}") from None
    obs = jax.tree.map(np.asarray, jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)
    try:
        out = export_policy(
            args.out or args.run_dir, network, params, env.action_size, obs, output_size, env=env_record(env)
        )
    except PolicyFileError as exc:
        raise SystemExit(f"mjxcath-export: {exc}") from None
    print(f"wrote {out}")
    if args.check:
        batch = jax.tree.map(lambda x: x[None], obs)
        ref = np.asarray(make_policy_apply(network, output_size, env.action_size)(params, batch))
        err = float(np.abs(ref - NumpyPolicy(out)(batch)).max())
        print(f"max |numpy - jax| = {err:.2e}")
        if err > 1e-5:
            return 1
    return 0
