"""``mjxcath-train``: train DDPG or PPO on the catheter navigation env (or a probe env) with thousands of
parallel envs.

    mjxcath-train --num-envs 1024 --total-steps 600000 --seed 1                # DDPG (the default subcommand)
    mjxcath-train ppo --num-envs 1024 --clip-eps 0.1 --env.phantom arch2
    mjxcath-train --probe pointmass --total-steps 200000 --batch-size 4096
    mjxcath-train --resume runs/ddpg_arch1_s0 [--total-steps 1200000]

One config tree (``TrainArgs``): the algorithm's hyper-parameters as a subcommand (``ddpg`` | ``ppo``, their
fields at the top level: ``--gamma 0.98 --actor-network.hidden 512 512``), the env (``--env.phantom arch2
--env.sim exact``), the run settings (``LoopConfig``, at the top level: ``--num-envs``, ``--total-steps``,
``--seed``, ``--eval-every``, ...), and the run's own fields. ``mjxcath-train ppo --help`` lists them all.

A run lives in ``runs/<name>/`` (``mjxcath.cli.runs``): ``config.json`` (the whole tree), checkpoints,
``policy.npz``, ``progress.csv``, ``tb/``. ``--resume RUN_DIR`` continues a run from its newest checkpoint with
its recorded config, ending with the same parameters as an uninterrupted run; it takes a larger
``--total-steps`` to extend the run and ``--time-limit-s`` (a wall-clock allowance for this start: past it the run
stops at the next log boundary with a policy and a checkpoint) and refuses any other setting. A newest checkpoint that cannot be read is
skipped (and moved to ``checkpoints.corrupt/``) for the one before, with a message. Every option is checked before
anything is written (``check``); a run whose losses or parameters stop being finite stops with exit code 1 and
saves nothing from that state (``mjxcath.algos.guard``). docs/RELIABILITY.md lists every case. Without an accelerator, a run not given
``--num-envs`` is a CPU learning run from the state, short unless ``--total-steps`` says otherwise (``cpu_default``; a
notice says so). Data-parallel training
on the local devices of one host: ``--num-devices N`` (0 = all) splits the env batch across N devices.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
from collections.abc import Sequence
from typing import Annotated, Literal

import tyro

from mjxcath import provenance
from mjxcath.algos.checkpoint import config_from_dict, config_to_dict, latest_checkpoint
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.ddpg.config import DDPGConfig
from mjxcath.algos.ppo.config import PPOConfig
from mjxcath.cli import checks, process
from mjxcath.cli.runs import RunRecord, make_env, read_run, write_run
from mjxcath.envs import NavConfig

#: Subcommand name -> hyper-parameter class (the module ``mjxcath.algos.<name>`` trains it).
ALGOS: dict[str, type] = {"ddpg": DDPGConfig, "ppo": PPOConfig}
Probe = Literal["bandit", "pointmass", "imageprobe"]
AlgoConfig = Annotated[
    Annotated[DDPGConfig, tyro.conf.subcommand("ddpg")] | Annotated[PPOConfig, tyro.conf.subcommand("ppo")],
    tyro.conf.arg(name=""),
]
#: The env a run trains on by default: the paper's task (arch1, BCA), from pixels, with the training defaults.
TRAIN_ENV = NavConfig()
#: Flags ``--resume`` takes besides the run directory.
RESUME_FLAGS = ("--resume", "--total-steps", "--time-limit-s", "--progress-bar", "--no-progress-bar")
#: ``RESUME_FLAGS`` that take a value.
_VALUED = ("--resume", "--total-steps", "--time-limit-s")


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train DDPG or PPO on the catheter navigation env (or a probe env); see ``mjxcath.cli.train``."""

    algo: AlgoConfig = DDPGConfig()
    """The learner and its hyper-parameters: subcommand ``ddpg`` (default) or ``ppo``."""
    env: NavConfig = TRAIN_ENV
    """The navigation env (``--env.phantom arch2``, ``--env.sim exact``); ``num_envs`` is set from the run's."""
    loop: Annotated[LoopConfig, tyro.conf.OmitArgPrefixes] = LoopConfig()
    """Run settings: seed, budget, envs, devices, log/eval/checkpoint intervals."""
    probe: Probe | None = None
    """Train on a probe env with a known answer (``mjxcath.envs.probes``) instead of the navigation env."""
    name: str | None = None
    """Run name (default ``<algo>_<phantom>[_<target>]_s<seed>``, or ``<algo>_<probe>_s<seed>``)."""
    runs_dir: str = "runs"
    """Where run directories go."""
    resume: str | None = None
    """Continue the run in this directory with its recorded config (only ``--total-steps`` may be given, to
    extend it)."""
    overwrite: bool = False
    """Start a run whose directory exists again from scratch (its files are removed)."""
    progress_bar: bool = True
    """Show a progress bar."""

    @property
    def algo_name(self) -> str:
        """``ddpg`` or ``ppo``."""
        return next(name for name, cls in ALGOS.items() if isinstance(self.algo, cls))

    @property
    def run_name(self) -> str:
        """The run's name."""
        if self.name:
            return self.name
        where = (
            [self.probe]
            if self.probe
            else [self.env.phantom, *([self.env.target] if self.env.target else [])]
        )
        return "_".join([self.algo_name, *where, f"s{self.loop.seed}"])

    @property
    def run_dir(self) -> str:
        """The run's directory."""
        return self.resume.rstrip("/") if self.resume else os.path.join(self.runs_dir, self.run_name)

    def record(self) -> RunRecord:
        """What ``config.json`` keeps of the run."""
        env = None if self.probe else config_to_dict(self.env)
        return RunRecord(
            self.algo_name, config_to_dict(self.algo), config_to_dict(self.loop), env, self.probe
        )


