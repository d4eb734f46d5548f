"""``scripts/record_demos.py``: record the scripted expert (``mjxcath.envs.expert``) as demonstrations.

    python scripts/record_demos.py --env.phantom arch2 --num-envs 32 --num-steps 1500 --out demos/arch2.npz
    python scripts/record_demos.py --env.phantom arch2 --env.obs-type state --noise-std 0.2 --out demos/s.npz

Runs ``--num-envs`` envs for ``--num-steps`` control steps each (an ended episode starts the next at once) and
writes one demonstration file (``mjxcath.algos.demos``: the replay format; a pixel env's images as render
states). The file is what ``mjxcath-train ddpg --demos FILE`` seeds its replay with and ``scripts/train_bc.py``
fits; record it on the env the run trains on (``--env.*``: the training defaults unless given). Prints the
episodes that ended, how many reached the target and their mean time.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence

import tyro

from mjxcath.envs.expert import ExpertConfig
from mjxcath.envs.navigation import NavConfig


@dataclasses.dataclass(frozen=True)
class RecordArgs:
    """Record the scripted expert as demonstrations (``mjxcath.cli.demos``)."""

    out: str
    """The demonstration file to write (``.npz``)."""
    env: NavConfig = NavConfig()
    """The env (the training defaults: arch1, pixels; ``--env.phantom arch2``)."""
    expert: ExpertConfig = ExpertConfig()
    """The expert's gains and thresholds."""
    num_envs: int = 32
    """Envs recorded side by side (the file's env columns)."""
    num_steps: int = 1000
    """Control steps per env."""
    noise_std: float = 0.1
    """Std of the Gaussian noise on the executed action (the expert's own action is kept as the label)."""
    seed: int = 0
    """Seed of the resets and the noise."""

    def __post_init__(self) -> None:
        for name in ("num_envs", "num_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if not self.noise_std >= 0:
            raise ValueError(f"--noise-std must be >= 0, got {self.noise_std}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    from mjxcath.cli import checks, process

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = tyro.cli(RecordArgs, args=argv)
        checks.check_options(args.env, "env.")
        checks.check_env(args.env)
    except ValueError as exc:
        print(f"record_demos: {exc}", file=sys.stderr)
        return 2
    process.setup()

    import jax
    import numpy as np

    from mjxcath import provenance
    from mjxcath.algos import demos
    from mjxcath.algos.checkpoint import config_to_dict
    from mjxcath.envs import CatheterNavigation
    from mjxcath.envs.expert import ScriptedExpert

    env = CatheterNavigation(dataclasses.replace(args.env, num_envs=args.num_envs))
    expert = ScriptedExpert(env, args.expert)
    t0 = time.monotonic()
    rows = demos.record_expert(
        env,
        expert.act,
        expert.init(),
        jax.random.PRNGKey(args.seed),
        args.num_envs,
        args.num_steps,
        noise_std=args.noise_std,
    )
    wall = time.monotonic() - t0
    ended = int(np.sum(rows.done))
    won = int(np.sum(rows.extras["success"]))
    lengths = episode_lengths(rows)
    meta = {
        "env": config_to_dict(args.env),
        "source": "scripted expert (mjxcath.envs.expert)",
        "expert": config_to_dict(args.expert),
        "noise_std": args.noise_std,
        "seed": args.seed,
        "commit": provenance.commit(),
        "episodes_ended": ended,
        "episodes_successful": won,
    }
    if env.config.obs_type != "state":
        meta["stored_obs"] = demos.RENDER_STATE
    path = demos.save_demo(args.out, rows, meta)
    steps = args.num_envs * args.num_steps
    mean = f", {np.mean(lengths[1]) * env.dt:.2f} s to the target on average" if lengths[1].size else ""
    print(
        f"wrote {path}: {steps} steps ({args.num_envs} envs x {args.num_steps}) in {wall:.0f} s; {ended} episodes "
        f"ended, {won} at the target{mean}; {int(np.sum(demos.successful(rows)))} steps of successful episodes"
    )
    return 0


def episode_lengths(rows) -> tuple:
    """``(lengths of every ended episode, lengths of the successful ones)`` (control steps) of recorded rows
    ``(T, E)``; an env's first episode counts from step 0."""
    import numpy as np

    done, won = np.asarray(rows.done) > 0, np.asarray(rows.extras["success"]) > 0
    every, good = [], []
    for e in range(done.shape[1]):
        start = 0
        for t in np.flatnonzero(done[:, e]):
            every.append(t + 1 - start)
            if won[t, e]:
                good.append(t + 1 - start)
            start = t + 1
    return np.asarray(every), np.asarray(good)


if __name__ == "__main__":
    raise SystemExit(main())
