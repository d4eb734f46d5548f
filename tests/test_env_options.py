"""The navigation env's learning options: training episode cap, staggered starts, initial rotation, divergence
handling, the lumen-exit penalty, proprioception, wire width, geodesic reward shaping and the wall-force cost (tiny
wire, MuJoCo C backend)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import poison_qvel, small_tube, tiny_env

import mjxcath
from mjxcath.envs.geodesic import GeodesicPath

B = 6


def _run(env, steps, action=(0.5, 0.3), seed=0):
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    s = reset(jax.random.split(jax.random.PRNGKey(seed), B))
    a = jnp.tile(jnp.asarray(action, jnp.float32), (B, 1))
    out = []
    for _ in range(steps):
        prev = s
        s = step(s, a)
        out.append((prev, s))
    return out


def test_training_cap_and_staggered_starts():
    kw = dict(obs_type="state", max_episode_steps=50, train_episode_steps=5, stagger_starts=True, num_envs=B)
    train_env = tiny_env(training=True, **kw)
    eval_env = tiny_env(**kw)
    assert train_env.episode_steps == 5 and eval_env.episode_steps == 50
    first = jax.jit(jax.vmap(train_env.reset))(jax.random.split(jax.random.PRNGKey(0), B)).info["steps"]
    assert np.all((np.asarray(first) >= 0) & (np.asarray(first) < 5)) and len(set(np.asarray(first))) > 1
    done = np.array([np.asarray(s.done) for _, s in _run(train_env, 12)])  # (T, B)
    first_end = done.argmax(axis=0)
    np.testing.assert_array_equal(first_end, 4 - np.asarray(first))  # each env ends after its remaining steps
    assert np.all(done.sum(axis=0) >= 2)  # and then every 5 steps
    assert np.all(np.array([np.asarray(s.done) for _, s in _run(eval_env, 12)]) == 0)  # evaluation: 50 steps


@pytest.mark.parametrize("impl", ["c", pytest.param("jax", marks=pytest.mark.slow)])
def test_initial_rotation_turns_the_wire_and_autoreset_matches_reset(impl):
    env = tiny_env(impl, obs_type="state", initial_rotation=np.pi, num_envs=B)
    rot = env.scene.rotator_qpos
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), B))
    angles = np.asarray(s.data.qpos[:, rot])
    assert np.all(np.abs(angles) <= np.pi) and np.std(angles) > 0.5
    key = jax.random.PRNGKey(7)
    full = jax.jit(env.reset)(key)
    _, ro, _ = jax.jit(env._autoreset_candidate)(key)
    obs, _ = env._observe(ro, None, jnp.zeros(2, jnp.float32))
    np.testing.assert_allclose(np.asarray(obs), np.asarray(full.obs), atol=1e-6)
    # the rotation is physics state: a pre-curved tip turned by pi bends the other way
    env0 = tiny_env(impl, obs_type="state", num_envs=B)
    heads = [np.asarray(_run(e, 30, action=(0.3, 0.0))[-1][1].info["head"]) for e in (env, env0)]
    assert np.max(np.abs(heads[0] - heads[1])) > 1e-4


def test_divergence_terminates_when_asked():
    env = tiny_env(obs_type="state", divergence="terminate", num_envs=3)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(4), 3))
    out = jax.jit(jax.vmap(env.step))(s.replace(data=poison_qvel(env, s.data, 0)), jnp.zeros((3, 2)))
    np.testing.assert_array_equal(np.asarray(out.info["terminated"]), [1, 0, 0])
    np.testing.assert_array_equal(np.asarray(out.info["truncation"]), [0, 0, 0])
    np.testing.assert_array_equal(np.asarray(out.metrics["diverged"]), [1, 0, 0])


def test_a_training_head_outside_the_lumen_ends_its_episode_with_the_penalty():
    """lumen_exit_penalty: a training env ends the episode (a termination) with the penalty subtracted; an
    evaluation env with the same config, or a training env without it, keeps going and only reports it."""
    tube = small_tube()
    # lumen tubes of a hundredth of the vessel's radius: the head is outside them from the first step
    thin = {
        k: np.asarray(v) * np.array([1.0, 1.0, 1.0, 0.01])
        for k, v in (tube.lumen or tube.centerlines).items()
    }
    phantom = dataclasses.replace(tube, lumen=thin)
    kw = dict(obs_type="state", phantom_obj=phantom, num_envs=3)
    ends = tiny_env(lumen_exit_penalty=7.0, training=True, **kw)
    s = jax.jit(jax.vmap(ends.reset))(jax.random.split(jax.random.PRNGKey(2), 3))
    out = jax.jit(jax.vmap(ends.step))(s, jnp.zeros((3, 2)))
    np.testing.assert_array_equal(np.asarray(out.metrics["head_outside_lumen"]), [1, 1, 1])
    np.testing.assert_array_equal(np.asarray(out.info["terminated"]), [1, 1, 1])
    np.testing.assert_array_equal(np.asarray(out.done), [1, 1, 1])
    # shaping off (the paper's env): the reward is eq. (1), -distance, minus the penalty
    np.testing.assert_allclose(np.asarray(out.reward), -np.asarray(out.metrics["distance"]) - 7.0, rtol=1e-6)
    for env in (tiny_env(lumen_exit_penalty=7.0, **kw), tiny_env(training=True, **kw)):
        s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), 3))
        out = jax.jit(jax.vmap(env.step))(s, jnp.zeros((3, 2)))
        np.testing.assert_array_equal(np.asarray(out.metrics["head_outside_lumen"]), [1, 1, 1])
        np.testing.assert_array_equal(np.asarray(out.done), [0, 0, 0])
        np.testing.assert_allclose(np.asarray(out.reward), -np.asarray(out.metrics["distance"]), rtol=1e-6)


def test_proprioception_beside_the_image():
    env = tiny_env(obs_type="pixels", proprio=True, image_size=32, num_envs=B)
    assert env.observation_shape == {"pixels": (32, 32, 1), "proprio": (5,)}
    prev, s = _run(env, 3, action=(0.7, -2.0))[-1]
    p = np.asarray(s.obs["proprio"])
    sc = env.scene
    np.testing.assert_allclose(p[:, 0], np.asarray(s.data.qpos[:, sc.slider_qpos]), atol=1e-6)
    rot = np.asarray(s.data.qpos[:, sc.rotator_qpos])
    np.testing.assert_allclose(p[:, 1:3], np.stack([np.cos(rot), np.sin(rot)], 1), atol=1e-6)
    np.testing.assert_allclose(p[:, 3:], np.tile([0.7, -1.0], (B, 1)))  # the applied (clipped) action
    r0 = jax.jit(env.reset)(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(r0.obs["proprio"])[3:], 0.0)


def test_min_wire_width_draws_a_thicker_wire():
    thin = tiny_env(obs_type="pixels", phantom="arch1", phantom_obj=None)
    thick = tiny_env(obs_type="pixels", phantom="arch1", phantom_obj=None, min_wire_px=2.0)
    background = np.asarray(thin._renderer.background, float)

    def ink(env):  # how much darker than the wire-free image the wire makes it
        img = np.asarray(jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)[..., 0].astype(float)
        return np.clip(background - img, 0, None).sum()

    assert ink(thick) > 1.5 * ink(thin) > 0


def test_geodesic_distance_by_hand():
    # an L: 10 cm along x, then 10 cm along y; the target at the end
    path = GeodesicPath(np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0]]), np.array([0.1, 0.1, 0]))
    assert path.length == pytest.approx(0.2) and path.target_arc == pytest.approx(0.2)
    d = lambda *p: float(path.distance(jnp.asarray(p, jnp.float32)))  # noqa: E731
    assert d(0.0, 0.0, 0.0) == pytest.approx(0.2, abs=1e-6)
    assert d(0.05, 0.0, 0.0) == pytest.approx(0.15, abs=1e-6)
    assert d(0.05, -0.01, 0.0) == pytest.approx(0.16, abs=1e-6)  # 1 cm off the path
    assert d(0.1, 0.1, 0.0) == pytest.approx(0.0, abs=1e-6)
    # straight-line distance from (0.07, 0.04) to the target is 0.067, but along the path it is 0.09
    assert d(0.07, 0.04, 0.0) == pytest.approx(0.06 + 0.03, abs=1e-6)
    # the point at an arc length: along the first leg, at the corner, along the second, clamped at both ends
    at = lambda s: np.asarray(path.point_at(jnp.float32(s)))  # noqa: E731
    for s, want in (
        (0.05, (0.05, 0, 0)),
        (0.1, (0.1, 0, 0)),
        (0.17, (0.1, 0.07, 0)),
        (-1, (0, 0, 0)),
        (1, (0.1, 0.1, 0)),
    ):
        np.testing.assert_allclose(at(s), want, atol=1e-7)


def test_shaping_is_potential_based_and_eq1_is_reported():
    k, gamma = 20.0, 0.9
    env = tiny_env(
        obs_type="state", phantom="arch1", phantom_obj=None, shaping=k, shaping_gamma=gamma, num_envs=B
    )
    for prev, s in _run(env, 8, action=(1.0, 0.2)):
        phi0 = -np.array([float(env._path.distance(h)) for h in prev.info["head"]])
        phi1 = -np.array([float(env._path.distance(h)) for h in s.info["final_head"]])
        np.testing.assert_allclose(
            np.asarray(s.metrics["reward/shaping"]), k * (gamma * phi1 - phi0), atol=1e-5
        )
        np.testing.assert_allclose(
            np.asarray(s.reward),
            np.asarray(s.metrics["reward/eq1"]) + np.asarray(s.metrics["reward/shaping"]),
            rtol=1e-6,  # a float32 sum, as XLA orders it
        )
        dist = np.linalg.norm(np.asarray(s.info["final_head"]) - np.asarray(env.target_pos), axis=-1)
        np.testing.assert_allclose(np.asarray(s.metrics["reward/eq1"]), -dist, rtol=1e-5)
    plain = tiny_env(obs_type="state", phantom="arch1", phantom_obj=None, num_envs=B)
    _, s = _run(plain, 2)[-1]
    np.testing.assert_array_equal(np.asarray(s.reward), np.asarray(s.metrics["reward/eq1"]))
    no_paths = dataclasses.replace(small_tube(), centerlines={})
    with pytest.raises(ValueError, match="shaping needs a centerline"):
        tiny_env(obs_type="state", shaping=1.0, phantom_obj=no_paths)


def test_force_penalty_charges_the_wall_force_of_every_step():
    c = 0.05
    env = tiny_env(obs_type="state", force_penalty=c, num_envs=B)
    plain = tiny_env(obs_type="state", num_envs=B)
    touched = 0.0
    runs = _run(env, 25, action=(1.0, 1.0)), _run(plain, 25, action=(1.0, 1.0))
    for (_, s), (_, p) in zip(*runs, strict=True):
        force = np.asarray(s.metrics["wall_force"])
        touched = max(touched, float(force.max()))
        np.testing.assert_allclose(np.asarray(s.metrics["reward/force"]), -c * force, rtol=1e-6)
        np.testing.assert_allclose(
            np.asarray(s.reward), np.asarray(s.metrics["reward/eq1"]) - c * force, rtol=1e-5, atol=1e-7
        )
        # the cost changes the reward only: the same actions give the same physics and eq. (1)
        np.testing.assert_array_equal(
            np.asarray(s.metrics["reward/eq1"]), np.asarray(p.metrics["reward/eq1"])
        )
        np.testing.assert_array_equal(np.asarray(p.metrics["reward/force"]), 0.0)
    assert touched > 0.01  # the full push reaches the wall: the test exercises a nonzero cost


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("train_episode_steps", 0, "train_episode_steps"),
        ("divergence", "explode", "divergence"),
        ("shaping", -1.0, "shaping"),
        ("initial_rotation", -0.1, "initial_rotation"),
        ("impl", "cuda", "impl must be one of"),
        ("min_wire_px", -1.0, "min_wire_px"),
        ("lumen_exit_penalty", -10.0, "lumen_exit_penalty"),
        ("force_penalty", -0.1, "force_penalty"),
    ],
)
def test_bad_options_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        mjxcath.NavConfig(**{field: value})
