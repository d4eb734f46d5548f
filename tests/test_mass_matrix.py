"""PhysicsConfig.mass_matrix under MJX impl="warp" (mjxcath.sim.mass_matrix): every factorisation option steps
like MuJoCo C, takes the path it names, and the guard catches a changed MuJoCo Warp."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxcath.sim import mass_matrix as mm
from mjxcath.sim.catheter import tiny
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.physics import PHYSICS_PRESETS, PhysicsConfig, UnsupportedOptionError, check_backend
from mjxcath.sim.scene import build_scene

STEPS = 8
CTRL = np.array([[1.0, 0.5], [0.6, -1.0]])  # (envs, nu): push + rotate, two envs of one batch
PHYS = dataclasses.replace(PHYSICS_PRESETS["cathsim_nofluid"], wall_solref=(0.008, 1.0))  # nofluid_stiff
WIRES = {"tiny": (6, 2), "long": (34, 2)}  # (body, tip) links: 16 DOFs (a tile already) and 72 (> 64: sparse)


@functools.cache
def scene(wire: str, jacobian: str = "sparse"):
    return build_scene(tiny(*WIRES[wire]), get_phantom("tube"), dataclasses.replace(PHYS, jacobian=jacobian))


@functools.cache
def mujoco_c(wire: str, jacobian: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(head position (E, 3), qvel (E, nv), qacc (E, nv)) of MuJoCo C after STEPS steps of each env's control."""
    sc = scene(wire, jacobian)
    out = []
    for ctrl in CTRL:
        d = mujoco.MjData(sc.model)
        d.ctrl[:] = ctrl
        for _ in range(STEPS):
            mujoco.mj_step(sc.model, d)
        out.append((d.site_xpos[sc.head_site].copy(), d.qvel.copy(), d.qacc.copy()))
    return tuple(np.stack(x) for x in zip(*out, strict=True))


def mjx_warp(wire: str, physics: PhysicsConfig) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """(layout, head, qvel, qacc) of a batch of len(CTRL) envs after STEPS ``vmap(mjx.step)`` with impl="warp"."""
    sc = scene(wire, physics.jacobian)
    mx = mm.put_model_warp(sc.model, physics)
    d0 = mm.make_data_warp(sc.model, physics, len(CTRL))
    mm.check_layout(mx, d0)
    d = jax.vmap(lambda c: d0.replace(ctrl=c))(jnp.asarray(CTRL, jnp.float32))
    step = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))
    for _ in range(STEPS):
        d = step(d)
    head = np.asarray(d.site_xpos[:, sc.head_site])
    return mm.describe_layout(mx), head, np.asarray(d.qvel), np.asarray(d.qacc)


@pytest.mark.parametrize(
    "wire, mass_matrix, jacobian, block_dim, tiles",
    [
        ("tiny", "auto", "sparse", None, [16]),  # MuJoCo Warp's own choice: one 16-DOF tile
        ("tiny", "sparse", "sparse", None, []),  # the path the 168-DOF CathSim wire takes today
        ("long", "auto", "sparse", None, []),  # 72 > 64 DOFs: MuJoCo Warp goes sparse
        ("long", "dense_tile", "sparse", None, [72]),  # the limit raised: one 72-DOF tile
        ("long", "dense_tile", "sparse", 64, [72]),  # the same with 64 threads per tile block
        ("tiny", "sparse", "dense", None, []),  # dense constraint Jacobian (MuJoCo Warp: nv <= 60 only)
    ],
)
def test_option_steps_like_mujoco_c(wire, mass_matrix, jacobian, block_dim, tiles) -> None:
    physics = dataclasses.replace(PHYS, mass_matrix=mass_matrix, jacobian=jacobian, tile_block_dim=block_dim)
    layout, head, qvel, qacc = mjx_warp(wire, physics)
    nv = scene(wire).model.nv
    assert layout["tiles"] == tiles
    assert layout["sparse_dofs"] == (0 if tiles else nv)
    if block_dim is not None:
        assert layout["block_dim"]["cholesky_factorize_solve"] == block_dim
    head_c, qvel_c, qacc_c = mujoco_c(wire, jacobian)
    assert np.abs(qvel_c).max() > 1e-3, "the scripted controls must move the wire"
    assert np.linalg.norm(head - head_c, axis=1).max() < 1e-6
    assert np.abs(qvel - qvel_c).max() < 1e-4 * np.abs(qvel_c).max()
    # a wrong factor shows at once in the accelerations (M^-1 f)
    assert np.linalg.norm(qacc - qacc_c) < 1e-3 * np.linalg.norm(qacc_c)


def test_dense_jacobian_needs_a_short_wire() -> None:
    """MuJoCo Warp refuses jacobian="dense" beyond 60 DOFs: not an option for the 84- or 168-DOF wires."""
    with pytest.raises(ValueError, match="Dense is unsupported for nv > 60"):
        mm.put_model_warp(scene("long", "dense").model, dataclasses.replace(PHYS, jacobian="dense"))


