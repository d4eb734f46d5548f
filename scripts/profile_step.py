"""Per-stage profile of one batched physics step (MuJoCo Warp through MJX), plus env-step and renderer times.

The scene is the env's own (``mjxcath.make("navigate", phantom=..., sim=..., num_envs=N)``). The env is first
stepped ``--warmup-steps`` control steps with a pushing action (a fresh insertion has no contacts), then its
physics state (qpos, qvel, ctrl, mocap, warm start) is copied into a MuJoCo Warp ``Data`` of ``N`` worlds built
from the same MjModel with the same capacities, and the vendored MuJoCo Warp (``mujoco.mjx.third_party.
mujoco_warp``, the copy MJX's ``impl="warp"`` runs) is stepped directly with warp arrays:

* ``host`` timing (every device): the stage functions of ``mujoco_warp._src.forward.step`` (kinematics, com_pos,
  crb, collision: broadphase / narrowphase, make_constraint, transmission, com_vel, passive (springs, damping,
  fluid), rne, actuation, factor_solve_i, solve, deriv_smooth_vel, _advance, ...) are wrapped for the profiled
  steps only, each timed with ``wp.synchronize_device()`` and ``time.perf_counter()`` around it (no graph
  capture). A parent's time not covered by its children is reported as its ``(self)`` row.
* ``events`` timing (CUDA only): MuJoCo Warp's own timers (``warp_util.EventTracer`` with the ``@event_scope``
  CUDA events), recorded in one captured graph of ``step`` and replayed, as ``testspeed --event_trace`` does.
  Events inside the solver's conditional ``capture_while`` loop are not recorded by MuJoCo Warp.
* ``total``: the step without per-stage synchronisation (a captured graph on CUDA, plain calls on CPU),
  the reference the stage sums are compared with.

Also reported: solver iterations used (``d.solver_niter``, mean/max over envs), contacts and constraint rows per
env, capacity overflow, the MJX-level jitted ``vmap(env.step)`` time per control and physics step, and the pure-JAX
128x128 top-view renderer (``mjxcath.render.TopViewRenderer``) time per batched frame.

    python scripts/profile_step.py --phantom arch1 --sim exact nofluid --num-envs 4096 --steps 10 \\
        --json profile.json --markdown PROFILE.md
    python scripts/profile_step.py --phantom tube --catheter tiny --num-envs 4 --steps 2   # CPU smoke run
"""

from __future__ import annotations

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from typing import Any  # noqa: E402

from mjxcath.cli.process import set_cpu_xla_flags  # noqa: E402
from mjxcath.provenance import commit as provenance_commit  # noqa: E402


@dataclasses.dataclass(frozen=True)
class ProfileConfig:
    """What to profile (one run per sim preset)."""

    phantom: str = "arch1"
    """Registered phantom name."""
    sims: tuple[str, ...] = ("exact",)
    """Simulation presets (``mjxcath.SIM_PRESETS``), profiled one after the other."""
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


# --------------------------------------------------------------------------- timing tree
@dataclasses.dataclass
class Node:
    """One timed function in the call tree: total seconds and calls over all profiled steps."""

    seconds: float = 0.0
    calls: int = 0
    children: dict[str, Node] = dataclasses.field(default_factory=dict)


# (module name under mujoco_warp._src, attribute): the functions ``forward.step`` reaches, wrapped where the
# caller looks them up (module globals, so calls through ``smooth.crb`` and bare ``fwd_position`` both see them)
PROBES: tuple[tuple[str, str], ...] = (
    ("forward", "step"),
    ("forward", "forward"),
    ("forward", "fwd_position"),
    ("forward", "fwd_kinematics"),
    ("forward", "fwd_velocity"),
    ("forward", "fwd_actuation"),
    ("forward", "fwd_acceleration"),
    ("forward", "implicit"),
    ("forward", "euler"),
    ("forward", "rungekutta4"),
    ("forward", "_advance"),
    ("forward", "xfrc_accumulate"),
    ("smooth", "kinematics"),
    ("smooth", "com_pos"),
    ("smooth", "camlight"),
    ("smooth", "flex"),
    ("smooth", "tendon"),
    ("smooth", "crb"),
    ("smooth", "tendon_armature"),
    ("smooth", "factor_m"),
    ("smooth", "factor_solve_i"),
    ("smooth", "solve_m"),
    ("smooth", "transmission"),
    ("smooth", "com_vel"),
    ("smooth", "rne"),
    ("smooth", "tendon_bias"),
    ("smooth", "rne_postconstraint"),
    ("collision_driver", "collision"),
    ("collision_driver", "nxn_broadphase"),
    ("collision_driver", "sap_broadphase"),
    ("collision_driver", "_narrowphase"),
    ("collision_driver", "primitive_narrowphase"),
    ("collision_driver", "convex_narrowphase"),
    ("collision_driver", "sdf_narrowphase"),
    ("constraint", "make_constraint"),
    ("passive", "passive"),
    ("solver", "solve"),
    ("derivative", "deriv_smooth_vel"),
    ("sensor", "sensor_pos"),
    ("sensor", "sensor_vel"),
    ("sensor", "sensor_acc"),
)

