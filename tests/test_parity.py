"""The env's physics backends against MuJoCo C and against each other, on the same MjModel and actions.

* every backend against a plain ``mj_step`` loop (tiny wire in the test tube; MuJoCo C bit for bit);
* the training configuration (84-link wire, ``nofluid_stiff``, arch1): MuJoCo C (``impl="c"``) and MuJoCo Warp
  give the same head trajectory, rewards, terminations, wall forces and observations within float tolerance.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjxcath
from mjxcath.sim.contacts import WallRange, wall_contacts_c
from mjxcath.sim.physics import get_physics

STEPS = 100


def scripted_action(t: int, steps: int = STEPS) -> np.ndarray:
    """Push for a third, push while rotating for a third, then pull while rotating back."""
    if t < steps // 3:
        return np.array([0.6, 0.0])
    if t < 2 * steps // 3:
        return np.array([0.3, 0.8])
    return np.array([-0.4, -0.6])


def run_env(env: mjxcath.CatheterNavigation, steps: int) -> dict[str, np.ndarray]:
    """Per-step head, reward, done, wall force, contacts and observation of one env under scripted actions."""
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    out: dict[str, list] = {k: [] for k in ("head", "reward", "done", "wall_force", "num_contacts", "obs")}
    for t in range(steps):
        s = step(s, jnp.asarray(scripted_action(t, steps), jnp.float32))
        out["head"].append(np.asarray(s.info["final_head"]))
        out["reward"].append(float(s.reward))
        out["done"].append(float(s.done))
        out["wall_force"].append(float(s.metrics["wall_force"]))
        out["num_contacts"].append(float(s.metrics["num_contacts"]))
        out["obs"].append(jax.tree.map(np.asarray, s.info["final_obs"]))
    return {k: (v if k == "obs" else np.array(v)) for k, v in out.items()}


def run_mujoco(env: mjxcath.CatheterNavigation, steps: int) -> dict[str, np.ndarray]:
    """The same actions on a plain MjData with ``mj_step`` (insertion point as the env's reset puts it)."""
    m = env.mj_model
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    d = mujoco.MjData(m)
    d.mocap_pos[:] = np.asarray(s.data.mocap_pos)
    d.qpos[:] = np.asarray(s.data.qpos)  # the initial rotation
    mujoco.mj_forward(m, d)
    walls = WallRange.of(env.scene.wall_geoms)
    head, force = [], []
    for t in range(steps):
        d.ctrl[:] = scripted_action(t, steps).astype(np.float32)  # as the env passes it
        for _ in range(env.scene.physics.substeps):
            mujoco.mj_step(m, d)
        head.append(d.site_xpos[env.scene.head_site].copy())
        force.append(wall_contacts_c(d, walls)[0])
    return {"head": np.array(head), "wall_force": np.array(force)}


@pytest.mark.parametrize(
    "impl, physics",
    [
        ("c", "cathsim"),
        pytest.param("jax", "cathsim_nofluid", marks=pytest.mark.slow),
        pytest.param("warp", "cathsim", marks=pytest.mark.slow),  # warp on arch1: the next test
    ],
)
def test_head_matches_mujoco_c(impl, physics):
    # the full test tube (16 staves a ring): MuJoCo C and MJX agree on which staves the wire touches
    env = mjxcath.make(
        "navigate",
        impl=impl,
        sim="tiny",
        physics_config=get_physics(physics),
        phantom="tube",
        insertion_noise=0.0,
        obs_type="state",
    )
    ours, ref = run_env(env, STEPS), run_mujoco(env, STEPS)
    errs = np.linalg.norm(ours["head"] - ref["head"], axis=-1)
    assert ours["num_contacts"].max() > 0, "the scripted sequence must touch the wall"
    assert np.all(np.isfinite(errs))
    if impl == "c":  # the same float64 state stepped by the same code: identical up to the float32 readout
        np.testing.assert_array_equal(ours["head"], ref["head"].astype(np.float32))
        np.testing.assert_array_equal(ours["wall_force"], ref["wall_force"].astype(np.float32))
    else:
        assert errs[-1] < 1e-4, f"head differs from MuJoCo C by {errs[-1]:.2e} m after {STEPS} control steps"


def test_training_preset_c_matches_warp_on_arch1():
    """84-link wire, ``nofluid_stiff``, arch1 (the training configuration), state and pixel observations."""
    steps = 45
    kw = dict(phantom="arch1", sim="nofluid_stiff", insertion_noise=0.0, obs_type="both", image_size=64)
    c = run_env(mjxcath.make("navigate", impl="c", **kw), steps)
    warp_env = mjxcath.make("navigate", impl="warp", **kw)
    w = run_env(warp_env, steps)
    ref = run_mujoco(warp_env, steps)
    assert c["num_contacts"].max() > 0, "the scripted sequence must touch the wall"
    np.testing.assert_array_equal(c["head"], ref["head"].astype(np.float32))  # impl="c" is MuJoCo C
    err = np.linalg.norm(c["head"] - w["head"], axis=-1)
    assert err.max() < 2e-4, f"head: C vs Warp differ by up to {err.max():.2e} m"
    np.testing.assert_allclose(c["reward"], w["reward"], rtol=0, atol=2e-4)  # reward = -distance (m)
    np.testing.assert_array_equal(c["done"], w["done"])
    # wall forces: the same contacts, forces within float32 solver tolerance of the summed normal force
    np.testing.assert_array_equal(c["num_contacts"] > 0, w["num_contacts"] > 0)
    np.testing.assert_allclose(c["wall_force"], w["wall_force"], rtol=0.05, atol=0.05 * c["wall_force"].max())
    for oc, ow in zip(c["obs"], w["obs"], strict=True):
        np.testing.assert_allclose(oc["state"][-6:], ow["state"][-6:], atol=2e-4)  # head and target
        differ = np.mean(np.abs(oc["pixels"].astype(int) - ow["pixels"].astype(int)) > 8)
        assert differ < 0.002, f"{differ:.2%} of the pixels differ"


def test_c_backend_state_is_mujoco_c_bit_for_bit():
    """``impl="c"`` keeps MuJoCo's float64 state exactly: after every step it equals ``mj_step``'s."""
    from mjxcath.sim.mujoco_c import STATE_SPEC

    env = mjxcath.make("navigate", impl="c", sim="tiny", phantom="tube", obs_type="state")
    m = env.mj_model
    s = jax.jit(env.reset)(jax.random.PRNGKey(3))
    step = jax.jit(env.step)
    d = mujoco.MjData(m)
    d.mocap_pos[:] = np.asarray(s.data.mocap_pos)
    d.qpos[:] = np.asarray(s.data.qpos)  # the initial rotation (a float32 value, exact in float64)
    mujoco.mj_forward(m, d)
    ref = np.empty(mujoco.mj_stateSize(m, STATE_SPEC))
    for t in range(30):
        a = scripted_action(t, 30).astype(np.float32)
        s = step(s, jnp.asarray(a))
        d.ctrl[:] = a
        for _ in range(env.scene.physics.substeps):
            mujoco.mj_step(m, d)
        mujoco.mj_getState(m, d, ref, STATE_SPEC)
        np.testing.assert_array_equal(np.asarray(s.data.state).view(np.float64), ref)
