"""Catheter-wall contact forces from each backend's own contact and constraint arrays.

This is the one module that reads MJX's private fields (``d._impl``: the contact and ``efc`` arrays, which
MJX keeps outside its public ``Data``). ``check_mjx_fields`` fails loudly, naming the field, when an MJX upgrade
moves or renames one of them (tested), instead of the forces silently turning into zeros.

Every function returns ``WallContacts``: the sum of the normal forces of the catheter-wall contacts (N), the
largest single catheter-wall contact force, the number of active catheter-wall contacts and whether the
contact or constraint capacity overflowed (contacts were dropped; MJX-warp only, MuJoCo C grows its arena and
warns).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

CONTACT_ROWS = (
    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS),
    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL),
)

#: MJX private fields read here, per implementation (``d._impl.<name>``).
MJX_FIELDS: dict[str, tuple[str, ...]] = {
    "warp": ("efc__force", "efc__id", "efc__type", "contact__geom", "nefc", "overflow"),
    "jax": ("contact", "efc_force"),
}
#: fields of ``d._impl.contact`` under ``impl="jax"``.
MJX_JAX_CONTACT_FIELDS = ("dim", "dist", "includemargin", "geom", "efc_address")


class WallContacts(NamedTuple):
    """Catheter-wall contact summary of one physics state (float32 / bool scalars)."""

    force: jax.Array
    max_force: jax.Array
    count: jax.Array
    overflow: jax.Array


class WallRange(NamedTuple):
    """The wall geoms are the contiguous ids ``[lo, hi)`` (``build_scene`` adds them in one block)."""

    lo: int
    hi: int

    @staticmethod
    def of(wall_geoms: np.ndarray) -> WallRange:
        """The range of a scene's ``wall_geoms`` (empty: ``(-1, -1)``)."""
        if len(wall_geoms) == 0:
            return WallRange(-1, -1)
        lo, hi = int(wall_geoms[0]), int(wall_geoms[-1]) + 1
        if hi - lo != len(wall_geoms):
            raise ValueError("wall geoms must be contiguous ids")
        return WallRange(lo, hi)

    def contains(self, geom):
        """Whether ``geom`` (array of ids) is a wall geom."""
        return (geom >= self.lo) & (geom < self.hi)


def check_mjx_fields(d, impl: str) -> None:
    """Raise ``RuntimeError`` naming the missing field if MJX's private arrays are not where this module reads
    them (an MJX upgrade moved them)."""
    impl_data = getattr(d, "_impl", None)
    if impl_data is None:
        raise RuntimeError("mjx.Data has no '_impl': MJX moved its private data; update mjxcath.sim.contacts")
    for name in MJX_FIELDS[impl]:
        if not hasattr(impl_data, name):
            raise RuntimeError(
                f"mjx.Data._impl has no field {name!r} under impl={impl!r}: MJX changed its private contact "
                "arrays; update mjxcath.sim.contacts"
            )
    if impl == "jax":
        for name in MJX_JAX_CONTACT_FIELDS:
            if not hasattr(impl_data.contact, name):
                raise RuntimeError(
                    f"mjx.Data._impl.contact has no field {name!r}: MJX changed its contact arrays; update "
                    "mjxcath.sim.contacts"
                )


def wall_contacts_warp(d, walls: WallRange) -> WallContacts:
    """From MuJoCo Warp's constraint rows: contact rows whose contact touches a wall geom."""
    impl = d._impl
    njmax = impl.efc__force.shape[0]
    rows = jnp.arange(njmax)
    cid = impl.efc__id
    geom = impl.contact__geom[jnp.clip(cid, 0, impl.contact__geom.shape[0] - 1)]
    is_contact = jnp.isin(impl.efc__type, jnp.array(CONTACT_ROWS))
    wall = (rows < impl.nefc) & is_contact & (walls.contains(geom[:, 0]) | walls.contains(geom[:, 1]))
    force = jnp.where(wall, impl.efc__force, 0.0)
    # rows of one contact are consecutive: group them by changes of the contact id
    first = jnp.concatenate([jnp.ones(1, bool), cid[1:] != cid[:-1]]) & wall
    group = jnp.cumsum(first) - 1
    per_contact = jax.ops.segment_sum(force, jnp.where(wall, group, njmax), num_segments=njmax + 1)[:-1]
    # a full constraint table means rows were (or may have been) dropped
    overflow = (impl.overflow != 0) | (impl.nefc >= njmax)
    return WallContacts(force.sum(), per_contact.max(), first.sum(), overflow)


def wall_contacts_jax(d, walls: WallRange, condim: int) -> WallContacts:
    """From MJX ``impl="jax"``'s fixed contact list: active contacts (within the margin) with a wall geom."""
    impl = d._impl
    con = impl.contact
    rows_per = jnp.where(con.dim > 1, 2 * (con.dim - 1), 1)
    active = con.dist < con.includemargin
    wall = active & (walls.contains(con.geom[:, 0]) | walls.contains(con.geom[:, 1]))
    efc_force = impl.efc_force
    offs = jnp.arange(max(1, 2 * (condim - 1)))
    idx = con.efc_address[:, None] + offs[None, :]
    valid = (offs[None, :] < rows_per[:, None]) & (con.efc_address[:, None] >= 0)
    per_contact = jnp.where(valid, efc_force[jnp.clip(idx, 0, efc_force.shape[0] - 1)], 0.0).sum(axis=1)
    per_contact = jnp.where(wall, per_contact, 0.0)
    max_force = per_contact.max() if per_contact.size else jnp.zeros(())
    return WallContacts(per_contact.sum(), max_force, wall.sum(), jnp.zeros((), bool))


def wall_contact_forces_c(d: mujoco.MjData, walls: WallRange) -> np.ndarray:
    """The normal force (N) of each active catheter-wall contact of MuJoCo C's ``d`` ((k,) NumPy, k >= 0).

    A contact with ``efc_address >= 0`` has ``1`` (frictionless) or ``2 (dim - 1)`` (pyramidal) consecutive
    constraint rows; its force is their sum, as in the MJX readers above.
    """
    n = d.ncon
    if n == 0:
        return np.zeros(0)
    con = d.contact
    geom = con.geom
    adr = con.efc_address
    wall = (walls.contains(geom[:, 0]) | walls.contains(geom[:, 1])) & (adr >= 0)
    if not wall.any():
        return np.zeros(0)
    adr, dim = adr[wall], con.dim[wall]
    if np.all(dim == 1):
        return np.asarray(d.efc_force[adr], np.float64)
    nrows = np.where(dim > 1, 2 * (dim - 1), 1)
    csum = np.concatenate([[0.0], np.cumsum(d.efc_force)])
    return csum[adr + nrows] - csum[adr]


def wall_contacts_c(d: mujoco.MjData, walls: WallRange) -> tuple[float, float, int]:
    """``(force sum, max contact force, count)`` of ``wall_contact_forces_c``."""
    per = wall_contact_forces_c(d, walls)
    if per.size == 0:
        return 0.0, 0.0, 0
    return float(per.sum()), float(per.max()), int(per.size)