def test_check_layout_rejects_mixed_settings() -> None:
    m = scene("long").model
    mx = mm.put_model_warp(m, dataclasses.replace(PHYS, mass_matrix="dense_tile"))
    d0 = mm.make_data_warp(m, PHYS, 1)  # auto: the sparse layout's qLD (nC entries), too short for the tile
    with pytest.raises(ValueError, match="qLD has 2628 entries per env, its model's layout needs 5184"):
        mm.check_layout(mx, d0)


def test_block_layout_is_scoped() -> None:
    from mujoco.mjx.third_party.mujoco_warp._src import types

    m = scene("long").model
    with pytest.raises(RuntimeError, match="inside"):
        with mm.block_layout("dense_tile", m):
            assert types.M_BLOCK_DENSE_MAX == 72
            raise RuntimeError("inside")
    with mm.block_layout("sparse", m):
        assert (types.M_BLOCK_DENSE_MAX, types.M_BLOCK_SCALAR_MAX) == (0, 0)
    assert (types.M_BLOCK_DENSE_MAX, types.M_BLOCK_SCALAR_MAX) == (64, 6)


def test_guard_catches_a_changed_constant(monkeypatch) -> None:
    from mujoco.mjx.third_party.mujoco_warp._src import types

    mm.check_mujoco_warp()  # the installed MuJoCo Warp is the checked one
    monkeypatch.setattr(types, "M_BLOCK_DENSE_MAX", 96)
    with pytest.raises(mm.MuJoCoWarpChanged, match=r"types\.M_BLOCK_DENSE_MAX is 96, expected 64"):
        mm.put_model_warp(scene("tiny").model, dataclasses.replace(PHYS, mass_matrix="dense_tile"))


def test_guard_catches_a_changed_function(monkeypatch) -> None:
    from mujoco.mjx.third_party.mujoco_warp._src import io

    def m_block_layout(mjm):  # a stand-in with different source
        return {}

    monkeypatch.setattr(io, "m_block_layout", m_block_layout)
    with pytest.raises(
        mm.MuJoCoWarpChanged, match=r"source of mujoco_warp\._src\.io\.m_block_layout changed"
    ):
        mm.check_mujoco_warp()


def test_guard_catches_an_ignored_limit(monkeypatch) -> None:
    """Same source, same constants, but put_model did not use them: the post-condition names it."""
    from mujoco.mjx.third_party.mujoco_warp._src import io

    original = io.m_block_layout
    monkeypatch.setattr(mm, "check_mujoco_warp", lambda: None)
    with mm.block_layout("auto", scene("long").model):
        frozen = original(scene("long").model)  # the default (sparse) layout of the 72-DOF wire
    monkeypatch.setattr(io, "m_block_layout", lambda mjm: frozen)
    with pytest.raises(mm.MuJoCoWarpChanged, match="ignored the block limits"):
        mm.put_model_warp(scene("long").model, dataclasses.replace(PHYS, mass_matrix="dense_tile"))


def test_shared_memory_formula_matches_warp() -> None:
    """``dense_tile_shared_bytes`` is what warp reserves for MuJoCo Warp's fused tile kernel, and the 168-DOF
    CathSim tile fits an sm_90 block (232,448 bytes) but not twice."""
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src import smooth, types

    n = 20
    tile = types.TileSet(
        adr=wp.array([0], dtype=int, device="cpu"),
        size=n,
        elemid=wp.array(np.zeros(n * n, np.int32), dtype=int, device="cpu"),
    )
    module = smooth._tile_cholesky_factorize_solve_block(tile).module.load(wp.get_device("cpu"))
    # the dynamic shared memory warp configures for the kernel's launch (its module metadata)
    smem = [v for k, v in module.meta.items() if k.endswith("_kernel_forward_smem_bytes")]
    assert smem == [mm.dense_tile_shared_bytes(n)]
    assert mm.dense_tile_shared_bytes(168) == 227_136
    assert mm.dense_tile_shared_bytes(169) <= 232_448 < mm.dense_tile_shared_bytes(170)
    assert mm.dense_tile_shared_bytes(180) <= mm.CPU_SHARED_BYTES < mm.dense_tile_shared_bytes(181)


def test_dense_tile_beyond_shared_memory_raises(monkeypatch) -> None:
    monkeypatch.setattr(mm, "shared_memory_limit", lambda: (20_000, "a small GPU"))
    with pytest.raises(ValueError, match="72-DOF tree needs 42048 bytes .* a small GPU allows 20000"):
        mm.put_model_warp(scene("long").model, dataclasses.replace(PHYS, mass_matrix="dense_tile"))
    # MuJoCo Warp's own tiles (<= 64 DOFs) are not second-guessed
    mm.put_model_warp(scene("tiny").model, dataclasses.replace(PHYS, mass_matrix="dense_tile"))


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="mass_matrix must be one of"):
        PhysicsConfig(mass_matrix="cholesky")
    with pytest.raises(ValueError, match="tile_block_dim"):
        PhysicsConfig(tile_block_dim=0)
    with pytest.raises(UnsupportedOptionError, match="impl='jax' has its own"):
        check_backend(PhysicsConfig(fluid_density=0.0, fluid_viscosity=0.0, mass_matrix="dense_tile"), "jax",
                      has_mesh_walls=False)  # fmt: skip
