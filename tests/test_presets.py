"""Sim presets (catheter + physics) and the fidelity harness."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

import mjxcath
from mjxcath.sim import fidelity
from mjxcath.sim.catheter import cathsim
from mjxcath.sim.presets import SIM_PRESETS, TRAINING_DEFAULT, coarsen_catheter, get_sim_preset


@pytest.mark.parametrize("name", sorted(SIM_PRESETS))
def test_presets_build_and_compile(name: str) -> None:
    cath, phys = get_sim_preset(name)
    assert phys.control_dt == pytest.approx(0.012)
    scene = mjxcath.build_scene(cath, mjxcath.get_phantom("tube"), phys)
    assert scene.model.nv == cath.nv
    assert scene.model.opt.timestep == pytest.approx(phys.timestep)


def test_exact_is_cathsim() -> None:
    cath, phys = get_sim_preset("exact")
    assert cath == cathsim()
    assert phys == mjxcath.PHYSICS_PRESETS["cathsim"]
    assert TRAINING_DEFAULT in SIM_PRESETS
    with pytest.raises(ValueError, match="unknown sim preset"):
        get_sim_preset("nope")


def test_coarse_catheter_length_and_stiffness() -> None:
    base = cathsim()
    cath, _ = get_sim_preset("links42")
    assert cath.total_links == 42
    assert cath.length == pytest.approx(base.length)
    ratio = cath.pitch / base.pitch
    # EI ~ k * pitch preserved at the same arc length along the body
    for n_new in (1, 10, 39):
        s = n_new * cath.pitch
        k_base = base.stiffness * base.stiffness_decay ** (s / base.pitch - 1)
        assert cath.link_stiffness(n_new) * cath.pitch == pytest.approx(k_base * base.pitch, rel=1e-9)
    assert cath.tip_stiffness * cath.pitch == pytest.approx(base.tip_stiffness * base.pitch)
    # total pre-curvature of the tip and mass per length kept, capsules still overlap by 0.5 mm
    assert cath.num_tip_links * cath.tip_springref == pytest.approx(base.num_tip_links * base.tip_springref)
    assert cath.mass / cath.pitch == pytest.approx(base.mass / base.pitch)
    assert 2 * (cath.half_length + cath.radius) - cath.pitch == pytest.approx(0.0005)
    assert cath.hinge_offset == pytest.approx(base.hinge_offset * ratio)
    # the compiled model carries the rescaled stiffness
    scene = mjxcath.build_scene(cath, mjxcath.get_phantom("tube"), get_sim_preset("links42")[1])
    j = scene.model.joint("cath_hx001").id
    assert scene.model.jnt_stiffness[j] == pytest.approx(cath.link_stiffness(1))
    with pytest.raises(ValueError, match="num_tip_links >= 1"):
        coarsen_catheter(base, 10, 0)


def test_sequences_shapes_and_seeds() -> None:
    a = fidelity.make_sequences(50, seeds=(3,))
    b = fidelity.make_sequences(50, seeds=(3,))
    assert [s.name for s in a] == ["push", "push_rotate", "pull_back", "random3"]
    for sa, sb in zip(a, b, strict=True):
        assert sa.actions.shape == (50, 2)
        assert np.abs(sa.actions).max() <= 1.0
        np.testing.assert_array_equal(sa.actions, sb.actions)


def test_harness_zero_for_exact_nonzero_for_perturbed() -> None:
    phantom = mjxcath.get_phantom("tube")
    cath, phys = get_sim_preset("exact")
    actions = fidelity.make_sequences(6, seeds=())[1].actions
    scene = mjxcath.build_scene(cath, phantom, phys)
    ref = fidelity.run_sequence(scene, actions)
    again = fidelity.run_sequence(mjxcath.build_scene(cath, phantom, phys), actions)
    same = fidelity.compare(ref, again, phantom.targets)
    assert same["head_mean_mm"] == 0.0 and same["head_max_mm"] == 0.0
    assert same["force_mean_abs_dev"] == 0.0 and same["outcome_agree"]
    assert ref.physics_steps == 6 * phys.substeps and ref.head.shape == (6, 3)
    assert np.isfinite(ref.wall_force).all() and (ref.wall_force >= 0).all()
    stiff = dataclasses.replace(cath, stiffness=2.0 * cath.stiffness, tip_springref=0.0)
    pert = fidelity.run_sequence(mjxcath.build_scene(stiff, phantom, phys), actions)
    diff = fidelity.compare(ref, pert, phantom.targets)
    assert diff["head_mean_mm"] > 1e-3 and diff["head_max_mm"] >= diff["head_mean_mm"]


def test_reached_targets() -> None:
    head = np.array([[0.0, 0, 0], [0.0, 0.01, 0], [0.0, 0.02, 0]])
    out = fidelity.reached_targets(head, {"a": np.array([0.0, 0.021, 0]), "b": np.array([1.0, 0, 0])}, 0.008)
    assert out == {"a": 2, "b": -1}


def test_wall_force_is_sum_of_wall_normal_forces() -> None:
    cath, phys = get_sim_preset("fast")
    scene = mjxcath.build_scene(cath, mjxcath.get_phantom("tube"), phys)
    m, d = scene.model, mujoco.MjData(scene.model)
    d.ctrl[:] = [0.3, 0.2]
    for _ in range(60):
        mujoco.mj_step(m, d)
    mask = np.zeros(m.ngeom, bool)
    mask[scene.wall_geoms] = True
    con = d.contact[: d.ncon]
    wall = (mask[con.geom1] | mask[con.geom2]) & (con.efc_address >= 0)
    assert wall.any()
    # condim 1: one constraint row per contact, its force is the normal force
    expected = float(np.abs(d.efc_force[con.efc_address[wall]]).sum())
    assert fidelity.wall_force(m, d, mask) == pytest.approx(expected, rel=1e-9)
    assert expected > 0


def test_stiff_euler_disables_implicit_damping() -> None:
    from mjxcath.sim.phantoms import get_phantom
    from mjxcath.sim.scene import build_scene

    flag = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    cath, phys = get_sim_preset("stiff_euler")
    m = build_scene(cath, get_phantom("tube"), phys).model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER and m.opt.disableflags & flag
    cath, phys = get_sim_preset("nofluid_stiff")
    m = build_scene(cath, get_phantom("tube"), phys).model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST and not m.opt.disableflags & flag
