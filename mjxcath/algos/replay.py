"""Fixed-shape replay memory on device: a time-major ring buffer over pytrees.

Leaves have shape ``(T, E, ...)``: T rows (time) of E parallel envs, so one batched env step is one row and
a stored episode stays contiguous along T within its env column (which is what n-step returns need).
Capacity in transitions is ``T * E``. Insert writes ``U`` rows at once (wrapping around); sampling draws
(row, env) pairs uniformly over the filled rows.

For image observations, store compact render states instead of pixels (``acting.ObsCodec``); the sampled
batch is re-rendered with ``ObsCodec.decode``. ``nbytes_per_transition`` reports the memory cost.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxcath.algos.acting import Transition

PyTree = Any


@struct.dataclass
class ReplayBuffer:
    """Ring buffer state. ``data`` leaves ``(T, E, ...)``; ``pos`` next row to write; ``size`` filled rows."""

    data: PyTree
    pos: jax.Array
    size: jax.Array

    @property
    def num_rows(self) -> int:
        """T, the number of rows."""
        return jax.tree.leaves(self.data)[0].shape[0]

    @property
    def num_envs(self) -> int:
        """E, the number of env columns."""
        return jax.tree.leaves(self.data)[0].shape[1]


def replay_init(example_row: PyTree, num_rows: int) -> ReplayBuffer:
    """An empty buffer of ``num_rows`` rows shaped like ``example_row`` (leaves ``(E, ...)``)."""
    data = jax.tree.map(lambda x: jnp.zeros((num_rows, *x.shape), x.dtype), example_row)
    return ReplayBuffer(data=data, pos=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def nbytes_per_transition(buffer: ReplayBuffer) -> float:
    """Bytes of device memory per stored transition (all leaves)."""
    total = sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree.leaves(buffer.data))
    return total / (buffer.num_rows * buffer.num_envs)


def replay_insert(buffer: ReplayBuffer, rows: PyTree) -> ReplayBuffer:
    """Write ``rows`` (leaves ``(U, E, ...)``, U <= T) at ``pos``, wrapping around over the oldest rows."""
    t = buffer.num_rows
    u = jax.tree.leaves(rows)[0].shape[0]
    if u > t:
        raise ValueError(f"cannot insert {u} rows into a buffer of {t} rows")
    idx = (buffer.pos + jnp.arange(u, dtype=jnp.int32)) % t
    data = jax.tree.map(lambda d, r: d.at[idx].set(r.astype(d.dtype)), buffer.data, rows)
    return ReplayBuffer(data=data, pos=(buffer.pos + u) % t, size=jnp.minimum(buffer.size + u, t))


def _physical_row(buffer: ReplayBuffer, logical: jax.Array) -> jax.Array:
    """Row index of logical row ``logical`` (0 = oldest filled row)."""
    return (buffer.pos - buffer.size + logical) % buffer.num_rows


def sample_indices(buffer: ReplayBuffer, rng: jax.Array, batch_size: int, window: int = 1) -> tuple[Any, Any]:
    """Uniform ``(logical_row (B,), env (B,))`` with room for ``window`` consecutive rows after the start.
    Requires ``size >= window`` (otherwise indices are clamped to the filled part)."""
    kr, ke = jax.random.split(rng)
    high = jnp.maximum(buffer.size - window + 1, 1)
    row = jax.random.randint(kr, (batch_size,), 0, high)
    env = jax.random.randint(ke, (batch_size,), 0, buffer.num_envs)
    return row, env


def gather(buffer: ReplayBuffer, logical_row: jax.Array, env: jax.Array) -> PyTree:
    """Entries at ``(logical_row, env)``; index arrays of any equal shape S -> leaves ``(*S, ...)``."""
    row = _physical_row(buffer, logical_row)
    return jax.tree.map(lambda d: d[row, env], buffer.data)


def replay_sample(buffer: ReplayBuffer, rng: jax.Array, batch_size: int) -> PyTree:
    """``batch_size`` entries drawn uniformly (with replacement) from the filled rows; leaves ``(B, ...)``."""
    row, env = sample_indices(buffer, rng, batch_size)
    return gather(buffer, row, env)


def nstep_targets(
    reward: jax.Array, done: jax.Array, terminated: jax.Array, gamma: float
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """n-step return pieces from ``n`` consecutive steps of one env column, cut at the first ``done``.

    Args:
      reward, done, terminated: ``(B, n)`` for steps t .. t+n-1.
      gamma: discount.
    Returns:
      ``(ret (B,), discount (B,), last (B,) int32)``: ``ret = sum_{k<=m} gamma^k r_{t+k}``, where
      ``m = last`` is the first ended step or n-1; ``discount = gamma^(m+1) * (1 - terminated_{t+m})``;
      the critic target is ``ret + discount * Q(next_obs_{t+m}, .)`` (bootstraps on truncation only).
    """
    n = reward.shape[-1]
    alive = jnp.cumprod(
        jnp.concatenate([jnp.ones_like(done[..., :1]), 1.0 - done[..., :-1]], axis=-1), axis=-1
    )
    powers = gamma ** jnp.arange(n, dtype=jnp.float32)
    ret = (alive * powers * reward).sum(-1)
    last = (alive.sum(-1) - 1).astype(jnp.int32)
    term_last = jnp.take_along_axis(terminated, last[..., None], axis=-1)[..., 0]
    discount = gamma ** (last.astype(jnp.float32) + 1.0) * (1.0 - term_last)
    return ret, discount, last


def replay_sample_nstep(
    buffer: ReplayBuffer, rng: jax.Array, batch_size: int, n: int, gamma: float
) -> tuple[Transition, jax.Array, jax.Array]:
    """Sample n-step transitions from a buffer of ``Transition`` rows.

    Returns ``(batch, ret (B,), discount (B,))`` where ``batch`` is the first transition of each window with
    ``next_obs`` replaced by the true next obs after step ``t+m`` (see ``nstep_targets``).
    """
    row, env = sample_indices(buffer, rng, batch_size, window=n)
    first = gather(buffer, row, env)
    if n == 1:
        return first, first.reward, gamma * (1.0 - first.terminated)
    rows = row[:, None] + jnp.arange(n, dtype=row.dtype)[None, :]
    phys = _physical_row(buffer, rows)
    envs = jnp.broadcast_to(env[:, None], rows.shape)
    d = buffer.data
    ret, discount, last = nstep_targets(
        d.reward[phys, envs], d.done[phys, envs], d.terminated[phys, envs], gamma
    )
    last_row = _physical_row(buffer, row + last)
    next_obs = jax.tree.map(lambda x: x[last_row, env], d.next_obs)
    return first.replace(next_obs=next_obs), ret, discount
