"""The wall-contact readers and the guard on MJX's private fields."""

import types

import mujoco
import numpy as np
import pytest
from mujoco import mjx

import mjxcath
from mjxcath.sim import contacts


@pytest.mark.parametrize("impl", ["jax", "warp"])
def test_mjx_private_fields_are_where_contacts_reads_them(impl):
    env = mjxcath.make("navigate", impl=impl, sim="tiny", phantom="tube", obs_type="state")
    d = mjx.make_data(env.mj_model, impl=impl, **({"naconmax": 8, "njmax": 32} if impl == "warp" else {}))
    contacts.check_mjx_fields(d, impl)  # passes on the installed MJX


@pytest.mark.parametrize("impl", ["jax", "warp"])
def test_guard_fails_loudly_when_a_field_moves(impl):
    fake = types.SimpleNamespace(_impl=types.SimpleNamespace(contact=types.SimpleNamespace()))
    with pytest.raises(RuntimeError, match="MJX changed|update mjxcath.sim.contacts"):
        contacts.check_mjx_fields(fake, impl)
    with pytest.raises(RuntimeError, match="no '_impl'"):
        contacts.check_mjx_fields(types.SimpleNamespace(), impl)


def test_c_wall_contacts_by_hand():
    """Sum, max and count of the catheter-wall contact forces equal a Python loop over ``d.contact``."""
    env = mjxcath.make("navigate", impl="c", sim="tiny", phantom="tube", obs_type="state")
    m = env.mj_model
    d = mujoco.MjData(m)
    walls = contacts.WallRange.of(env.scene.wall_geoms)
    assert contacts.wall_contacts_c(d, walls) == (0.0, 0.0, 0)
    # push the wire into the tube wall until there are contacts, then check against a Python loop
    for _ in range(400):
        d.ctrl[:] = [1.0, 0.7]
        mujoco.mj_step(m, d)
        if d.ncon > 1:
            break
    assert d.ncon > 0
    want_sum, want_max, want_n = 0.0, 0.0, 0
    for i in range(d.ncon):
        c = d.contact[i]
        if c.efc_address >= 0 and (walls.contains(c.geom[0]) or walls.contains(c.geom[1])):
            rows = 1 if c.dim == 1 else 2 * (c.dim - 1)
            f = float(d.efc_force[c.efc_address : c.efc_address + rows].sum())
            want_sum, want_max, want_n = want_sum + f, max(want_max, f), want_n + 1
    got = contacts.wall_contacts_c(d, walls)
    assert got[2] == want_n > 0
    np.testing.assert_allclose(got[:2], (want_sum, want_max), rtol=1e-12)
