"""Train DDPG or PPO on the catheter navigation env (or a probe env) with thousands of parallel envs.

    python scripts/train_mjx.py --algo ddpg --num-envs 1024 --phantom arch1 --target bca --total-steps 600000
    python scripts/train_mjx.py --algo ddpg --env pointmass --total-steps 200000 --batch-size 4096
    python scripts/train_mjx.py --resume runs/ddpg_arch1_bca_0

Script options (below) come first in ``--help``; every field of the algorithm's config (``DDPGConfig`` /
``PPOConfig``) is also settable: ``--gamma 0.98 --actor-network.hidden 512 512`` (``--algo ddpg --help``
lists them). Logs go to ``runs/<name>/`` (progress.csv, tb/, config.json, run_args.json, checkpoints/,
policy.npz). ``--resume RUN_DIR`` continues the run in RUN_DIR from its newest checkpoint with its saved
config and env settings, ending with the same parameters as an uninterrupted run.
On a CPU-only machine, ``--num-envs`` defaults to a small number (a notice is printed).
Data-parallel training on the local devices of one host: ``--num-devices N`` (a config field; default 1,
0 = all local devices) splits the env batch (``--num-envs`` must be divisible by N) across N devices with
JAX sharding (``mjxcath.algos.sharding``); checkpoints restore with any device count.
"""

from __future__ import annotations

import sys as _sys

_sys.path.insert(0, __import__("os").path.dirname(__file__))
import argparse
import dataclasses
import json
import os
import sys
from typing import Any

from _xla_env import set_cpu_xla_flags  # noqa: E402

CPU_NUM_ENVS = 4
CPU_TOTAL_STEPS = 512
CPU_EVAL_MAX_STEPS = 100
CPU_EVAL_EPISODES = 4
CPU_BATCH_SIZE = 32
CPU_UPDATES_PER_ITERATION = 1
RUN_ARGS_FILE = "run_args.json"
PROBES = ("bandit", "pointmass", "imageprobe")


def script_parser() -> argparse.ArgumentParser:
    """Options of the script itself (the algorithm config's options are parsed by tyro)."""
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter, add_help=False
    )
    p.add_argument("--algo", choices=("ddpg", "ppo"), default="ddpg")
    p.add_argument(
        "--env", default="navigate", help="navigate (mjxcath.make) or a probe: " + ", ".join(PROBES)
    )
    p.add_argument("--phantom", default="arch1", help="phantom name for --env navigate")
    p.add_argument("--target", default="bca", help="target site for --env navigate")
    p.add_argument(
        "--obs-type", default="pixels", help="state | pixels | both (navigate); pixels | dict (imageprobe)"
    )
    p.add_argument(
        "--sim",
        default=None,
        help="simulation preset for --env navigate (mjxcath.sim.presets.SIM_PRESETS; default: "
        "mjxcath.sim.presets.TRAINING_DEFAULT; `--sim exact` is CathSim's exact physics)",
    )
    p.add_argument(
        "--env-kw", action="append", default=[], metavar="KEY=JSON", help="extra env option, repeatable"
    )
    p.add_argument(
        "--num-envs", type=int, default=None, help="parallel envs (default: the config's; small on CPU)"
    )
    p.add_argument(
        "--total-steps", type=int, default=None, help="env steps (sets total_steps / num_timesteps)"
    )
    p.add_argument("--name", default=None, help="run name (default <algo>_<env>_<phantom>_<target>_s<seed>)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR")
    p.add_argument("--no-progress-bar", action="store_true")
    p.add_argument("-h", "--help", action="store_true")
    return p


def config_class(algo: str) -> type:
    """The algorithm's config dataclass (``CONFIG_CLASS`` of its module, or its ``<ALGO>Config``)."""
    from mjxcath.algos import get_algo

    module = get_algo(algo)
    return getattr(module, "CONFIG_CLASS", None) or getattr(module, f"{algo.upper()}Config")


def _set_steps(cfg: Any, num_envs: int | None, total_steps: int | None) -> Any:
    fields = {f.name for f in dataclasses.fields(cfg)}
    changes: dict[str, Any] = {}
    if num_envs is not None:
        changes["num_envs"] = num_envs
    if total_steps is not None:
        changes["total_steps" if "total_steps" in fields else "num_timesteps"] = total_steps
    return dataclasses.replace(cfg, **changes)


