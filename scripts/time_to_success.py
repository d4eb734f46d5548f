"""Learning per env step and per second: when each run's in-training evaluation first reached a success rate.

    python scripts/time_to_success.py results/ddpg_pixels_h200_defaults/* --threshold 0.95 --out runs/tts

For every RUN_DIR (``progress.csv``, ``config.json``; ``provenance.json`` names the device, ``eval.json`` the
final 100-episode evaluation where ``mjxcath-eval`` wrote one): the first evaluation row of ``progress.csv`` at or
above ``--threshold`` (the trainer's ``eval_episodes`` episodes of at most ``eval_max_steps`` steps), its env steps
and its ``time`` (seconds since the process began training, compilation included; the process start before it
is not), the env steps per second up to that row, and whether the run's later evaluations stayed at or above the
threshold. A run that never reached it shows its best evaluation. Writes OUT.md and OUT.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any

from mjxcath.cli import runs


def reach(rows: list[dict[str, str]], threshold: float) -> dict[str, Any]:
    """``{first, best, evals, held}`` of a progress.csv's rows: ``first`` the first evaluation at or above
    ``threshold`` as ``{step, time, success}`` (None if none), ``best`` the best evaluation (the first of equals),
    ``evals`` how many evaluation rows there are, ``held`` whether every evaluation after ``first`` stayed at or
    above ``threshold``. Rows at one step: the last kept, as ``plot_training`` does."""
    num = runs.number
    evals = [
        {"step": num(r["step"]), "time": num(r.get("time")), "success": num(r[runs.EVAL_KEY])}
        for r in runs.by_step(rows)
    ]
    if not evals:
        raise ValueError("progress.csv has no evaluation row (column eval/success_rate)")
    idx = next((i for i, e in enumerate(evals) if e["success"] >= threshold), None)
    best = max(evals, key=lambda e: (e["success"], -e["step"]))
    held = idx is not None and all(e["success"] >= threshold for e in evals[idx:])
    return {"first": None if idx is None else evals[idx], "best": best, "evals": len(evals), "held": held}


def run_row(run_dir: str, threshold: float) -> dict[str, Any]:
    """One run's row: its settings, ``reach`` of its progress.csv, its device and its final evaluation."""
    record = runs.read_run(run_dir)
    rows = runs.read_progress(run_dir)
    out: dict[str, Any] = {
        "run": run_dir.rstrip("/"),
        "algo": record.algo,
        "phantom": (record.env or {}).get("phantom", record.probe or "?"),
        "obs_type": (record.env or {}).get("obs_type", "?"),
        "num_envs": record.loop.get("num_envs"),
        "seed": record.loop.get("seed", 0),
        **reach(rows, threshold),
    }
    f = out["first"]
    out["steps_per_s"] = f["step"] / f["time"] if f and f["time"] > 0 else math.nan
    prov = os.path.join(run_dir, "provenance.json")
    out["device"] = "?"
    if os.path.exists(prov):
        with open(prov) as fh:
            starts = json.load(fh).get("starts", [])
        out["device"] = starts[0].get("device", "?") if starts else "?"
    final = os.path.join(run_dir, "eval.json")
    out["final"] = None
    if os.path.exists(final):
        with open(final) as fh:
            s = json.load(fh)["summary"]
        out["final"] = {"episodes": int(s["episodes"]), "success_rate": float(s["success_rate"])}
    return out


def markdown(rows: list[dict[str, Any]], threshold: float) -> str:
    """The table of ``run_row`` rows."""
    t = f"{100 * threshold:g} %"
    head = (
        f"| run | algo | arch | obs | envs | device | first eval >= {t}: env steps | its time (s, compile included) "
        f"| env steps / s to there | later evals held it | best eval | final evaluation |"
    )
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        f, b = r["first"], r["best"]
        first = "never" if f is None else f"{int(f['step']):,}"
        when = "-" if f is None or not math.isfinite(f["time"]) else f"{f['time']:.0f}"
        rate = "-" if f is None or not math.isfinite(r["steps_per_s"]) else f"{r['steps_per_s']:,.0f}"
        held = "-" if f is None else ("yes" if r["held"] else "no")
        best = f"{100 * b['success']:.0f} % at {int(b['step']):,}"
        fin = "-" if r["final"] is None else f"{r['final']['success_rate']:.0f} % of {r['final']['episodes']}"
        lines.append(
            f"| `{r['run']}` | {(r['algo'] or '?').upper()} | {r['phantom']} | {r['obs_type']} | {r['num_envs'] or '-'} | "
            f"{r['device']} | {first} | {when} | {rate} | {held} | {best} | {fin} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories (progress.csv and config.json)")
    p.add_argument("--threshold", type=float, default=0.95, help="success rate in [0, 1] (default 0.95)")
    p.add_argument("--out", required=True, help="write OUT.md and OUT.json")
    args = p.parse_args(argv)
    if not 0.0 < args.threshold <= 1.0:
        raise SystemExit(f"time_to_success: --threshold must be in (0, 1], got {args.threshold}")
    rows = []
    for run in args.runs:
        try:
            rows.append(run_row(run, args.threshold))
        except (OSError, ValueError, KeyError) as exc:
            print(f"time_to_success: skipping {run}: {exc}", file=sys.stderr)
    if not rows:
        raise SystemExit("time_to_success: no run with evaluations in progress.csv")
    table = markdown(rows, args.threshold)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    command = " ".join(sys.argv[1:] if argv is None else argv)
    with open(args.out + ".md", "w") as f:
        f.write(f"{table}\n\nCommand: `python scripts/time_to_success.py {command}`\n")
    with open(args.out + ".json", "w") as f:
        json.dump({"threshold": args.threshold, "rows": rows}, f, indent=1)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
