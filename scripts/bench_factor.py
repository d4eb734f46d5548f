"""Mass-matrix factorisation options of MuJoCo Warp against each other and against MuJoCo C, in one process.

For each (sim preset, batch size, variant), on the arch1 phantom: physics-only control steps/s of a jitted
``lax.scan`` over control steps, each ``substeps`` x ``vmap(mjx.step)`` with ``impl="warp"`` (the env's physics
without its metrics and observation), compile time apart; contact capacity sized from the preset
(``naconmax_per_env`` x batch, ``njmax`` per env) and any overflow reported; a trajectory check against MuJoCo C
(the head of the first ``--check-envs`` envs after all control steps of the run, from the same initial state under
the same controls, so a fast but wrong variant is flagged); and the fair CPU baseline, ``mujoco.rollout`` on all
host threads from the warmed GPU state of the same preset and batch (fewer envs when the preset is too slow for
``--cpu-budget-s``; the rate is per env step either way).

A variant is ``<mass_matrix>[+bd=<threads>][+jac=<jacobian>]`` (``PhysicsConfig.mass_matrix``,
``tile_block_dim``, ``jacobian``): ``auto`` is MuJoCo Warp as today (the 168-DOF wire: sparse L'DL),
``dense_tile`` one dense tile Cholesky in shared memory (``mjxcath.sim.mass_matrix``), ``dense_tile+bd=128`` the
same with 128 threads per tile block. ``jac=dense`` is refused by MuJoCo Warp beyond 60 DOFs.

Order (a cut run keeps the most important numbers): the first sim at the first batch size with every
``--variants`` entry (``mujoco.rollout`` after the first two), then the other sims at the first batch size, then
the first sim at the other batch sizes, then the rest, each with ``--sweep-variants`` (``best``: the fastest
variant of the first pair that passed the check). ``--out DIR`` gets ``bench_factor.json`` and
``BENCH_FACTOR.md``, rewritten after every measurement; a progress line is printed after each.

    python scripts/bench_factor.py --out results/bench_factor_h100      # GPU: ~7 min on one H100 or H200
    python scripts/bench_factor.py --out /tmp/bf --phantom tube --catheter tiny --sims nofluid_stiff \
        --batch-sizes 2 --steps 2 --warmup-steps 2 --variants auto sparse   # CPU smoke run, ~25 s

No measurement starts after ``--deadline-s`` (420 s from the start of the process; each is cut to the time left
and to ``--config-budget-s``), so with its last measurement the run ends within ~8 minutes. On the GPU host (the
wheels installed in /tmp/site), in one line, cut at 470 s whatever happens, the files in $OUT:

    export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 MJXCATH_COMMIT=<commit>; mkdir -p $OUT; \
    timeout -k 10 470 python scripts/bench_factor.py --out $OUT 2>&1 | grep --line-buffered -v '^Module ' \
    > $OUT/log; tail -n 30 $OUT/log; cat $OUT/BENCH_FACTOR.md
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import gc
import json
import math
import os
import time
from typing import Any

import tyro

_T_START = time.perf_counter()  # the deadline counts from the start of the process
PRIMARY_VARIANTS = ("auto", "dense_tile", "dense_tile+bd=128")


@dataclasses.dataclass(frozen=True)
class Args:
    """Command line of the factorisation benchmark."""

    out: str = "results/bench_factor"
    """Folder for ``bench_factor.json`` and ``BENCH_FACTOR.md``."""
    phantom: str = "arch1"
    """Registered phantom."""
    sims: tuple[str, ...] = ("nofluid_stiff", "stiff_euler", "exact", "links42")
    """Sim presets (``mjxcath.sim.presets.SIM_PRESETS``); the first is measured first and most."""
    batch_sizes: tuple[int, ...] = (4096, 1024, 16384, 256)
    """Envs per batched step; the first is measured first and most."""
    variants: tuple[str, ...] = PRIMARY_VARIANTS
    """Variants for the first sim at the first batch size, in this order (``auto`` first: the reference)."""
    sweep_variants: tuple[str, ...] = ("best", "auto")
    """Variants for every other (sim, batch) pair; ``best`` is the fastest checked variant of the first pair."""
    catheter: str | None = None
    """Catheter preset replacing the sim preset's (``tiny`` for a CPU smoke run); None: the preset's."""
    steps: int = 5
    """Control steps per jitted chunk; the last chunk is the timed one."""
    warmup_steps: int = 15
    """Control steps after the first (compiling) chunk and before the timed one (rounded up to whole chunks)."""
    check_envs: int = 4
    """Envs of each batch compared with MuJoCo C after all control steps of the run."""
    check_tol_m: float = 2e-3
    """Head deviation from MuJoCo C (m) above which a variant is flagged (float32 vs float64 through contacts)."""
    config_budget_s: float = 75.0
    """Seconds one (sim, batch, variant) measurement may take; fewer warm-up chunks when it would take more."""
    deadline_s: float = 420.0
    """Seconds after start after which no measurement begins (each is also cut to the time left)."""
    min_task_s: float = 20.0
    """A measurement is skipped when less than this is left before the deadline."""
    cpu: bool = True
    """Measure the ``mujoco.rollout`` baseline of each (sim, batch)."""
    cpu_threads: int | None = None
    """Threads of ``mujoco.rollout``; None: all CPUs of the host."""
    cpu_budget_s: float = 15.0
    """Seconds of the timed ``mujoco.rollout``: fewer envs than the batch when the preset is slower."""
    seed: int = 0
    """Seed of the random controls (push in [0.3, 1], rotate in [-1, 1], per env and control step)."""

    def __post_init__(self) -> None:
        if (
            min(self.steps, self.check_envs) < 1
            or self.warmup_steps < 0
            or not self.sims
            or not self.batch_sizes
        ):
            raise ValueError(
                "bench_factor needs steps >= 1, check_envs >= 1, warmup_steps >= 0, sims and batches"
            )


# --------------------------------------------------------------------------- variants
@dataclasses.dataclass(frozen=True)
class Variant:
    """A factorisation setting: fields of ``PhysicsConfig``."""

    name: str
    mass_matrix: str = "auto"
    tile_block_dim: int | None = None
    jacobian: str | None = None  # None: the preset's

    def physics(self, base: Any) -> Any:
        """``base`` (a PhysicsConfig) with this variant's fields."""
        changes: dict[str, Any] = {"mass_matrix": self.mass_matrix, "tile_block_dim": self.tile_block_dim}
        if self.jacobian is not None:
            changes["jacobian"] = self.jacobian
        return dataclasses.replace(base, **changes)


