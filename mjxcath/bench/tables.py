"""The reports of the benchmarks: Markdown tables of the factorisation benchmark and of the per-stage profile,
and the writers of their JSON and Markdown files (whole or not at all: a run cut mid-write keeps the last)."""

from __future__ import annotations

import json
import math
from typing import Any

from mjxcath.fileio import atomic_open


def write_text(path: str, text: str) -> None:
    """``text`` into ``path``, replacing it whole."""
    with atomic_open(path) as f:
        f.write(text)


def write_json(path: str, doc: Any) -> None:
    """``doc`` as JSON (indent 1) into ``path``, replacing it whole."""
    write_text(path, json.dumps(doc, indent=1))


def cell(text: Any) -> str:
    """A Markdown table cell: no pipes or line breaks."""
    return str(text).replace("|", "/").replace("\n", " ")


def fmt(x: Any, spec: str = ",.0f") -> str:
    """``x`` formatted by ``spec``; ``-`` for None and NaN."""
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


# --------------------------------------------------------------------------- factorisation benchmark
def factor_markdown(rows: list[dict[str, Any]], header: dict[str, Any], args: Any) -> str:
    """The factorisation report: provenance, then one table row per measurement (GPU variants and MuJoCo C),
    grouped by (sim, batch) in the order of ``args.sims`` and ``args.batch_sizes`` (``args``: a ``FactorArgs``)."""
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
            status = cell(r.get("error") or r.get("skipped") or "")
            lines.append(
                f"| {r['sim']} | {r['batch']} | {what} | MuJoCo C | {fmt(mine)} | {fmt(r.get('physics_steps_per_s'))} "
                f"| {fmt(r.get('ms_per_control_step'), '.1f')} | | | | | {r.get('steps', '-')} timed | | | | {status} |"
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
                f"| {r['sim']} | {r['batch']} | {r['variant']} | {layout} | {cell(r.get('error') or r.get('skipped'))} "
                "| | | | | | | | | | | |"
            )
            continue
        c, chk = r["contacts"], r["check"]
        steps = f"{r['warmup_steps']} + {r['timed_steps']}"
        lines.append(
            f"| {r['sim']} | {r['batch']} | {r['variant']} | {layout} | {fmt(mine)} | {fmt(r['physics_steps_per_s'])} "
            f"| {fmt(r['ms_per_control_step'], '.1f')} | {vs_auto} | {vs_cpu} | {fmt(r['compile_s'], '.1f')} "
            f"| {fmt(r['first_chunk_s'], '.1f')} | {steps} | {c['per_env_mean']:.1f} "
            f"| {', '.join(r['overflow']) or 'none'} | {fmt(chk['head_dev_max_m'], '.2e')} m "
            f"| {'ok' if chk['ok'] else 'FLAGGED'} |"
        )
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- per-stage profile
def _stage_table(section: dict[str, Any]) -> list[str]:
    """The stage rows (indented by depth) and the category sums of one timing section."""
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


def profile_markdown(results: list[dict[str, Any]], header: dict[str, str]) -> str:
    """The per-stage report of all profiled presets (``results``: ``profile_sim`` of each)."""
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
            lines += _stage_table(ev)
        else:
            lines += ["", f"MuJoCo Warp event timers: {ev.get('skipped') or ev.get('error')}"]
        lines += ["", f"Host-timed stages ({r['host']['method']}):", ""]
        lines += _stage_table(r["host"])
    return "\n".join(lines) + "\n"
