"""Wall forces under each definition, and how they scale with the wire's stiffness and the rotator's gain.

    python scripts/force_scaling.py --phantom arch1 --episodes 10 --max-steps 400 \\
        --json results/force_scaling/arch1.json --markdown results/force_scaling/arch1.md

Why are our wall forces 3-4 orders of magnitude above the paper's (docs/RESULTS.md, "Force definitions")? This
holds one action (default: full push with full rotation, which reaches arch1's BCA) from the env's reset (1 mm
insertion noise, seeded) in MuJoCo C and records every catheter-wall contact's normal force at every control step,
for the catheter as it is and with its hinge stiffness (body and tip) or the rotator's torque gain scaled. Per
episode it reports each definition in use:

- ``sum_mean``: per step the sum over contacts, averaged over the episode's steps (our "mean force");
- ``per_contact_step``: per step with contacts the mean over them, averaged over those steps (our "mean force per
  contact");
- ``per_contact_all``: the mean over every contact of every step, pooled (the paper's "mean": its forces
  "averaged over contacts");
- ``max``: the largest single contact force of the episode (ours and the paper's "max");
- ``contacts``: contacts per step, and the share of steps with any.

A scenario is ``STIFFNESS_SCALE,GEAR_SCALE[,SLIDER_SCALE]`` (``--scenario 0.01,1``, repeatable): the hinge
stiffness, the rotator's torque gain, and the slider's velocity gain and damping together (the same free speed,
the stall force scaled). Forces that follow one of them say what sets them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import mujoco
import numpy as np
from constant_baseline import ball_offset

import mjxcath.sim.phantoms.arch  # noqa: F401  (registers the arches)
from mjxcath.sim.contacts import WallRange, wall_contact_forces_c
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.presets import TRAINING_DEFAULT, get_sim_preset
from mjxcath.sim.scene import build_scene

SCENARIOS: tuple[tuple[float, float, float], ...] = (
    (1.0, 1.0, 1.0),
    (0.1, 1.0, 1.0),
    (0.01, 1.0, 1.0),
    (10.0, 1.0, 1.0),
    (1.0, 0.1, 1.0),
    (1.0, 0.0, 1.0),
    (1.0, 1.0, 0.1),
    (1.0, 1.0, 0.01),
    (1.0, 0.01, 0.01),
)
"""Default (stiffness, rotator gain, slider) scales."""


def episode_forces(per_step: list[np.ndarray], control_dt: float) -> dict:
    """The definitions above for one episode from its per-step contact forces (a list of (k_t,) arrays)."""
    counts = np.array([f.size for f in per_step])
    sums = np.array([f.sum() for f in per_step])
    touched = [f for f in per_step if f.size]
    pooled = np.concatenate(touched) if touched else np.zeros(0)
    return {
        "sum_mean": float(sums.mean()) if sums.size else 0.0,
        "per_contact_step": float(np.mean([f.mean() for f in touched])) if touched else 0.0,
        "per_contact_all": float(pooled.mean()) if pooled.size else 0.0,
        "max": float(pooled.max()) if pooled.size else 0.0,
        "contacts_per_step": float(counts.mean()) if counts.size else 0.0,
        "steps_with_contact": float((counts > 0).mean()) if counts.size else 0.0,
        "seconds": len(per_step) * control_dt,
    }


def run_scenario(
    phantom_name: str,
    action: tuple[float, float],
    stiffness_scale: float,
    gear_scale: float,
    slider_scale: float,
    episodes: int,
    max_steps: int,
    sim: str,
    seed: int = 0,
    delta: float = 0.008,
    insertion_noise: float = 0.001,
    target: str = "bca",
) -> dict:
    """``episodes`` of the held ``action`` on the scaled catheter; per-episode forces and their means."""
    cath, phys = get_sim_preset(sim)
    cath = dataclasses.replace(
        cath,
        stiffness=cath.stiffness * stiffness_scale,
        tip_stiffness=cath.tip_stiffness * stiffness_scale,
        rotator_gear=cath.rotator_gear * gear_scale,
        slider_kv=cath.slider_kv * slider_scale,
        slider_damping=cath.slider_damping * slider_scale,
    )
    phantom = get_phantom(phantom_name)
    sc = build_scene(cath, phantom, phys)
    m = sc.model
    walls = WallRange.of(sc.wall_geoms)
    tgt = m.site_pos[sc.target_sites[target]].copy()
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(m)
    mount0 = d.mocap_pos[sc.mount_mocap].copy()
    rows = []
    for _ in range(episodes):
        mujoco.mj_resetData(m, d)
        d.mocap_pos[sc.mount_mocap] = mount0 + ball_offset(rng, insertion_noise)
        mujoco.mj_forward(m, d)
        per_step: list[np.ndarray] = []
        success, diverged = False, False
        for _ in range(max_steps):
            d.ctrl[:] = action
            for _ in range(phys.substeps):
                mujoco.mj_step(m, d)
            if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
                diverged = True
                break
            per_step.append(wall_contact_forces_c(d, walls))
            if np.linalg.norm(d.site_xpos[sc.head_site] - tgt) <= delta:
                success = True
                break
        rows.append({"success": success, "diverged": diverged, **episode_forces(per_step, phys.control_dt)})
    keys = [k for k in rows[0] if k not in ("success", "diverged")]
    return {
        "phantom": phantom_name,
        "action": list(action),
        "stiffness_scale": stiffness_scale,
        "gear_scale": gear_scale,
        "slider_scale": slider_scale,
        "stiffness_link1": cath.stiffness,
        "tip_stiffness": cath.tip_stiffness,
        "rotator_gear": cath.rotator_gear,
        "slider_kv": cath.slider_kv,
        "slider_damping": cath.slider_damping,
        "sim": sim,
        "episodes": episodes,
        "max_steps": max_steps,
        "success_rate": 100.0 * np.mean([r["success"] for r in rows]),
        "diverged": int(sum(r["diverged"] for r in rows)),
        "mean": {k: float(np.mean([r[k] for r in rows])) for k in keys},
        "std": {k: float(np.std([r[k] for r in rows])) for k in keys},
        "per_episode": rows,
    }


def markdown(results: list[dict], command: str, wall_s: float) -> str:
    r0 = results[0]
    lines = [
        f"Held action {r0['action']} on {r0['phantom']}, `{r0['sim']}`, {r0['episodes']} episodes of at most "
        f"{r0['max_steps']} control steps each (MuJoCo C); command: `{command}`; {wall_s:.0f} s.",
        "",
        "| stiffness x | rotator gain x | slider x | success % | sum over contacts, mean over steps (N) "
        "| per contact, mean over steps with contacts (N) | per contact, pooled over the episode (N) "
        "| max contact (N) | contacts per step | steps with contact |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        m = r["mean"]

        def f(k: str, r: dict = r) -> str:
            return f"{r['mean'][k]:.3g} ± {r['std'][k]:.2g}"

        lines.append(
            f"| {r['stiffness_scale']:g} | {r['gear_scale']:g} | {r['slider_scale']:g} | {r['success_rate']:.0f} | {f('sum_mean')} "
            f"| {f('per_contact_step')} | {f('per_contact_all')} | {f('max')} | {m['contacts_per_step']:.1f} "
            f"| {100 * m['steps_with_contact']:.0f} % |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phantom", default="arch1")
    ap.add_argument(
        "--sim", default=TRAINING_DEFAULT, help="simulation preset (default: the training default)"
    )
    ap.add_argument("--action", default="1,1", metavar="PUSH,ROTATE", help="the held action (default 1,1)")
    ap.add_argument(
        "--scenario",
        action="append",
        default=None,
        metavar="STIFFNESS,GEAR[,SLIDER]",
        help="scale factors of the hinge stiffness, the rotator gain and the slider's gain and damping, "
        "repeatable (default: " + " ".join(",".join(f"{x:g}" for x in sc) for sc in SCENARIOS) + ")",
    )
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--max-steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None)
    args = ap.parse_args(argv)

    def numbers(text: str, what: str, sizes: tuple[int, ...]) -> tuple[float, ...]:
        try:
            out = tuple(float(x) for x in text.split(","))
        except ValueError:
            out = ()
        if len(out) not in sizes:
            ap.error(f"{what} must be {' or '.join(map(str, sizes))} comma-separated numbers, got {text!r}")
        return out

    action = numbers(args.action, "--action", (2,))
    scenarios = (
        [(numbers(s, "--scenario", (2, 3)) + (1.0,))[:3] for s in args.scenario]
        if args.scenario
        else list(SCENARIOS)
    )
    if any(a <= 0 or b < 0 or c <= 0 for a, b, c in scenarios):
        ap.error("--scenario scales must be > 0 (stiffness, slider) and >= 0 (rotator gain)")
    if args.episodes < 1 or args.max_steps < 1:
        ap.error("--episodes and --max-steps must be >= 1")
    t0 = time.time()
    results = []
    for stiff, gear, slider in scenarios:
        r = run_scenario(
            args.phantom, action, stiff, gear, slider, args.episodes, args.max_steps, args.sim, args.seed
        )
        results.append(r)
        print(
            f"stiffness x{stiff:g}, gain x{gear:g}, slider x{slider:g}: {r['success_rate']:.0f} % success, "
            f"pooled per-contact {r['mean']['per_contact_all']:.3g} N, max {r['mean']['max']:.3g} N",
            flush=True,
        )
    command = "python scripts/force_scaling.py " + " ".join(argv if argv is not None else sys.argv[1:])
    md = markdown(results, command, time.time() - t0)
    print(md)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"command": command, "results": results}, fh, indent=1)
    if args.markdown:
        with open(args.markdown, "w") as fh:
            fh.write(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