def parse_variant(text: str) -> Variant:
    """``dense_tile+bd=128+jac=sparse`` -> Variant."""
    head, *opts = text.split("+")
    fields: dict[str, Any] = {"mass_matrix": head}
    for opt in opts:
        key, _, value = opt.partition("=")
        if key == "bd":
            fields["tile_block_dim"] = int(value)
        elif key == "jac":
            fields["jacobian"] = value
        else:
            raise ValueError(f"variant {text!r}: unknown option {key!r} (bd=<threads>, jac=<jacobian>)")
    from mjxcath.sim.physics import MASS_MATRIX_OPTIONS

    if head not in MASS_MATRIX_OPTIONS:
        raise ValueError(f"variant {text!r}: mass_matrix must be one of {MASS_MATRIX_OPTIONS}")
    return Variant(name=text, **fields)


def plan(args: Args) -> list[tuple[str, str, int, str]]:
    """The measurements in order: ("gpu" | "cpu", sim, batch, variant name or "")."""
    sims, batches = args.sims, args.batch_sizes
    tasks: list[tuple[str, str, int, str]] = []

    def pair(sim: str, batch: int, variants: tuple[str, ...], cpu_after: int) -> None:
        for i, v in enumerate(variants):
            if args.cpu and i == cpu_after:
                tasks.append(("cpu", sim, batch, ""))
            tasks.append(("gpu", sim, batch, v))
        if args.cpu and cpu_after >= len(variants):
            tasks.append(("cpu", sim, batch, ""))

    pair(sims[0], batches[0], args.variants, 2)
    for sim in sims[1:]:
        pair(sim, batches[0], args.sweep_variants, 1)
    for batch in batches[1:]:
        pair(sims[0], batch, args.sweep_variants, 1)
    for batch in batches[1:]:
        for sim in sims[1:]:
            pair(sim, batch, args.sweep_variants[:1], 1)
    return tasks


