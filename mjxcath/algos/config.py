"""``LoopConfig``: the run-level settings every learner's training loop takes (seed, budget, env batch across
devices, logging, evaluation, checkpoints). The algorithms' own configs (``mjxcath.algos.ddpg.DDPGConfig``,
``mjxcath.algos.ppo.PPOConfig``) hold only their hyper-parameters. Both are saved in ``config.json`` beside the
checkpoints (``checkpoint.save_config``)."""

from __future__ import annotations

import dataclasses

from mjxcath.algos import sharding


def check_at_least(owner: str, name: str, value: float, low: float, meaning: str = "") -> None:
    """``ValueError`` naming ``owner.name`` and its valid range unless ``value >= low`` (NaN fails too)."""
    if not value >= low:
        extra = f" ({meaning})" if meaning else ""
        raise ValueError(f"{owner}.{name} must be >= {low}{extra}, got {value}")


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """How a training run goes, whatever the algorithm. Step counts are env steps summed over all parallel
    envs; intervals are rounded to whole training iterations by the loop (``loop.chunk_plan``)."""

    seed: int = 0
    """PRNG seed; a run is deterministic for a seed."""
    total_steps: int = 300_000
    """Env steps to train for (rounded up to whole iterations); a resumed run may be given more to extend it.
    The paper trained for 600k (``--total-steps 600000``: Table III's runs, ``scripts/experiments.sh train``)."""
    num_envs: int = 1024
    """Parallel environments stepped together."""
    num_devices: int = 1
    """Devices to split the env batch across; 0 = all local devices (num_envs must be divisible by it)."""
    mesh_always: bool = False
    """Place the training state on a device mesh and jit with shardings even on one device: the data-parallel
    code path of ``num_devices > 1``, runnable (and checkable) on a single GPU."""
    log_every: int = 10_000
    """Env steps between progress reports (0 = only at the end); one jitted call covers the steps between two
    reports."""
    eval_every: int = 100_000
    """Env steps between evaluations of the deterministic policy (0 = only at the end)."""
    eval_episodes: int = 20
    """Episodes per evaluation (paper: 10), run in parallel: on a GPU 20 cost what 10 do (0 = no evaluation
    during training: evaluate the exported policy afterwards, e.g. several runs in one batch with
    ``mjxcath-eval``)."""
    eval_max_steps: int = 600
    """Cap on the steps of an evaluation episode during training. A successful episode of the recorded pixel
    runs reaches the target in ~80 steps; the cap keeps the evaluations of a policy that does not yet succeed
    (which would otherwise run the env's full 2,000 steps, minutes of latency-bound stepping on a GPU; see
    docs/ALGORITHMS.md) from dominating the run. The
    reported numbers come from ``mjxcath-eval`` with the env's 2,000-step episodes; success within the cap is
    a lower bound of it."""
    checkpoint_every: int = 100_000
    """Env steps between checkpoints of the full training state (0 = only at the end); needs a run_dir."""
    checkpoints_to_keep: int = 3
    """Newest checkpoints kept on disk."""
    time_limit_s: float = 0.0
    """Wall-clock allowance (s) of this start of the run, compilation included (0 = none): past it, the run
    stops at the next chunk end as if training were over there (evaluates, writes ``policy.npz`` and a
    checkpoint), so a job with a time allowance ends with a usable policy; ``--resume`` goes on to
    ``total_steps`` (with a new allowance if one is given)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_at_least(owner, "total_steps", self.total_steps, 1)
        check_at_least(owner, "num_envs", self.num_envs, 1)
        check_at_least(owner, "num_devices", self.num_devices, 0, "0 = all local devices")
        for name in ("log_every", "eval_every", "checkpoint_every"):
            check_at_least(owner, name, getattr(self, name), 0, "0 = only at the end")
        check_at_least(owner, "eval_episodes", self.eval_episodes, 0, "0 = no evaluation")
        check_at_least(owner, "eval_max_steps", self.eval_max_steps, 1)
        check_at_least(owner, "checkpoints_to_keep", self.checkpoints_to_keep, 1)
        check_at_least(owner, "time_limit_s", self.time_limit_s, 0.0, "0 = none")
        if self.num_devices > 0:
            sharding.check_divisible(self.num_envs, self.num_devices)
