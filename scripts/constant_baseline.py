"""Constant-action baselines: how often a fixed [push, rotate] command reaches the target (MuJoCo C).

    python scripts/constant_baseline.py --phantoms arch1 arch2 --episodes 20 --max-steps 400 \
        --out results/constant_baseline

A learned policy's success rate means little if holding one action does as well, so every Table III row in
docs/RESULTS.md is read against this. Each episode starts like the env's reset (straight wire, slider at 0, the
insertion point displaced uniformly in a ball of ``insertion_noise``; seeded), then applies the same action every
control step (``substeps`` physics steps) until the head is within ``delta`` of the target (success) or
``max_steps`` steps have run. Reported per (phantom, action): success %, steps to the target over successes, the
closest approach, and episodes whose head left the lumen (the env's ``head_outside_lumen`` test) before success.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

import mjxcath.sim.phantoms.arch  # noqa: F401  (registers the arches)
from mjxcath.sim.fidelity import depth_outside_lumen, lumen_segments
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.presets import TRAINING_DEFAULT, get_sim_preset
from mjxcath.sim.scene import build_scene

ACTIONS: tuple[tuple[float, float], ...] = ((1.0, 1.0), (1.0, -1.0), (1.0, 0.0), (0.5, 1.0), (0.5, -1.0))
"""Default actions: full push with full rotation either way, full push alone, half push with rotation."""


def ball_offset(rng: np.random.Generator, radius: float) -> np.ndarray:
    """A point uniform in the ball of ``radius`` (3,), as the env's insertion noise."""
    v = rng.normal(size=3)
    return radius * rng.uniform() ** (1.0 / 3.0) * v / max(np.linalg.norm(v), 1e-12)


