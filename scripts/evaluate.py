"""Evaluate a trained policy like the paper's Table III (10 seeded episodes, run in one batch).

    python scripts/evaluate.py results/ddpg_arch1_bca_s0_h200_njmax2000 --episodes 10 \
        --out results/eval_ddpg_arch1_cpu --media docs/img/ddpg_arch1
    python scripts/evaluate.py some/policy.npz --phantom arch1 --target bca --sim nofluid_dt12 \
        --env-kw '{"njmax": 2000}'

    python scripts/evaluate.py runs/ddpg_arch2_bca_s0 runs/ddpg_arch2_bca_s1 runs/ppo_arch2_bca_s0 --episodes 100

RUN_DIR: reads ``run_args.json`` (env settings), ``policy.npz`` (the policy) and ``config.json`` (algo name).
POLICY_NPZ: the env comes from --env/--phantom/--target/--obs-type/--sim/--env-kw.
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

import sys as _sys

_sys.path.insert(0, __import__("os").path.dirname(__file__))
import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

from _provenance import commit as _git_commit  # noqa: E402
from _xla_env import set_cpu_xla_flags  # noqa: E402

ARCH_NAMES = {"arch1": "I", "arch2": "II"}


def parser() -> argparse.ArgumentParser:
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "source",
        nargs="+",
        help="run directory (run_args.json + policy.npz) or a policy.npz file; several sources of one env are "
        "evaluated in one batch (policy k in its own copy of the same --episodes reset states)",
    )
    p.add_argument("--episodes", type=int, default=10, help="episodes, run in parallel (paper: 10)")
    p.add_argument(
        "--max-steps", type=int, default=None, help="step limit (default: the env's max_episode_steps)"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the episodes' resets (and of sampled actions)"
    )
    p.add_argument(
        "--policy-mode",
        choices=("deterministic", "sampled", "both"),
        default="deterministic",
        help="deterministic action (paper), samples of a PPO policy's action distribution, or both in one batch "
        "(sampled copies only for sources that have a distribution)",
    )
    p.add_argument("--chunk", type=int, default=50, help="steps per jitted chunk")
    p.add_argument("--env", default="navigate")
    p.add_argument("--phantom", default="arch1")
    p.add_argument("--target", default="bca")
    p.add_argument("--obs-type", default="pixels")
    p.add_argument("--sim", default=None, help="simulation preset (mjxcath.sim.presets)")
    p.add_argument(
        "--env-kw", default="{}", help="extra env fields as JSON (override run_args.json's env_kw)"
    )
    p.add_argument("--algo", default=None, help="algo label (default: config.json's algo, else 'policy')")
    p.add_argument(
        "--out",
        default=None,
        help="output prefix for .json/.md (default SOURCE_DIR/eval; with several sources OUT_<name> each, and "
        "OUT.md with all rows)",
    )
    p.add_argument("--media", default=None, help="prefix of filmstrip/GIF/3-D pictures (records frames)")
    p.add_argument("--strip-frames", type=int, default=6, help="frames per filmstrip")
    p.add_argument("--gif-frames", type=int, default=120, help="frames at most in a GIF (subsampled)")
    p.add_argument("--no-3d", action="store_true", help="skip the MuJoCo 3-D filmstrip")
    p.add_argument(
        "--save-traj", default=None, help="npz of the pictured episodes' frames/qpos/head (re-rendering)"
    )
    p.add_argument("--note", default="", help="free text written into the Markdown file")
    return p


def resolve(args: argparse.Namespace, source: str) -> tuple[dict[str, Any], str, str, str | None]:
    """``(run_args, policy_path, algo, run_dir)`` from a run dir or a policy.npz plus env flags."""
    env_kw = json.loads(args.env_kw)
    if os.path.isdir(source):
        run_dir = source.rstrip("/")
        with open(os.path.join(run_dir, "run_args.json")) as f:
            run_args = json.load(f)
        run_args["env_kw"] = {**run_args.get("env_kw", {}), **env_kw}
        policy = os.path.join(run_dir, "policy.npz")
        if not os.path.exists(policy):
            hint = (
                f"`python scripts/export_policy.py {run_dir}` writes it from the newest checkpoint"
                if os.path.isdir(os.path.join(run_dir, "checkpoints"))
                else "and no checkpoints/ to export it from"
            )
            raise SystemExit(f"evaluate.py: {run_dir} has no policy.npz; {hint}")
        algo = args.algo
        if algo is None and os.path.exists(os.path.join(run_dir, "config.json")):
            with open(os.path.join(run_dir, "config.json")) as f:
                algo = json.load(f).get("algo")
        return run_args, policy, algo or "policy", run_dir
    if args.sim is not None:
        env_kw = {"sim": args.sim, **env_kw}
    run_args = {
        "env": args.env,
        "phantom": args.phantom,
        "target": args.target,
        "obs_type": args.obs_type,
        "env_kw": env_kw,
    }
    return run_args, source, args.algo or "policy", None


def training_eval(run_dir: str | None) -> dict[str, float] | None:
    """The last ``eval/*`` row of the run's progress.csv (the training-time evaluation), if any."""
    import csv

    path = None if run_dir is None else os.path.join(run_dir, "progress.csv")
    if path is None or not os.path.exists(path):
        return None
    last = None
    with open(path) as f:
        for row in csv.DictReader(f):
            if row.get("eval/success_rate"):
                last = row
    if last is None:
        return None
    keys = (
        "step",
        "eval/episode_reward",
        "eval/success_rate",
        "eval/wall_force",
        "eval/max_contact_force_max",
    )
    return {k: float(last[k]) for k in keys if last.get(k)}


def write_media(prefix: str, env: Any, traj: Any, ep: dict[str, Any], args: argparse.Namespace) -> list[str]:
    """Filmstrip PNG, GIF and (if possible) a 3-D filmstrip for one successful and one failed episode."""
    import numpy as np

    from mjxcath import eval as et
    from mjxcath.eval.media import write_video

    written: list[str] = []
    os.makedirs(os.path.dirname(os.path.abspath(prefix)), exist_ok=True)
    dt = float(env.dt)
    for name, i in et.pick_episodes(ep).items():
        length = int(ep["length"][i])
        label = f"episode {i} ({name}, {length} steps, {length * dt:.2f} s)"
        if traj.frames is not None:
            frames = traj.frames[i, : length + 1]  # reset + every step (terminal: the pre-reset view)
            idx = et.strip_indices(len(frames), args.strip_frames)
            written.append(et.save_filmstrip(f"{prefix}_{name}_strip.png", frames[idx], idx * dt, label))
            gidx = et.strip_indices(len(frames), args.gif_frames)
            fps = max(1.0, min(25.0, len(gidx) / 6.0))  # ~6 s long
            written.append(write_video(f"{prefix}_{name}.gif", frames[gidx], fps=fps, scale=2))
        if traj.qpos is not None and not args.no_3d:
            qpos = traj.qpos[
                i, :length
            ]  # reset + steps before the terminal one (the terminal state is reset)
            idx = et.strip_indices(len(qpos), args.strip_frames)
            model = env.mj_model
            scene = env.scene
            # the collision walls stay as the model draws them (hidden); the vessel's visual mesh is translucent
            rgba = {}
            for g in range(model.ngeom):
                if (model.geom(g).name or "").startswith("phantom"):
                    rgba[g] = (0.85, 0.55, 0.55, 0.3)
            rgba.update({int(g): (0.1, 0.2, 0.9, 1.0) for g in scene.catheter_geoms})
            walls = np.asarray(scene.wall_geoms) if len(scene.wall_geoms) else np.arange(model.ngeom)
            lookat, distance = et.view_of(model, walls, qpos[0], traj.mocap_pos[i])
            try:
                imgs = et.render_3d(
                    model, qpos[idx], traj.mocap_pos[i], lookat=lookat, distance=distance, geom_rgba=rgba
                )
            except Exception as exc:  # noqa: BLE001 (no GL context: report, keep the rest)
                print(f"3-D rendering unavailable ({type(exc).__name__}: {exc}); skipped", file=sys.stderr)
                args.no_3d = True
                continue
            written.append(et.save_filmstrip(f"{prefix}_{name}_3d.png", imgs, idx * dt, label + ", 3-D view"))
    return written


def source_label(source: str, run_dir: str | None) -> str:
    """A short name of a source for output files: the run directory's name, else the policy file's stem."""
    base = os.path.basename(run_dir) if run_dir else os.path.splitext(os.path.basename(source.rstrip("/")))[0]
    return base or "policy"


def main(argv: list[str] | None = None) -> int:
    """Evaluate, print the table, write JSON/Markdown (and pictures)."""
    argv = sys.argv[1:] if argv is None else argv
    args = parser().parse_args(argv)
    set_cpu_xla_flags()
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

    import jax
    from train_mjx import build_env

    from mjxcath import eval as et

    sources = [resolve(args, src) for src in args.source]
    run_args = sources[0][0]
    for (other, _, _, _), src in zip(sources[1:], args.source[1:], strict=True):
        if other != run_args:
            raise SystemExit(
                f"evaluate.py: sources evaluated together must share one env; {src} has {other}, "
                f"{args.source[0]} has {run_args}: evaluate them in separate calls"
            )
    # one entry per (source, mode) evaluated: the batch holds len(entries) copies of the same reset states
    modes = {
        "deterministic": ("deterministic",),
        "sampled": ("sampled",),
        "both": ("deterministic", "sampled"),
    }

    def meta_of(path: str) -> dict[str, Any]:
        try:
            return et.read_meta(path)
        except (ValueError, OSError, KeyError) as exc:
            raise SystemExit(f"evaluate.py: {path} is not a readable policy.npz ({exc})") from None

    entries: list[tuple[int, str]] = []
    for i, (_, path, _, _) in enumerate(sources):
        for mode in modes[args.policy_mode]:
            if mode == "sampled" and args.policy_mode == "both" and not et.has_distribution(meta_of(path)):
                continue  # "both": a deterministic actor (DDPG) is evaluated once
            entries.append((i, mode))
    k = len(entries)
    if k > 1 and (args.media or args.save_traj):
        raise SystemExit(
            "evaluate.py: --media / --save-traj take one source and one policy mode (frames of every episode are "
            "kept)"
        )
    names = [source_label(src, rd) for src, (_, _, _, rd) in zip(args.source, sources, strict=True)]
    if len(set(names)) < len(names) and args.out:
        names = [f"{i}_{lab}" for i, lab in enumerate(names)]
    suffixes = ["_sampled" if mode == "sampled" else "" for _, mode in entries]
    labels = [names[i] + suf for (i, _), suf in zip(entries, suffixes, strict=True)]
    outs = []
    for (i, _), label, suf in zip(entries, labels, suffixes, strict=True):
        _, policy_path, _, run_dir = sources[i]
        own = os.path.join(run_dir or os.path.dirname(os.path.abspath(policy_path)), "eval" + suf)
        outs.append(args.out if k == 1 and args.out else (f"{args.out}_{label}" if args.out else own))
    if len(set(map(os.path.abspath, outs))) < k:
        raise SystemExit(
            "evaluate.py: two sources would write the same output (a source given twice, or two policy files in "
            "one directory): pass --out PREFIX"
        )
    t_start = time.time()
    env = build_env(run_args, k * args.episodes)
    try:
        loaded = [et.load_policy(sources[i][1], mode) for i, mode in entries]
    except ValueError as exc:
        raise SystemExit(f"evaluate.py: {exc}") from None
    if k == 1:
        policy_apply, params, _ = loaded[0]
    else:
        policy_apply, params = et.combine_policies([(a, p) for a, p, _ in loaded], args.episodes)
    max_steps = args.max_steps or int(getattr(getattr(env, "config", None), "max_episode_steps", 2000))
    cfg = et.RolloutConfig(
        num_episodes=args.episodes,
        max_steps=max_steps,
        seed=args.seed,
        chunk=min(args.chunk, max_steps),
        record_frames=args.media is not None,
        record_qpos=args.media is not None and not args.no_3d and hasattr(env, "mj_model"),
        repeats=k,
    )
    print(
        f"env {run_args} impl={getattr(env, 'impl', '?')} dt={env.dt}; {k} polic{'y' if k == 1 else 'ies'} "
        f"({', '.join(labels)}) x "
        f"{args.episodes} episodes x <= {max_steps} steps, one batch of {cfg.batch}"
    )

    def progress(steps: int, running: int, elapsed: float) -> None:
        print(f"  step {steps}/{max_steps}: {running} episodes running, {elapsed:.0f} s", flush=True)

    traj_all = et.rollout(env, policy_apply, params, cfg, progress=progress)
    wall = time.time() - t_start
    command = "python scripts/evaluate.py " + " ".join(shlex.quote(a) for a in argv)
    arch = ARCH_NAMES.get(run_args.get("phantom", ""), run_args.get("phantom", "?"))
    common = {
        "command": command,
        "commit": _git_commit(),
        "device": str(jax.devices()[0]),
        "impl": getattr(env, "impl", None),
        "run_args": run_args,
    }
    rows = []
    for j, (i, mode) in enumerate(entries):
        _, policy_path, algo, run_dir = sources[i]
        n = args.episodes
        traj = traj_all if k == 1 else et.select_episodes(traj_all, j * n, (j + 1) * n)
        ep = et.episode_metrics(traj, float(env.dt))
        summary = et.summarize(ep)
        rows.append((arch, algo.upper() + (" (sampled)" if mode == "sampled" else ""), summary))
        write_result(
            args,
            env,
            traj,
            ep,
            summary,
            et.markdown_table([rows[-1]]),
            outs[j],
            {
                **common,
                "policy": policy_path,
                "policy_mode": mode,
                "algo": algo,
                "dt": float(env.dt),
                "max_steps": max_steps,
                "episodes": n,
                "seed": args.seed,
                "batch": cfg.batch,
                "batched_with": [
                    args.source[b] + (" (sampled)" if m == "sampled" else "") for b, m in entries
                ]
                if k > 1
                else [],
                "rollout_wall_s": traj_all.wall_s,
                "wall_s": wall,
            },
            run_dir,
        )
        print(
            f"{labels[j]}: success",
            ep["success"].astype(int).tolist(),
            "lengths",
            ep["length"].astype(int).tolist(),
        )
    table = et.markdown_table(rows)
    if k > 1 and args.out:
        with open(args.out + ".md", "w") as f:
            body = "\n".join(
                f"- row {j + 1}: `{args.source[i]}`, {mode} policy" for j, (i, mode) in enumerate(entries)
            )
            f.write(f"{table}\n\n{body}\n\nCommand: `{command}`; {wall:.0f} s wall time for the batch.\n")
    print(table)
    print(
        f"evaluated {k} polic{'y' if k == 1 else 'ies'} in {wall:.0f} s ({traj_all.wall_s:.0f} s of rollout, compile included)"
    )
    return 0


def write_result(
    args: argparse.Namespace,
    env: Any,
    traj: Any,
    ep: dict[str, Any],
    summary: dict[str, Any],
    table: str,
    out: str,
    header: dict[str, Any],
    run_dir: str | None,
) -> None:
    """``OUT.json`` (per-episode numbers, summary, command) and ``OUT.md`` (Table III layout) of one source,
    plus its pictures with ``--media``."""
    import numpy as np

    from mjxcath import eval as et

    if args.save_traj:
        picked = et.pick_episodes(ep)
        arrays = {
            f"{k}_{n}": v[i]
            for n, i in picked.items()
            for k, v in (
                ("frames", traj.frames),
                ("qpos", traj.qpos),
                ("mocap_pos", traj.mocap_pos),
                ("head", traj.head),
            )
            if v is not None
        }
        np.savez_compressed(
            args.save_traj, dt=env.dt, **arrays, **{f"index_{n}": i for n, i in picked.items()}
        )
    media = write_media(args.media, env, traj, ep, args) if args.media else []
    max_steps = header["max_steps"]
    unfinished = int((ep["ended"] == 0).sum())
    notes = [
        f"{header['episodes']} episodes, seeds split from PRNGKey({args.seed}), {header['policy_mode']} policy, "
        f"at most {max_steps} control steps of {env.dt} s",
    ]
    if header["policy_mode"] == "sampled":
        notes.append(
            "sampled policy: every step's action is a draw tanh(loc + std N(0, 1)) of the PPO policy's "
            "distribution, as it acted while training (the paper's evaluation is deterministic)"
        )
    if header["batched_with"]:
        notes.append(
            f"evaluated in one batch of {header['batch']} envs with {len(header['batched_with'])} policies "
            f"({', '.join(header['batched_with'])}), each from the same reset states"
        )
    if max_steps < int(getattr(getattr(env, "config", None), "max_episode_steps", max_steps)):
        notes.append(f"--max-steps {max_steps} is SHORTER than the env's episode limit (paper: 2000 steps)")
    if unfinished:
        notes.append(f"{unfinished} episode(s) still running at the step limit (counted as failures)")
    if ep["overflow_steps"].sum() > 0:
        notes.append(f"contact/constraint capacity overflowed on {int(ep['overflow_steps'].sum())} step(s)")
    result = {
        **header,
        "summary": summary,
        "per_episode": {k: v.tolist() for k, v in ep.items()},
        "training_eval": training_eval(run_dir),
        "media": media,
        "notes": notes,
    }
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out + ".json", "w") as f:
        json.dump(et.finite_or_none(result), f, indent=1)
    md = [
        f"# Evaluation of `{header['policy']}`",
        "",
        table,
        "",
        f"Command: `{header['command']}`  ",
        f"Commit {header['commit']}, device {header['device']}, MJX impl {header['impl']}; wall time "
        f"{header['wall_s']:.0f} s ({header['rollout_wall_s']:.0f} s of rollout, compile included).",
        "",
        *[f"- {n}" for n in notes],
        "- reward: sum over the episode; mean force: the env's `wall_force` (sum of the catheter-wall contact "
        "forces, N) averaged over the episode's steps; mean force per contact: wall_force / num_contacts averaged "
        "over steps with contacts; max force: per-episode maximum of `max_contact_force`; force proxy: CathSim's "
        "`force_proxy` (episode mean); time: steps x dt over successful episodes; path length: head displacement "
        "summed over the steps before the terminal one; crossed the wall: episodes whose head left the lumen at "
        "some step. All mean ± std over episodes.",
    ]
    if result["training_eval"]:
        te = result["training_eval"]
        md.append(
            "- training-time evaluation (last eval row of progress.csv, on the training device): "
            + ", ".join(f"{k} = {v:.4g}" for k, v in te.items())
        )
    if args.note:
        md += ["", args.note]
    if media:
        md += ["", "Pictures:", *[f"- `{m}`" for m in media]]
    with open(out + ".md", "w") as f:
        f.write("\n".join(md) + "\n")
    print(f"wrote {out}.json, {out}.md" + (f", {len(media)} pictures" if media else ""))


if __name__ == "__main__":
    raise SystemExit(main())