CATEGORIES: dict[str, str] = {
    "kinematics": "kinematics",
    "com_pos": "kinematics",
    "camlight": "kinematics",
    "flex": "kinematics",
    "tendon": "kinematics",
    "fwd_kinematics": "kinematics",
    "crb": "inertia (crb)",
    "tendon_armature": "inertia (crb)",
    "factor_m": "factorisation (M, M - dt D)",
    "factor_solve_i": "factorisation (M, M - dt D)",
    "solve_m": "factorisation (M, M - dt D)",
    "nxn_broadphase": "collision: broadphase",
    "sap_broadphase": "collision: broadphase",
    "_narrowphase": "collision: narrowphase",
    "primitive_narrowphase": "collision: narrowphase",
    "convex_narrowphase": "collision: narrowphase",
    "sdf_narrowphase": "collision: narrowphase",
    "collision": "collision: other",
    "make_constraint": "constraint rows (make_constraint)",
    "transmission": "transmission",
    "com_vel": "velocity (com_vel, rne)",
    "rne": "velocity (com_vel, rne)",
    "tendon_bias": "velocity (com_vel, rne)",
    "fwd_velocity": "velocity (com_vel, rne)",
    "passive": "passive: springs, damping, fluid",
    "fwd_actuation": "actuation",
    "fwd_acceleration": "smooth acceleration",
    "xfrc_accumulate": "smooth acceleration",
    "solve": "constraint solve",
    "_linesearch": "constraint solve",
    "_solver_iteration": "constraint solve",
    "deriv_smooth_vel": "integration: velocity derivatives (incl. fluid)",
    "implicit": "integration",
    "euler": "integration",
    "rungekutta4": "integration",
    "discrete": "integration",
    "_advance": "integration",
}
"""Function name -> stage category of the issue's breakdown; others go to ``other``."""


class HostTracer:
    """Wraps ``PROBES`` while active: each call is timed with device synchronisation before and after."""

    def __init__(self, device: Any) -> None:
        """``device``: the warp device whose queue is synchronised around every probe."""
        self.device = device
        self.root: dict[str, Node] = {}
        self._stack: list[dict[str, Node]] | None = None

    def _wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        import warp as wp

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if self._stack is None:
                return fn(*args, **kwargs)
            wp.synchronize_device(self.device)
            node = self._stack[-1].setdefault(name, Node())
            self._stack.append(node.children)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                wp.synchronize_device(self.device)
                node.seconds += time.perf_counter() - t0
                node.calls += 1
                self._stack.pop()

        return wrapper

    @contextlib.contextmanager
    def installed(self) -> Iterator[HostTracer]:
        """Install the wrappers for the duration of the block (restored afterwards, also on error)."""
        import importlib

        saved = []
        try:
            for mod_name, attr in PROBES:
                mod = importlib.import_module(f"mujoco.mjx.third_party.mujoco_warp._src.{mod_name}")
                if not hasattr(mod, attr):
                    continue
                fn = getattr(mod, attr)
                saved.append((mod, attr, fn))
                setattr(mod, attr, self._wrap(attr, fn))
            yield self
        finally:
            for mod, attr, fn in reversed(saved):
                setattr(mod, attr, fn)

    @contextlib.contextmanager
    def recording(self) -> Iterator[None]:
        """Record the probes called inside the block into ``self.root``."""
        self._stack = [self.root]
        try:
            yield
        finally:
            self._stack = None


def events_to_nodes(trace: dict[str, Any], into: dict[str, Node]) -> None:
    """Add one ``warp_util.EventTracer.trace()`` result (name -> (elapsed ms per call, sub-trace)) into ``into``."""
    for name, (events, sub) in trace.items():
        node = into.setdefault(name, Node())
        node.seconds += sum(events) / 1e3
        node.calls += len(events)
        events_to_nodes(sub, node.children)


