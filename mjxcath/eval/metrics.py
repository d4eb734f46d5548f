"""Per-episode numbers of a recorded rollout and the paper's Table III layout (pure NumPy).

``episode_metrics(traj, dt)`` -> per-episode numbers (tested on hand-made trajectories); ``summarize(ep)`` ->
mean/std over episodes; ``markdown_table`` lays them out like the paper's Table III.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mjxcath.eval.rollout import Trajectory


def active_mask(done: np.ndarray) -> np.ndarray:
    """Steps that belong to each episode: up to and including the first ``done``. ``(E, T) -> (E, T)`` bool."""
    d = np.asarray(done) > 0.5
    before = np.cumsum(d, axis=1) - d  # dones strictly before t
    return before == 0


def episode_metrics(traj: Trajectory, dt: float) -> dict[str, np.ndarray]:
    """Per-episode numbers, each ``(E,)`` float64.

    ``reward`` (sum over the episode's steps of the paper's eq. (1), the ``reward/eq1`` metric, when the env
    reports it, else of its reward), ``training_reward`` (sum of the env's reward, shaping included), ``length`` (steps), ``seconds`` (length * dt), ``success`` (0/1:
    the ``success`` metric > 0.5 on some step of the episode), ``ended`` (0/1: ``done`` within the recorded
    steps), ``time_to_target`` (seconds, NaN unless success), ``wall_force`` (mean over steps of the summed
    wall-contact force, N), ``force_per_contact`` (mean of wall_force / num_contacts over steps with contacts,
    N; NaN if none), ``max_force`` (max over steps of ``max_contact_force``, N), ``force_proxy`` (mean) and
    ``force_proxy_max``, ``num_contacts`` (mean), ``path_length`` (m, head displacement summed over the steps
    before the terminal one, see the module docstring), ``final_distance`` and ``min_distance`` (m),
    ``overflow_steps`` (steps with ``contact_overflow``), ``diverged`` (0/1), and where the env reports
    ``head_outside_lumen``: ``outside_lumen`` (0/1: > 0.5 on some step: the wire went through the vessel wall);
    where it reports ``arch`` (a phantom pool): ``arch``, the index of the episode's arch in the pool;
    where the trajectory has ``actions``: ``action{j}_mean`` and ``action{j}_abs`` (mean over the episode's steps
    of action j and of its magnitude; for ``navigate`` j = 0 push (+) / pull (-), j = 1 rotate).
    """
    a = active_mask(traj.done)
    af = a.astype(np.float64)
    n = np.maximum(af.sum(axis=1), 1.0)
    m = traj.metrics
    e, t = a.shape
    zeros = np.zeros((e, t))

    def mean_of(k: str) -> np.ndarray:
        return (af * m.get(k, zeros)).sum(axis=1) / n

    def max_of(k: str) -> np.ndarray:
        return np.where(a, m.get(k, zeros), -np.inf).max(axis=1)

    success = (np.where(a, m.get("success", zeros), 0.0) > 0.5).any(axis=1)
    length = af.sum(axis=1)
    done = np.asarray(traj.done) > 0.5
    terminal = a & done
    # head path: segments ending at steps that are in the episode and not terminal (terminal = reset state)
    pts = np.concatenate([traj.head0[:, None], traj.head], axis=1)
    seg = np.linalg.norm(np.diff(pts, axis=1), axis=-1)
    path = (seg * (a & (~terminal | traj.head_final))).sum(axis=1)
    nc = m.get("num_contacts", zeros)
    with_contact = a & (nc > 0)
    per_contact = np.where(with_contact, m.get("wall_force", zeros) / np.where(nc > 0, nc, 1.0), 0.0)
    cnt = with_contact.sum(axis=1)
    last = np.clip(length.astype(int) - 1, 0, t - 1)
    dist = m.get("distance", zeros)
    out = {
        "reward": (af * m.get("reward/eq1", traj.reward)).sum(axis=1),
        "training_reward": (af * traj.reward).sum(axis=1),
        "length": length,
        "seconds": length * dt,
        "success": success.astype(np.float64),
        "ended": done.any(axis=1).astype(np.float64),
        "time_to_target": np.where(success, length * dt, np.nan),
        "wall_force": mean_of("wall_force"),
        "force_per_contact": np.where(cnt > 0, per_contact.sum(axis=1) / np.maximum(cnt, 1), np.nan),
        "max_force": max_of("max_contact_force"),
        "force_proxy": mean_of("force_proxy"),
        "force_proxy_max": max_of("force_proxy"),
        "num_contacts": mean_of("num_contacts"),
        "path_length": path,
        "final_distance": dist[np.arange(e), last],
        "min_distance": np.where(a, dist, np.inf).min(axis=1),
        "overflow_steps": (af * m.get("contact_overflow", zeros)).sum(axis=1),
        "diverged": (np.where(a, m.get("diverged", zeros), 0.0) > 0.5).any(axis=1).astype(np.float64),
    }
    if "arch" in m:  # a phantom pool: the episode's arch (the same at every step of an episode)
        out["arch"] = np.asarray(m["arch"])[:, 0].astype(np.float64)
    if "head_outside_lumen" in m:  # envs without a lumen (probes) have no such column
        out["outside_lumen"] = (
            (np.where(a, m["head_outside_lumen"], 0.0) > 0.5).any(axis=1).astype(np.float64)
        )
    if traj.actions is not None:
        act = np.asarray(traj.actions, np.float64)
        for j in range(act.shape[-1]):
            out[f"action{j}_mean"] = (af * act[..., j]).sum(axis=1) / n
            out[f"action{j}_abs"] = (af * np.abs(act[..., j])).sum(axis=1) / n
    return out


def _mean_std(x: np.ndarray) -> dict[str, float | None]:
    """Mean and (population) std over the finite entries; None when there are none."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(x.mean()), "std": float(x.std()), "n": int(x.size)}


