"""Navigation env behaviour on a tiny catheter: shapes, resets, termination, bad input.

The contract tests run on the MuJoCo C backend (fast to compile); those that touch the physics state run on
MuJoCo C and MJX ``impl="jax"`` both (backend parity of trajectories is in test_parity.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import poison_qvel, tiny_env

from mjxcath.algos import acting

B = 3


@pytest.fixture(scope="module", params=["c", pytest.param("jax", marks=pytest.mark.slow)])
def env(request):
    return tiny_env(request.param, max_episode_steps=4, num_envs=B, obs_type="state")


@pytest.fixture(scope="module")
def c_env():
    return tiny_env("c", max_episode_steps=4, num_envs=B, obs_type="state")


@pytest.fixture(scope="module")
def fns(env):
    traces = {"step": 0}

    def counted_step(s, a):
        traces["step"] += 1  # runs once per trace, never per call
        return jax.vmap(env.step)(s, a)

    return jax.jit(jax.vmap(env.reset)), jax.jit(counted_step), traces


def test_reset_is_deterministic_and_perturbs_insertion(env, fns):
    reset, _, _ = fns
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    s1, s2 = reset(keys), reset(keys)
    np.testing.assert_array_equal(s1.data.mocap_pos, s2.data.mocap_pos)
    mount = np.asarray(env.mj_model.body_pos[env.mj_model.body_mocapid >= 0][0])
    disp = np.linalg.norm(np.asarray(s1.data.mocap_pos[:, 0]) - mount, axis=1)
    assert np.all(disp <= 1e-3 + 1e-7) and np.all(disp > 0)
    assert len({tuple(np.round(p, 9)) for p in np.asarray(s1.data.mocap_pos[:, 0])}) == B
    # head sits at the displaced insertion point, straight wire
    head = np.asarray(s1.info["head"])
    np.testing.assert_allclose(
        head - env.scene.phantom.insertion_pos, np.asarray(s1.data.mocap_pos[:, 0]) - mount, atol=1e-6
    )
    assert s1.obs.shape == (B, env.state_obs_size) and s1.obs.dtype == jnp.float32
    assert np.all(np.asarray(s1.done) == 0) and np.all(np.asarray(s1.info["steps"]) == 0)


def test_step_truncates_and_autoresets_without_retracing(env, fns):
    reset, step, traces = fns
    s = reset(jax.random.split(jax.random.PRNGKey(1), B))
    a = jnp.tile(jnp.array([0.5, 0.2], jnp.float32), (B, 1))
    dones, truncs, steps = [], [], []
    for _ in range(9):
        s = step(s, a)
        dones.append(np.asarray(s.done))
        truncs.append(np.asarray(s.info["truncation"]))
        steps.append(np.asarray(s.info["steps"]))
    assert traces["step"] == 1, "step was retraced"
    dones, truncs, steps = map(np.array, (dones, truncs, steps))
    np.testing.assert_array_equal(dones[:, 0], [0, 0, 0, 1, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(truncs, dones)  # no success possible in 4 steps: every end is a time-out
    np.testing.assert_array_equal(steps[:, 0], [1, 2, 3, 0, 1, 2, 3, 0, 1])
    # the reward is eq. (1): minus the distance of the step's head (before any reset) to the target, computed here
    dist = np.linalg.norm(np.asarray(s.info["final_head"]) - np.asarray(env.target_pos), axis=-1)
    assert np.all(dist > env.config.delta)  # no success in these steps: the reward is -distance throughout
    np.testing.assert_allclose(np.asarray(s.reward), -dist, rtol=1e-5)
    assert np.all(np.isfinite(np.asarray(s.obs)))


def test_autoreset_restores_initial_state(env, fns):
    reset, step, _ = fns
    s0 = reset(jax.random.split(jax.random.PRNGKey(2), B))
    s = s0
    for _ in range(4):
        s = step(s, jnp.ones((B, 2), jnp.float32))
    assert np.all(np.asarray(s.done) == 1)
    np.testing.assert_allclose(np.asarray(s.data.qpos), 0.0, atol=1e-7)  # new episode: straight, slider at 0
    # final_obs is the last observation of the ended episode (slider pushed in), not the reset one
    assert np.all(np.asarray(s.info["final_obs"])[:, 0] > 0.01)
    assert np.all(np.asarray(s.obs)[:, 0] == 0.0)
    # final_head is the pushed-in head of the ended episode; the data holds the reset head
    pushed = np.linalg.norm(np.asarray(s.info["final_head"]) - np.asarray(s0.info["head"]), axis=-1)
    assert np.all(pushed > 0.005), pushed
    # info["head"] is the new episode's: the straight wire at its own displaced insertion point
    mount = np.asarray(env.mj_model.body_pos[env.mj_model.body_mocapid >= 0][0])
    np.testing.assert_allclose(
        np.asarray(s.info["head"]) - env.scene.phantom.insertion_pos,
        np.asarray(s.data.mocap_pos[:, 0]) - mount,
        atol=1e-6,
    )
    np.testing.assert_allclose(np.asarray(s0.info["final_head"]), np.asarray(s0.info["head"]), atol=1e-6)


def test_nan_action_replaced_and_counted(env, fns):
    reset, step, _ = fns
    s = reset(jax.random.split(jax.random.PRNGKey(3), B))
    a = jnp.array([[jnp.nan, 0.0], [0.3, jnp.inf], [0.3, 0.0]], jnp.float32)
    out = step(s, a)
    np.testing.assert_array_equal(np.asarray(out.metrics["nan_actions"]), [1, 1, 0])
    assert np.all(np.isfinite(np.asarray(out.data.qpos)))
    # a non-finite entry acts as 0: the same step as with the zeroed action
    zeroed = step(s, jnp.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.0]], jnp.float32))
    np.testing.assert_array_equal(np.asarray(out.data.qpos), np.asarray(zeroed.data.qpos))
    # what a learner records as taken (acting.applied_action): the zeroed action, clipped to [-1, 1]
    big = jnp.array([[jnp.nan, 3.0], [-2.0, jnp.inf], [0.3, 0.0]], jnp.float32)
    applied = acting.applied_action(env, big)
    np.testing.assert_array_equal(np.asarray(applied), np.float32([[0.0, 1.0], [-1.0, 0.0], [0.3, 0.0]]))
    np.testing.assert_array_equal(np.asarray(step(s, big).data.qpos), np.asarray(step(s, applied).data.qpos))


def test_diverged_env_is_reset_without_touching_others(env, fns):
    reset, step, _ = fns
    s = reset(jax.random.split(jax.random.PRNGKey(4), B))
    a = jnp.tile(jnp.array([0.5, 0.5], jnp.float32), (B, 1))
    s = step(s, a)
    clean = step(s, a)
    poisoned = s.replace(data=poison_qvel(env, s.data, 1))
    out = step(poisoned, a)
    np.testing.assert_array_equal(np.asarray(out.metrics["diverged"]), [0, 1, 0])
    np.testing.assert_array_equal(np.asarray(out.done), [0, 1, 0])
    # a diverged simulation ends its episode as a time-out (divergence="truncate", the default)
    assert float(out.info["terminated"][1]) == 0 and float(out.info["truncation"][1]) == 1
    for leaf in jax.tree.leaves((out.data.qpos, out.data.qvel, out.obs, out.reward, out.info["final_obs"])):
        assert np.all(np.isfinite(np.asarray(leaf)))
    np.testing.assert_allclose(np.asarray(out.data.qpos[1]), 0.0, atol=1e-7)  # reset
    for i in (0, 2):  # the other envs are bit-identical to the clean step
        np.testing.assert_array_equal(np.asarray(out.data.qpos[i]), np.asarray(clean.data.qpos[i]))
        np.testing.assert_array_equal(np.asarray(out.obs[i]), np.asarray(clean.obs[i]))


@pytest.mark.parametrize(
    "action, err, match",
    [
        (np.zeros(3, np.float32), ValueError, r"shape \(2,\)"),
        (np.zeros((4, 2), np.float32), ValueError, r"shape \(2,\)"),
        (np.zeros(2, np.int32), TypeError, "floating-point"),
    ],
)
def test_bad_action_raises_clear_error(c_env, action, err, match):
    s = jax.jit(c_env.reset)(jax.random.PRNGKey(0))
    with pytest.raises(err, match=match):
        jax.jit(c_env.step)(s, action)  # the shape/dtype check runs at trace time, before any physics


def test_success_terminates_with_bonus():
    env = tiny_env(delta=1.0, obs_type="state")  # every head position is within 1 m of the target
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    s = jax.jit(env.step)(s, jnp.zeros(2, jnp.float32))
    assert float(s.reward) == 10.0 and float(s.done) == 1 and float(s.info["terminated"]) == 1
    assert float(s.info["truncation"]) == 0 and float(s.metrics["success"]) == 1


def test_env_state_checkpoint_roundtrip(env, fns, tmp_path):
    """The physics state checkpoints and restores exactly (MJX data has zero-size leaves, e.g. ``act``; MuJoCo
    C's state is float64 bits in uint32)."""
    from mjxcath.algos.checkpoint import Checkpointer

    reset, _, _ = fns
    s = reset(jax.random.split(jax.random.PRNGKey(5), B))
    if env.impl == "jax":
        assert any(np.size(x) == 0 for x in jax.tree.leaves(s))
    ckpt = Checkpointer(str(tmp_path))
    ckpt.save(7, s)
    restored = ckpt.restore(s)
    ckpt.close()
    for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(restored), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_autoreset_candidate_matches_full_reset(env):
    """The cheap auto-reset (shifted initial kinematics, no per-env forward) gives reset()'s observation."""
    key = jax.random.PRNGKey(11)
    full = jax.jit(env.reset)(key)
    data, ro, _ = jax.jit(env._autoreset_candidate)(key)
    obs, _ = env._observe(ro, None, jnp.zeros(2, jnp.float32))
    np.testing.assert_allclose(np.asarray(obs), np.asarray(full.obs), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(data.mocap_pos), np.asarray(full.data.mocap_pos))
    np.testing.assert_array_equal(np.asarray(data.qpos), np.asarray(full.data.qpos))


def test_outside_lumen_check(c_env):
    env = c_env
    """The head starts inside the lumen; points far outside the wall are flagged."""
    phantom = env.scene.phantom
    assert not bool(env.outside_lumen(jnp.asarray(phantom.insertion_pos, jnp.float32)))
    for cl in phantom.centerlines.values():
        for x, y, z, r in np.asarray(cl)[:: max(1, len(cl) // 5)]:
            assert not bool(env.outside_lumen(jnp.array([x, y, z], jnp.float32)))
            assert bool(env.outside_lumen(jnp.array([x, y, z + 3.0 * r], jnp.float32)))  # above the vessel
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert float(s.metrics["head_outside_lumen"]) == 0.0


@pytest.mark.parametrize("n", [64, pytest.param(1024, marks=pytest.mark.slow)])
def test_pixel_obs_for_many_envs_under_jit_vmap(n):
    """Image observations for n envs in one jitted, vmapped step (no host round-trip per env); 1024 in the slow
    suite."""
    env = tiny_env(obs_type="pixels", num_envs=n, image_size=64)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    s = jax.jit(jax.vmap(env.step))(s, jnp.tile(jnp.array([1.0, 0.0], jnp.float32), (n, 1)))
    assert s.obs.shape == (n, 64, 64, 1) and s.obs.dtype == jnp.uint8
    frames = np.asarray(s.obs)
    assert frames.min() < frames.max()  # catheter and vessel drawn
    assert s.info["render_state"].shape[0] == n and s.info["render_state"].dtype == jnp.float16
