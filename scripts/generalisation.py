"""How policies do on arches they were not trained on: success per arch, held-out and named.

    python scripts/generalisation.py runs/ddpg_pool runs/ddpg_pixels_arch1 runs/ddpg_pixels_arch2 --out runs/gen

For every run (a run directory of ``mjxcath-train`` with ``policy.npz`` and ``config.json``, or a behaviour clone's
folder of ``scripts/train_bc.py``), ``mjxcath-eval`` on
  * ``heldout``: a pool of ``--heldout`` procedural arches drawn with ``--heldout-seed`` (never seen in training
    if the seed differs from the training pool's), ``--episodes`` episodes, episode i on arch i mod the pool size
    (``mjxcath-eval``'s default: every arch the same number of episodes, within one);
  * ``named``: the registered arches ``--named`` (default arch1 arch2) as a pool, covered in turn likewise;
  * ``training`` (runs trained on a pool): their own training pool.
A run trained on one phantom sees every pool through its own camera (``--env.pool-view PHANTOM``: the scale it was
trained at); a run trained on a pool sees them through the pool's (``POOL_VIEW``). Writes ``OUT/<run>_<suite>.{json,md}``
(``mjxcath-eval``'s files: ``per_episode["arch"]`` and ``summary["by_arch"]``) and ``OUT/generalisation.{md,json}``:
per run and suite the success over all episodes, the mean, minimum and spread over arches, and every arch's rate.
``--reach OUT/reach.json`` (``scripts/expert_reach.py`` on the same arches) adds the scripted expert's rows: what
can be reached on each arch, beside what the policies reach; ``--rows A/generalisation.json ...`` adds the rows of
earlier calls (with no runs: merges them without evaluating). ``OUT/generalisation.png``: success per arch, a bar
per row.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from mjxcath.cli import evaluate


def run_env(run: str) -> tuple[str, dict]:
    """``(what mjxcath-eval evaluates, the env config the policy was trained on)`` of a run: an mjxcath-train run
    directory (its ``config.json``'s ``env``) as it is, a behaviour clone's folder (``scripts/train_bc.py``) as its
    ``policy.npz``, whose meta records the env of the demonstrations. Exits with what was expected otherwise."""
    from mjxcath.policy_file import PolicyFileError, read_meta

    path = os.path.join(run, "config.json")
    if os.path.exists(path):
        with open(path) as f:
            env = json.load(f).get("env")
        if env:
            return run, env
    policy = os.path.join(run, "policy.npz")
    try:
        env = read_meta(policy).get("env") if os.path.exists(policy) else None
    except PolicyFileError as exc:
        raise SystemExit(f"generalisation: {policy}: {exc}") from None
    if not env:
        raise SystemExit(
            f"generalisation: {run} records no env: expected a run directory of mjxcath-train (config.json with "
            "its env) or of scripts/train_bc.py (policy.npz recording the env)"
        )
    return policy, env


def suites(env: dict, args: argparse.Namespace) -> dict[str, list[str]]:
    """Suite name -> the ``mjxcath-eval`` env flags of that suite for a run trained on ``env``."""
    pooled = env.get("arch_pool", 0) > 0 or len(env.get("arch_pool_extra", ())) > 0
    view = [] if pooled else ["--env.pool-view", env["phantom"]]
    out = {
        "heldout": ["--env.arch-pool", str(args.heldout), "--env.arch-pool-seed", str(args.heldout_seed)]
        + ["--env.arch-pool-types", *map(str, args.types), "--env.arch-pool-extra", *view],
        "named": ["--env.arch-pool", "0", "--env.arch-pool-extra", *args.named, *view],
    }
    if pooled:
        out["training"] = []
    return out


def rates(result: dict) -> dict[str, float]:
    """Arch name -> success % of one ``mjxcath-eval`` result."""
    names = result["arches"]
    return {names[int(k)]: v["success_rate"] for k, v in result["summary"]["by_arch"].items()}


def reach_rows(args: argparse.Namespace) -> list[dict]:
    """Rows of the scripted expert (``scripts/expert_reach.py``'s ``reach.json``) on the held-out and named
    suites' arches: what can be reached on each, beside what the policies reach."""
    with open(args.reach) as f:
        data = json.load(f)
    reach, per_arch = {r["arch"]: r for r in data["arches"]}, data["args"]["episodes"]
    wanted = {
        "heldout": [f"pool{args.heldout_seed}_{i}" for i in range(args.heldout)],
        "named": list(args.named),
    }
    rows = []
    for suite, names in wanted.items():
        missing = [n for n in names if n not in reach]
        if missing:
            raise SystemExit(f"generalisation: {args.reach} has no arches {missing} of the {suite} suite")
        by_arch = {n: reach[n]["success_rate"] for n in names}
        rows.append(
            {
                "run": "scripted expert",
                "trained_on": "-",
                "suite": suite,
                "episodes": per_arch * len(names),
                "success_rate": float(np.mean(list(by_arch.values()))),
                "by_arch": by_arch,
                "command": data["command"],
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    head = "| run | trained on | suite | episodes | success % | over arches: mean / min / std | arches >= 90 % | per arch |"
    lines = [head, "|" + "---|" * 8]
    for r in rows:
        v = np.array(list(r["by_arch"].values()))
        per = ", ".join(f"{k} {x:.0f}" for k, x in r["by_arch"].items())
        lines.append(
            f"| {r['run']} | {r['trained_on']} | {r['suite']} | {r['episodes']} | {r['success_rate']:.0f} | "
            f"{v.mean():.0f} / {v.min():.0f} / {v.std():.0f} | {(v >= 90).sum()} of {len(v)} drawn | {per} |"
        )
    return "\n".join(lines)


def legend_entries(rows: list[dict]) -> dict[tuple[str, str], str]:
    """(run, trained on) -> its legend label, in the order rows first name them: one colour and one bar slot
    per policy (or the expert) in every panel, labelled with its success in each suite it was scored on."""
    out: dict[tuple[str, str], str] = {}
    for r in rows:
        key = (r["run"], r["trained_on"])
        if key in out:
            continue
        rates = ", ".join(
            f"{q['success_rate']:.0f} % {q['suite']}" for q in rows if (q["run"], q["trained_on"]) == key
        )
        out[key] = f"{r['run']} ({r['trained_on']}): {rates}"
    return out


def plot(rows: list[dict], path: str) -> None:
    """Success per arch, one panel per suite (held-out, named; a pool run's own training pool left out), one bar
    per row (run or expert) at each arch, each run in the same colour and slot in every panel."""
    from mjxcath.extras import pyplot

    plt = pyplot("scripts/generalisation.py (generalisation.png)")

    suites = [s for s in ("heldout", "named") if any(r["suite"] == s for r in rows)]
    if not suites:
        return
    entries = legend_entries([r for r in rows if r["suite"] in suites])
    slot = {key: i for i, key in enumerate(entries)}
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    widths = [max(len(next(r for r in rows if r["suite"] == s)["by_arch"]), 2) for s in suites]
    fig, axes = plt.subplots(
        1,
        len(suites),
        figsize=(2.0 + 0.45 * sum(widths), 3.6),
        gridspec_kw={"width_ratios": widths},
        squeeze=False,
    )
    step = 0.8 / len(entries)
    for ax, suite in zip(axes[0], suites, strict=True):
        mine = [r for r in rows if r["suite"] == suite]
        arches = list(dict.fromkeys(a for r in mine for a in r["by_arch"]))
        for r in mine:
            i = slot[(r["run"], r["trained_on"])]
            x = np.arange(len(arches)) + (i - (len(entries) - 1) / 2) * step
            y = [r["by_arch"].get(a, np.nan) for a in arches]
            ax.bar(x, y, width=step, color=colours[i % len(colours)])
        ax.set_xticks(np.arange(len(arches)))
        ax.set_xticklabels([a.split("_")[-1] if a.startswith("pool") else a for a in arches], fontsize=7)
        ax.set_ylim(0, 105)
        ax.set_title({"heldout": "held-out arches (index)", "named": "arch1, arch2"}[suite], fontsize=9)
        ax.set_ylabel("success %")
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[i % len(colours)]) for i in range(len(entries))]
    fig.legend(
        handles,
        list(entries.values()),
        fontsize=7,
        loc="lower center",
        ncol=min(len(entries), 3),
        frameon=False,
    )
    rows_of_legend = -(-len(entries) // 3)
    fig.tight_layout(rect=(0, 0.05 + 0.05 * rows_of_legend, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="*", help="run directories (policy.npz and config.json)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--heldout", type=int, default=20, help="held-out arches (default 20)")
    p.add_argument(
        "--heldout-seed", type=int, default=1000, help="seed of the held-out arches (default 1000)"
    )
    p.add_argument("--types", type=int, nargs="+", default=[1, 2], help="arch types of the held-out pool")
    p.add_argument(
        "--named", nargs="+", default=["arch1", "arch2"], help="registered arches (default arch1 arch2)"
    )
    p.add_argument("--episodes", type=int, default=200, help="episodes per run and suite (default 200)")
    p.add_argument("--max-steps", type=int, default=2000, help="episode limit (default 2000, the paper's)")
    p.add_argument(
        "--reach",
        help="reach.json of scripts/expert_reach.py on the same arches: adds the scripted expert's rows",
    )
    p.add_argument(
        "--suites",
        nargs="+",
        choices=["heldout", "named", "training"],
        help="only these suites (default: all that apply)",
    )
    p.add_argument(
        "--arches-at-random",
        action="store_true",
        help="draw each episode's arch at random (mjxcath-eval --arches-at-random) instead of in turn",
    )
    p.add_argument(
        "--rows",
        nargs="+",
        default=[],
        help="generalisation.json files of earlier calls: their rows join the table and the figure",
    )
    args = p.parse_args(argv)
    if not args.runs and not args.rows:
        raise SystemExit("generalisation: give run directories, --rows files, or both")
    if args.heldout < 1 or args.episodes < 1 or args.max_steps < 1:
        raise SystemExit("generalisation: --heldout, --episodes and --max-steps must be >= 1")
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for path in args.rows:
        with open(path) as f:
            rows += json.load(f)
    sources = {run: run_env(run) for run in args.runs}  # every run readable before the first evaluation
    for run in args.runs:
        source, env = sources[run]
        name = os.path.basename(os.path.normpath(run))
        pooled = env.get("arch_pool", 0) > 0 or len(env.get("arch_pool_extra", ())) > 0
        trained = (
            f"pool of {env['arch_pool']} (seed {env['arch_pool_seed']})"
            + "".join(f" + {x}" for x in env["arch_pool_extra"])
            if pooled
            else env["phantom"]
        )
        for suite, flags in suites(env, args).items():
            if args.suites and suite not in args.suites:
                continue
            out = os.path.join(args.out, f"{name}_{suite}")
            cmd = [
                source,
                *flags,
                "--episodes",
                str(args.episodes),
                "--max-steps",
                str(args.max_steps),
                "--out",
                out,
                *(["--arches-at-random"] if args.arches_at_random else []),
            ]
            print(f"== {name} / {suite}: mjxcath-eval {' '.join(cmd)}", flush=True)
            evaluate.main(cmd)
            with open(out + ".json") as f:
                res = json.load(f)
            rows.append(
                {
                    "run": name,
                    "trained_on": trained,
                    "suite": suite,
                    "episodes": res["episodes"],
                    "success_rate": res["summary"]["success_rate"],
                    "by_arch": rates(res),
                    "command": "mjxcath-eval " + " ".join(cmd),
                }
            )
    if args.reach:
        rows += reach_rows(args)
    # a row met twice (the expert's rows of several calls merged): kept once
    seen: set[tuple[str, str, str]] = set()
    rows = [
        r for r in rows if (key := (r["run"], r["suite"], r["command"])) not in seen and not seen.add(key)
    ]
    md = table(rows)
    with open(os.path.join(args.out, "generalisation.md"), "w") as f:
        f.write(md + "\n\nCommands:\n\n" + "\n".join(f"- `{r['command']}`" for r in rows) + "\n")
    with open(os.path.join(args.out, "generalisation.json"), "w") as f:
        json.dump(rows, f, indent=1)
    plot(rows, os.path.join(args.out, "generalisation.png"))
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
