"""The per-stage profile of one batched physics step (MuJoCo Warp through MJX), with env-step and renderer times.

``ProfileArgs`` is the command line of ``scripts/profile_step.py`` (its docstring tells what is measured and
how); ``profile_sim`` profiles one sim preset, ``run`` all of them, rewriting the JSON and Markdown after each.
The timing tree (probes, host tracer, event traces, rows and categories) is ``mjxcath.bench.stages``.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import sys
import time
from typing import Annotated, Any

import tyro

from mjxcath.bench.stages import HostTracer, Node, categorise, events_to_nodes, flatten


@dataclasses.dataclass(frozen=True)
class ProfileConfig:
    """What to profile (one run per sim preset)."""

    phantom: str = "arch1"
    """Registered phantom name."""
    sims: Annotated[tuple[str, ...], tyro.conf.arg(name="sim")] = ("exact",)
    """Simulation presets (``mjxcath.SIM_PRESETS``), profiled one after the other (``--sim a b``)."""
    catheter: str | None = None
    """Catheter preset overriding the sim preset's (``tiny`` for CPU smoke runs); None: the preset's."""
    num_envs: int = 4096
    """Worlds per batched step."""
    steps: int = 10
    """Timed repeats of each measurement (physics steps for the stage profile, control steps for the env)."""
    warmup_steps: int = 30
    """Control steps of the env with the pushing action before profiling (rounded up to a multiple of steps)."""
    push: float = 1.0
    """Push/pull action during warm-up and the env-step timing."""
    rotate: float = 0.0
    """Rotate action during warm-up and the env-step timing."""
    image_size: int = 128
    """Side of the rendered top-view image."""
    skip_env: bool = False
    """Skip the MJX-level env step timing (warm-up still runs)."""
    skip_render: bool = False
    """Skip the renderer timing."""
    skip_events: bool = False
    """Skip MuJoCo Warp's event timers (CUDA only anyway)."""

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.steps < 1 or self.warmup_steps < 0 or not self.sims:
            raise ValueError(
                "ProfileConfig needs num_envs >= 1, steps >= 1, warmup_steps >= 0 and a sim preset"
            )


@dataclasses.dataclass(frozen=True)
class ProfileArgs:
    """Command line of the profile: what to profile and where the report goes."""

    config: Annotated[ProfileConfig, tyro.conf.arg(name="")] = ProfileConfig()
    """What to profile."""
    json: str | None = None
    """Write the results as JSON here."""
    markdown: str | None = None
    """Write the Markdown report here."""


# --------------------------------------------------------------------------- the profile
def _stats(x: Any) -> dict[str, float]:
    import numpy as np

    x = np.asarray(x, float)
    return {"mean": float(x.mean()), "max": float(x.max()), "min": float(x.min())}


STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart", "time")
"""The ``mjx.Data`` fields that make the physics state (everything else ``step`` recomputes)."""


def warp_data_from_env(mj_model: Any, data: dict[str, Any], num_envs: int, naconmax: int, njmax: int) -> Any:
    """A MuJoCo Warp ``Data`` of ``num_envs`` worlds holding a batched physics state.

    Args:
      mj_model: the scene's MjModel.
      data: ``STATE_FIELDS`` name -> array with a leading (num_envs,) axis (e.g. ``qpos`` (num_envs, nq)).
      num_envs: worlds.
      naconmax: contact capacity summed over worlds.
      njmax: constraint rows per world.
    """
    import numpy as np
    from mujoco.mjx.third_party import mujoco_warp as mjw

    dw = mjw.make_data(mj_model, nworld=num_envs, naconmax=naconmax, njmax=njmax)
    for name in STATE_FIELDS:
        dst = getattr(dw, name, None)
        src = data.get(name)
        if dst is None or src is None or dst.size == 0:
            continue
        src, like = np.asarray(src), dst.numpy()
        if src.size != like.size:
            raise ValueError(f"{name}: env data has {src.shape}, warp data {like.shape}")
        dst.assign(src.reshape(like.shape).astype(like.dtype))
    return dw


