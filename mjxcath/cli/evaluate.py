"""``mjxcath-eval``: evaluate trained policies like the paper's Table III (10 seeded episodes, run in one batch).

    mjxcath-eval runs/ddpg_arch1_s0 --episodes 10 --out results/eval_ddpg_arch1 --media docs/img/ddpg_arch1
    mjxcath-eval some/policy.npz --env.phantom arch2 --env.sim nofluid_dt12 --env.njmax 2000
    mjxcath-eval runs/ddpg_arch2_s0 runs/ddpg_arch2_s1 runs/ppo_arch2_s0 --episodes 100

SOURCE: a run directory (its ``policy.npz``; algo and env from its ``config.json``) or a ``policy.npz``. The env
is the one the policy was trained on, as ``policy.npz`` records it (else the run's ``config.json``; a bare policy
file without one: the training default, ``mjxcath.cli.train.TRAIN_ENV``); ``--env.<field> VALUE`` flags
(``NavConfig`` fields) override it, and a line says which env each source is evaluated on and what the flags
changed. Everything is checked before any env is built: the options (``--episodes``, ``--max-steps``, ``--chunk``,
... >= 1), each policy file (readable, finite, its parameters fitting its network in one forward pass), the env
config (phantom, target and sim preset exist) and the policy's observation shapes against the env config's.
Writes ``OUT.json`` (per-episode numbers, summary, command, wall time) and ``OUT.md`` (Table III layout); OUT
defaults to SOURCE_DIR/eval (``scripts/table3.py`` reads a run's ``eval.json``).
Several sources of one env are evaluated in one batch of sources x episodes envs, each policy in its own copy of
the same reset states (a 2000-step evaluation is latency-bound: 3 policies took 173 s on an H100, one 127 s); each
source gets its own OUT (``--out OUT`` gives ``OUT_<run name>`` each and a combined ``OUT.md``). GPU execution is
not bitwise reproducible: episodes of one policy can end differently in another batch (docs/RESULTS.md).
The paper's evaluation acts with the deterministic policy (DDPG's actor, PPO's ``tanh(mean)``). ``--policy-mode
sampled`` acts with draws from a PPO policy's tanh-Gaussian instead (as it acted while training; DDPG has no
distribution and is refused); ``--policy-mode both`` adds, for every source with a distribution, a sampled copy
to the batch beside the deterministic one, written to ``OUT_<name>_sampled`` (one batch, the same reset states).
With ``--media PREFIX`` it records the agent's pixel observations and writes, for the first successful and the
first failed episode, ``PREFIX_<success|failure>_strip.png`` (frames with their time), ``PREFIX_<...>.gif`` and,
when MuJoCo's offscreen renderer works, ``PREFIX_<...>_3d.png`` (an oblique 3-D view of the same episode).
Metric definitions: ``mjxcath/eval/metrics.py``.
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import sys
import time
from collections.abc import Sequence
from typing import Annotated, Any, Literal

import tyro

from mjxcath.cli import process

# MuJoCo picks its offscreen GL backend when it is first imported (below, through the env modules), so the
# evaluation's default, OSMesa (software GL: any machine, GPU or not), is set here; a user's MUJOCO_GL wins
process.set_gl("osmesa")

from mjxcath.cli import checks
from mjxcath.cli.eval_output import source_label, write_result
from mjxcath.cli.runs import RunRecord, make_env, nav_config_from, read_run
from mjxcath.cli.train import TRAIN_ENV
from mjxcath.envs import NavConfig
from mjxcath.extras import check_extra
from mjxcath.fileio import atomic_open
from mjxcath.policy_file import PolicyFileError
from mjxcath.provenance import commit as git_commit

PROG = "mjxcath-eval"
ARCH_NAMES = {"arch1": "I", "arch2": "II"}
MODES = {"deterministic": ("deterministic",), "sampled": ("sampled",), "both": ("deterministic", "sampled")}


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """Evaluate trained policies like the paper's Table III; see ``mjxcath.cli.evaluate``."""

    source: Annotated[tyro.conf.Positional[tuple[str, ...]], tyro.conf.arg(metavar="SOURCE")]
    """Run directories or policy.npz files; several sources of one env are evaluated in one batch (policy k in
    its own copy of the same --episodes reset states)."""
    episodes: int = 10
    """Episodes, run in parallel (paper: 10)."""
    max_steps: int | None = None
    """Step limit (default: the env's max_episode_steps)."""
    seed: int = 0
    """Seed of the episodes' resets (and of sampled actions)."""
    policy_mode: Literal["deterministic", "sampled", "both"] = "deterministic"
    """Deterministic action (paper), samples of a PPO policy's action distribution, or both in one batch (sampled
    copies only for sources that have a distribution)."""
    chunk: int = 50
    """Steps per jitted chunk."""
    arches_at_random: bool = False
    """On a phantom pool, draw each episode's arch at random (as in training) instead of covering the pool in
    turn (episode i on arch i mod the pool size: every arch gets the same number of episodes, within one)."""
    env: NavConfig = TRAIN_ENV
    """Env overrides: only the ``--env.<field>`` flags given change the policy's own env."""
    algo: str | None = None
    """Algo label (default: the run's algo, else 'policy')."""
    out: str | None = None
    """Output prefix for .json/.md (default SOURCE_DIR/eval; with several sources OUT_<name> each, and OUT.md
    with all rows)."""
    media: str | None = None
    """Prefix of filmstrip/GIF/3-D pictures (records frames)."""
    strip_frames: int = 6
    """Frames per filmstrip."""
    gif_frames: int = 120
    """Frames at most in a GIF (subsampled)."""
    no_3d: bool = False
    """Skip the MuJoCo 3-D filmstrip."""
    save_traj: str | None = None
    """npz of the pictured episodes' frames/qpos/head (re-rendering)."""
    note: str = ""
    """Free text written into the Markdown file."""

    def __post_init__(self) -> None:
        for name in ("episodes", "chunk", "strip_frames", "gif_frames"):
            value = getattr(self, name)
            if value < 1:
                raise ValueError(f"{checks.flag('', name)} must be >= 1, got {value}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(
                f"--max-steps must be >= 1 (leave it out for the env's max_episode_steps), got {self.max_steps}"
            )


