"""What ``mjxcath-eval`` writes for each source: ``OUT.json`` (per-episode numbers, summary, command, wall
time), ``OUT.md`` (Table III layout), filmstrips and GIFs (``--media``), and the run's own last training-time
evaluation beside them."""

from __future__ import annotations

import json
import os
import sys
from typing import TYPE_CHECKING, Any

from mjxcath.fileio import atomic_open

if TYPE_CHECKING:
    from mjxcath.cli.evaluate import EvalArgs


def training_eval(run_dir: str | None) -> dict[str, float] | None:
    """The ``eval/*`` row of the run's progress.csv at its last evaluated step (the training-time evaluation), if
    any."""
    from mjxcath.cli import runs

    path = None if run_dir is None else os.path.join(run_dir, runs.PROGRESS_FILE)
    if path is None or not os.path.exists(path):
        return None
    evals = runs.by_step(runs.read_progress(path))
    if not evals:
        return None
    last = evals[-1]
    keys = (
        "step",
        "eval/episode_reward",
        "eval/success_rate",
        "eval/wall_force",
        "eval/max_contact_force_max",
    )
    return {k: float(last[k]) for k in keys if last.get(k)}


def episode_scene(env: Any, ep: dict[str, Any], i: int) -> Any:
    """The compiled scene episode ``i`` ran in: a phantom pool's scene of that episode's arch, else the env's."""
    pool = getattr(env, "pool", None)
    if pool is None or "arch" not in ep:
        return env.scene
    return pool.scenes[int(ep["arch"][i])]


def write_media(prefix: str, env: Any, traj: Any, ep: dict[str, Any], args: EvalArgs) -> list[str]:
    """Filmstrip PNG, GIF and (if possible) a 3-D filmstrip for one successful and one failed episode."""
    import numpy as np

    from mjxcath import eval as et
    from mjxcath.eval.media import write_video

    written: list[str] = []
    draw_3d = not args.no_3d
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
        if traj.qpos is not None and draw_3d:
            qpos = traj.qpos[
                i, :length
            ]  # reset + steps before the terminal one (the terminal state is reset)
            idx = et.strip_indices(len(qpos), args.strip_frames)
            scene = episode_scene(env, ep, i)
            model = scene.model
            # the collision walls stay as the model draws them (hidden); the vessel's visual mesh is translucent
            rgba = {}
            for g in range(model.ngeom):
                if (model.geom(g).name or "").startswith("phantom"):
                    rgba[g] = (0.85, 0.55, 0.55, 0.3)
            rgba.update({int(g): (0.1, 0.2, 0.9, 1.0) for g in scene.catheter_geoms})
            if getattr(env, "pool", None) is not None:  # its padding capsules lie 5 m below: frame the arch
                from mjxcath.sim.pool import unpadded_walls

                walls = unpadded_walls(scene)
            else:
                walls = np.asarray(scene.wall_geoms) if len(scene.wall_geoms) else np.arange(model.ngeom)
            lookat, distance = et.view_of(model, walls, qpos[0], traj.mocap_pos[i])
            try:
                imgs = et.render_3d(
                    model, qpos[idx], traj.mocap_pos[i], lookat=lookat, distance=distance, geom_rgba=rgba
                )
            except Exception as exc:  # noqa: BLE001 (no GL context: report, keep the rest)
                print(f"3-D rendering unavailable ({type(exc).__name__}: {exc}); skipped", file=sys.stderr)
                draw_3d = False
                continue
            written.append(et.save_filmstrip(f"{prefix}_{name}_3d.png", imgs, idx * dt, label + ", 3-D view"))
    return written


def source_label(source: str, run_dir: str | None) -> str:
    """A short name of a source for output files: the run directory's name, else the policy file's stem."""
    base = os.path.basename(run_dir) if run_dir else os.path.splitext(os.path.basename(source.rstrip("/")))[0]
    return base or "policy"


def write_result(
    args: EvalArgs,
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
    pool = header.get("pool")
    if pool:
        notes.append(
            f"a pool of {pool['arches']} arches: "
            + (
                f"episode i on arch i mod {pool['arches']} (the same number of episodes per arch, within one)"
                if pool["in_turn"]
                else "each episode's arch drawn at random (--arches-at-random)"
            )
        )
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
    with atomic_open(out + ".json") as f:  # a reader (scripts/table3.py) sees the old result or the new one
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
    with atomic_open(out + ".md") as f:
        f.write("\n".join(md) + "\n")
    print(f"wrote {out}.json, {out}.md" + (f", {len(media)} pictures" if media else ""))
