"""The catheter model, physics presets and scene assembly, checked against the CathSim facts."""

import mujoco
import numpy as np
import pytest

import mjxcath
from mjxcath.sim.catheter import add_catheter
from mjxcath.sim.physics import UnsupportedOptionError, check_backend, get_physics


def _scene(catheter=None, physics="cathsim"):
    return mjxcath.build_scene(
        catheter or mjxcath.cathsim(), mjxcath.get_phantom("tube"), get_physics(physics)
    )


def test_cathsim_catheter_parameters():
    cfg = mjxcath.cathsim()
    sc = _scene(cfg)
    m = sc.model
    assert cfg.total_links == 84 and m.nu == 2
    assert m.nv == cfg.nv == 2 + 2 * 83
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    assert names[:2] == ["slider", "rotator"]
    # stiffness schedule of the body links: 20 * 0.995^(n-1), both hinges of link n
    for n in (1, 2, 40, 79):
        j = names.index(f"cath_hx{n:03d}")
        assert m.jnt_stiffness[j] == pytest.approx(20.0 * 0.995 ** (n - 1))
        assert m.jnt_stiffness[names.index(f"cath_hy{n:03d}")] == pytest.approx(20.0 * 0.995 ** (n - 1))
    # pre-curved passive tip: first tip link twists (z) and bends (y); springref pi/12, stiffness 1, damping 0.5
    assert f"cath_hz{80:03d}" in names and f"cath_hy{80:03d}" in names and f"cath_hx{80:03d}" not in names
    tip = [j for j, nm in enumerate(names) if nm and nm.startswith("cath_h") and int(nm[-3:]) >= 80]
    assert len(tip) == 8
    np.testing.assert_allclose(m.qpos_spring[m.jnt_qposadr[tip]], np.pi / 12)
    np.testing.assert_allclose(m.jnt_stiffness[tip], 1.0)
    np.testing.assert_allclose(m.dof_damping[m.jnt_dofadr[tip]], 0.5)
    np.testing.assert_allclose(m.dof_armature, 0.05)
    # the wire starts straight
    assert np.all(m.qpos0 == 0)
    # mass clamp and capsule geometry
    links = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"cath_link{i:03d}") for i in range(84)]
    np.testing.assert_allclose(m.body_mass[links], 1e-5)
    np.testing.assert_allclose(m.geom_size[sc.catheter_geoms, :2], [[0.0005, 0.00075]] * 84)
    # slider: velocity actuator kv 5 with force limit 300; rotator: motor gear 40
    assert m.actuator_gainprm[0, 0] == pytest.approx(5.0) and m.actuator_biasprm[0, 2] == pytest.approx(-5.0)
    np.testing.assert_allclose(m.actuator_forcerange[0], [-300, 300])
    assert m.actuator_gear[1, 0] == pytest.approx(40.0)
    np.testing.assert_allclose(m.jnt_range[0], [0.0, 0.2])
    # the head (last link centre) starts at the insertion point
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site_xpos[sc.head_site], sc.phantom.insertion_pos, atol=1e-9)


def test_slider_steady_speed_matches_hand_computation():
    """kv (u - v) = damping v  =>  v = kv / (kv + damping) u = 5/7 u m/s (no walls, no gravity, no fluid)."""
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    cfg = mjxcath.tiny(num_links=3, num_tip_links=0, fluid=False)
    add_catheter(spec, cfg, np.zeros(3), np.array([0.0, 1.0, 0.0]))
    m = spec.compile()
    d = mujoco.MjData(m)
    d.ctrl[:] = [0.1, 0.0]
    for _ in range(500):  # 1 s: many time constants (armature / (kv + damping) = 7 ms), 7 cm of travel
        mujoco.mj_step(m, d)
    assert d.qvel[0] == pytest.approx(5.0 / 7.0 * 0.1, rel=1e-3)


def test_cathsim_physics_options():
    m = _scene(mjxcath.tiny()).model
    o = m.opt
    assert o.timestep == pytest.approx(0.004) and mjxcath.get_physics("cathsim").substeps == 3
    assert o.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert (
        o.solver == mujoco.mjtSolver.mjSOL_NEWTON
        and o.iterations == 100
        and o.tolerance == pytest.approx(1e-8)
    )
    assert o.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and o.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    assert o.density == pytest.approx(1055.0) and o.viscosity == pytest.approx(0.004)
    np.testing.assert_allclose(o.gravity, [0, 0, -9.81])
    sc = _scene(mjxcath.tiny())
    np.testing.assert_allclose(m.geom_margin[sc.wall_geoms], 0.004)
    assert np.all(m.geom_condim[sc.wall_geoms] == 1) and np.all(m.geom_condim[sc.catheter_geoms] == 1)
    assert np.all(m.geom_fluid[sc.catheter_geoms, 0] == 1.0)  # ellipsoid fluid model on the wire


def test_scene_camera_and_targets():
    sc = _scene(mjxcath.tiny())
    m = sc.model
    assert m.ncam == 1 and m.cam_fovy[sc.camera] == pytest.approx(45.0)
    np.testing.assert_allclose(m.cam_quat[sc.camera], [1, 0, 0, 0])
    for name, pos in sc.phantom.targets.items():
        np.testing.assert_allclose(m.site_pos[sc.target_sites[name]], pos)
    # the camera sees the whole visual mesh
    v = sc.phantom.visual_vertices
    cam = m.cam_pos[sc.camera]
    half = np.tan(np.deg2rad(45) / 2) * (cam[2] - v[:, 2])
    assert np.all(np.abs(v[:, 0] - cam[0]) < half) and np.all(np.abs(v[:, 1] - cam[1]) < half)


def test_unsupported_options_name_option_and_backend():
    with pytest.raises(UnsupportedOptionError, match="fluid.*impl='warp'"):
        mjxcath.make("navigate", impl="jax", sim="tiny", physics_config=get_physics("cathsim"))
    with pytest.raises(UnsupportedOptionError, match="mesh.*impl='warp'"):
        check_backend(get_physics("cathsim_nofluid"), "jax", has_mesh_walls=True)
    with pytest.raises(ValueError, match="impl must be one of"):
        check_backend(get_physics("cathsim"), "cuda", has_mesh_walls=False)


def test_bad_config_errors():
    with pytest.raises(ValueError, match="unknown phantom"):
        mjxcath.make("navigate", phantom="nope")
    with pytest.raises(KeyError, match="available"):
        mjxcath.make("navigate", sim="tiny", impl="jax", target="nope")
    with pytest.raises(ValueError, match="obs_type"):
        mjxcath.NavConfig(obs_type="rgb")
    with pytest.raises(TypeError, match="unknown NavConfig fields"):
        mjxcath.make("navigate", dleta=0.1)
    with pytest.raises(ValueError, match="unknown env"):
        mjxcath.make("swim")