# --------------------------------------------------------------------------- the benchmark
class Bench:
    """State shared by the measurements of one run: scenes, controls, warmed states, MuJoCo C references."""

    def __init__(self, args: Args) -> None:
        import mjxcath
        from mjxcath.sim.phantoms import get_phantom

        self.args = args
        self.t0 = _T_START
        self.phantom = get_phantom(args.phantom)
        self.catheter_override = mjxcath.CATHETER_PRESETS[args.catheter]() if args.catheter else None
        self.rows: list[dict[str, Any]] = []
        self.warm: dict[
            tuple[str, int], dict[str, Any]
        ] = {}  # (sim, batch) -> warmed state for mujoco.rollout
        self.nthread = args.cpu_threads or os.cpu_count() or 1

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    @functools.cache  # noqa: B019 - one Bench per process
    def preset(self, sim: str) -> tuple[Any, Any]:
        from mjxcath.sim.presets import get_sim_preset

        cath, phys = get_sim_preset(sim)
        return (self.catheter_override or cath), phys

    @functools.cache  # noqa: B019
    def scene(self, sim: str, jacobian: str | None) -> Any:
        from mjxcath.sim.scene import build_scene

        cath, phys = self.preset(sim)
        if jacobian is not None:
            phys = dataclasses.replace(phys, jacobian=jacobian)
        return build_scene(cath, self.phantom, phys)

    @functools.cache  # noqa: B019
    def controls(self, batch: int, nu: int, length: int) -> Any:
        """(length, batch, nu) float32: push in [0.3, 1] and rotate in [-1, 1], fixed per env and control step."""
        import numpy as np

        rng = np.random.default_rng(self.args.seed)
        c = rng.uniform(-1.0, 1.0, size=(length, batch, nu))
        c[..., 0] = 0.3 + 0.35 * (c[..., 0] + 1.0)
        return c.astype(np.float32)

    # ----------------------------------------------------------------------- MuJoCo C
    @functools.cache  # noqa: B019
    def reference_heads(self, sim: str, jacobian: str | None, batch: int, n_control: int) -> Any:
        """Head positions (k, 3) of MuJoCo C for the first ``check_envs`` envs after ``n_control`` control steps."""
        import mujoco
        import mujoco.rollout
        import numpy as np

        sc = self.scene(sim, jacobian)
        m, sub = sc.model, sc.physics.substeps
        k = min(self.args.check_envs, batch)
        ctrl = self.controls(batch, m.nu, self.n_controls())[:n_control, :k]  # (T, k, nu)
        control = np.repeat(np.swapaxes(ctrl, 0, 1), sub, axis=1).astype(np.float64)  # (k, T * sub, nu)
        d = mujoco.MjData(m)
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state0 = np.zeros(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state0, spec)
        datas = [mujoco.MjData(m) for _ in range(min(k, self.nthread))]
        state, _ = mujoco.rollout.rollout(m, datas, np.repeat(state0[None], k, axis=0), control)
        heads = []
        for i in range(k):
            mujoco.mj_setState(m, d, state[i, -1], spec)
            heads.append(head_from_qpos(m, sc.head_site, d.qpos, d.mocap_pos, d.mocap_quat))
        return np.stack(heads)

    def bench_cpu(self, sim: str, batch: int, budget: float) -> dict[str, Any]:
        """``mujoco.rollout`` on all threads over ``steps`` control steps from the warmed GPU state of (sim, batch)."""
        import mujoco
        import mujoco.rollout
        import numpy as np

        sc = self.scene(sim, None)
        m, sub, steps = sc.model, sc.physics.substeps, self.args.steps
        row: dict[str, Any] = {
            "kind": "cpu",
            "sim": sim,
            "batch": batch,
            "backend": f"mujoco.rollout {self.nthread} threads",
        }
        warm = self.warm.get((sim, batch))
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        nstate = mujoco.mj_stateSize(m, spec)
        d = mujoco.MjData(m)
        if warm is None:  # no GPU run of this pair: the initial state, controls from step 0
            state0 = np.zeros(nstate)
            mujoco.mj_getState(m, d, state0, spec)
            states, warmstart, t_start = np.repeat(state0[None], batch, axis=0), None, 0
            row["start"] = "initial state (no GPU run of this pair)"
        else:
            states = np.zeros((batch, nstate))
            for i in range(batch):
                for name in ("qpos", "qvel", "act", "mocap_pos", "mocap_quat"):
                    getattr(d, name)[:] = warm[name][i].reshape(getattr(d, name).shape)
                d.time = float(warm["time"][i])
                mujoco.mj_getState(m, d, states[i], spec)
            warmstart, t_start = warm["qacc_warmstart"].astype(np.float64), warm["t_start"]
            row["start"] = f"warmed GPU state of {warm['variant']} after {t_start} control steps"
        ctrl = self.controls(batch, m.nu, self.n_controls())[t_start : t_start + steps]  # (steps, batch, nu)
        control = np.repeat(np.swapaxes(ctrl, 0, 1), sub, axis=1).astype(np.float64)  # (batch, steps*sub, nu)
        with mujoco.rollout.Rollout(nthread=self.nthread) as pool:
            datas = [mujoco.MjData(m) for _ in range(self.nthread)]
            n = min(batch, self.nthread)
            ws = None if warmstart is None else warmstart[:n]
            t0 = time.perf_counter()
            pool.rollout(
                m, datas, states[:n], control[:n, :sub], initial_warmstart=ws
            )  # probe: 1 control step
            probe = time.perf_counter() - t0
            env_steps_per_s = n / max(probe, 1e-9)  # control steps of single envs per second
            fit = int(budget * env_steps_per_s / steps) // self.nthread * self.nthread
            n = max(min(batch, self.nthread), min(batch, fit))
            ws = None if warmstart is None else warmstart[:n]
            t0 = time.perf_counter()
            pool.rollout(m, datas, states[:n], control[:n], initial_warmstart=ws)
            wall = time.perf_counter() - t0
        rate = n * steps / wall
        row.update(
            envs_measured=n,
            steps=steps,
            wall_s=wall,
            control_steps_per_s=rate,
            physics_steps_per_s=rate * sub,
            ms_per_control_step=1e3 * wall / steps,
        )
        return row

    def n_controls(self) -> int:
        """Control steps the controls array covers (the longest run: first chunk, warm-up chunks, timed chunk)."""
        a = self.args
        return a.steps * (2 + math.ceil(a.warmup_steps / a.steps))

    # ----------------------------------------------------------------------- MJX impl="warp"
    def bench_gpu(
        self, sim: str, batch: int, variant: Variant, budget: float, store_warm: bool
    ) -> dict[str, Any]:
        """One (sim, batch, variant): build, compile, first chunk, warm-up chunks, timed chunk, check."""
        import jax
        import jax.numpy as jnp
        import numpy as np
        from mujoco import mjx
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

        from mjxcath.sim import mass_matrix as mm

        t_task = time.perf_counter()
        a = self.args
        _, base = self.preset(sim)
        physics = variant.physics(base)
        sc = self.scene(sim, variant.jacobian)
        m, sub = sc.model, physics.substeps
        row: dict[str, Any] = {"kind": "gpu", "sim": sim, "batch": batch, "variant": variant.name}
        row["physics"] = {
            "mass_matrix": physics.mass_matrix,
            "tile_block_dim": physics.tile_block_dim,
            "jacobian": physics.jacobian,
            "integrator": physics.integrator,
            "substeps": sub,
            "fluid": physics.fluid,
        }
        row["model"] = {"nv": int(m.nv), "nC": int(m.nC), "ngeom": int(m.ngeom), "trees": mm.tree_sizes(m)}
        t0 = time.perf_counter()
        mx = mm.put_model_warp(m, physics)
        d0 = mm.make_data_warp(m, physics, batch)
        mm.check_layout(mx, d0)
        row["build_s"] = time.perf_counter() - t0
        row["layout"] = mm.describe_layout(mx)
        row["naconmax"] = physics.naconmax_per_env * batch
        row["njmax"] = physics.njmax

        per_env, shared = _state_bytes(d0)
        row["state_bytes"] = {"per_env": per_env, "shared": shared}
        need, limit = 1.2 * (per_env * batch + shared), _device_bytes_limit()
        if limit and need > limit:
            row["skipped"] = (
                f"predicted {need / 2**30:.1f} GiB of state > device limit {limit / 2**30:.1f} GiB"
            )
            return row

        k = a.steps
        ctrl = self.controls(batch, m.nu, self.n_controls())
        bits = jnp.asarray([1 << i for i in range(16)], jnp.int32)
        vstep = jax.vmap(lambda d: mjx.step(mx, d))

        def chunk(d, acc, ctrls):
            def body(carry, c):
                d, acc = carry
                d = d.replace(ctrl=c.astype(d.ctrl.dtype))
                for _ in range(sub):
                    d = vstep(d)
                    impl = d._impl
                    acc = {
                        "flags": acc["flags"] | jnp.any((impl.overflow[:, None] & bits) != 0, axis=0),
                        "nacon_max": jnp.maximum(acc["nacon_max"], impl.nacon.max()),
                        "nacon_sum": acc["nacon_sum"] + impl.nacon.max().astype(jnp.float32),
                        "nefc_max": jnp.maximum(acc["nefc_max"], impl.nefc.max()),
                        "nefc_sum": acc["nefc_sum"] + impl.nefc.mean(),
                        "substeps": acc["substeps"] + 1,
                    }
                return (d, acc), None

            return jax.lax.scan(body, (d, acc), ctrls)[0]

        def fresh_acc():
            return {
                "flags": jnp.zeros(16, bool),
                "nacon_max": jnp.zeros((), jnp.int32),
                "nacon_sum": jnp.zeros((), jnp.float32),
                "nefc_max": jnp.zeros((), jnp.int32),
                "nefc_sum": jnp.zeros((), jnp.float32),
                "substeps": jnp.zeros((), jnp.int32),
            }

        d = jax.vmap(lambda c: d0.replace(ctrl=c))(jnp.asarray(ctrl[0]))
        acc = fresh_acc()
        run = jax.jit(chunk, donate_argnums=(0, 1))
        t0 = time.perf_counter()
        compiled = run.lower(d, acc, jnp.asarray(ctrl[0:k])).compile()
        row["compile_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        d, acc = compiled(d, acc, jnp.asarray(ctrl[0:k]))
        jax.block_until_ready(d.qpos)
        row["first_chunk_s"] = time.perf_counter() - t0  # MuJoCo Warp's kernels, graph capture, k steps
        done, chunk_s, host = k, [], None
        warm_chunks = max(1, math.ceil(a.warmup_steps / k))  # >= 1: the timed chunk never captures graphs
        while True:
            left = budget - (time.perf_counter() - t_task)
            last = bool(chunk_s) and (len(chunk_s) >= warm_chunks or left < 2.5 * chunk_s[-1])
            if last:
                # outside the timing: the warmed state for mujoco.rollout, the counters before the timed chunk
                if store_warm:
                    host = {n: np.asarray(getattr(d, n)) for n in _STATE_FIELDS}
                    host.update(t_start=done, variant=variant.name)
                before = {kk: np.asarray(v) for kk, v in acc.items()}
            c = jax.block_until_ready(jnp.asarray(ctrl[done : done + k]))
            t0 = time.perf_counter()
            d, acc = compiled(d, acc, c)
            jax.block_until_ready(d.qpos)
            chunk_s.append(time.perf_counter() - t0)
            done += k
            if last:
                break
        wall = chunk_s[-1]
        stats = {kk: np.asarray(v) for kk, v in acc.items()}
        rate = batch * k / wall
        row.update(
            warmup_steps=done - 2 * k,
            timed_steps=k,
            control_steps_total=done,
            timed_chunk_s=wall,
            warm_chunk_s=chunk_s[:-1],
            control_steps_per_s=rate,
            physics_steps_per_s=rate * sub,
            ms_per_control_step=1e3 * wall / k,
        )
        known = {int(f): f.name for f in OverflowType if f.name not in ("NONE", "ALL")}
        flags = [known.get(1 << i, f"bit{i}") for i in range(16) if stats["flags"][i]]
        capacity = {"NEFC", "NJMAX_NNZ", "BROADPHASE", "NARROWPHASE", "CCD", "NVMAX", "EPA_HORIZON"}
        n_sub = max(int(stats["substeps"] - before["substeps"]), 1)  # the timed chunk's physics steps
        row["contacts"] = {
            "per_env_mean": float(stats["nacon_sum"] - before["nacon_sum"]) / n_sub / batch,
            "efc_rows_per_env_mean": float(stats["nefc_sum"] - before["nefc_sum"]) / n_sub,
            "window": "timed chunk",
            "total_max": int(stats["nacon_max"]),
            "efc_rows_per_env_max": int(stats["nefc_max"]),
            "max_window": "all control steps",
        }
        row["overflow"] = sorted(set(flags) & capacity) + (
            ["NACON"] if int(stats["nacon_max"]) > row["naconmax"] else []
        )
        row["overflow_flags"] = flags  # all of MuJoCo Warp's flags, solver iteration limits too
        if host is not None:
            self.warm[(sim, batch)] = host

        # trajectory check: heads of the first envs against MuJoCo C after all `done` control steps
        # (site_xpos of mjx.step's output belongs to the state before its last integration: use the final qpos)
        qpos, mpos, mquat = (
            np.asarray(x[: a.check_envs], np.float64) for x in (d.qpos, d.mocap_pos, d.mocap_quat)
        )
        heads = np.stack([head_from_qpos(m, sc.head_site, *x) for x in zip(qpos, mpos, mquat, strict=True)])
        ref = self.reference_heads(sim, variant.jacobian, batch, done)
        dev = np.linalg.norm(heads - ref, axis=1)
        finite = bool(np.all(np.isfinite(heads))) and bool(np.all(np.isfinite(np.asarray(d.qpos))))
        row["check"] = {
            "envs": int(len(dev)),
            "control_steps": done,
            "head_dev_max_m": float(dev.max()) if finite else float("nan"),
            "head_dev_mean_m": float(dev.mean()) if finite else float("nan"),
            "finite": finite,
            "ok": bool(finite and dev.max() <= a.check_tol_m),
        }
        row["task_s"] = time.perf_counter() - t_task
        row["xla_peak_bytes"] = _device_stat("peak_bytes_in_use")  # XLA's pool only, not warp's scratch
        del d, acc, compiled, run
        return row


def head_from_qpos(m: Any, head_site: int, qpos: Any, mocap_pos: Any, mocap_quat: Any) -> Any:
    """Head position (3,) of the state (qpos, mocap) by MuJoCo C's kinematics."""
    import mujoco

    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos, mocap_pos, mocap_quat
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[head_site].copy()


_STATE_FIELDS = ("qpos", "qvel", "act", "mocap_pos", "mocap_quat", "time", "qacc_warmstart")
"""The ``mjx.Data`` fields that make the physics state (what ``mujoco.rollout`` starts from)."""


def _state_bytes(d0: Any) -> tuple[int, int]:
    """(bytes per env, bytes shared by the batch) of one env's MJX warp data (contacts are one pool)."""
    import jax
    from mujoco.mjx.warp import types as mjxw_types

    per_env = shared = 0
    for path, leaf in jax.tree_util.tree_flatten_with_path(d0)[0]:
        name = getattr(path[-1], "name", str(path[-1]))
        if name in mjxw_types.DATA_NON_VMAP:
            shared += leaf.nbytes
        else:
            per_env += leaf.nbytes
    return int(per_env), int(shared)


def _device_stat(name: str) -> int | None:
    """One of ``jax.devices()[0].memory_stats()`` (None on devices without them, such as the CPU)."""
    import jax

    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001 - CPU devices have no memory stats
        return None
    return stats.get(name)


def _device_bytes_limit() -> int | None:
    return _device_stat("bytes_limit")


# --------------------------------------------------------------------------- output
def _cell(text: Any) -> str:
    """A Markdown table cell: no pipes or line breaks."""
    return str(text).replace("|", "/").replace("\n", " ")


def _fmt(x: Any, spec: str = ",.0f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def to_markdown(rows: list[dict[str, Any]], header: dict[str, Any], args: Args) -> str:
    """The report: provenance, then one table row per measurement (GPU variants and MuJoCo C), grouped by
    (sim, batch) in the order of ``args.sims`` and ``args.batch_sizes``."""
    lines = ["# MuJoCo Warp mass-matrix factorisation: variants vs MuJoCo C", ""]
    lines += [f"- {k}: {v}" for k, v in header.items()]
    lines += [
        "",
        "Rates exclude compilation (`compile s`: XLA; `first chunk s`: MuJoCo Warp's kernels, graph capture and the "
        "first chunk). `vs auto` / `vs C`: rate over MuJoCo Warp's default path / `mujoco.rollout` of the same "
        "preset and batch in this run. `check`: head of the first envs after all control steps vs MuJoCo C.",
        "",
        "| sim | envs | backend / variant | M layout | control steps/s | physics steps/s | ms / control step "
        "| vs auto | vs C | compile s | first chunk s | steps (warm-up + timed) | contacts / env | overflow "
        "| head dev vs C (max) | check |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rate = {(r["sim"], r["batch"], r.get("variant", "C")): r.get("control_steps_per_s") for r in rows}
    order = {(s, b): (i, j) for i, s in enumerate(args.sims) for j, b in enumerate(args.batch_sizes)}
    for r in sorted(rows, key=lambda r: order.get((r["sim"], r["batch"]), (99, 99))):
        key = (r["sim"], r["batch"])
        auto, cpu = rate.get(key + ("auto",)), rate.get(key + ("C",))
        mine = r.get("control_steps_per_s")
        vs_auto = f"{mine / auto:.2f}x" if mine and auto and r["kind"] == "gpu" else "-"
        vs_cpu = f"{mine / cpu:.2f}x" if mine and cpu and r["kind"] == "gpu" else "-"
        if r["kind"] == "cpu":
            what = f"{r['backend']}" + (
                f" ({r['envs_measured']} of {r['batch']} envs)" if "envs_measured" in r else ""
            )
            status = _cell(r.get("error") or r.get("skipped") or "")
            lines.append(
                f"| {r['sim']} | {r['batch']} | {what} | MuJoCo C | {_fmt(mine)} | {_fmt(r.get('physics_steps_per_s'))} "
                f"| {_fmt(r.get('ms_per_control_step'), '.1f')} | | | | | {r.get('steps', '-')} timed | | | | {status} |"
            )
            continue
        lay = r.get("layout")
        layout = "-"
        if lay:
            parts = [f"tile {'+'.join(map(str, lay['tiles']))}"] if lay["tiles"] else []
            parts += [f"sparse {lay['sparse_dofs']} DOFs"] if lay["sparse_dofs"] else []
            parts += [f"bd {lay['block_dim']['cholesky_factorize_solve']}"] if lay["tiles"] else []
            layout = ", ".join(parts)
        if "error" in r or "skipped" in r:
            lines.append(
                f"| {r['sim']} | {r['batch']} | {r['variant']} | {layout} | {_cell(r.get('error') or r.get('skipped'))} "
                "| | | | | | | | | | | |"
            )
            continue
        c, chk = r["contacts"], r["check"]
        steps = f"{r['warmup_steps']} + {r['timed_steps']}"
        lines.append(
            f"| {r['sim']} | {r['batch']} | {r['variant']} | {layout} | {_fmt(mine)} | {_fmt(r['physics_steps_per_s'])} "
            f"| {_fmt(r['ms_per_control_step'], '.1f')} | {vs_auto} | {vs_cpu} | {_fmt(r['compile_s'], '.1f')} "
            f"| {_fmt(r['first_chunk_s'], '.1f')} | {steps} | {c['per_env_mean']:.1f} "
            f"| {', '.join(r['overflow']) or 'none'} | {_fmt(chk['head_dev_max_m'], '.2e')} m "
            f"| {'ok' if chk['ok'] else 'FLAGGED'} |"
        )
    return "\n".join(lines) + "\n"


def _write(path: str, text: str) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _progress(bench: Bench, row: dict[str, Any]) -> None:
    what = row.get("variant") or row.get("backend")
    if "error" in row or "skipped" in row:
        msg = row.get("error") or row.get("skipped")
    elif row["kind"] == "cpu":
        msg = f"{row['control_steps_per_s']:,.0f} control steps/s ({row['envs_measured']} envs, {row['wall_s']:.1f} s)"
    else:
        chk = row["check"]
        msg = (
            f"{row['control_steps_per_s']:,.0f} control steps/s ({row['ms_per_control_step']:.1f} ms/step; compile "
            f"{row['compile_s']:.1f} s, first chunk {row['first_chunk_s']:.1f} s); contacts/env "
            f"{row['contacts']['per_env_mean']:.1f}; overflow {row['overflow'] or 'none'}; head dev vs C "
            f"{chk['head_dev_max_m']:.2e} m {'ok' if chk['ok'] else 'FLAGGED'}"
        )
    print(f"[{bench.elapsed():6.1f} s] {row['sim']} {row['batch']} {what}: {msg}", flush=True)


def main(args: Args) -> None:
    """Run the plan until the deadline; rewrite the JSON and Markdown after every measurement."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # warp allocates beside XLA
    import jax
    import warp as wp

    from mjxcath import provenance

    wp.config.quiet = True
    os.makedirs(args.out, exist_ok=True)
    bench = Bench(args)
    dev = jax.devices()[0]
    header = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "gpu (nvidia-smi)": "; ".join(provenance.gpus()) or "none",
        "jax device": f"{dev.device_kind} ({jax.default_backend()})",
        "host": f"{os.cpu_count()} CPU threads; mujoco.rollout threads {bench.nthread}",
        "versions": ", ".join(f"{k} {v}" for k, v in provenance.versions().items()),
        "commit": provenance.commit(),
        "command": provenance.command_line(),
        "phantom": args.phantom + (f", catheter {args.catheter}" if args.catheter else ""),
        "timing": f"chunks of {args.steps} control steps (jit of lax.scan of substeps x vmap(mjx.step)), the last "
        "one timed; compile excluded",
    }
    print(json.dumps(header), flush=True)
    variants: dict[str, Variant] = {}
    for name in dict.fromkeys(args.variants + args.sweep_variants):
        if name != "best":
            variants[name] = parse_variant(name)
    best: str | None = None
    primary = (args.sims[0], args.batch_sizes[0])
    measured: set[tuple[str, int, str]] = set()
    todo = collections.deque(plan(args))
    while todo:
        kind, sim, batch, vname = todo.popleft()
        if kind == "cpu" and (sim, batch) not in bench.warm:
            later = [i for i, t in enumerate(todo) if t[0] == "gpu" and t[1:3] == (sim, batch)]
            if later:  # after the pair's next GPU measurement, which leaves the warmed state
                todo.insert(later[0] + 1, (kind, sim, batch, vname))
                continue
        if vname == "best":
            if best is None:  # resolved once, after the first pair's variants
                ok = [r for r in bench.rows if r["kind"] == "gpu" and (r["sim"], r["batch"]) == primary]
                ok = [r for r in ok if r.get("check", {}).get("ok")]
                best = max(ok, key=lambda r: r["control_steps_per_s"])["variant"] if ok else ""
            vname = best
            if not vname:
                continue
        if kind == "gpu":
            if (sim, batch, vname) in measured:
                continue
            measured.add((sim, batch, vname))
        left = args.deadline_s - bench.elapsed()
        base = {"kind": kind, "sim": sim, "batch": batch}
        if kind == "gpu":
            base["variant"] = vname
        else:
            base["backend"] = f"mujoco.rollout {bench.nthread} threads"
        if left < args.min_task_s:
            row = {**base, "skipped": f"deadline ({left:.0f} s left)"}
        else:
            try:
                if kind == "gpu":
                    store = (sim, batch) not in bench.warm
                    row = bench.bench_gpu(sim, batch, variants[vname], min(args.config_budget_s, left), store)
                else:
                    row = bench.bench_cpu(sim, batch, min(args.cpu_budget_s, left))
            except Exception as e:  # noqa: BLE001 - record it and go on with the next measurement
                msg = str(e)
                first = msg.splitlines()[0][:300] if msg else ""
                row = {**base, "error": f"{type(e).__name__}: {first}", "error_detail": msg[:4000]}
            # free what the measurement leaves on the device: XLA executables and the CUDA graphs MuJoCo Warp's FFI
            # captured (each holds the step's scratch arrays, gigabytes at 4096 envs)
            jax.clear_caches()
            wp.clear_jax_callable_graph_cache()
            gc.collect()
        bench.rows.append(row)
        _progress(bench, row)
        _write(
            os.path.join(args.out, "bench_factor.json"),
            json.dumps({"header": header, "args": dataclasses.asdict(args), "rows": bench.rows}, indent=1),
        )
        _write(os.path.join(args.out, "BENCH_FACTOR.md"), to_markdown(bench.rows, header, args))
    flagged = [r for r in bench.rows if r["kind"] == "gpu" and "check" in r and not r["check"]["ok"]]
    overflow = [r for r in bench.rows if r.get("overflow")]
    print(
        f"done in {bench.elapsed():.0f} s: {len(bench.rows)} rows, {len(flagged)} flagged, {len(overflow)} overflowed",
        flush=True,
    )


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__))