def parse(argv: Sequence[str]) -> TrainArgs:
    """``TrainArgs`` from the command line (bad values exit with the field and its valid range named)."""
    return tyro.cli(TrainArgs, args=list(argv), config=(tyro.conf.CascadeSubcommandArgs,))


def _flag(token: str) -> str:
    """A command-line token's flag name, normalised (``--total_steps=5`` -> ``--total-steps``)."""
    return token.split("=", 1)[0].replace("_", "-")


def given_flags(argv: Sequence[str]) -> set[str]:
    """The flags written on the command line (values and subcommands left out)."""
    return {_flag(t) for t in argv if t.startswith("--")}


def _resume_extras(argv: Sequence[str]) -> list[str]:
    """What the command line gives besides ``RESUME_FLAGS``: other flags by name, subcommands as written."""
    extras, i = [], 0
    while i < len(argv):
        tok = argv[i]
        name = _flag(tok)
        if name in _VALUED:
            i += 1 if "=" in tok else 2  # and its value
            continue
        if (tok.startswith("-") and tok[1:2].isalpha() or tok.startswith("--")) and name not in RESUME_FLAGS:
            extras.append(name)
        elif tok in ALGOS:
            extras.append(tok)
        i += 1
    return extras


def resumed(args: TrainArgs, argv: Sequence[str]) -> TrainArgs:
    """The recorded ``TrainArgs`` of the run in ``args.resume``; a larger ``--total-steps`` extends it, and
    ``--time-limit-s`` gives this start its own allowance (else the recorded one holds)."""
    extras = _resume_extras(argv)
    if extras:
        raise SystemExit(
            f"mjxcath-train: --resume continues {args.resume} with the config it recorded; it takes only "
            f"--total-steps (to extend the run), --time-limit-s and --progress-bar/--no-progress-bar, not "
            f"{', '.join(extras)}"
        )
    run_dir = args.run_dir
    try:
        rec = read_run(run_dir)
        saved = TrainArgs(
            algo=config_from_dict(ALGOS[rec.algo], rec.config),
            env=rec.nav_config(),
            loop=config_from_dict(LoopConfig, rec.loop),
            probe=rec.probe,  # type: ignore[arg-type]
            name=os.path.basename(run_dir),
            runs_dir=os.path.dirname(run_dir),
            resume=run_dir,
            progress_bar=args.progress_bar,
        )
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"mjxcath-train: cannot resume {run_dir}: {exc}") from None
    if "--total-steps" in given_flags(argv):
        if args.loop.total_steps < saved.loop.total_steps:
            raise SystemExit(
                f"mjxcath-train: --total-steps {args.loop.total_steps} is below the run's "
                f"{saved.loop.total_steps}; a resumed run may only be extended"
            )
        saved = dataclasses.replace(
            saved, loop=dataclasses.replace(saved.loop, total_steps=args.loop.total_steps)
        )
    if "--time-limit-s" in given_flags(argv):
        saved = dataclasses.replace(
            saved, loop=dataclasses.replace(saved.loop, time_limit_s=args.loop.time_limit_s)
        )
    return saved


#: The CPU default run: a short learning run from state observations on MuJoCo C (``impl="c"``).
CPU_NUM_ENVS = 32
CPU_TOTAL_STEPS = 40_000
CPU_EVAL_EPISODES = 10
CPU_EVAL_MAX_STEPS = 300
CPU_ALGO = {"batch_size": 128, "replay_ratio": 0.5, "warmup_steps": 4_000, "learning_starts": 4_000}
#: What the end of a training run prints (the final evaluation).
SUMMARY = (
    "eval/success_rate",
    "eval/success_seconds",
    "eval/episode_reward",
    "eval/episode_length",
    "eval/distance",
    "eval/wall_force",
    "eval/head_outside_lumen_max",
    "eval/critic_calibration",
    "train/episode_reward",
)