def sample_counts(dw: Any, num_envs: int) -> dict[str, Any]:
    """Solver iterations, contacts and constraint rows per env of the current warp data, and overflow flags."""
    import numpy as np

    nacon = int(dw.nacon.numpy()[0])
    ncollision = int(dw.ncollision.numpy()[0])
    worlds = dw.contact.worldid.numpy()[: min(nacon, dw.naconmax)]
    return {
        "niter": dw.solver_niter.numpy().astype(float),
        "nefc": dw.nefc.numpy().astype(float),
        "ncon": np.bincount(worlds, minlength=num_envs).astype(float),
        "overflow": bool(
            nacon > dw.naconmax or ncollision > dw.naconmax or int(dw.nefc.numpy().max()) > dw.njmax
        ),
    }


def profile_physics(
    mj_model: Any, data: dict[str, Any], cfg: ProfileConfig, naconmax: int, njmax: int
) -> dict[str, Any]:
    """Stage times, totals and counts of ``cfg.steps`` MuJoCo Warp steps from the state ``data`` (see
    ``warp_data_from_env``)."""
    import numpy as np
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw
    from mujoco.mjx.third_party.mujoco_warp._src import forward, warp_util

    device = wp.get_device()
    out: dict[str, Any] = {"warp_device": str(device), "naconmax": naconmax, "njmax": njmax}
    with wp.ScopedDevice(device):
        m = mjw.put_model(mj_model)
        d = warp_data_from_env(mj_model, data, cfg.num_envs, naconmax, njmax)
        t0 = time.perf_counter()
        forward.step(m, d)  # kernel compile / load (usually cached by MJX already)
        wp.synchronize_device(device)
        out["first_step_s"] = time.perf_counter() - t0

        # 1. total without per-stage synchronisation
        graph = None
        if device.is_cuda:
            with wp.ScopedCapture() as capture:
                forward.step(m, d)
            graph = capture.graph
            wp.capture_launch(graph)
        else:
            forward.step(m, d)
        wp.synchronize_device(device)
        per_step = []
        for _ in range(cfg.steps):
            t0 = time.perf_counter()
            if graph is not None:
                wp.capture_launch(graph)
            else:
                forward.step(m, d)
            wp.synchronize_device(device)
            per_step.append(1e3 * (time.perf_counter() - t0))
        out["total_ms"] = sum(per_step) / cfg.steps
        out["total_ms_min"] = min(per_step)
        out["total_method"] = "captured CUDA graph" if graph is not None else "plain calls (no graph capture)"
        del graph  # frees the graph's allocations before the next capture

        # 2. host-timed stages, with counts after every step
        tracer = HostTracer(device)
        counts, host_steps = [], []
        with tracer.installed():
            for _ in range(cfg.steps):
                t0 = time.perf_counter()
                with tracer.recording():
                    forward.step(m, d)
                    wp.synchronize_device(device)
                host_steps.append(1e3 * (time.perf_counter() - t0))
                counts.append(sample_counts(d, cfg.num_envs))
        host_total = 1e3 * sum(n.seconds for n in tracer.root.values()) / cfg.steps
        rows = flatten(tracer.root, cfg.steps, host_total)
        out["host"] = {
            "method": "wp.synchronize_device + time.perf_counter around each stage function, no graph capture",
            "sum_ms": host_total,
            "step_ms_min": min(host_steps),
            "stages": rows,
            "categories": categorise(rows, host_total),
        }
        out["solver_niter"] = _stats(np.concatenate([c["niter"] for c in counts]))
        out["contacts_per_env"] = _stats(np.concatenate([c["ncon"] for c in counts]))
        out["efc_rows_per_env"] = _stats(np.concatenate([c["nefc"] for c in counts]))
        out["overflow"] = any(c["overflow"] for c in counts)
        out["solver_iterations_cap"] = int(mj_model.opt.iterations)

        # 3. MuJoCo Warp's own event timers (CUDA events in a captured graph, as testspeed --event_trace)
        if cfg.skip_events:
            out["events"] = {"skipped": "--skip-events"}
        elif not device.is_cuda:
            out["events"] = {"skipped": "MuJoCo Warp's event timers need CUDA events; host timing only"}
        else:
            try:
                tree: dict[str, Node] = {}
                with warp_util.EventTracer(enabled=True) as ev:
                    with wp.ScopedCapture() as capture:
                        forward.step(m, d)
                    for _ in range(cfg.steps):
                        wp.capture_launch(capture.graph)
                        wp.synchronize_device(device)
                        events_to_nodes(ev.trace(), tree)
                ev_total = 1e3 * sum(n.seconds for n in tree.values()) / cfg.steps
                ev_rows = flatten(tree, cfg.steps, ev_total)
                out["events"] = {
                    "method": "mujoco_warp warp_util.EventTracer (CUDA events of @event_scope functions) in a "
                    "captured graph; nothing is recorded inside the solver's capture_while loop",
                    "sum_ms": ev_total,
                    "stages": ev_rows,
                    "categories": categorise(ev_rows, ev_total),
                }
            except Exception as e:  # noqa: BLE001 - report, keep the host profile
                out["events"] = {"error": f"{type(e).__name__}: {e}"}
    return out


