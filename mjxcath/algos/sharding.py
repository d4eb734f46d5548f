"""Data-parallel training over the local devices of one host with JAX's own sharding (no custom layer).

A 1-D ``Mesh`` over N local devices with axis ``"data"``: the env-batch axis of the training state (leading
axis ``E`` of env states, noise and episode statistics; axis 1 of the time-major ``(T, E, ...)`` replay
buffer) is split across the devices, everything else (params, targets, optimiser states, normaliser, rngs,
counters) is replicated. Under ``jax.jit`` with these input/output shardings XLA (GSPMD) partitions the
vmapped env step and the losses; batch means over a sharded axis become cross-device all-reduces, so the
gradients, and thus the parameters, are identical on every device. Random numbers do not depend on the
sharding (``jax_threefry_partitionable``, the default), so an N-device run matches a 1-device run with the
same global batch and seed up to float reduction order.

Checkpoints: orbax saves ``jax.Array`` leaves as global arrays and restores them into the shardings of the
target, so a checkpoint written with N devices restores with M (build the target with M, then restore).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

PyTree = Any
DATA_AXIS = "data"


def resolve_num_devices(num_devices: int) -> int:
    """The device count to use: ``num_devices``, or all local devices when it is 0."""
    available = jax.local_device_count()
    if num_devices < 0:
        raise ValueError(f"num_devices must be >= 0 (0 = all local devices), got {num_devices}")
    n = available if num_devices == 0 else num_devices
    if n > available:
        raise ValueError(f"num_devices = {n} but only {available} local devices are available")
    return n


def check_divisible(num_envs: int, num_devices: int) -> None:
    """Raise ``ValueError`` unless ``num_envs`` splits evenly across ``num_devices``."""
    if num_envs % num_devices:
        raise ValueError(
            f"num_envs = {num_envs} is not divisible by num_devices = {num_devices}: "
            "the env batch is split evenly across devices"
        )


def make_mesh(num_devices: int) -> Mesh:
    """A 1-D mesh with axis ``"data"`` over the first ``num_devices`` local devices (0 = all)."""
    n = resolve_num_devices(num_devices)
    return Mesh(np.asarray(jax.local_devices()[:n]), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
    """Sharding that keeps a full copy on every device of ``mesh``."""
    return NamedSharding(mesh, PartitionSpec())


def env_sharded(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """Sharding that splits array axis ``axis`` (the env axis) across the ``"data"`` mesh axis."""
    return NamedSharding(mesh, PartitionSpec(*([None] * axis), DATA_AXIS))


def tree_shardings(tree: PyTree, mesh: Mesh, num_envs: int, axis: int | None) -> PyTree:
    """Shardings for ``tree``'s leaves: env-sharded along ``axis`` for leaves whose axis ``axis`` has size
    ``num_envs`` (per-env data), replicated for the others (scalars, aggregates) or when ``axis`` is None."""

    def leaf(x: Any) -> NamedSharding:
        shape = np.shape(x)
        if axis is not None and len(shape) > axis and shape[axis] == num_envs:
            return env_sharded(mesh, axis)
        return replicated(mesh)

    return jax.tree.map(leaf, tree)


def train_state_shardings(state: PyTree, mesh: Mesh, num_envs: int, env_axes: Mapping[str, int]) -> PyTree:
    """Shardings for a training-state dataclass (flax ``struct.dataclass``).

    Args:
      state: the training state (arrays or ``jax.ShapeDtypeStruct`` leaves).
      mesh: the device mesh (axis ``"data"``).
      num_envs: the global env batch E (must be divisible by the mesh size).
      env_axes: field name -> env axis of that field's leaves (e.g. ``{"env_state": 0, "buffer": 1}``);
        fields not named here are replicated.
    Returns:
      a pytree of ``NamedSharding`` with ``state``'s structure.
    """
    check_divisible(num_envs, mesh.size)
    names = {f.name for f in dataclasses.fields(state)}
    unknown = set(env_axes) - names
    if unknown:
        raise ValueError(f"unknown training-state fields {sorted(unknown)}")
    return state.replace(
        **{name: tree_shardings(getattr(state, name), mesh, num_envs, env_axes.get(name)) for name in names}
    )


def data_parallel(
    state: PyTree, num_devices: int, num_envs: int, env_axes: Mapping[str, int], *, always: bool = False
) -> tuple[PyTree, tuple[PyTree, NamedSharding] | None]:
    """Place a training state for data-parallel training on ``num_devices`` (already resolved) devices.

    With more than one device (or ``always``, to run this path on one device) the env axes named in
    ``env_axes`` are split across a 1-D mesh and the rest replicated. Returns ``(state, out_shardings)``:
    ``out_shardings`` = ``(state shardings, replicated)`` for jitting a ``state -> (state, metrics)`` step, or
    None (state unchanged) on the plain single-device path.
    """
    if num_devices <= 1 and not always:
        return state, None
    mesh = make_mesh(num_devices)
    shardings = train_state_shardings(state, mesh, num_envs, env_axes)
    return place(state, shardings), (shardings, replicated(mesh))


def distinct_buffers(state: PyTree, out_shardings: tuple[PyTree, NamedSharding] | None) -> PyTree:
    """A copy of ``state`` with a buffer of its own for every leaf (an init may share arrays between leaves),
    so the state can be donated to a jitted step; kept on ``out_shardings``' placement when given."""
    kw = {} if out_shardings is None else {"out_shardings": out_shardings[0]}
    return jax.jit(lambda t: jax.tree.map(lambda x: x + jnp.zeros_like(x), t), **kw)(state)


def place(tree: PyTree, shardings: PyTree) -> PyTree:
    """``tree`` placed onto the mesh with ``shardings`` (a matching pytree or prefix of ``NamedSharding``)."""
    return jax.device_put(tree, shardings)


def on_default_device(abstract: PyTree) -> PyTree:
    """``jax.ShapeDtypeStruct`` leaves of ``abstract`` with a single-device sharding on the default device, as
    a restore target: orbax then reshards a checkpoint written on any number of devices onto this one."""
    device = jax.local_devices()[0]
    return jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=jax.sharding.SingleDeviceSharding(device)),
        abstract,
    )


def to_host(tree: PyTree) -> PyTree:
    """Global (gathered) numpy copies of ``tree``'s leaves, whatever their sharding."""
    return jax.device_get(tree)
