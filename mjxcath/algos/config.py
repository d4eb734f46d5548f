"""``TrainConfig``: the fields every learner's config has (seed, budget, env batch across devices, evaluation,
checkpoints) and their checks, written once. ``ddpg.DDPGConfig`` and ``ppo.PPOConfig`` extend it with their own
hyper-parameters (a subclass may give a shared field another default: PPO's ``num_envs``, DDPG's
``eval_every``). Saved with every checkpoint as ``config.json`` (``checkpoint.save_config``)."""

from __future__ import annotations

import dataclasses

from mjxcath.algos import sharding


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """What every training run has. Step counts are env steps summed over all parallel envs."""

    seed: int = 0
    """PRNG seed; a run is deterministic for a seed."""
    total_steps: int = 600_000
    """Env steps to train for (rounded up to whole iterations)."""
    num_envs: int = 1024
    """Parallel environments stepped together."""
    num_devices: int = 1
    """Devices to split the env batch across; 0 = all local devices (num_envs must be divisible by it)."""
    mesh_always: bool = False
    """Place the training state on a device mesh and jit with shardings even on one device: the data-parallel
    code path of ``num_devices > 1``, runnable (and checkable) on a single GPU."""
    eval_every: int = 100_000
    """Env steps between evaluations of the deterministic policy (0 = only at the end)."""
    eval_episodes: int = 10
    """Episodes per evaluation (paper: 10), run in parallel (0 = no evaluation during training: evaluate the
    exported policy afterwards, e.g. several runs in one batch with ``scripts/evaluate.py``)."""
    eval_max_steps: int = 2000
    """Cap on the steps of an evaluation episode (the env's own time limit normally ends it first)."""
    checkpoint_every: int = 100_000
    """Env steps between checkpoints of the full training state (0 = only at the end); needs a run_dir."""
    checkpoints_to_keep: int = 3
    """Newest checkpoints kept on disk."""

    def __post_init__(self) -> None:
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        if self.num_devices < 0:
            raise ValueError(f"num_devices must be >= 0 (0 = all local devices), got {self.num_devices}")
        if self.num_devices > 0:
            sharding.check_divisible(self.num_envs, self.num_devices)
        if self.eval_episodes < 0:
            raise ValueError(f"eval_episodes must be >= 0 (0 = no evaluation), got {self.eval_episodes}")