def time_env_and_render(env: Any, state: Any, cfg: ProfileConfig, phantom: Any) -> tuple[Any, dict[str, Any]]:
    """Warm the env up with the pushing action, then time the jitted env step and the renderer."""
    import jax
    import jax.numpy as jnp

    from mjxcath.algos.acting import batched_step

    action = jnp.tile(jnp.asarray([cfg.push, cfg.rotate], jnp.float32), (cfg.num_envs, 1))

    @jax.jit
    def chunk(s: Any) -> Any:
        def body(s: Any, _: None) -> tuple[Any, None]:
            return batched_step(env, s, action), None

        return jax.lax.scan(body, s, None, length=cfg.steps)[0]

    out: dict[str, Any] = {}
    t0 = time.perf_counter()
    state = jax.block_until_ready(chunk(state))
    out["env_compile_and_first_chunk_s"] = time.perf_counter() - t0
    for _ in range(max(0, -(-cfg.warmup_steps // cfg.steps) - 1)):
        state = chunk(state)
    state = jax.block_until_ready(state)
    if not cfg.skip_env:
        t0 = time.perf_counter()
        state = jax.block_until_ready(chunk(state))
        ms = 1e3 * (time.perf_counter() - t0) / cfg.steps
        sub = env.scene.physics.substeps
        out["env_step"] = {
            "ms_per_control_step": ms,
            "ms_per_physics_step": ms / sub,
            "substeps": sub,
            "physics_steps_per_s": 1e3 * cfg.num_envs / (ms / sub),
            "contact_overflow": float(state.metrics["contact_overflow"].max()),
        }
    if not cfg.skip_render:
        from mjxcath.render import TopViewRenderer

        r = TopViewRenderer(
            env.mj_model,
            phantom,
            width=cfg.image_size,
            height=cfg.image_size,
            catheter_geoms=env.scene.catheter_geoms,
        )
        draw = jax.jit(jax.vmap(lambda xpos, xmat: r.draw(r.render_state(xpos, xmat))))
        xpos, xmat = state.data.geom_xpos, state.data.geom_xmat
        t0 = time.perf_counter()
        img = jax.block_until_ready(draw(xpos, xmat))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(cfg.steps):
            img = draw(xpos, xmat)
        jax.block_until_ready(img)
        out["render"] = {
            "ms_per_batched_frame": 1e3 * (time.perf_counter() - t0) / cfg.steps,
            "image": f"{cfg.image_size}x{cfg.image_size} uint8",
            "compile_s": compile_s,
            "nonblank": bool(img.min() != img.max()),
        }
    return state, out


def profile_sim(cfg: ProfileConfig, sim: str) -> dict[str, Any]:
    """The whole profile of one sim preset."""
    import jax
    import numpy as np

    import mjxcath
    from mjxcath.algos.acting import batched_reset

    overrides: dict[str, Any] = {}
    if cfg.catheter is not None:
        overrides["catheter_config"] = mjxcath.CATHETER_PRESETS[cfg.catheter]()
    t0 = time.perf_counter()
    env = mjxcath.make(
        "navigate", phantom=cfg.phantom, sim=sim, num_envs=cfg.num_envs, impl="warp", **overrides
    )
    state = jax.jit(lambda k: batched_reset(env, k, cfg.num_envs))(jax.random.PRNGKey(0))
    state = jax.block_until_ready(state)
    res: dict[str, Any] = {"sim": sim, "phantom": cfg.phantom, "num_envs": cfg.num_envs, "steps": cfg.steps}
    res.update(catheter=cfg.catheter or "preset's", warmup_action=[cfg.push, cfg.rotate])
    res["build_and_reset_s"] = time.perf_counter() - t0
    m = env.mj_model
    phys = env.scene.physics
    res["model"] = {
        "nq": m.nq,
        "nv": m.nv,
        "ngeom": m.ngeom,
        "timestep": float(m.opt.timestep),
        "substeps": phys.substeps,
        "integrator": phys.integrator,
        "solver": phys.solver,
        "iterations": phys.iterations,
        "fluid": phys.fluid,
    }
    state, timings = time_env_and_render(env, state, cfg, mjxcath.get_phantom(cfg.phantom))
    res.update(timings)
    res["warmup_control_steps"] = cfg.steps * max(1, -(-cfg.warmup_steps // cfg.steps))
    res["env_contacts_per_env_after_warmup"] = _stats(state.metrics["num_contacts"])
    # the physics state on the host; the env's device buffers are freed before warp allocates its own
    host_data = {k: np.asarray(getattr(state.data, k)) for k in STATE_FIELDS if hasattr(state.data, k)}
    del state
    res.update(profile_physics(m, host_data, cfg, phys.naconmax_per_env * cfg.num_envs, phys.njmax))
    return res


# --------------------------------------------------------------------------- the run
def header(command: str | None = None) -> dict[str, str]:
    """Provenance of the profile: date, device, commit, command (None: this process's), versions."""
    from mjxcath import provenance

    return {
        "date": time.strftime("%Y-%m-%d"),
        "device": f"{provenance.jax_device()}, {os.cpu_count()} CPU threads, {platform.machine()}",
        "commit": provenance.commit(),
        "command": command or provenance.command_line(),
        "versions": provenance.versions_text(),
        "note": "times exclude compilation; ms per batched step over all envs",
    }


def run(args: ProfileArgs, command: str | None = None) -> list[dict[str, Any]]:
    """Profile every requested preset; print the report, write JSON/Markdown if asked (rewritten after every
    preset: a cut-off run keeps what it measured). Returns ``profile_sim`` of each preset."""
    from mjxcath.bench import tables

    cfg = args.config
    head = header(command)
    results: list[dict[str, Any]] = []
    for sim in cfg.sims:
        results.append(profile_sim(cfg, sim))
        md = tables.profile_markdown(results, head)
        if args.json:
            tables.write_json(
                args.json, {"header": head, "config": dataclasses.asdict(cfg), "results": results}
            )
        if args.markdown:
            tables.write_text(args.markdown, md)
    print(md, flush=True)
    if any(r["overflow"] for r in results):
        print("WARNING: contact/constraint capacity overflowed in a profiled step", file=sys.stderr)
    return results