def _cpu_warmup(cfg: Any, total_steps: int) -> Any:
    """Shrink warm-up / learning-start steps that would not fit the short CPU default run."""
    changes = {
        f.name: min(getattr(cfg, f.name), total_steps // 4)
        for f in dataclasses.fields(cfg)
        if f.name in ("warmup_steps", "learning_starts")
    }
    names = {f.name for f in dataclasses.fields(cfg)}
    # a 2000-step evaluation episode takes minutes on a CPU: evaluate shorter episodes in the CPU default run
    if "eval_max_steps" in names:
        changes["eval_max_steps"] = min(cfg.eval_max_steps, CPU_EVAL_MAX_STEPS)
    if "eval_episodes" in names:
        changes["eval_episodes"] = min(cfg.eval_episodes, CPU_EVAL_EPISODES)
    # CNN updates on 1024 images take seconds each on a CPU: smaller batches, and log often enough to see progress
    if "batch_size" in names:
        changes["batch_size"] = min(cfg.batch_size, CPU_BATCH_SIZE)
    if "updates_per_iteration" in names:
        changes["updates_per_iteration"] = min(cfg.updates_per_iteration, CPU_UPDATES_PER_ITERATION)
    if "log_every" in names:
        changes["log_every"] = min(cfg.log_every, total_steps // 8)
    return dataclasses.replace(cfg, **changes)


def _eval_episodes(cfg: Any) -> int:
    return int(getattr(cfg, "eval_episodes", getattr(cfg, "num_eval_envs", 10)))


def build_env(run_args: dict[str, Any], num_envs: int) -> Any:
    """The env described by ``run_args`` (``env``, ``phantom``, ``target``, ``obs_type``, ``env_kw``)."""
    name = run_args["env"]
    kw = dict(run_args.get("env_kw", {}))
    if name in PROBES:
        from mjxcath.envs.probes import make_probe

        if name == "imageprobe":
            kw.setdefault(
                "obs_type", run_args["obs_type"] if run_args["obs_type"] in ("pixels", "dict") else "pixels"
            )
        return make_probe(name, **kw)
    import mjxcath

    return mjxcath.make(
        name,
        phantom=run_args["phantom"],
        target=run_args["target"],
        obs_type=run_args["obs_type"],
        num_envs=num_envs,
        **kw,
    )


def main(argv: list[str] | None = None) -> int:
    """Parse options, build envs, train (or resume), export ``policy.npz``."""
    argv = sys.argv[1:] if argv is None else argv
    set_cpu_xla_flags()
    os.environ.setdefault("MUJOCO_GL", "egl")
    args, rest = script_parser().parse_known_args(argv)

    import jax
    import tyro

    from mjxcath.algos import get_algo
    from mjxcath.algos.checkpoint import config_from_dict, latest_checkpoint
    from mjxcath.algos.logging import make_progress_fn

    if args.resume:
        run_dir = args.resume.rstrip("/")
        with open(os.path.join(run_dir, "config.json")) as f:
            saved = json.load(f)
        with open(os.path.join(run_dir, RUN_ARGS_FILE)) as f:
            run_args = json.load(f)
        algo = saved["algo"]
        cfg = config_from_dict(config_class(algo), saved["config"])
        print(f"resuming {run_dir} ({algo}) from checkpoint step {latest_checkpoint(run_dir)}")
    else:
        algo = args.algo
        cls = config_class(algo)
        if args.help:
            script_parser().print_help()
            print("\nAlgorithm options:")
        cfg = tyro.cli(cls, args=(["--help"] if args.help else rest), prog=f"train_mjx.py --algo {algo}")
        num_envs, total_steps = args.num_envs, args.total_steps
        if jax.default_backend() == "cpu" and num_envs is None:
            num_envs = min(CPU_NUM_ENVS, cfg.num_envs)
            if total_steps is None:
                total_steps = CPU_TOTAL_STEPS
                cfg = _cpu_warmup(cfg, total_steps)
            print(
                f"notice: no accelerator found; using --num-envs {num_envs} --total-steps "
                f"{total_steps or 'default'} (with the CPU default step count: batch size <= {CPU_BATCH_SIZE}, "
                f"<= {CPU_UPDATES_PER_ITERATION} DDPG update per iteration, "
                f"{CPU_EVAL_EPISODES} evaluation episodes capped at {CPU_EVAL_MAX_STEPS} steps; pass --num-envs / --total-steps to override)"
            )
        cfg = _set_steps(cfg, num_envs, total_steps)
        env_kw = {k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.env_kw)}
        if args.env == "navigate" and not {"sim", "physics", "catheter"} & set(env_kw):
            from mjxcath.sim.presets import TRAINING_DEFAULT

            env_kw["sim"] = args.sim or TRAINING_DEFAULT
        elif args.sim:
            env_kw["sim"] = args.sim
        run_args = {
            "env": args.env,
            "phantom": args.phantom,
            "target": args.target,
            "obs_type": args.obs_type,
            "env_kw": env_kw,
        }
        name = (
            args.name
            or f"{algo}_{args.env}"
            + (f"_{args.phantom}_{args.target}" if args.env == "navigate" else "")
            + f"_s{cfg.seed}"
        )
        run_dir = os.path.join(args.runs_dir, name)
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, RUN_ARGS_FILE), "w") as f:
            json.dump(run_args, f, indent=2)

    env = build_env(run_args, cfg.num_envs)
    n_eval = _eval_episodes(cfg)
    eval_env = build_env(run_args, n_eval) if n_eval > 0 else None  # 0: no evaluation during training
    total = int(getattr(cfg, "total_steps", getattr(cfg, "num_timesteps", 0)))
    start = (latest_checkpoint(run_dir) or 0) if args.resume else 0
    backend = jax.default_backend()
    print(f"{algo} on {run_args['env']}: {cfg.num_envs} envs, {total} env steps, backend {backend}")
    progress = make_progress_fn(run_dir, total, initial_step=start, progress_bar=not args.no_progress_bar)
    try:
        _, metrics = get_algo(algo).train(
            env, cfg, run_dir=run_dir, progress_fn=progress, eval_env=eval_env, resume=bool(args.resume)
        )
    finally:
        progress.close()
    shown = {k: round(v, 4) for k, v in metrics.items() if k.startswith("eval/") and not k.endswith("_std")}
    print(f"done: {run_dir}\n{json.dumps(shown, indent=1)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
