"""The paper's Table III from training runs: the final evaluation of each run, mean +- std over seeds.

    python scripts/table3.py results/gpu2/runs/* --out results/gpu2/table3

Each RUN_DIR needs ``progress.csv`` (the last row with ``eval/success_rate`` is the run's final evaluation, made by
the trainer with ``eval_episodes`` deterministic episodes; an ``eval.json`` written by ``mjxcath-eval RUN_DIR``
takes its place when present) and ``config.json`` (``algo``, ``loop``, ``env``: ``phantom``, ``sim``; older runs:
``config`` and ``run_args.json``, read by ``mjxcath.cli.runs.read_run``). A run with an ``eval_sampled.json``
(``mjxcath-eval --policy-mode both``:
a PPO policy acting with draws from its distribution, as it did in training) adds a row ``PPO+SAMPLED``. Runs
with the same algo, phantom and preset are one table row; each column is the mean +- std over the row's seeds of
the per-run value (itself a mean over that run's evaluation episodes); a row of one seed shows instead the std over
that run's evaluation episodes, marked ``ᵉ``. Columns: episode reward; mean wall force (N; per step, summed over
the wire's wall contacts, averaged over the episode); max single-contact force (N; per-episode maximum); CathSim's
force proxy; success %; time to target (s) over successful episodes; share of episodes whose head left the lumen
(wall crossing; a success with a crossing is not a valid navigation); training wall-clock time (s, compile
included; the final evaluation not, unless the trainer logged it in the training's last row, as PPO does: see
``training_end``). Writes OUT.md and OUT.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any

import numpy as np

from mjxcath.cli import runs
from mjxcath.cli.runs import RunRecord

COLUMNS: tuple[tuple[str, str, float, int], ...] = (
    # (header, progress.csv key, scale, digits)
    ("reward", "eval/episode_reward", 1.0, 1),
    ("mean force (N)", "eval/wall_force", 1.0, 2),
    ("max contact force (N)", "eval/max_contact_force_max", 1.0, 2),
    ("force proxy (N)", "eval/force_proxy", 1.0, 2),
    ("success %", "eval/success_rate", 100.0, 1),
    ("time (s), successes", "eval/success_seconds", 1.0, 2),
    ("episodes crossing the wall %", "eval/head_outside_lumen_max", 100.0, 1),
    ("train wall-clock (s)", "time", 1.0, 0),
)


def final_eval(rows: list[dict[str, str]]) -> dict[str, float]:
    """The evaluation (``eval/success_rate``) row of a progress.csv's rows (``runs.read_progress``) at its last
    evaluated step, as floats (NaN if empty)."""
    evals = runs.by_step(rows)
    if not evals:
        raise ValueError("progress.csv has no evaluation row (column eval/success_rate)")
    return {k: runs.number(v) for k, v in evals[-1].items()}


#: evaluate.py summary key -> the trainer's progress.csv key (success % is converted separately)
EVAL_JSON_KEYS: tuple[tuple[str, str], ...] = (
    ("reward", "eval/episode_reward"),
    ("wall_force", "eval/wall_force"),
    ("max_force", "eval/max_contact_force_max"),
    ("force_proxy", "eval/force_proxy"),
    ("time_to_target", "eval/success_seconds"),
    ("outside_lumen", "eval/head_outside_lumen_max"),
)


def training_end(rows: list[dict[str, str]]) -> dict[str, float]:
    """``step`` (the largest logged) and ``time`` of the end of training in a progress.csv's rows
    (``runs.read_progress``).

    ``time`` is that of the last row at the final step without an evaluation (DDPG logs the final evaluation as a
    row of its own: training wall clock, compile included, the final evaluation not); when the final step's only
    row holds an evaluation too (PPO logs both in one row) it is that row's time, and ``time_includes_eval`` is 1.
    NaN where the file has no rows."""
    num = runs.number
    steps = [num(r.get("step")) for r in rows]
    finite = [x for x in steps if math.isfinite(x)]
    if not finite:
        return {"step": math.nan, "time": math.nan, "time_includes_eval": math.nan}
    final = max(finite)
    at_end = [r for r, x in zip(rows, steps, strict=True) if x == final]
    plain = [r for r in at_end if r.get("eval/success_rate", "") in ("", None)]
    row = (plain or at_end)[-1]
    return {"step": final, "time": num(row.get("time")), "time_includes_eval": 0.0 if plain else 1.0}


def eval_from_json(res: dict[str, Any]) -> tuple[dict[str, float], int]:
    """An ``evaluate.py`` result (the loaded ``OUT.json``) in the trainer's ``eval/*`` keys, and its episode
    count."""
    s = res["summary"]
    ev: dict[str, float] = {}
    for key, csv_key in EVAL_JSON_KEYS:
        m = s.get(key, {})
        ev[csv_key] = math.nan if m.get("mean") is None else float(m["mean"])
        ev[csv_key + "_std"] = math.nan if m.get("std") is None else float(m["std"])
    p = float(s["success_rate"]) / 100.0
    ev["eval/success_rate"], ev["eval/success_rate_std"] = p, math.sqrt(p * (1.0 - p))
    return ev, int(s["episodes"])


RunFiles = tuple[RunRecord, list[dict[str, str]]]


def _task(env_label: dict[str, Any]) -> dict[str, Any]:
    """An env label without ``obs_type``: the observations an evaluation builds do not change the task."""
    return {k: v for k, v in env_label.items() if k != "obs_type"}


def read_run_files(run_dir: str) -> RunFiles:
    """The run's record (``mjxcath.cli.runs.read_run``) and the rows of its ``progress.csv``."""
    return runs.read_run(run_dir), runs.read_progress(run_dir)


