"""``scripts/train_bc.py``: behaviour cloning of demonstrations into a policy file (``mjxcath.algos.bc``).

    python scripts/train_bc.py demos/arch2.npz --out runs/bc_arch2
    mjxcath-eval runs/bc_arch2/policy.npz --episodes 20                        # how well the clone does alone
    mjxcath-train ddpg --env.phantom arch2 --init-actor runs/bc_arch2/policy.npz --demos demos/arch2.npz

Fits the actor network (``--bc.network.*``: DDPG's ``actor_network`` defaults, NatureCNN on the image beside
the proprioception) to the demonstrations' expert actions, over the steps of episodes that reached the target.
Writes ``OUT/policy.npz`` (the env it was recorded on in its meta, so ``mjxcath-eval`` rebuilds it),
``OUT/config.json`` (these arguments) and ``OUT/progress.csv`` (the loss every 100 steps).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from typing import Annotated

import tyro

from mjxcath.algos.bc import BCConfig


@dataclasses.dataclass(frozen=True)
class BCArgs:
    """Behaviour cloning of demonstrations (``mjxcath.cli.bc``)."""

    demos: Annotated[tuple[str, ...], tyro.conf.Positional]
    """Demonstration files or folders of them (``scripts/record_demos.py``, ``scripts/teleop.py --record``)."""
    out: str = "runs/bc"
    """Folder to write ``policy.npz``, ``config.json`` and ``progress.csv`` to."""
    bc: BCConfig = BCConfig()
    """Steps, batch, learning rate, network."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    from mjxcath.cli import checks, process

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = tyro.cli(BCArgs, args=argv)
        checks.check_options(args.bc, "bc.")
        if not args.demos:
            raise ValueError(
                "name the demonstration files or folders to fit (scripts/record_demos.py writes them)"
            )
        for path in args.demos:
            if not os.path.exists(path):
                raise ValueError(f"{path!r}: no such demonstration file or folder")
    except ValueError as exc:
        print(f"train_bc: {exc}", file=sys.stderr)
        return 2
    process.setup()

    import numpy as np

    from mjxcath.algos import acting, bc, demos
    from mjxcath.algos.checkpoint import config_from_dict, config_to_dict
    from mjxcath.algos.export import export_policy
    from mjxcath.envs import CatheterNavigation, NavConfig

    try:
        loaded = demos.load_demos(args.demos)
    except (OSError, ValueError) as exc:
        print(f"train_bc: {exc}", file=sys.stderr)
        return 2
    recorded = [m.get("env") for _, m in loaded]
    if not isinstance(recorded[0], dict):
        print("train_bc: the demonstrations do not record their env (meta['env'])", file=sys.stderr)
        return 2
    try:
        env = CatheterNavigation(dataclasses.replace(config_from_dict(NavConfig, recorded[0]), num_envs=1))
        for _, meta in loaded[1:]:
            demos.check_same_task(meta, env)
        obs, actions, meta = bc.dataset(loaded, args.bc.successful_only)
    except ValueError as exc:
        print(f"train_bc: {exc}", file=sys.stderr)
        return 2
    codec = acting.make_obs_codec(env, meta.get("stored_obs") == demos.RENDER_STATE)
    print(f"fitting {len(actions)} demonstration steps ({len(loaded)} files) for {args.bc.steps} steps")
    t0 = time.monotonic()
    params, history = bc.fit(args.bc, obs, actions, codec)
    wall = time.monotonic() - t0
    os.makedirs(args.out, exist_ok=True)
    policy = export_policy(
        os.path.join(args.out, "policy.npz"),
        args.bc.network,
        params,
        env.action_size,
        acting.example_obs(env),
        env=config_to_dict(env.config),
    )
    with open(os.path.join(args.out, "config.json"), "w") as f:
        json.dump(
            {"bc": config_to_dict(args.bc), "demos": list(args.demos), "steps_fitted": len(actions)},
            f,
            indent=1,
        )
    with open(os.path.join(args.out, "progress.csv"), "w") as f:
        f.write("step,loss,preact_abs\n")
        f.writelines(f"{h['step']},{h['loss']:.6g},{h['preact_abs']:.6g}\n" for h in history)
    print(
        f"wrote {policy} in {wall:.0f} s: action MSE {history[0]['loss']:.4f} at step {history[0]['step']}, "
        f"{history[-1]['loss']:.4f} at the end (mean |pre-tanh| {np.round(history[-1]['preact_abs'], 2)})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
