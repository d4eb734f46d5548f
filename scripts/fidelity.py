"""Fidelity of the fast sim presets against ``exact`` in MuJoCo C: head/wall-force deviation, outcomes, speed.

python scripts/fidelity.py --steps 200 --seeds 0 --markdown docs/FIDELITY.md --json docs/fidelity.json

With ``--wall``: the adversarial wall check instead (full push into the wall, ``mjxcath.sim.fidelity.wall_check``):

python scripts/fidelity.py --wall --presets nofluid_dt12 nofluid stiff_dt6 nofluid_stiff \\
    --phantoms tube arch1 arch2 --steps 300 --seeds 0 --markdown /tmp/wall.md --json /tmp/wall.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time


def _machine() -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} CPU threads (load average {load:.1f} at start; shared machine)"


def _commit() -> str:
    from mjxcath.provenance import commit

    return commit()


def to_markdown(result: dict, command: str, machine: str, seconds: float) -> str:
    """The summary table (one row per preset) and the per-run table, as Markdown."""
    from mjxcath.sim.fidelity import ACCEPT_MEAN_HEAD_MM
    from mjxcath.sim.presets import get_sim_preset

    ref = result["reference"]
    summ = result["summary"]
    ref_sps = summ[ref]["steps_per_s"] / get_sim_preset(ref)[1].substeps
    phantoms = ", ".join(sorted({r["phantom"] for r in result["runs"]}))
    sequences = ", ".join(dict.fromkeys(r["sequence"] for r in result["runs"]))
    radius_mm = result["success_radius"] * 1e3
    lines = [
        "# Simulation presets: fidelity against `exact` (MuJoCo C)",
        "",
        f"Command: `{command}`  ",
        f"Machine: {machine}; MuJoCo C `mj_step`, one thread; commit {_commit()}; harness {seconds:.0f} s.",
        "",
        f"Phantoms: {phantoms}; sequences: {sequences}. Head deviation: distance between the heads after "
        "each control step (mean/max over steps, then mean/max over runs). Wall force: sum of the normal "
        "forces of the catheter-wall contacts after each control step; deviation = mean absolute difference. "
        "Outcome: "
        f"the same targets reached (head within {radius_mm:.0f} mm). Acceptable: mean head deviation < "
        f"{ACCEPT_MEAN_HEAD_MM} mm and no divergence. Speed-up: control steps/s relative to `{ref}`.",
        "",
        "| preset | links | dt x substeps | solver (it, tol) | fluid | head mean (mm) | head max (mm) | "
        "wall force dev (N) (ref mean) | outcomes agree | physics steps/s | control steps/s | speed-up | "
        "acceptable |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summ.items():
        cath, phys = get_sim_preset(name)
        ctrl = s["steps_per_s"] / phys.substeps
        lines.append(
            f"| `{name}` | {cath.total_links} | {phys.timestep * 1e3:g} ms x {phys.substeps} | "
            f"{phys.solver} ({phys.iterations}, {phys.tolerance:g}) | {'on' if phys.fluid else 'off'} | "
            f"{s['head_mean_mm']:.2f} | {s['head_max_mm']:.2f} | "
            f"{s['force_mean_abs_dev']:.3f} ({s['force_ref_mean']:.3f}) | "
            f"{100 * s['outcome_agreement']:.0f} % | {s['steps_per_s']:.0f} | {ctrl:.1f} | "
            f"{ctrl / ref_sps:.1f}x | {'yes' if s['acceptable'] else 'no'} |"
        )
    lines += [
        "",
        "## Per run",
        "",
        "| phantom | sequence | preset | head mean (mm) | head max (mm) | force dev (N) | targets reached "
        "(ref / preset) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result["runs"]:
        if r["preset"] == ref:
            continue
        lines.append(
            f"| {r['phantom']} | {r['sequence']} | `{r['preset']}` | {r['head_mean_mm']:.2f} | "
            f"{r['head_max_mm']:.2f} | {r['force_mean_abs_dev']:.3f} | {','.join(r['reached_ref']) or '-'} / "
            f"{','.join(r['reached_other']) or '-'} |"
        )
    return "\n".join(lines) + "\n"


def wall_markdown(result: dict, command: str, machine: str, seconds: float) -> str:
    """The wall-check summary table (one row per preset) and its per-run failures, as Markdown."""
    summ = result["summary"]
    phantoms = ", ".join(dict.fromkeys(r["phantom"] for r in result["runs"]))
    sequences = ", ".join(dict.fromkeys(r["sequence"] for r in result["runs"]))
    steps = max(r["steps"] for r in result["runs"])
    lines = [
        f"Command: `{command}`  ",
        f"Machine: {machine}; MuJoCo C `mj_step`, one thread, islands off; commit {_commit()}; {seconds:.0f} s.",
        "",
        f"Phantoms: {phantoms}; sequences ({steps} control steps each): {sequences}.",
        "",
        "| preset | dt x substeps | Newton (it, tol) | wall solref | runs through wall | steps through wall | "
        "max depth through wall (mm) | runs / steps outside lumen (env metric) | wall force mean / p99 / max "
        "(N) | solver it mean / max | ms per control step (C) | holds |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summ.items():
        phys = result["physics"][name]
        ref = phys["wall_solref"]
        lines.append(
            f"| `{name}` | {phys['timestep'] * 1e3:g} ms x {phys['substeps']} | {phys['iterations']}, "
            f"{phys['tolerance']:g} | {'default' if ref is None else f'{ref[0] * 1e3:g} ms, {ref[1]:g}'} | "
            f"{s['runs_wall']} / {s['runs']} | {s['steps_wall']} / {s['steps']} | {s['max_wall_depth_mm']:.2f} | "
            f"{s['runs_outside']} / {s['steps_outside']} | {s['force_mean']:.1f} / {s['force_p99']:.0f} / "
            f"{s['force_max']:.0f} | {s['niter_mean']:.1f} / {s['niter_max']} | "
            f"{s['ms_per_control_step']:.2f} | {'yes' if s['holds'] else 'no'} |"
        )
    bad = [r for r in result["runs"] if r["steps_outside"] > 0]
    if bad:
        lines += ["", "Runs with the head outside the lumen:", ""]
        lines += [
            "| preset | phantom | sequence | steps outside (through wall) | max depth through wall (mm) |"
        ]
        lines += ["|---|---|---|---|---|"]
        for r in bad:
            lines.append(
                f"| `{r['preset']}` | {r['phantom']} | {r['sequence']} | {r['steps_outside']} "
                f"({r['steps_wall']}) | {r['max_wall_depth_mm']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def main_wall(args: argparse.Namespace, command: str, machine: str) -> None:
    """``--wall``: run ``mjxcath.sim.fidelity.wall_check`` and write its tables."""
    import dataclasses

    from mjxcath.sim.fidelity import make_wall_sequences, wall_check
    from mjxcath.sim.presets import get_sim_preset

    t0 = time.perf_counter()
    seqs = make_wall_sequences(args.steps, seeds=args.seeds)
    result = wall_check(args.presets, args.phantoms, seqs, log=print)
    result["physics"] = {p: dataclasses.asdict(get_sim_preset(p)[1]) for p in args.presets}
    seconds = time.perf_counter() - t0
    md = wall_markdown(result, command, machine, seconds)
    _write(args, md, result, command, machine, seconds)


def _write(
    args: argparse.Namespace, md: str, result: dict, command: str, machine: str, seconds: float
) -> None:
    """Print the report and write it to ``--markdown`` / ``--json`` (the JSON with command, machine, seconds)."""
    print(md)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(md)
    if args.json:
        result.update(command=command, machine=machine, seconds=seconds)
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


def main() -> None:
    from mjxcath.sim.fidelity import evaluate, make_sequences
    from mjxcath.sim.presets import SIM_PRESETS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=[p for p in SIM_PRESETS if p != "exact"])
    ap.add_argument("--reference", default="exact")
    ap.add_argument("--phantoms", nargs="+", default=["tube", "arch1"])
    ap.add_argument("--steps", type=int, default=200, help="control steps per sequence")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0], help="seeds of the random smooth sequences")
    ap.add_argument("--push", type=float, default=0.06, help="push action of the scripted sequences")
    ap.add_argument("--markdown", default=None, help="write the Markdown report here")
    ap.add_argument("--json", default=None, help="write the JSON result here")
    ap.add_argument("--wall", action="store_true", help="run the adversarial wall check instead")
    ap.add_argument(
        "--actions", default=None, help="npz of recorded policy actions (E, T, 2) to replay as well"
    )
    ap.add_argument("--policy-only", action="store_true", help="with --actions: only the recorded sequences")
    args = ap.parse_args()
    if args.policy_only and not args.actions:
        ap.error("--policy-only needs --actions")

    command = "python scripts/fidelity.py " + " ".join(sys.argv[1:])
    machine = _machine()
    if args.wall:
        main_wall(args, command, machine)
        return
    t0 = time.perf_counter()
    seqs = [] if args.policy_only else make_sequences(args.steps, seeds=args.seeds, push=args.push)
    if args.actions:  # recorded policy actions (scripts/record_policy_actions.py), replayed open-loop
        import numpy as np

        from mjxcath.sim.fidelity import ActionSequence

        rec = np.load(args.actions)
        seqs += [ActionSequence(f"policy{e}", np.asarray(a, float)) for e, a in enumerate(rec["actions"])]
    result = evaluate(args.presets, args.phantoms, seqs, reference=args.reference, log=print)
    seconds = time.perf_counter() - t0
    md = to_markdown(result, command, machine, seconds)
    _write(args, md, result, command, machine, seconds)


if __name__ == "__main__":
    main()
