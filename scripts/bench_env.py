"""Environment throughput: control and physics steps/s for batch sizes on the current device.

Compile time is reported apart from the timed steps; contact-capacity overflows are counted and reported (a run
that overflowed says so in its row). Optionally measures the CPU baseline on the same scene: MuJoCo C on one thread
(``mj_step``) and ``mujoco.rollout`` over all CPU threads.

    python scripts/bench_env.py --batch-sizes 1024 4096 --steps 50 --cpu-baseline --markdown docs/BENCHMARKS.md
"""

from __future__ import annotations

import sys as _sys

_sys.path.insert(0, __import__("os").path.dirname(__file__))
import argparse
import json
import os
import platform
import sys
import time

from _provenance import commit as provenance_commit  # noqa: E402
from _xla_env import set_cpu_xla_flags  # noqa: E402


def _machine() -> str:
    import jax

    dev = jax.devices()[0]
    return f"{dev.device_kind} ({jax.default_backend()}), {os.cpu_count()} CPU threads, {platform.processor() or platform.machine()}"


def _commit() -> str:
    return provenance_commit()


def bench_mjx(args, batch: int) -> dict:
    """Time ``args.steps`` control steps of ``batch`` envs in one jitted scan (after a compile call)."""
    import jax
    import jax.numpy as jnp

    import mjxcath
    from mjxcath.algos.acting import batched_reset, batched_step

    env = mjxcath.make(
        "navigate",
        phantom=args.phantom,
        catheter=args.catheter,
        physics=args.physics,
        sim=args.sim,
        impl=args.impl,
        num_envs=batch,
        obs_type=args.obs,
        max_episode_steps=args.max_episode_steps,
    )
    reset = jax.jit(lambda k: batched_reset(env, k, batch))

    @jax.jit
    def rollout(state, key):
        def body(carry, k):
            s = carry
            a = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
            s = batched_step(env, s, a)
            return s, (s.metrics["contact_overflow"].max(), s.metrics["num_contacts"].mean())

        return jax.lax.scan(body, state, jax.random.split(key, args.steps))

    t0 = time.perf_counter()
    state = reset(jax.random.PRNGKey(0))
    jax.block_until_ready(state.obs)
    t_reset = time.perf_counter() - t0
    t0 = time.perf_counter()
    lowered = rollout.lower(state, jax.random.PRNGKey(1)).compile()
    t_compile = time.perf_counter() - t0
    state, _ = lowered(state, jax.random.PRNGKey(1))  # warm-up run
    jax.block_until_ready(state.obs)
    t0 = time.perf_counter()
    state, (overflow, contacts) = lowered(state, jax.random.PRNGKey(2))
    jax.block_until_ready(state.obs)
    t_run = time.perf_counter() - t0
    ctrl = batch * args.steps / t_run
    return {
        "backend": f"mjx-{env.impl}",
        "batch": batch,
        "obs": args.obs,
        "control_steps_per_s": ctrl,
        "physics_steps_per_s": ctrl * env.scene.physics.substeps,
        "ms_per_batched_step": 1e3 * t_run / args.steps,
        "compile_s": t_compile,
        "reset_compile_s": t_reset,
        "overflow_steps": int(jnp.sum(overflow > 0)),
        "mean_contacts": float(jnp.mean(contacts)),
        "nv": env.mj_model.nv,
    }