def run_constant(
    phantom_name: str,
    action: tuple[float, float],
    episodes: int,
    max_steps: int,
    sim: str,
    target: str = "bca",
    delta: float = 0.008,
    insertion_noise: float = 0.001,
    seed: int = 0,
    noise_std: float = 0.0,
    initial_rotation: float = 0.0,
) -> dict:
    """Episodes of one constant action; returns the per-episode results and their summary.

    ``noise_std > 0``: each step's action is ``tanh(arctanh(action) + noise_std * N(0, 1))`` per component
    (the tanh-squashed Gaussian of a PPO policy whose mode is ``action``), seeded. ``initial_rotation > 0``:
    each episode starts with the wire turned about its axis by a uniform angle in ``[-initial_rotation,
    initial_rotation]``, as the env's reset (``NavConfig.initial_rotation``), seeded."""
    cath, phys = get_sim_preset(sim)
    phantom = get_phantom(phantom_name)
    sc = build_scene(cath, phantom, phys)
    m = sc.model
    tgt = m.site_pos[sc.target_sites[target]].copy()
    segs, radii, _ = lumen_segments(phantom)  # the env's head_outside_lumen test: depth > 0
    rng = np.random.default_rng(seed)  # reset offsets: the same stream with or without action noise
    noise_rng = np.random.default_rng([seed, 1])
    rotation_rng = np.random.default_rng([seed, 2])
    d = mujoco.MjData(m)
    mount0 = d.mocap_pos[sc.mount_mocap].copy()
    loc = np.arctanh(np.clip(np.asarray(action, np.float64), -0.995, 0.995))
    rows = []
    for _ in range(episodes):
        mujoco.mj_resetData(m, d)
        d.mocap_pos[sc.mount_mocap] = mount0 + ball_offset(rng, insertion_noise)
        if initial_rotation > 0:
            d.qpos[sc.rotator_qpos] = rotation_rng.uniform(-initial_rotation, initial_rotation)
        mujoco.mj_forward(m, d)
        best, steps, crossed, success, dist_sum = np.inf, max_steps, False, False, 0.0
        for t in range(max_steps):
            d.ctrl[:] = (
                action if noise_std <= 0 else np.tanh(loc + noise_std * noise_rng.normal(size=loc.shape))
            )
            for _ in range(phys.substeps):
                mujoco.mj_step(m, d)
            head = d.site_xpos[sc.head_site]
            dist = float(np.linalg.norm(head - tgt))
            best, dist_sum = min(best, dist), dist_sum + dist
            crossed |= bool(depth_outside_lumen(head[None], segs, radii)[0][0] > 0)
            if dist <= delta:
                success, steps = True, t + 1
                break
        rows.append(
            {
                "success": success,
                "steps": steps,
                "closest_mm": best * 1e3,
                "final_mm": dist * 1e3,
                "mean_mm": dist_sum / steps * 1e3,
                "crossed": bool(crossed),
            }
        )
    succ = [r for r in rows if r["success"]]
    return {
        "phantom": phantom_name,
        "action": list(action),
        "noise_std": noise_std,
        "initial_rotation": initial_rotation,
        "sim": sim,
        "episodes": episodes,
        "max_steps": max_steps,
        "success_rate": 100.0 * len(succ) / episodes,
        "steps_to_target": float(np.mean([r["steps"] for r in succ])) if succ else None,
        "seconds_to_target": float(np.mean([r["steps"] for r in succ]) * phys.control_dt) if succ else None,
        "closest_mm_median": float(np.median([r["closest_mm"] for r in rows])),
        "final_mm_median": float(np.median([r["final_mm"] for r in rows])),
        "mean_mm_median": float(np.median([r["mean_mm"] for r in rows])),
        "episodes_crossing_wall": int(sum(r["crossed"] for r in rows)),
        "per_episode": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phantoms", nargs="+", default=["arch1", "arch2"])
    ap.add_argument(
        "--sim", default=TRAINING_DEFAULT, help="simulation preset (default: the training default)"
    )
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--max-steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--action",
        action="append",
        default=None,
        metavar="PUSH,ROTATE",
        help="an action to hold, repeatable; write --action=-1,0 for a negative push (default: full push with full "
        "rotation either way, full push, half push with rotation)",
    )
    ap.add_argument(
        "--noise-std",
        type=float,
        default=0.0,
        help="pre-tanh Gaussian noise on every step's action (a PPO policy's exploration around the held action)",
    )
    ap.add_argument(
        "--initial-rotation",
        type=float,
        default=0.0,
        help="half-range (rad) of the uniform random rotation of the wire at reset, as the env's "
        "--env.initial-rotation (default 0: the paper's reset)",
    )
    ap.add_argument("--out", default=None, help="write OUT.json and OUT.md")
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.max_steps < 1:
        ap.error("--episodes and --max-steps must be >= 1")
    if not a.initial_rotation >= 0:
        ap.error(f"--initial-rotation must be >= 0 (rad), got {a.initial_rotation}")
    if a.noise_std < 0:
        ap.error(f"--noise-std must be >= 0, got {a.noise_std}")
    actions = ACTIONS
    if a.action:
        try:
            actions = tuple(tuple(float(x) for x in v.split(",")) for v in a.action)
        except ValueError:
            ap.error(f"--action takes a PUSH,ROTATE pair of numbers, got {a.action}")
        if any(len(x) != 2 or not np.isfinite(x).all() or max(abs(v) for v in x) > 1 for x in actions):
            ap.error(f"--action takes a PUSH,ROTATE pair of finite numbers in [-1, 1], got {a.action}")
    t0 = time.time()
    results = []
    for ph in a.phantoms:
        for act in actions:
            r = run_constant(
                ph,
                act,
                a.episodes,
                a.max_steps,
                a.sim,
                seed=a.seed,
                noise_std=a.noise_std,
                initial_rotation=a.initial_rotation,
            )
            results.append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "per_episode"}), flush=True)
    lines = [
        f"{'Noisy' if a.noise_std > 0 else 'Constant'} actions, `{a.sim}`, {a.episodes} episodes each (1 mm insertion noise, seed {a.seed}), at most "
        f"{a.max_steps} control steps; MuJoCo C."
        + (
            f" The wire starts turned by a uniform angle in [-{a.initial_rotation:g}, {a.initial_rotation:g}] rad."
            if a.initial_rotation > 0
            else ""
        )
        + (
            f" Every step's action: tanh(arctanh(action) + {a.noise_std} N(0, 1))." if a.noise_std > 0 else ""
        ),
        "",
        "| arch | [push, rotate] | success % | time to target (s) | median closest (mm) | median final (mm) "
        "| median of the mean over steps (mm) | episodes crossing the wall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        t = "-" if r["seconds_to_target"] is None else f"{r['seconds_to_target']:.2f}"
        lines.append(
            f"| {r['phantom']} | {r['action']} | {r['success_rate']:.0f} | {t} | {r['closest_mm_median']:.1f} | "
            f"{r['final_mm_median']:.1f} | {r['mean_mm_median']:.1f} | {r['episodes_crossing_wall']} |"
        )
    md = "\n".join(lines) + "\n"
    print(md)
    if a.out:
        cmd = "python scripts/constant_baseline.py " + " ".join(
            argv if argv is not None else __import__("sys").argv[1:]
        )
        with open(a.out + ".json", "w") as f:
            json.dump({"command": cmd, "wall_s": time.time() - t0, "results": results}, f, indent=1)
        with open(a.out + ".md", "w") as f:
            f.write(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
