"""The measurements of the factorisation benchmark: one (sim, batch, variant) under MJX ``impl="warp"`` and the
``mujoco.rollout`` baseline of one (sim, batch), sharing scenes, controls, warmed states and MuJoCo C references."""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

import mjxcath
from mjxcath.bench import rollout
from mjxcath.bench.factor import FactorArgs, Variant
from mjxcath.sim import mass_matrix as mm
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.presets import get_sim_preset
from mjxcath.sim.scene import build_scene

CAPACITY_FLAGS = {"NEFC", "NJMAX_NNZ", "BROADPHASE", "NARROWPHASE", "CCD", "NVMAX", "EPA_HORIZON"}
"""MuJoCo Warp's overflow flags that mean a capacity was too small (the others are solver iteration limits)."""


class FactorBench:
    """State shared by the measurements of one run: scenes, controls, warmed states, MuJoCo C references."""

    def __init__(self, args: FactorArgs, t_start: float) -> None:
        """``t_start``: ``time.perf_counter()`` the deadline counts from."""
        self.args = args
        self.t0 = t_start
        self.phantom = get_phantom(args.phantom)
        self.catheter_override = mjxcath.CATHETER_PRESETS[args.catheter]() if args.catheter else None
        self.rows: list[dict[str, Any]] = []
        self.warm: dict[
            tuple[str, int], dict[str, Any]
        ] = {}  # (sim, batch) -> warmed state for mujoco.rollout
        self.nthread = args.cpu_threads or os.cpu_count() or 1

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    @functools.cache  # noqa: B019 - one FactorBench per run
    def preset(self, sim: str) -> tuple[Any, Any]:
        cath, phys = get_sim_preset(sim)
        return (self.catheter_override or cath), phys

    @functools.cache  # noqa: B019
    def scene(self, sim: str, jacobian: str | None) -> Any:
        cath, phys = self.preset(sim)
        if jacobian is not None:
            phys = dataclasses.replace(phys, jacobian=jacobian)
        return build_scene(cath, self.phantom, phys)

    @functools.cache  # noqa: B019
    def controls(self, batch: int, nu: int, length: int) -> np.ndarray:
        """(length, batch, nu) float32: push in [0.3, 1] and rotate in [-1, 1], fixed per env and control step."""
        rng = np.random.default_rng(self.args.seed)
        c = rng.uniform(-1.0, 1.0, size=(length, batch, nu))
        c[..., 0] = 0.3 + 0.35 * (c[..., 0] + 1.0)
        return c.astype(np.float32)

    def n_controls(self) -> int:
        """Control steps the controls array covers (the longest run: first chunk, warm-up chunks, timed chunk)."""
        a = self.args
        return a.steps * (2 + math.ceil(a.warmup_steps / a.steps))

    # ----------------------------------------------------------------------- MuJoCo C
    @functools.cache  # noqa: B019
    def reference_heads(self, sim: str, jacobian: str | None, batch: int, n_control: int) -> np.ndarray:
        """Head positions (k, 3) of MuJoCo C for the first ``check_envs`` envs after ``n_control`` control steps."""
        sc = self.scene(sim, jacobian)
        k = min(self.args.check_envs, batch)
        ctrl = self.controls(batch, sc.model.nu, self.n_controls())[:n_control, :k]  # (T, k, nu)
        return rollout.reference_heads(sc, ctrl, min(k, self.nthread))

    def bench_cpu(self, sim: str, batch: int, budget: float) -> dict[str, Any]:
        """``mujoco.rollout`` on all threads over ``steps`` control steps from the warmed GPU state of (sim, batch)."""
        sc = self.scene(sim, None)
        row: dict[str, Any] = {
            "kind": "cpu",
            "sim": sim,
            "batch": batch,
            "backend": f"mujoco.rollout {self.nthread} threads",
        }
        controls = self.controls(batch, sc.model.nu, self.n_controls())
        warm = self.warm.get((sim, batch))
        return rollout.rollout_baseline(row, sc, controls, self.args.steps, warm, self.nthread, budget)

    # ----------------------------------------------------------------------- MJX impl="warp"
    def bench_gpu(
        self, sim: str, batch: int, variant: Variant, budget: float, store_warm: bool
    ) -> dict[str, Any]:
        """One (sim, batch, variant): build, compile, first chunk, warm-up chunks, timed chunk, check."""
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

        per_env, shared = state_bytes(d0)
        row["state_bytes"] = {"per_env": per_env, "shared": shared}
        need, limit = 1.2 * (per_env * batch + shared), device_stat("bytes_limit")
        if limit and need > limit:
            row["skipped"] = (
                f"predicted {need / 2**30:.1f} GiB of state > device limit {limit / 2**30:.1f} GiB"
            )
            return row

        k = a.steps
        ctrl = self.controls(batch, m.nu, self.n_controls())
        compiled, d, acc, compile_s = _compile_chunk(mx, d0, ctrl, k, sub)
        row["compile_s"] = compile_s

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
                    host = {n: np.asarray(getattr(d, n)) for n in rollout.WARM_FIELDS}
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
        n_sub = max(int(stats["substeps"] - before["substeps"]), 1)  # the timed chunk's physics steps
        row["contacts"] = {
            "per_env_mean": float(stats["nacon_sum"] - before["nacon_sum"]) / n_sub / batch,
            "efc_rows_per_env_mean": float(stats["nefc_sum"] - before["nefc_sum"]) / n_sub,
            "window": "timed chunk",
            "total_max": int(stats["nacon_max"]),
            "efc_rows_per_env_max": int(stats["nefc_max"]),
            "max_window": "all control steps",
        }
        row["overflow"] = sorted(set(flags) & CAPACITY_FLAGS) + (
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
        heads = np.stack(
            [rollout.head_from_qpos(m, sc.head_site, *x) for x in zip(qpos, mpos, mquat, strict=True)]
        )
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
        row["xla_peak_bytes"] = device_stat("peak_bytes_in_use")  # XLA's pool only, not warp's scratch
        del d, acc, compiled
        return row


def _compile_chunk(mx: Any, d0: Any, ctrl: np.ndarray, k: int, sub: int) -> tuple[Any, Any, Any, float]:
    """The jitted chunk of ``k`` control steps (``sub`` x ``vmap(mjx.step)`` each, counters of contacts,
    constraint rows and overflow flags carried along), compiled for the batch of ``ctrl`` (T, batch, nu):
    (compiled, batched data, fresh counters, compile seconds)."""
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

    acc = {
        "flags": jnp.zeros(16, bool),
        "nacon_max": jnp.zeros((), jnp.int32),
        "nacon_sum": jnp.zeros((), jnp.float32),
        "nefc_max": jnp.zeros((), jnp.int32),
        "nefc_sum": jnp.zeros((), jnp.float32),
        "substeps": jnp.zeros((), jnp.int32),
    }
    d = jax.vmap(lambda c: d0.replace(ctrl=c))(jnp.asarray(ctrl[0]))
    run = jax.jit(chunk, donate_argnums=(0, 1))
    t0 = time.perf_counter()
    compiled = run.lower(d, acc, jnp.asarray(ctrl[0:k])).compile()
    return compiled, d, acc, time.perf_counter() - t0


def state_bytes(d0: Any) -> tuple[int, int]:
    """(bytes per env, bytes shared by the batch) of one env's MJX warp data (contacts are one pool)."""
    from mujoco.mjx.warp import types as mjxw_types

    per_env = shared = 0
    for path, leaf in jax.tree_util.tree_flatten_with_path(d0)[0]:
        name = getattr(path[-1], "name", str(path[-1]))
        if name in mjxw_types.DATA_NON_VMAP:
            shared += leaf.nbytes
        else:
            per_env += leaf.nbytes
    return int(per_env), int(shared)


def device_stat(name: str) -> int | None:
    """One of ``jax.devices()[0].memory_stats()`` (None on devices without them, such as the CPU)."""
    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001 - CPU devices have no memory stats
        return None
    return stats.get(name)
