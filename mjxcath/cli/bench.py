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
    repeats: int = 3
    """Timings per batch size, the env's and ``mujoco.rollout``'s alternating, each from the same state with the
    same actions; the rows give the median of each (on a shared machine single timings move by 10-20 %)."""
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
        if self.repeats < 1:
            raise ValueError(f"--repeats must be >= 1, got {self.repeats}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"--num-threads must be >= 1 (or left out: every core), got {self.num_threads}")


def bench_env(args: BenchArgs, batch: int) -> dict:
    """Control steps/s of ``batch`` envs in one jitted scan (compile and warm-up excluded). Also returns, for
    the rollout baseline, the physics state the timed scan started from and its actions (``_start``,
    ``_actions``), so that both measure the same work."""
    import jax
    import numpy as np

    import mjxcath
    from mjxcath.algos.acting import batched_reset, batched_step
    from mjxcath.bench.rollout import start_of_env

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
    def run(state, actions):
        def body(s, a):
            s = batched_step(env, s, a)
            return s, (s.metrics["contact_overflow"].max(), s.metrics["num_contacts"].mean())

        return jax.lax.scan(body, state, actions)

    rng = np.random.default_rng(0)
    warm_actions, actions = (
        rng.uniform(-1.0, 1.0, (args.steps, batch, env.action_size)).astype(np.float32) for _ in range(2)
    )
    state = reset(jax.random.PRNGKey(0))
    jax.block_until_ready(state.obs)
    t0 = time.perf_counter()
    compiled = run.lower(state, warm_actions).compile()
    t_compile = time.perf_counter() - t0
    state, _ = compiled(state, warm_actions)  # warm-up
    jax.block_until_ready(state.obs)
    start = start_of_env(env, state.data)

    def timed() -> tuple[float, tuple]:
        """Seconds of the timed scan and its per-step statistics, from the same state each time (the physics
        state is a value)."""
        t0 = time.perf_counter()
        end, stats = compiled(state, actions)
        jax.block_until_ready(end.obs)
        return time.perf_counter() - t0, stats

    t_run, (overflow, contacts) = timed()
    return {
        "backend": f"env impl={env.impl}",
        "batch": batch,
        "obs": args.obs,
        "control_steps_per_s": batch * args.steps / t_run,
        "ms_per_batched_step": 1e3 * t_run / args.steps,
        "compile_s": t_compile,
        "overflow_steps": int(np.sum(np.asarray(overflow) > 0)),
        "mean_contacts": float(np.mean(np.asarray(contacts))),
        "times_s": [t_run],
        "_env": env,
        "_start": start,
        "_actions": np.swapaxes(actions, 0, 1),  # (batch, steps, nu)
        "_timed": timed,
    }


def bench_rollout(
    env, batch: int, steps: int, num_threads: int | None, start=None, actions=None, between=None, repeats=1
) -> dict:
    """``mujoco.rollout`` of ``batch`` envs for ``steps`` control steps (``substeps`` physics steps each, the
    control held), all host threads, persistent thread pool; the first call (pool start) is not timed. From
    ``start`` (``mjxcath.bench.rollout.start_of_env``: the state the env's timed scan began from, with its solver warm start) with
    ``actions`` (batch, steps, nu), the env's own, when given; else from the initial state with random
    controls. ``repeats`` timings, each followed by a call of ``between`` (e.g. another timing of the env) if given:
    the median, with every timing in ``times_s``."""
    import mujoco
    import numpy as np
    from mujoco import rollout

    from mjxcath.bench.rollout import held_controls, initial_state
    from mjxcath.sim.mujoco_c import default_num_threads

    m = env.mj_model
    sub = env.scene.physics.substeps
    nthread = num_threads or default_num_threads()
    if start is None:
        states, warm = np.tile(initial_state(m), (batch, 1)), None
    else:
        states, warm = start
    if actions is None:
        actions = np.random.default_rng(0).uniform(-1, 1, (batch, steps, m.nu))
    ctrl = held_controls(np.asarray(actions), sub)
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    times = []
    with rollout.Rollout(nthread=nthread) as r:
        r.rollout(m, datas, states, ctrl[:, : 2 * sub], initial_warmstart=warm)  # start the pool
        for _ in range(repeats):
            t0 = time.perf_counter()
            r.rollout(m, datas, states, ctrl, initial_warmstart=warm)
            times.append(time.perf_counter() - t0)
            if between is not None:
                between()
    t = float(np.median(times))
    return {
        "backend": f"mujoco.rollout {nthread} threads",
        "batch": batch,
        "obs": "-",
        "control_steps_per_s": batch * steps / t,
        "ms_per_batched_step": 1e3 * t / steps,
        "times_s": times,
        "start": "initial state" if start is None else "the env's state at the start of its timed steps",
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
    import numpy as np

    rows = []
    for b in args.batch_sizes:
        r = bench_env(args, b)
        env, start, actions, timed = r.pop("_env"), r.pop("_start"), r.pop("_actions"), r.pop("_timed")
        rows.append(r)
        env_times = r["times_s"]

        def time_env(times: list = env_times, timed=timed) -> None:
            if len(times) < args.repeats:
                times.append(timed()[0])

        base = None
        if args.rollout_baseline:  # alternating: env, rollout, env, rollout, ...
            base = bench_rollout(
                env, b, args.steps, args.num_threads, start, actions, between=time_env, repeats=args.repeats
            )
        while len(env_times) < args.repeats:
            time_env()
        t = float(np.median(env_times))
        r.update(control_steps_per_s=b * args.steps / t, ms_per_batched_step=1e3 * t / args.steps)
        if base is not None:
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
        "auto-reset on) after as many warm-up steps, compile excluded; `mujoco.rollout` from the same states with "
        "the same actions."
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
