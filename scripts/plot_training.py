"""Training curves from run directories (the paper's Fig. 3 layout): episode reward, reward per env step, eval success.

    python scripts/plot_training.py results/ddpg_arch1_* results/ppo_arch1_* --out docs/img/curves_arch1.png

Each RUN_DIR needs ``progress.csv`` (``step``, ``train/episode_reward``, ``train/step_reward``,
``eval/success_rate``) and ``config.json`` (``algo``, ``loop.seed``, ``env``; older runs: ``config.seed`` and
``run_args.json``, read by ``mjxcath.cli.runs.read_run``). Rows of one phantom share a figure
row; runs with the same algo, phantom, target, env settings and learner config except the seed are one curve:
the mean over seeds on a common step grid, with a min-max band. Rows without a value (NaN or empty) are skipped;
a step logged twice (a resumed run) keeps its last row.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import numpy as np

from mjxcath.cli import runs
from mjxcath.cli.runs import read_run

REWARD_KEY = "train/episode_reward"
#: mean reward of every env step of a log interval (eq. (1): minus the head-target distance in m, +10 at the
#: target): a curve even when no training episode ended (1024 envs x 586 steps at the paper's 600k budget)
STEP_REWARD_KEY = "train/step_reward"
SUCCESS_KEY = "eval/success_rate"
PANELS = (
    (REWARD_KEY, "episode reward (train)", ""),
    (STEP_REWARD_KEY, "reward per env step (train)", ""),
    (SUCCESS_KEY, "eval success rate", " (%)"),
)


def read_curve(path: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps (n,), values (n,))`` of ``key`` in a progress.csv (or a run directory's), sorted by step, rows
    without a finite value dropped, the last row kept for a repeated step (``runs.by_step``)."""
    rows = runs.by_step(runs.read_progress(path), key)
    steps = np.array([runs.number(r["step"]) for r in rows], np.float64)
    return steps, np.array([runs.number(r[key]) for r in rows], np.float64)


# LoopConfig fields that say how a run is kept, not what it learns: runs differing only in these (and the seed) are
# one curve, e.g. a seed stopped earlier by its wall-clock allowance
RUN_CONTROL = ("time_limit_s", "checkpoint_every", "checkpoints_to_keep")


def run_info(run_dir: str) -> dict[str, Any]:
    """Algo, phantom, seed and a grouping key (everything but the seed) of a run directory."""
    record = read_run(run_dir)
    loop = {k: v for k, v in record.loop.items() if k not in RUN_CONTROL}
    seed = loop.pop("seed", 0)
    env = record.env_label
    key = json.dumps([record.algo, env, record.config, loop], sort_keys=True)
    return {
        "algo": record.algo,
        "phantom": (record.env or {}).get("phantom", record.probe or "?"),
        "seed": seed,
        "env": env,
        "key": key,
    }


def aggregate(curves: list[tuple[np.ndarray, np.ndarray]], num: int = 200) -> dict[str, np.ndarray]:
    """Mean, min and max over runs on a common grid.

    One run: its own points. Several: the runs' own steps inside the range all runs cover (sparse curves such as
    the evaluations keep their points), or ``num`` steps spanning that range where there are more than ``num``;
    each run linearly interpolated. Returns ``{"step", "mean", "lo", "hi"}`` (n,) arrays (empty when no run has a
    point).
    """
    curves = [(s, v) for s, v in curves if len(s)]
    if not curves:
        e = np.zeros((0,))
        return {"step": e, "mean": e, "lo": e, "hi": e}
    if len(curves) == 1:
        s, v = curves[0]
        return {"step": s, "mean": v, "lo": v, "hi": v}
    lo_s = max(s[0] for s, _ in curves)
    hi_s = min(s[-1] for s, _ in curves)
    if hi_s <= lo_s:
        grid = np.array([lo_s])
    else:
        own = np.unique(np.concatenate([s for s, _ in curves]))
        own = own[(own >= lo_s) & (own <= hi_s)]
        grid = own if len(own) <= num else np.linspace(lo_s, hi_s, num)
    ys = np.stack([np.interp(grid, s, v) for s, v in curves])
    return {"step": grid, "mean": ys.mean(axis=0), "lo": ys.min(axis=0), "hi": ys.max(axis=0)}


def group_runs(run_dirs: list[str]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """phantom -> group key -> runs (each ``run_info`` plus ``dir``)."""
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for d in run_dirs:
        info = {**run_info(d), "dir": d}
        out.setdefault(info["phantom"], {}).setdefault(info["key"], []).append(info)
    return out


def group_label(runs: list[dict[str, Any]], siblings: list[list[dict[str, Any]]]) -> str:
    """``DDPG`` plus the env settings that tell it apart from other groups of the same algo, and the seed count."""
    algo = runs[0]["algo"]
    same = [g for g in siblings if g[0]["algo"] == algo]
    label = algo.upper()
    if len(same) > 1:
        keys = sorted({k for g in same for k in g[0]["env"]})
        diff = [k for k in keys if len({json.dumps(g[0]["env"].get(k)) for g in same}) > 1]
        if diff:
            label += " (" + ", ".join(f"{k}={runs[0]['env'].get(k, 'default')}" for k in diff) + ")"
        else:
            label += f" ({os.path.basename(runs[0]['dir'].rstrip('/'))})"
    n = len(runs)
    return label + (f", {n} seeds" if n > 1 else ", 1 seed")


def steps_label(x: float) -> str:
    """An env-step tick: ``0``, ``200k``, ``1.5M``."""
    for scale, unit in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:g}{unit}"
    return f"{x:g}"


def plot(run_dirs: list[str], out: str) -> str:
    """Draw reward and success-rate curves per phantom (rows) into ``out`` (PNG)."""
    from mjxcath.extras import pyplot

    plt = pyplot("scripts/plot_training.py")

    groups = group_runs(run_dirs)
    phantoms = sorted(groups)
    fig, axes = plt.subplots(
        len(phantoms), len(PANELS), figsize=(5.5 * len(PANELS), 3.6 * len(phantoms)), squeeze=False
    )
    for row, ph in enumerate(phantoms):
        sib = list(groups[ph].values())
        for group in sib:
            label = group_label(group, sib)
            for col, (key, _, _) in enumerate(PANELS):
                agg = aggregate([read_curve(r["dir"], key) for r in group])
                if not len(agg["step"]):
                    continue
                scale = 100.0 if key == SUCCESS_KEY else 1.0
                ax = axes[row, col]
                marker = "o" if key == SUCCESS_KEY else None
                (line,) = ax.plot(agg["step"], scale * agg["mean"], marker=marker, ms=4, label=label)
                if len(group) > 1:
                    ax.fill_between(
                        agg["step"], scale * agg["lo"], scale * agg["hi"], alpha=0.2, color=line.get_color()
                    )
        for col, (_, name, unit) in enumerate(PANELS):
            ax = axes[row, col]
            ax.set_title(f"{ph}: {name}")
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda x, _: steps_label(x)))
            ax.set_ylabel(name + unit)
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(fontsize=8)
            else:  # e.g. no training episode ended: 1024 envs x 586 steps at 600k, episodes of 2000 steps
                ax.text(0.5, 0.5, "no values in these runs", ha="center", va="center", transform=ax.transAxes)
        axes[row, len(PANELS) - 1].set_ylim(-5, 105)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    """Parse options and write the figure."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--out", default="curves.png")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    print(f"wrote {plot(args.run_dirs, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