def _not_given(values: dict[str, object], given: set[str]) -> dict[str, object]:
    """The entries of ``values`` whose flag (``--replay-ratio`` for ``replay_ratio``) is not in ``given``."""
    return {k: v for k, v in values.items() if "--" + k.replace("_", "-") not in given}


def cpu_default(args: TrainArgs, given: set[str]) -> TrainArgs:
    """The run of a machine without an accelerator when the user did not size its env batch (no ``--num-envs``):
    a short learning run that shows the reward moving within minutes. ``CPU_NUM_ENVS`` envs
    for ``CPU_TOTAL_STEPS`` env steps from state observations (rendering and CNN updates on 1024 images take
    seconds per step on a CPU) on MuJoCo C, DDPG's batch, replay ratio and warm-up (``CPU_ALGO``) or PPO's as
    configured, and a final evaluation of ``CPU_EVAL_EPISODES`` episodes of at most ``CPU_EVAL_MAX_STEPS`` steps.
    ``--total-steps`` alone sets the run's length and keeps the rest of this run (a longer CPU run from the state,
    not 1024 rendered envs at the GPU's settings). A value the user gave (``--replay-ratio``, ``--eval-episodes``,
    ``--env.obs-type``, ...) is kept. Prints a notice of what it chose."""
    import jax

    if jax.default_backend() != "cpu" or "--num-envs" in given:
        return args
    loop = dataclasses.replace(args.loop, num_envs=min(CPU_NUM_ENVS, args.loop.num_envs))
    algo, env = args.algo, args.env
    total = loop.total_steps if "--total-steps" in given else CPU_TOTAL_STEPS
    short_loop = {
        "total_steps": total,
        "log_every": min(loop.log_every, max(total // 10, 1)),
        "eval_every": 0,
        "eval_episodes": min(loop.eval_episodes, CPU_EVAL_EPISODES),
        "eval_max_steps": min(loop.eval_max_steps, CPU_EVAL_MAX_STEPS),
    }
    loop = dataclasses.replace(loop, **_not_given(short_loop, given))
    names = {f.name for f in dataclasses.fields(algo)}
    algo = dataclasses.replace(algo, **_not_given({k: CPU_ALGO[k] for k in CPU_ALGO if k in names}, given))
    if args.probe is None and not any(g.startswith("--env.obs-type") for g in given):
        env = dataclasses.replace(env, obs_type="state")
    print(
        f"notice: no accelerator found: --num-envs {loop.num_envs} --total-steps {loop.total_steps} "
        f"--env.obs-type {env.obs_type} (a learning run on MuJoCo C; evaluation at the end, "
        f"{loop.eval_episodes} episodes of <= {loop.eval_max_steps} steps); pass --num-envs to choose the run"
    )
    return dataclasses.replace(args, algo=algo, loop=loop, env=env)


def check(args: TrainArgs) -> None:
    """Everything about the options that can be checked before work starts (``ValueError`` naming the option):
    every number finite and in range (``checks.check_options``), the algorithm against the run settings, the
    run name, the env's phantom, target and sim preset, and the device count."""
    checks.check_options(args.algo)
    checks.check_options(args.loop)
    checks.check_options(args.env, "env.")
    args.algo.check_loop(args.loop)
    if not args.resume:  # a resumed run starts from its checkpoint, not from these files
        checks.check_files(args.algo)
    name = os.path.basename(args.run_dir)
    if not args.resume and (not name or name in (".", "..") or (args.name and os.sep in args.name)):
        raise ValueError(
            f"--name {args.name!r} must be a plain directory name (no {os.sep!r}, not '.' or '..')"
        )
    if args.probe is None:
        checks.check_env(args.env)
    check_devices(args.loop)


def check_start_files(args: TrainArgs, env) -> None:
    """What a new run starts from, read before anything is written: every ``--demos`` file is a demonstration
    recorded on this run's task, and the ``--init-actor`` policy has the run's policy network (one trained on
    another task is used, with a notice). Exits with one line naming the file and what differs."""
    from mjxcath.algos import bc, demos
    from mjxcath.policy_file import PolicyFileError, read_meta

    paths = getattr(args.algo, "demos", ())
    try:
        for path in demos.demo_files(paths) if paths else ():
            demos.check_same_task(demos.read_meta(path), env)
    except (OSError, ValueError) as exc:
        raise SystemExit(f"mjxcath-train: --demos: {exc}") from None
    actor = getattr(args.algo, "init_actor", None)
    if not actor:
        return
    network = args.algo.actor_network if args.algo_name == "ddpg" else args.algo.policy_network
    try:
        meta = read_meta(actor)
    except (OSError, PolicyFileError) as exc:
        raise SystemExit(f"mjxcath-train: --init-actor {actor}: {exc}") from None
    differ = bc.network_differences(meta, network)
    if differ:
        which = "--actor-network" if args.algo_name == "ddpg" else "--policy-network"
        raise SystemExit(
            f"mjxcath-train: --init-actor {actor}: its network differs from the run's {which} ({'; '.join(differ)})"
        )
    try:
        demos.check_same_task(meta, env, where="--init-actor policy")
    except ValueError as exc:
        print(f"notice: {exc}; starting from it all the same")


def check_devices(loop: LoopConfig) -> None:
    """``--num-devices`` names devices this machine has, and the env batch splits evenly across them."""
    if loop.num_devices != 1:
        from mjxcath.algos import sharding

        sharding.check_divisible(loop.num_envs, sharding.resolve_num_devices(loop.num_devices))


def _exists(run_dir: str) -> bool:
    return os.path.isdir(run_dir) and bool(os.listdir(run_dir))


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the config tree, build the envs, train (or resume), export ``policy.npz``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    process.setup(gl="egl")
    args = parse(argv)
    try:
        check_devices(args.loop)  # before the CPU default shrinks the env batch
        args = resumed(args, argv) if args.resume else cpu_default(args, given_flags(argv))
        check(args)
    except ValueError as exc:
        raise SystemExit(f"mjxcath-train: {exc}") from None
    if not args.resume and _exists(args.run_dir) and not args.overwrite:
        raise SystemExit(
            f"mjxcath-train: {args.run_dir} exists: --resume {args.run_dir} continues that run, --overwrite "
            "starts it again from scratch, --name gives this one another name"
        )

    import jax

    from mjxcath.algos import get_algo
    from mjxcath.algos.checkpoint import CheckpointError
    from mjxcath.algos.guard import NonFiniteError
    from mjxcath.algos.logging import make_progress_fn
    from mjxcath.algos.loop import StartError
    from mjxcath.policy_file import PolicyFileError

    # the envs first: nothing is written before the config and the env are known to work
    n_eval = args.loop.eval_episodes
    try:
        env = make_env(args.env, args.probe, args.loop.num_envs, training=True)
        eval_env = (
            make_env(args.env, args.probe, n_eval) if n_eval > 0 else None
        )  # 0: no evaluation in training
    except (KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"mjxcath-train: cannot build the env: {type(exc).__name__}: {exc}") from None
    run_dir = args.run_dir
    if not args.resume or latest_checkpoint(run_dir) is None:  # a new start reads these; a resume does not
        check_start_files(args, env)
    if not args.resume and os.path.isdir(run_dir):
        shutil.rmtree(run_dir)  # empty, or --overwrite
    write_run(run_dir, args.record())
    start = (latest_checkpoint(run_dir) or 0) if args.resume else 0
    provenance.record_start(run_dir, argv, start)
    keys = ("arch_pool", "arch_pool_seed", "arch_pool_extra") if args.env.pooled else ("phantom",)
    where = args.probe or json.dumps({k: getattr(args.env, k) for k in (*keys, "target", "sim")})
    print(
        ("resuming " if args.resume else "")
        + f"{run_dir}: {args.algo_name} on {where}, {args.loop.num_envs} envs, {args.loop.total_steps} env steps"
        + (f" from step {start}" if start else "")
        + f", backend {jax.default_backend()}"
    )
    progress = make_progress_fn(
        run_dir, args.loop.total_steps, initial_step=start, progress_bar=args.progress_bar
    )
    try:
        _, metrics = get_algo(args.algo_name).train(
            env,
            args.algo,
            args.loop,
            run_dir=run_dir,
            progress_fn=progress,
            eval_env=eval_env,
            resume=bool(args.resume),
        )
    except (NonFiniteError, CheckpointError, PolicyFileError, StartError) as exc:
        raise SystemExit(f"mjxcath-train: {exc}") from None
    finally:
        progress.close()
    # a metric without a value (no training episode ended in the last report, no successful episode) is left out
    shown = {k: round(metrics[k], 4) for k in SUMMARY if k in metrics and math.isfinite(metrics[k])}
    if metrics.get("loop/time_limited"):
        print(
            f"stopped at the time limit ({args.loop.time_limit_s:g} s) after {int(metrics['loop/env_steps'])} of "
            f"{args.loop.total_steps} env steps; policy.npz holds that policy, `mjxcath-train --resume {run_dir}` "
            "goes on"
        )
    print(f"done: {run_dir} (every metric: {run_dir}/progress.csv)\n{json.dumps(shown, indent=1)}")
    return 0