def flatten(tree: dict[str, Node], steps: int, total_ms: float, prefix: str = "") -> list[dict[str, Any]]:
    """Rows (path, ms per step, share of ``total_ms``, calls per step, leaf) depth-first; parents get a
    ``(self)`` row for their time outside their children, so the leaf rows sum to the root's time."""
    rows: list[dict[str, Any]] = []
    for name, node in sorted(tree.items(), key=lambda kv: -kv[1].seconds):
        path = f"{prefix}/{name}" if prefix else name
        ms = 1e3 * node.seconds / steps
        rows.append(
            dict(
                path=path,
                name=name,
                ms=ms,
                share=ms / total_ms,
                calls=node.calls / steps,
                leaf=not node.children,
            )
        )
        if node.children:
            rows.extend(flatten(node.children, steps, total_ms, path))
            self_ms = ms - sum(1e3 * c.seconds / steps for c in node.children.values())
            rows.append(
                dict(
                    path=f"{path}/(self)",
                    name=name,
                    ms=self_ms,
                    share=self_ms / total_ms,
                    calls=0.0,
                    leaf=True,
                )
            )
    return rows


def categorise(rows: list[dict[str, Any]], total_ms: float) -> dict[str, dict[str, float]]:
    """Leaf rows summed per ``CATEGORIES`` entry of their function (``(self)`` rows by their parent's)."""
    out: dict[str, dict[str, float]] = {}
    for r in rows:
        if not r["leaf"]:
            continue
        cat = CATEGORIES.get(r["name"], "other")
        entry = out.setdefault(cat, {"ms": 0.0, "share": 0.0})
        entry["ms"] += r["ms"]
        entry["share"] = entry["ms"] / total_ms
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["ms"]))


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


# --------------------------------------------------------------------------- output
def _machine() -> str:
    import jax

    dev = jax.devices()[0]
    return f"{dev.device_kind} ({jax.default_backend()}), {os.cpu_count()} CPU threads, {platform.machine()}"


def _commit() -> str:
    return provenance_commit()


def _stage_table(section: dict[str, Any], total_ms: float) -> list[str]:
    lines = ["| stage | ms / step | share of sum | calls / step |", "|---|---|---|---|"]
    for r in section["stages"]:
        depth = r["path"].count("/")
        label = "&nbsp;&nbsp;" * depth + r["path"].rsplit("/", 1)[-1]
        ms = r["ms"]
        lines.append(f"| {label} | {ms:.3f} | {100 * ms / section['sum_ms']:.1f} % | {r['calls']:.1f} |")
    lines += ["", "| category | ms / step | share |", "|---|---|---|"]
    for cat, v in section["categories"].items():
        lines.append(f"| {cat} | {v['ms']:.3f} | {100 * v['share']:.1f} % |")
    return lines