def bench_cpu(args) -> list[dict]:
    """MuJoCo C single-thread mj_step and multi-threaded mujoco.rollout on the same model."""
    import mujoco
    import mujoco.rollout
    import numpy as np

    import mjxcath

    if args.sim:
        from mjxcath.sim.presets import get_sim_preset

        cath, phys = get_sim_preset(args.sim)
    else:
        cath, phys = mjxcath.CATHETER_PRESETS[args.catheter](), mjxcath.get_physics(args.physics)
    scene = mjxcath.build_scene(cath, mjxcath.get_phantom(args.phantom), phys)
    m = scene.model
    rng = np.random.default_rng(0)
    n = args.cpu_steps
    ctrl = rng.uniform(-1, 1, size=(n // phys.substeps + 1, m.nu)).repeat(phys.substeps, axis=0)[:n]
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    t0 = time.perf_counter()
    for i in range(n):
        d.ctrl[:] = ctrl[i]
        mujoco.mj_step(m, d)
    single = n / (time.perf_counter() - t0)
    rows = [
        {
            "backend": "mujoco-c 1 thread",
            "batch": 1,
            "obs": "-",
            "physics_steps_per_s": single,
            "control_steps_per_s": single / phys.substeps,
        }
    ]
    nthread = os.cpu_count() or 1
    nbatch = nthread * 2
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    d0 = mujoco.MjData(m)
    mujoco.mj_forward(m, d0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d0, state0, spec)
    controls = np.repeat(ctrl[None, : n // 2], nbatch, axis=0)
    t0 = time.perf_counter()
    mujoco.rollout.rollout(m, datas, np.repeat(state0[None], nbatch, axis=0), controls)
    multi = nbatch * (n // 2) / (time.perf_counter() - t0)
    rows.append(
        {
            "backend": f"mujoco.rollout {nthread} threads",
            "batch": nbatch,
            "obs": "-",
            "physics_steps_per_s": multi,
            "control_steps_per_s": multi / phys.substeps,
        }
    )
    return rows


def to_markdown(rows: list[dict], header: str) -> str:
    lines = [
        header,
        "",
        "| backend | envs | obs | control steps/s | physics steps/s | ms / batched step | compile s | overflow steps | mean contacts |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['backend']} | {r['batch']} | {r['obs']} | {r['control_steps_per_s']:,.0f} | {r['physics_steps_per_s']:,.0f} | "
            f"{r.get('ms_per_batched_step', float('nan')):.1f} | {r.get('compile_s', float('nan')):.1f} | "
            f"{r.get('overflow_steps', '-')} | {r.get('mean_contacts', float('nan')):.1f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[64])
    p.add_argument("--steps", type=int, default=20, help="control steps timed per batch size")
    p.add_argument("--phantom", default="tube")
    p.add_argument("--catheter", default="cathsim")
    p.add_argument("--physics", default="cathsim")
    p.add_argument(
        "--sim", default=None, help="sim preset (mjxcath.sim.presets), overrides --catheter/--physics"
    )
    p.add_argument("--impl", default=None, choices=[None, "jax", "warp"])
    p.add_argument("--obs", default="state", choices=["state", "pixels", "both"])
    p.add_argument("--max-episode-steps", type=int, default=2000)
    p.add_argument(
        "--cpu-baseline", action="store_true", help="also time MuJoCo C (1 thread) and mujoco.rollout"
    )
    p.add_argument("--cpu-steps", type=int, default=300, help="physics steps for the CPU baseline")
    p.add_argument("--json", default=None, help="write the rows as JSON here")
    p.add_argument("--markdown", default=None, help="append a Markdown table to this file")
    p.add_argument("--fail-on-overflow", action="store_true", help="exit 1 if contacts overflowed")
    args = p.parse_args()
    set_cpu_xla_flags()

    rows = []
    for b in args.batch_sizes:
        r = bench_mjx(args, b)
        print(json.dumps(r), flush=True)
        rows.append(r)
    if args.cpu_baseline:
        for r in bench_cpu(args):
            print(json.dumps(r), flush=True)
            rows.append(r)
    header = (
        f"### {args.phantom} / "
        + (f"sim preset `{args.sim}`" if args.sim else f"{args.catheter} catheter / physics `{args.physics}`")
        + "\n\n"
        f"Machine: {_machine()}. Commit `{_commit()}`. Command: `python {' '.join(sys.argv)}`. "
        f"Timed: {args.steps} control steps per batch (random actions, auto-reset on), compile excluded."
    )
    md = to_markdown(rows, header)
    print(md)
    if args.markdown:
        with open(args.markdown, "a") as f:
            f.write("\n" + md)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    if args.fail_on_overflow and any(r.get("overflow_steps", 0) for r in rows):
        print("contact capacity overflowed: raise PhysicsConfig.naconmax_per_env / njmax", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