@dataclasses.dataclass(frozen=True)
class Source:
    """One evaluated source: its policy file (read and checked), env config, label and run directory."""

    policy: str
    meta: dict[str, Any]
    env: NavConfig
    algo: str
    run_dir: str | None


def env_overrides(argv: Sequence[str], parsed: NavConfig) -> dict[str, Any]:
    """The NavConfig fields given as ``--env.<field>`` on the command line, with their parsed values."""
    fields = {f.name for f in dataclasses.fields(NavConfig)}
    out = {}
    for tok in argv:
        if not tok.startswith("--env."):
            continue
        name = tok.split("=", 1)[0][len("--env.") :].replace("-", "_")
        if name not in fields and name.startswith("no_") and name[3:] in fields:
            name = name[3:]  # a boolean's --env.no-<field>
        if name in fields:
            out[name] = getattr(parsed, name)
    return out


def _fail(msg: str) -> SystemExit:
    return SystemExit(f"{PROG}: {msg}")


def resolve(args: EvalArgs, source: str, overrides: dict[str, Any]) -> Source:
    """A run directory or policy file as a ``Source``: the policy read and checked, its env config resolved."""
    import mjxcath.eval as et

    run_dir, record = None, None
    policy = source
    if os.path.isdir(source):
        run_dir = source.rstrip("/")
        policy = os.path.join(run_dir, "policy.npz")
        if not os.path.exists(policy):
            hint = (
                f"`mjxcath-export {run_dir}` writes it from the newest checkpoint"
                if os.path.isdir(os.path.join(run_dir, "checkpoints"))
                else "and no checkpoints/ to export it from"
            )
            raise _fail(f"{run_dir} has no policy.npz; {hint}")
        try:
            record = read_run(run_dir)
        except FileNotFoundError:
            record = None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise _fail(f"{run_dir}/config.json cannot be read: {type(exc).__name__}: {exc}") from None
        if record is not None and record.probe is not None:
            raise _fail(
                f"{run_dir} was trained on the {record.probe} probe; evaluation runs the navigation env"
            )
    try:
        meta = et.read_meta(policy)
    except PolicyFileError as exc:
        raise _fail(f"not a readable policy.npz: {exc}") from None
    if meta.get("env"):
        recorded, origin = meta["env"], f"the env {policy} records"
    elif record is not None and record.env is not None:
        recorded, origin = record.env, f"the env of {run_dir}/config.json"
    else:
        recorded, origin = None, "the training default env (the policy records none)"
    try:
        base = nav_config_from(recorded)
        env = dataclasses.replace(base, **overrides)
    except (TypeError, ValueError) as exc:
        raise _fail(f"{source}: its env config does not make a NavConfig: {exc}") from None
    changed = {k: v for k, v in overrides.items() if getattr(base, k) != v}
    print(
        f"{source}: evaluating on {origin} (sim {base.sim!r}, phantom {base.phantom!r})"
        + "".join(
            f"; {checks.flag('env.', k)} {v!r} overrides its {getattr(base, k)!r}" for k, v in changed.items()
        )
    )
    try:
        checks.check_options(env, "env.")
        checks.check_env(env)
    except ValueError as exc:
        raise _fail(f"{source}: {exc}") from None
    wanted = et.obs_type_of(meta)
    if env.obs_type != wanted and not (meta.get("dict_obs") and env.obs_type == "both"):
        raise _fail(
            f"{policy} observes {wanted!r} but the env config gives obs_type {env.obs_type!r}"
            + (" (--env.obs-type overrides it)" if "obs_type" in overrides else "")
        )
    spec = {k: tuple(v["shape"]) for k, v in meta["obs_spec"].items()}
    have = checks.observation_shapes(env)
    if not _fits(spec, have, bool(meta.get("dict_obs"))):
        raise _fail(
            f"{policy} takes observations {spec}, the env config gives {have} (--env.image-size, "
            "--env.frame-stack, --env.proprio, --env.sim and --env.phantom set them)"
        )
    algo = args.algo or (record.algo if record is not None else None) or "policy"
    return Source(policy, meta, env, algo, run_dir)