def summarize(ep: dict[str, np.ndarray]) -> dict[str, Any]:
    """Mean +- std over episodes of every per-episode metric (NaNs skipped: ``time_to_target`` is over the
    successful episodes only), plus ``success_rate`` (%) and ``episodes``; with ``arch`` (a phantom pool),
    ``by_arch``: arch index -> ``{"episodes", "success_rate"}`` over that arch's episodes."""
    out: dict[str, Any] = {k: _mean_std(v) for k, v in ep.items()}
    out["success_rate"] = 100.0 * float(np.mean(ep["success"]))
    out["episodes"] = int(len(ep["success"]))
    if "arch" in ep:
        arch = ep["arch"].astype(int)
        out["by_arch"] = {
            int(a): {
                "episodes": int((arch == a).sum()),
                "success_rate": 100.0 * float(ep["success"][arch == a].mean()),
            }
            for a in np.unique(arch)
        }
    return out


def _fmt(s: dict[str, Any], digits: int) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.{digits}g} ± {s['std']:.{digits}g}"


def markdown_table(rows: list[tuple[str, str, dict[str, Any]]]) -> str:
    """Table III layout (arch, algo, reward, mean force, max force, success %, time) plus this project's extra
    columns. ``rows``: ``(arch, algo, summary)`` with ``summary`` from ``summarize``."""
    head = (
        "| arch | algo | episodes | reward | mean force (N) | mean force per contact (N) | max force (N) | "
        "force proxy | success % | time (s) | path length (m) | crossed the wall % |"
    )
    lines = [head, "|" + "---|" * 12]
    for arch, algo, s in rows:
        lines.append(
            f"| {arch} | {algo} | {s['episodes']} | {_fmt(s['reward'], 3)} | {_fmt(s['wall_force'], 3)} | "
            f"{_fmt(s['force_per_contact'], 3)} | {_fmt(s['max_force'], 3)} | {_fmt(s['force_proxy'], 3)} | "
            f"{s['success_rate']:.0f} | {_fmt(s['time_to_target'], 3)} | {_fmt(s['path_length'], 3)} | "
            + ("n/a" if "outside_lumen" not in s else f"{100 * s['outside_lumen']['mean']:.0f}")
            + " |"
        )
    return "\n".join(lines)


def pick_episodes(ep: dict[str, np.ndarray]) -> dict[str, int]:
    """Index of the first successful and the first failed episode (keys ``success``/``failure`` when present)."""
    out: dict[str, int] = {}
    for name, want in (("success", 1.0), ("failure", 0.0)):
        idx = np.flatnonzero(ep["success"] == want)
        if idx.size:
            out[name] = int(idx[0])
    return out


def finite_or_none(x: Any) -> Any:
    """JSON-safe copy: NaN/inf floats -> None, numpy scalars/arrays -> Python."""
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_or_none(v) for v in x]
    if isinstance(x, np.ndarray):
        return finite_or_none(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
