"""The one optimiser factory of the learners: Adam, optionally behind a global gradient-norm clip, with a
constant learning rate or a schedule (optax's ``step -> lr``)."""

from __future__ import annotations

import optax


def make_optimizer(
    learning_rate: float | optax.Schedule, max_grad_norm: float = 0.0
) -> optax.GradientTransformation:
    """``adam(learning_rate)``, chained after ``clip_by_global_norm(max_grad_norm)`` when ``max_grad_norm > 0``.

    Args:
      learning_rate: a constant, or a schedule ``count -> lr`` (e.g. ``optax.linear_schedule``) evaluated on
        the update count.
      max_grad_norm: global gradient-norm clip; ``<= 0`` turns it off.
    """
    adam = optax.adam(learning_rate)
    if max_grad_norm > 0:
        return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam)
    return adam