def _fits(spec: dict[str, tuple[int, ...]], have: dict[str, tuple[int, ...]], dict_obs: bool) -> bool:
    """A policy's observation spec fits the env's: the same single array, or (a policy of a dict observation,
    such as an actor reading the pixels and proprioception of an ``obs_type="both"`` env) each of its keys with
    the same shape in the env's dict."""
    if not dict_obs:
        return spec == have
    return all(have.get(k) == shape for k, shape in spec.items())


def check_policy(src: Source, loaded: tuple[Any, Any, Any], mode: str) -> None:
    """One forward pass of the loaded policy on a zero observation of its spec: parameters that do not fit the
    network its meta records fail here, in a second, not in the rollout's compilation."""
    import jax
    import numpy as np

    apply, params, meta = loaded
    obs = {
        k: np.zeros((1, *v["shape"]), np.dtype(v.get("dtype", "float32")))
        for k, v in meta["obs_spec"].items()
    }
    batch = obs if meta.get("dict_obs") else next(iter(obs.values()))
    try:
        out = apply(params, batch, jax.random.PRNGKey(0))
    except Exception as exc:  # noqa: BLE001 (flax reports a mismatch as any of several errors)
        msg = " ".join(str(exc).split())[:300]
        raise _fail(
            f"{src.policy}: its parameters do not fit the network its meta records ({type(exc).__name__}: {msg})"
        ) from None
    if np.shape(out) != (1, int(meta["action_size"])):
        raise _fail(f"{src.policy}: gives actions of shape {np.shape(out)[1:]}, not ({meta['action_size']},)")
    if mode == "deterministic" and not np.all(np.isfinite(np.asarray(out))):
        raise _fail(f"{src.policy}: gives non-finite actions on a zero observation")