def to_markdown(results: list[dict[str, Any]], header: dict[str, str]) -> str:
    """A Markdown report of all profiled presets."""
    lines = [f"## Per-stage profile of one batched physics step ({header['date']})", ""]
    lines += [f"- {k}: {v}" for k, v in header.items() if k != "date"]
    for r in results:
        mdl = r["model"]
        lines += [
            "",
            f"### {r['phantom']}, sim `{r['sim']}` (catheter: {r['catheter']}), {r['num_envs']} envs",
            "",
            f"Model: nq {mdl['nq']}, nv {mdl['nv']}, ngeom {mdl['ngeom']}, dt {1e3 * mdl['timestep']:g} ms x "
            f"{mdl['substeps']}, {mdl['integrator']}, {mdl['solver']} (cap {mdl['iterations']} it), fluid "
            f"{mdl['fluid']}. Warm-up: {r['warmup_control_steps']} control steps of action [push, rotate] = {r['warmup_action']}; then "
            f"{r['steps']} timed repeats.",
            "",
            "| measure | value |",
            "|---|---|",
            f"| physics step, no per-stage sync ({r['total_method']}) | {r['total_ms']:.3f} ms |",
            f"| sum of host-timed stages | {r['host']['sum_ms']:.3f} ms |",
        ]
        ev = r["events"]
        if "sum_ms" in ev:
            lines.append(f"| sum of MuJoCo Warp event timers | {ev['sum_ms']:.3f} ms |")
        s, c, e = r["solver_niter"], r["contacts_per_env"], r["efc_rows_per_env"]
        lines += [
            f"| solver iterations used, mean / max over envs | {s['mean']:.1f} / {s['max']:.0f} "
            f"(cap {r['solver_iterations_cap']}) |",
            f"| contacts per env, mean / max | {c['mean']:.1f} / {c['max']:.0f} |",
            f"| constraint rows per env, mean / max | {e['mean']:.1f} / {e['max']:.0f} (njmax {r['njmax']}) |",
            f"| capacity overflow | {'YES: contacts dropped, raise naconmax/njmax' if r['overflow'] else 'no'} |",
        ]
        if "env_step" in r:
            es = r["env_step"]
            lines += [
                f"| MJX jitted vmap(env.step), per control step | {es['ms_per_control_step']:.3f} ms |",
                f"| same, per physics step | {es['ms_per_physics_step']:.3f} ms "
                f"({es['physics_steps_per_s']:,.0f} physics steps/s) |",
            ]
        if "render" in r:
            lines.append(
                f"| pure-JAX {r['render']['image']} renderer, per batched frame | "
                f"{r['render']['ms_per_batched_frame']:.3f} ms |"
            )
        if "sum_ms" in ev:
            lines += ["", f"MuJoCo Warp event timers ({ev['method']}):", ""]
            lines += _stage_table(ev, r["total_ms"])
        else:
            lines += ["", f"MuJoCo Warp event timers: {ev.get('skipped') or ev.get('error')}"]
        lines += ["", f"Host-timed stages ({r['host']['method']}):", ""]
        lines += _stage_table(r["host"], r["total_ms"])
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> tuple[ProfileConfig, str | None, str | None]:
    """Command line -> (``ProfileConfig``, JSON path, Markdown path)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = ProfileConfig()
    p.add_argument("--phantom", default=d.phantom)
    p.add_argument("--sim", nargs="+", default=list(d.sims), help="one or more sim presets")
    p.add_argument("--catheter", default=None, help="catheter preset overriding the sim preset's (e.g. tiny)")
    p.add_argument("--num-envs", type=int, default=d.num_envs)
    p.add_argument("--steps", type=int, default=d.steps, help="timed repeats")
    p.add_argument("--warmup-steps", type=int, default=d.warmup_steps, help="control steps before profiling")
    p.add_argument("--push", type=float, default=d.push)
    p.add_argument("--rotate", type=float, default=d.rotate)
    p.add_argument("--image-size", type=int, default=d.image_size)
    p.add_argument("--skip-env", action="store_true")
    p.add_argument("--skip-render", action="store_true")
    p.add_argument("--skip-events", action="store_true")
    p.add_argument("--json", default=None, help="write the results as JSON here")
    p.add_argument("--markdown", default=None, help="write the Markdown report here")
    a = p.parse_args(argv)
    cfg = ProfileConfig(
        phantom=a.phantom,
        sims=tuple(a.sim),
        catheter=a.catheter,
        num_envs=a.num_envs,
        steps=a.steps,
        warmup_steps=a.warmup_steps,
        push=a.push,
        rotate=a.rotate,
        image_size=a.image_size,
        skip_env=a.skip_env,
        skip_render=a.skip_render,
        skip_events=a.skip_events,
    )
    return cfg, a.json, a.markdown


def main(argv: list[str] | None = None) -> None:
    """Profile every requested preset; print the report, write JSON/Markdown if asked."""
    set_cpu_xla_flags()
    # JAX (the env) and warp (the direct MuJoCo Warp steps) share the GPU: no 75 % preallocation by XLA
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    cfg, json_path, md_path = parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    header = {
        "date": time.strftime("%Y-%m-%d"),
        "device": _machine(),
        "commit": _commit(),
        "command": "python " + " ".join(shlex.quote(x) for x in ([sys.argv[0]] + (argv or sys.argv[1:]))),
        "versions": _versions(),
        "note": "times exclude compilation; ms per batched step over all envs",
    }
    results: list[dict[str, Any]] = []
    for sim in cfg.sims:
        results.append(profile_sim(cfg, sim))
        md = to_markdown(
            results, header
        )  # rewritten after every preset: a cut-off run keeps what it measured
        if json_path:
            with open(json_path, "w") as f:
                json.dump(
                    {"header": header, "config": dataclasses.asdict(cfg), "results": results}, f, indent=1
                )
        if md_path:
            with open(md_path, "w") as f:
                f.write(md)
    print(md, flush=True)
    if any(r["overflow"] for r in results):
        print("WARNING: contact/constraint capacity overflowed in a profiled step", file=sys.stderr)


def _versions() -> str:
    import jax
    import mujoco
    import warp as wp

    return f"jax {jax.__version__}, mujoco {mujoco.__version__}, warp {wp.config.version}"


if __name__ == "__main__":
    main()
