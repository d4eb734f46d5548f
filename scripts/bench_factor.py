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
and to ``--config-budget-s``), so with its last measurement the run ends within ~8 minutes. For a machine whose
jobs are cut at a fixed limit, a hard stop around it keeps the files written so far:

    timeout -k 10 470 python scripts/bench_factor.py --out results/bench_factor_h100 2>&1 | tee bench_factor.log
"""

from __future__ import annotations

import os
import time

import tyro

from mjxcath.bench.factor import FactorArgs, run
from mjxcath.cli import process

_T_START = time.perf_counter()  # the deadline counts from the start of the process


def main(args: FactorArgs) -> None:
    """Run the plan until the deadline (``mjxcath.bench.factor.run``), XLA and MuJoCo Warp sharing the GPU."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # warp allocates beside XLA
    process.quiet_warp()
    run(args, _T_START)


if __name__ == "__main__":
    main(tyro.cli(FactorArgs, description=__doc__))
