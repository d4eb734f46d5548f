"""The factorisation benchmark: MuJoCo Warp's mass-matrix options against each other and against MuJoCo C.

``FactorArgs`` is the command line of ``scripts/bench_factor.py`` (its docstring tells what is measured and how);
``plan`` orders the measurements so that a run cut by its deadline keeps the most important numbers; ``run``
measures them one after the other (``mjxcath.bench.factor_bench``) and rewrites ``bench_factor.json`` and
``BENCH_FACTOR.md`` after each.
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import json
import os
import time
from typing import Any

PRIMARY_VARIANTS = ("auto", "dense_tile", "dense_tile+bd=128")


@dataclasses.dataclass(frozen=True)
class FactorArgs:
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


# --------------------------------------------------------------------------- variants and plan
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


def plan(args: FactorArgs) -> list[tuple[str, str, int, str]]:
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


# --------------------------------------------------------------------------- the run
def header(args: FactorArgs, nthread: int) -> dict[str, str]:
    """Provenance of the run: date, GPU, JAX device, host, versions, commit, command, phantom, timing."""
    from mjxcath import provenance

    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "gpu (nvidia-smi)": "; ".join(provenance.gpus()) or "none",
        "jax device": provenance.jax_device(),
        "host": f"{os.cpu_count()} CPU threads; mujoco.rollout threads {nthread}",
        "versions": provenance.versions_text(),
        "commit": provenance.commit(),
        "command": provenance.command_line(),
        "phantom": args.phantom + (f", catheter {args.catheter}" if args.catheter else ""),
        "timing": f"chunks of {args.steps} control steps (jit of lax.scan of substeps x vmap(mjx.step)), the last "
        "one timed; compile excluded",
    }


def run(args: FactorArgs, t_start: float | None = None) -> list[dict[str, Any]]:
    """Run the plan until the deadline (``args.deadline_s`` after ``t_start``, a ``time.perf_counter()``; None:
    now); rewrite the JSON and Markdown in ``args.out`` after every measurement. Returns the rows."""
    import jax
    import warp as wp

    from mjxcath.bench import tables
    from mjxcath.bench.factor_bench import FactorBench

    os.makedirs(args.out, exist_ok=True)
    bench = FactorBench(args, time.perf_counter() if t_start is None else t_start)
    head = header(args, bench.nthread)
    print(json.dumps(head), flush=True)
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
        print(f"[{bench.elapsed():6.1f} s] {progress_line(row)}", flush=True)
        doc = {"header": head, "args": dataclasses.asdict(args), "rows": bench.rows}
        tables.write_json(os.path.join(args.out, "bench_factor.json"), doc)
        tables.write_text(
            os.path.join(args.out, "BENCH_FACTOR.md"), tables.factor_markdown(bench.rows, head, args)
        )
    flagged = [r for r in bench.rows if r["kind"] == "gpu" and "check" in r and not r["check"]["ok"]]
    overflow = [r for r in bench.rows if r.get("overflow")]
    print(
        f"done in {bench.elapsed():.0f} s: {len(bench.rows)} rows, {len(flagged)} flagged, {len(overflow)} overflowed",
        flush=True,
    )
    return bench.rows


def progress_line(row: dict[str, Any]) -> str:
    """``<sim> <batch> <variant or backend>: <rate, compile, contacts, overflow, check>`` of one row."""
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
    return f"{row['sim']} {row['batch']} {what}: {msg}"
