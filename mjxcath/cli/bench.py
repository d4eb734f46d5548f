"""``mjxcath-bench``: env throughput against the raw physics of MuJoCo C (``mujoco.rollout``), side by side.

For each batch size: control steps/s of the whole env (physics, metrics, auto-reset, observations; one jitted
``lax.scan`` of ``--steps`` batched steps with random actions, compile timed apart) and, in the same run, of
``mujoco.rollout`` on the same model, batch and number of steps with all host threads: the physics alone, the
fair CPU baseline. The ratio column is what the env keeps of the raw physics rate.

    mjxcath-bench --impl c --batch-sizes 1 2 8 32 128            # the MuJoCo C backend on this CPU
    mjxcath-bench --impl warp --batch-sizes 1024 4096 --obs pixels  # MuJoCo Warp on a GPU
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from typing import Literal

import tyro


@dataclasses.dataclass(frozen=True)
class BenchArgs:
    """What to measure."""

    batch_sizes: tuple[int, ...] = (1, 2, 8, 32, 128)
    """Env batch sizes."""
    steps: int = 50
    """Control steps timed per batch size (after a warm-up run of the same length)."""
    impl: Literal["c", "warp", "jax"] | None = None
    """Physics backend of the env (None: warp on a GPU, MuJoCo C otherwise)."""
    sim: str = "nofluid_stiff"
    """Simulation preset (``mjxcath.sim.presets.SIM_PRESETS``)."""
    phantom: str = "arch1"
    """Phantom."""
    obs: Literal["state", "pixels", "both"] = "state"
    """Observation type."""
    rollout_baseline: bool = True
    """Also time ``mujoco.rollout`` (all host threads) on the same model, batch and steps."""
    num_threads: int | None = None
    """Host threads for MuJoCo C (env and rollout); None: all this process may use."""
    json: str | None = None
    """Write the rows as JSON here."""
    markdown: str | None = None
    """Write the Markdown table here."""
    fail_on_overflow: bool = False
    """Exit 1 if the contact capacity overflowed (MuJoCo Warp)."""

    def __post_init__(self) -> None:
        if not self.batch_sizes or min(self.batch_sizes) < 1:
            raise ValueError(f"--batch-sizes must be one or more sizes >= 1, got {self.batch_sizes}")
        if self.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {self.steps}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"--num-threads must be >= 1 (or left out: every core), got {self.num_threads}")


def bench_env(args: BenchArgs, batch: int) -> dict:
    """Control steps/s of ``batch`` envs in one jitted scan (compile and warm-up excluded)."""
    import jax
    import jax.numpy as jnp

    import mjxcath
    from mjxcath.algos.acting import batched_reset, batched_step

    env = mjxcath.make(
        "navigate",
        phantom=args.phantom,
        sim=args.sim,
        impl=args.impl,
        num_envs=batch,
        obs_type=args.obs,
        num_threads=args.num_threads,
    )
    reset = jax.jit(lambda k: batched_reset(env, k, batch))

    @jax.jit
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
            s = batched_step(env, s, a)
            return s, (s.metrics["contact_overflow"].max(), s.metrics["num_contacts"].mean())

        return jax.lax.scan(body, state, jax.random.split(key, args.steps))

    state = reset(jax.random.PRNGKey(0))
    jax.block_until_ready(state.obs)
    t0 = time.perf_counter()
    compiled = run.lower(state, jax.random.PRNGKey(1)).compile()
    t_compile = time.perf_counter() - t0
    state, _ = compiled(state, jax.random.PRNGKey(1))  # warm-up
    jax.block_until_ready(state.obs)
    t0 = time.perf_counter()
    state, (overflow, contacts) = compiled(state, jax.random.PRNGKey(2))
    jax.block_until_ready(state.obs)
    t_run = time.perf_counter() - t0
    ctrl = batch * args.steps / t_run
    return {
        "backend": f"env impl={env.impl}",
        "batch": batch,
        "obs": args.obs,
        "control_steps_per_s": ctrl,
        "ms_per_batched_step": 1e3 * t_run / args.steps,
        "compile_s": t_compile,
        "overflow_steps": int(jnp.sum(overflow > 0)),
        "mean_contacts": float(jnp.mean(contacts)),
        "_env": env,
    }


def bench_rollout(env, batch: int, steps: int, num_threads: int | None) -> dict:
    """``mujoco.rollout`` of ``batch`` envs for ``steps`` control steps (``substeps`` physics steps each, the
    control held), all host threads, persistent thread pool; the first call (pool start) is not timed."""
    import mujoco
    import numpy as np
    from mujoco import rollout

    from mjxcath.bench.rollout import held_controls, initial_state
    from mjxcath.sim.mujoco_c import default_num_threads

    m = env.mj_model
    sub = env.scene.physics.substeps
    nthread = num_threads or default_num_threads()
    s0 = initial_state(m)
    rng = np.random.default_rng(0)
    ctrl = held_controls(rng.uniform(-1, 1, (batch, steps, m.nu)), sub)
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    with rollout.Rollout(nthread=nthread) as r:
        r.rollout(m, datas, np.tile(s0, (batch, 1)), ctrl[:, : 2 * sub])  # start the pool
        t0 = time.perf_counter()
        r.rollout(m, datas, np.tile(s0, (batch, 1)), ctrl)
        t = time.perf_counter() - t0
    return {
        "backend": f"mujoco.rollout {nthread} threads",
        "batch": batch,
        "obs": "-",
        "control_steps_per_s": batch * steps / t,
        "ms_per_batched_step": 1e3 * t / steps,
    }


def to_markdown(rows: list[dict], header: str) -> str:
    """The rows as a Markdown table under ``header``."""
    lines = [
        header,
        "",
        "| backend | envs | obs | control steps/s | ms / batched step | env / rollout | compile s | overflow steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = f"{100 * r['ratio']:.0f} %" if "ratio" in r else ""
        compile_s = f"{r['compile_s']:.1f}" if "compile_s" in r else ""
        lines.append(
            f"| {r['backend']} | {r['batch']} | {r['obs']} | {r['control_steps_per_s']:,.0f} | "
            f"{r['ms_per_batched_step']:.2f} | {ratio} | {compile_s} | {r.get('overflow_steps', '')} |"
        )
    return "\n".join(lines) + "\n"


def run(args: BenchArgs) -> list[dict]:
    """Every row of the benchmark (printed as JSON lines while it runs)."""
    rows = []
    for b in args.batch_sizes:
        r = bench_env(args, b)
        env = r.pop("_env")
        rows.append(r)
        if args.rollout_baseline:
            base = bench_rollout(env, b, args.steps, args.num_threads)
            r["ratio"] = r["control_steps_per_s"] / base["control_steps_per_s"]
            rows.append(base)
        for row in rows[-2:] if args.rollout_baseline else rows[-1:]:
            print(json.dumps(row), flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    """Parse, measure, print (and write) the table."""
    args = tyro.cli(BenchArgs, args=argv)
    from mjxcath.cli import checks, process
    from mjxcath.envs import NavConfig

    try:  # the names before any env is built
        checks.check_env(NavConfig(phantom=args.phantom, sim=args.sim), prefix="")
    except ValueError as exc:
        raise SystemExit(f"mjxcath-bench: {exc}") from None
    process.set_cpu_xla_flags()
    process.quiet_warp()
    from mjxcath import provenance

    rows = run(args)
    machine = ", ".join(provenance.gpus()) or provenance.jax_device()
    header = (
        f"### {args.phantom} / `{args.sim}` / {args.obs} observations\n\n"
        f"Machine: {machine}, {os.cpu_count()} CPU threads. Commit `{provenance.commit()}`. "
        f"Command: `{provenance.command_line()}`. Timed: {args.steps} control steps per batch (random actions, "
        "auto-reset on), compile and warm-up excluded."
    )
    md = to_markdown(rows, header)
    print(md)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(md)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    if args.fail_on_overflow and any(r.get("overflow_steps", 0) for r in rows):
        print("contact capacity overflowed: raise PhysicsConfig.naconmax_per_env / njmax", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