def check_obs_shapes(src: Source, env: Any) -> None:
    """Refuse a policy whose exported observation shapes differ from the env's."""
    spec = {k: tuple(v["shape"]) for k, v in src.meta["obs_spec"].items()}
    shape = env.observation_shape
    have = {k: tuple(s) for k, s in shape.items()} if isinstance(shape, dict) else {"obs": tuple(shape)}
    if not _fits(spec, have, bool(src.meta.get("dict_obs"))):
        raise _fail(f"{src.policy} takes observations {spec}, the env gives {have}")


def env_label(env: NavConfig) -> dict[str, Any]:
    """The env settings that tell evaluations apart (``RunRecord.env_label``)."""
    return RunRecord("", {}, {}, dataclasses.asdict(env), None).env_label


def main(argv: Sequence[str] | None = None) -> int:
    """Evaluate, print the table, write JSON/Markdown (and pictures)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = tyro.cli(EvalArgs, args=argv)
    process.setup(gl="osmesa")

    import jax

    from mjxcath import eval as et

    if not args.source:
        raise _fail("give one or more run directories or policy.npz files")
    if args.media:
        try:
            check_extra("media", "--media (filmstrips and GIFs)")
        except ImportError as exc:
            raise _fail(str(exc)) from None
    overrides = env_overrides(argv, args.env)
    sources = [resolve(args, src, overrides) for src in args.source]
    first = sources[0]
    for other, src in zip(sources[1:], args.source[1:], strict=True):
        if env_label(other.env) != env_label(first.env):
            raise _fail(
                f"sources evaluated together must share one env; {src} has {env_label(other.env)}, "
                f"{args.source[0]} has {env_label(first.env)}: evaluate them in separate calls"
            )
    # one entry per (source, mode) evaluated: the batch holds len(entries) copies of the same reset states
    entries: list[tuple[int, str]] = []
    for i, src in enumerate(sources):
        for mode in MODES[args.policy_mode]:
            if mode == "sampled" and args.policy_mode == "both" and not et.has_distribution(src.meta):
                continue  # "both": a deterministic actor (DDPG) is evaluated once
            entries.append((i, mode))
    k = len(entries)
    if k > 1 and (args.media or args.save_traj):
        raise _fail(
            "--media / --save-traj take one source and one policy mode (frames of every episode are kept)"
        )
    names = [source_label(src, s.run_dir) for src, s in zip(args.source, sources, strict=True)]
    if len(set(names)) < len(names) and args.out:
        names = [f"{i}_{lab}" for i, lab in enumerate(names)]
    suffixes = ["_sampled" if mode == "sampled" else "" for _, mode in entries]
    labels = [names[i] + suf for (i, _), suf in zip(entries, suffixes, strict=True)]
    outs = []
    for (i, _), label, suf in zip(entries, labels, suffixes, strict=True):
        s = sources[i]
        own = os.path.join(s.run_dir or os.path.dirname(os.path.abspath(s.policy)), "eval" + suf)
        outs.append(args.out if k == 1 and args.out else (f"{args.out}_{label}" if args.out else own))
    if len(set(map(os.path.abspath, outs))) < k:
        raise _fail(
            "two sources would write the same output (a source given twice, or two policy files in one "
            "directory): pass --out PREFIX"
        )
    try:  # the policies before the env: a bad file or mode fails in a second, not after the env's compilation
        loaded = [et.load_policy(sources[i].policy, mode) for i, mode in entries]
    except ValueError as exc:
        raise _fail(str(exc)) from None
    for (i, mode), one in zip(entries, loaded, strict=True):
        check_policy(sources[i], one, mode)
    t_start = time.time()
    env = make_env(first.env, None, k * args.episodes)
    for s in sources:
        check_obs_shapes(s, env)
    if k == 1:
        policy_apply, params, _ = loaded[0]
    else:
        policy_apply, params = et.combine_policies([(a, p) for a, p, _ in loaded], args.episodes)
    max_steps = int(first.env.max_episode_steps) if args.max_steps is None else args.max_steps
    cfg = et.RolloutConfig(
        num_episodes=args.episodes,
        max_steps=max_steps,
        seed=args.seed,
        chunk=min(args.chunk, max_steps),
        record_frames=args.media is not None,
        record_qpos=args.media is not None and not args.no_3d and hasattr(env, "mj_model"),
        arches_in_turn=not args.arches_at_random,
        repeats=k,
    )
    label = env_label(first.env)
    print(
        f"env {label} impl={getattr(env, 'impl', '?')} dt={env.dt}; {k} polic{'y' if k == 1 else 'ies'} "
        f"({', '.join(labels)}) x {args.episodes} episodes x <= {max_steps} steps, one batch of {cfg.batch}"
    )

    def progress(steps: int, running: int, elapsed: float) -> None:
        print(f"  step {steps}/{max_steps}: {running} episodes running, {elapsed:.0f} s", flush=True)

    traj_all = et.rollout(env, policy_apply, params, cfg, progress=progress)
    wall = time.time() - t_start
    command = f"{PROG} " + " ".join(shlex.quote(a) for a in argv)
    arch = ARCH_NAMES.get(first.env.phantom, first.env.phantom)
    if getattr(env, "pool", None) is not None:
        arch = f"pool of {len(env.pool)}"
    common = {
        "command": command,
        "commit": git_commit(),
        "device": str(jax.devices()[0]),
        "impl": getattr(env, "impl", None),
        "env": dataclasses.asdict(first.env),
        "env_label": label,
    }
    if getattr(env, "pool", None) is not None:  # per_episode["arch"] indexes these
        common["arches"] = list(env.pool.names)
    rows = []
    for j, (i, mode) in enumerate(entries):
        s = sources[i]
        n = args.episodes
        traj = traj_all if k == 1 else et.select_episodes(traj_all, j * n, (j + 1) * n)
        ep = et.episode_metrics(traj, float(env.dt))
        summary = et.summarize(ep)
        rows.append((arch, s.algo.upper() + (" (sampled)" if mode == "sampled" else ""), summary))
        header = {
            **common,
            "policy": s.policy,
            "policy_mode": mode,
            "algo": s.algo,
            "dt": float(env.dt),
            "max_steps": max_steps,
            "episodes": n,
            "seed": args.seed,
            "pool": None
            if getattr(env, "pool", None) is None
            else {"arches": len(env.pool), "in_turn": cfg.arches_in_turn},
            "batch": cfg.batch,
            "batched_with": [args.source[b] + (" (sampled)" if m == "sampled" else "") for b, m in entries]
            if k > 1
            else [],
            "rollout_wall_s": traj_all.wall_s,
            "wall_s": wall,
        }
        write_result(args, env, traj, ep, summary, et.markdown_table([rows[-1]]), outs[j], header, s.run_dir)
        print(
            f"{labels[j]}: success",
            ep["success"].astype(int).tolist(),
            "lengths",
            ep["length"].astype(int).tolist(),
        )
    table = et.markdown_table(rows)
    if k > 1 and args.out:
        with atomic_open(args.out + ".md") as f:
            body = "\n".join(
                f"- row {j + 1}: `{args.source[i]}`, {mode} policy" for j, (i, mode) in enumerate(entries)
            )
            f.write(f"{table}\n\n{body}\n\nCommand: `{command}`; {wall:.0f} s wall time for the batch.\n")
    print(table)
    print(
        f"evaluated {k} polic{'y' if k == 1 else 'ies'} in {wall:.0f} s ({traj_all.wall_s:.0f} s of rollout, "
        "compile included)"
    )
    return 0
