"""MJX (both CPU backends) against MuJoCo C on the same MjModel: a scripted push / rotate / pull sequence."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjxcath

STEPS = 100


def scripted_action(t: int) -> np.ndarray:
    """Push for a third, push while rotating for a third, then pull while rotating back."""
    if t < STEPS // 3:
        return np.array([0.6, 0.0])
    if t < 2 * STEPS // 3:
        return np.array([0.3, 0.8])
    return np.array([-0.4, -0.6])


def run_parity(env: mjxcath.CatheterNavigation) -> tuple[np.ndarray, int]:
    """Head position errors (m) per control step, and the most wall contacts seen in one step."""
    m = env.mj_model
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    d = mujoco.MjData(m)
    d.mocap_pos[:] = np.asarray(s.data.mocap_pos)
    mujoco.mj_forward(m, d)
    errs, most_contacts = [], 0
    for t in range(STEPS):
        a = scripted_action(t)
        s = step(s, jnp.asarray(a, jnp.float32))
        d.ctrl[:] = a
        for _ in range(env.scene.physics.substeps):
            mujoco.mj_step(m, d)
        head = np.asarray(s.data.site_xpos[env.scene.head_site])
        errs.append(np.linalg.norm(head - d.site_xpos[env.scene.head_site]))
        most_contacts = max(most_contacts, int(s.metrics["num_contacts"]))
    return np.array(errs), most_contacts


@pytest.mark.parametrize(
    "impl, physics",
    [("jax", "cathsim_nofluid"), ("warp", "cathsim")],
)
def test_head_matches_mujoco_c(impl, physics):
    # the full test tube (16 staves a ring): MuJoCo C and MJX agree on which staves the wire touches
    env = mjxcath.make(
        "navigate", impl=impl, catheter="tiny", physics=physics, phantom="tube", insertion_noise=0.0
    )
    errs, most_contacts = run_parity(env)
    assert most_contacts > 0, "the scripted sequence must touch the wall"
    assert errs[-1] < 1e-4, f"head differs from MuJoCo C by {errs[-1]:.2e} m after {STEPS} control steps"
    assert np.all(np.isfinite(errs))