def read_run(run_dir: str, sampled: bool = False, files: RunFiles | None = None) -> dict[str, Any]:
    """``{algo, phantom, sim, seed, steps, eval, eval_source}`` of one run directory (``files``: its
    ``read_run_files``, when already read).

    The evaluation is ``eval.json`` in the run directory when there is one (``scripts/evaluate.py RUN_DIR``,
    e.g. several runs evaluated in one batch after training without evaluation), else the trainer's final
    evaluation in ``progress.csv`` (also when eval.json's env differs from the run's); training wall-clock
    time and env steps from ``training_end``. ``sampled``: the run's ``eval_sampled.json`` instead (a PPO policy
    acting with draws from its distribution, ``evaluate.py --policy-mode both``), as algo ``<algo>+sampled``; a
    run without one is a ``FileNotFoundError``."""
    record, rows = files or read_run_files(run_dir)
    label = record.env_label
    name = "eval_sampled.json" if sampled else "eval.json"
    eval_json = os.path.join(run_dir, name)
    evaluated = None
    if sampled or os.path.exists(eval_json):
        with open(eval_json) as f:
            evaluated = json.load(f)
        made_with = runs.env_of_eval(evaluated)
        # the same task: only which observations the env builds may differ (an actor on the pixels of a run whose
        # critic had the state is evaluated on the pixels env alone); e.g. another preset is another task
        if made_with is not None and _task(made_with) != _task(label):
            if sampled:
                raise ValueError(f"{eval_json} was made with other env settings than the run's")
            print(
                f"{run_dir}: {name} was made with other env settings ({made_with}) than the "
                f"run's ({label}); using the trainer's evaluation",
                file=sys.stderr,
            )
            evaluated = None
    if evaluated is not None:
        ev, episodes = eval_from_json(evaluated)
        source = "evaluate.py" + (" (sampled)" if sampled else "")
    else:
        ev, episodes, source = final_eval(rows), record.loop.get("eval_episodes"), "trainer"
    ev.update(training_end(rows))
    algo = record.algo or "?"
    env = record.env or {}
    return {
        "run": run_dir,
        "algo": algo + "+sampled" if sampled else algo,
        "phantom": env.get("phantom", record.probe or "?"),
        "sim": env.get("sim") or "default",
        "seed": record.loop.get("seed"),
        "steps": ev.get("step"),
        "eval_episodes": episodes,
        "eval": ev,
        "eval_source": source,
    }


