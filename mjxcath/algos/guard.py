"""The finiteness guard of the training loop: a run whose losses or learner state stop being finite is stopped at
the chunk end where that is first seen, before anything is evaluated, exported or checkpointed from it.

What is checked at every chunk end (``check``):
  * every reported ``train/*`` metric whose name holds ``loss`` (episode statistics are NaN by design while no
    episode has ended, so they are not checked);
  * every floating-point leaf of the learner's own state: the training state's fields that are not per-env data
    (``Learner.data_parallel_axes`` names those: env states, replay, exploration noise, episode statistics), i.e.
    parameters, target networks, optimiser moments, observation normalisers.
A diverged simulation is the env's business (it truncates the episode and keeps the last finite observation);
the guard is about the learner.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

#: Names shown at most in a message.
SHOWN = 6


class NonFiniteError(FloatingPointError):
    """Training produced a non-finite loss or learner state; nothing was saved from it.

    Attributes:
      env_steps: the chunk end (env steps) where it was seen.
      bad: the metrics (``train/critic_loss = nan``) and state leaves (``actor_params/params/head/kernel``) at
        fault.
      last_checkpoint: the newest checkpoint on disk (all of them finite), None if there is none.
    """

    def __init__(
        self, env_steps: int, bad: list[str], last_checkpoint: int | None, run_dir: str | None
    ) -> None:
        self.env_steps, self.bad, self.last_checkpoint = env_steps, bad, last_checkpoint
        shown = ", ".join(bad[:SHOWN]) + (f" and {len(bad) - SHOWN} more" if len(bad) > SHOWN else "")
        kept = (
            "no checkpoint was written before it"
            if last_checkpoint is None
            else f"the newest checkpoint, step {last_checkpoint}, is the last finite state"
        )
        where = f" of {run_dir}" if run_dir else ""
        super().__init__(
            f"training{where} stopped at env step {env_steps}: non-finite {shown}. Nothing was saved from this "
            f"state: {kept}, and no policy.npz was written from it. The run is deterministic, so resuming it "
            "repeats the divergence: lower the learning rates, clip the gradients (max_grad_norm) or scale the "
            "rewards down, and start a new run"
        )


def learner_fields(ts: Any, per_env: Mapping[str, int]) -> dict[str, Any]:
    """The training state's fields that are the learner's own (not per-env data), by name."""
    if dataclasses.is_dataclass(ts) and not isinstance(ts, type):
        return {f.name: getattr(ts, f.name) for f in dataclasses.fields(ts) if f.name not in per_env}
    return {"state": ts}


def _finite_flags(tree: Any) -> dict[str, jax.Array]:
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {
        jax.tree_util.keystr(path, simple=True, separator="/"): jnp.all(jnp.isfinite(leaf))
        for path, leaf in flat
        if jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.inexact)
    }


def make_state_check(per_env: Mapping[str, int]) -> Callable[[Any], dict[str, jax.Array]]:
    """A jitted ``ts -> {leaf path: all finite}`` over the learner's own fields (``learner_fields``)."""
    return jax.jit(lambda ts: _finite_flags(learner_fields(ts, per_env)))


def nonfinite_losses(report: Mapping[str, float]) -> list[str]:
    """``"<key> = <value>"`` for every non-finite ``train/*loss*`` metric."""
    return [
        f"{k} = {v}"
        for k, v in report.items()
        if k.startswith("train/") and "loss" in k and not math.isfinite(v)
    ]


def check(
    state_check: Callable[[Any], dict[str, jax.Array]], ts: Any, report: Mapping[str, float]
) -> list[str]:
    """What is not finite at a chunk end: loss metrics, then learner-state leaves (empty: all is well)."""
    flags = jax.device_get(state_check(ts))
    return nonfinite_losses(report) + [path for path, ok in flags.items() if not bool(ok)]
