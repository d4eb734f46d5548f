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

import os
import sys

import tyro

from mjxcath import provenance
from mjxcath.bench.profile import ProfileArgs, run
from mjxcath.cli import process


def main(argv: list[str] | None = None) -> None:
    """Profile every requested preset (``mjxcath.bench.profile.run``); print the report, write JSON/Markdown if
    asked."""
    process.set_cpu_xla_flags()
    # JAX (the env) and warp (the direct MuJoCo Warp steps) share the GPU: no 75 % preallocation by XLA
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    args = tyro.cli(ProfileArgs, args=argv, description=__doc__)
    process.quiet_warp()
    run(args, command=provenance.command_line([sys.argv[0]] + (argv or sys.argv[1:])))


if __name__ == "__main__":
    main()