def _mean_std(values: list[float]) -> tuple[float, float, int]:
    """Mean and std over the finite values, and how many there were."""
    x = np.array([v for v in values if math.isfinite(v)], np.float64)
    if x.size == 0:
        return math.nan, math.nan, 0
    return float(x.mean()), float(x.std()), int(x.size)


def table(runs: list[dict[str, Any]]) -> tuple[str, list[dict[str, Any]]]:
    """(Markdown, rows) grouping ``runs`` by (phantom, algo, sim)."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["phantom"], r["algo"], r["sim"]), []).append(r)
    head = ["arch", "algo", "preset", "seeds", "env steps", "eval episodes / seed"] + [c[0] for c in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows = []
    for (phantom, algo, sim), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: (r["seed"] is None, r["seed"]))
        row: dict[str, Any] = {
            "phantom": phantom,
            "algo": algo,
            "sim": sim,
            "seeds": [r["seed"] for r in rs],
            "steps": [r["steps"] for r in rs],
            "eval_sources": [r["eval_source"] for r in rs],
            "per_seed": {},
        }
        cells = [phantom, algo.upper(), f"`{sim}`", ",".join(str(s) for s in row["seeds"])]
        finite_steps = [x for x in row["steps"] if x is not None and math.isfinite(x)]
        if not finite_steps:
            cells += ["-"]
        else:  # a range where seeds stopped at different steps
            lo, hi = int(min(finite_steps)), int(max(finite_steps))
            cells += [f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"]
        cells += [",".join(sorted({str(r["eval_episodes"]) for r in rs}))]
        for name, key, scale, digits in COLUMNS:
            vals = [r["eval"].get(key, math.nan) * scale for r in rs]
            m, s, n = _mean_std(vals)
            row["per_seed"][name] = vals
            row[name] = {"mean": m, "std": s, "n": n}
            if len(rs) == 1:  # one seed: the spread over that run's evaluation episodes, marked with "e"
                s = rs[0]["eval"].get(key + "_std", math.nan) * scale
                row[name]["episode_std"] = s
            spread = "" if not math.isfinite(s) else f" ± {s:.{digits}f}" + ("ᵉ" if len(rs) == 1 else "")
            cell = "-" if n == 0 else f"{m:.{digits}f}{spread}" + ("" if n == len(rs) else f" ({n})")
            if key == "time" and any(r["eval"].get("time_includes_eval") == 1.0 for r in rs):
                cell += " (incl. final eval)"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
        rows.append(row)
    return "\n".join(lines) + "\n", rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories")
    ap.add_argument("--out", default=None, help="write OUT.md and OUT.json")
    a = ap.parse_args(argv)
    runs = []
    for d in a.runs:
        try:
            files = read_run_files(d)
            runs.append(read_run(d, files=files))
        except (OSError, ValueError) as e:  # a run cut before its final evaluation
            print(f"skipped {d}: {e}", file=sys.stderr)
            continue
        # a PPO run evaluated with --policy-mode both: its sampled evaluation, a row of its own
        if os.path.exists(os.path.join(d, "eval_sampled.json")):
            try:
                runs.append(read_run(d, sampled=True, files=files))
            except (OSError, ValueError) as e:
                print(f"skipped the sampled evaluation of {d}: {e}", file=sys.stderr)
    if not runs:
        print("no run with a final evaluation", file=sys.stderr)
        return 1
    md, rows = table(runs)
    print(md)
    if a.out:
        with open(a.out + ".md", "w") as f:
            f.write(md)
        with open(a.out + ".json", "w") as f:
            json.dump({"command": "python scripts/table3.py " + " ".join(a.runs), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
