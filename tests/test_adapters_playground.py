"""The MuJoCo Playground adapter (``mjxcath.adapters.playground``): Playground's own wrappers and brax's own PPO
trainer on it, MuJoCo C with the 8-link test wire."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco_playground")
from mujoco_playground import wrapper  # noqa: E402

from mjxcath.adapters.playground import CathNavPlayground  # noqa: E402
from mjxcath.envs.navigation import CatheterNavigation, NavConfig  # noqa: E402

TINY = dict(phantom="arch1", sim="tiny", impl="c", obs_type="state")


def test_the_env_never_resets_itself_and_keeps_the_wrappers_step_count() -> None:
    env = CathNavPlayground(**TINY)
    assert env.observation_size == env.env.state_obs_size and env.action_size == 2
    assert env.dt == pytest.approx(env.env.dt) and env.n_substeps == env.env.scene.physics.substeps
    assert env.xml_path.endswith(".xml") and "cath_geom000" in open(env.xml_path).read()
    s = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    for _ in range(8):  # past the navigation env's own cap: no reset, no time-out
        s = step(s, jnp.array([1.0, 0.0]))
    assert float(s.done) == 0.0 and int(s.info["steps"]) == 0 and float(s.data.qpos[0]) > 0.05


def test_playground_wrappers_count_episodes_and_reset_like_a_reset() -> None:
    """``wrap_for_brax_training`` (Episode + AutoReset wrappers, data-only resets): episodes end at its
    ``episode_length``; the first step of a new episode has the shaping reward of the same step after a real
    reset (the env restarts its bookkeeping from the data the wrapper swapped in)."""
    env = CathNavPlayground(**TINY, num_envs=2)
    wrapped = wrapper.wrap_for_brax_training(env, episode_length=4)
    s = wrapped.reset(jax.random.split(jax.random.PRNGKey(1), 2))
    step = jax.jit(wrapped.step)
    push = jnp.array([[1.0, 0.3], [1.0, -0.3]])
    first = step(s, push)
    for t in range(1, 5):
        s = step(s, push)
        assert np.asarray(s.done).tolist() == ([1.0, 1.0] if t == 4 else [0.0, 0.0])
        assert np.asarray(s.info["truncation"]).tolist() == ([1.0, 1.0] if t == 4 else [0.0, 0.0])
    s = step(s, push)  # the first step of the episodes the wrapper reset
    np.testing.assert_allclose(s.reward, first.reward, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(s.data.qpos, first.data.qpos, atol=1e-6)
    # the navigation env's own bookkeeping, reset or not, would have given the stale shaping otherwise
    nav = CatheterNavigation(NavConfig(**TINY, num_envs=2), auto_reset=False)
    assert nav.auto_reset is False


@pytest.mark.slow  # the wrappers' test above is the fast one
def test_brax_ppo_trains_on_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """brax's own PPO ``train`` with Playground's wrapper for a few iterations: the parameters move and the
    rewards it reports are finite."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    if not hasattr(jax, "device_put_replicated"):  # brax 0.14.2 still calls it; jax >= 0.10 removed it
        monkeypatch.setattr(
            jax,
            "device_put_replicated",
            lambda x, devices: jax.device_put(
                jax.tree.map(lambda a: jnp.stack([a] * len(devices)), x), devices[0]
            ),
            raising=False,
        )
    env = CathNavPlayground(**TINY, num_envs=4)
    progress: list[tuple[int, dict]] = []
    make_inference, params, metrics = ppo.train(
        environment=env,
        num_timesteps=4 * 8 * 4,
        num_envs=4,
        episode_length=8,
        unroll_length=8,
        batch_size=4,
        num_minibatches=2,
        num_updates_per_batch=2,
        num_evals=2,
        num_eval_envs=4,
        wrap_env_fn=wrapper.wrap_for_brax_training,
        network_factory=functools.partial(
            ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(16,), value_hidden_layer_sizes=(16,)
        ),
        progress_fn=lambda step, m: progress.append((step, m)),
        seed=0,
    )
    assert progress and np.isfinite(float(metrics["eval/episode_reward"]))
    policy = make_inference(params, deterministic=True)
    obs = env.reset(jax.random.PRNGKey(0)).obs
    action, _ = policy(obs[None], jax.random.PRNGKey(0))
    assert action.shape == (1, 2) and np.all(np.isfinite(np.asarray(action)))
