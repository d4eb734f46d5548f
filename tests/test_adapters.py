"""The gymnasium adapters (``mjxcath.adapters.gymnasium``) on MuJoCo C with the 8-link test wire."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from mjxcath.adapters.gymnasium import CathNavEnv, CathNavVectorEnv  # noqa: E402

#: A cheap env: the tiny wire on MuJoCo C, short episodes.
TINY = dict(phantom="arch1", sim="tiny", impl="c", max_episode_steps=5)


@pytest.mark.parametrize("obs_type", ["state", "pixels"])
def test_gymnasium_env_checker_passes(obs_type: str) -> None:
    env = CathNavEnv(obs_type=obs_type, render_mode="rgb_array", image_size=32, **TINY)
    check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.shape == (32, 32, 3) and frame.dtype == np.uint8 and frame.max() > frame.min()


def test_single_env_episodes_end_and_need_a_reset() -> None:
    env = CathNavEnv(obs_type="state", **TINY)
    obs, _ = env.reset(seed=0)
    ended = []
    for _ in range(5):
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        assert np.isfinite(reward) and {"distance", "wall_force", "success"} <= set(info)
        ended.append(terminated or truncated)
    assert truncated and not terminated and ended == [False] * 4 + [True]  # the 5-step cap
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2, np.float32))
    again, _ = env.reset(seed=0)
    np.testing.assert_array_equal(again, obs)  # a seed gives the same episode
    with pytest.raises(ValueError, match=r"action must have shape \(2,\)"):
        env.step(np.zeros(3, np.float32))


def test_vector_env_resets_in_the_same_step_and_reports_the_final_observation() -> None:
    envs = CathNavVectorEnv(3, obs_type="state", render_mode="rgb_array", image_size=32, **TINY)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, _ = envs.reset(seed=[0, 1, 2])
    assert envs.observation_space.contains(obs) and obs.shape == (3, envs.env.state_obs_size)
    first = obs
    push = np.tile(np.array([[1.0, 0.0]], np.float32), (3, 1))
    for _ in range(4):
        obs, reward, terminated, truncated, infos = envs.step(push)
        assert not (terminated | truncated).any() and "final_obs" not in infos
    last = obs
    obs, reward, terminated, truncated, infos = envs.step(push)
    assert truncated.all() and infos["_final_obs"].all() and reward.shape == (3,)
    assert not np.allclose(infos["final_obs"], last)  # the 5th step's own observation
    # the new episodes start where a reset starts: slider (qpos[0]) back at 0; the ended ones had pushed in
    np.testing.assert_array_equal(obs[:, 0], first[:, 0])
    assert (first[:, 0] == 0).all() and (infos["final_obs"][:, 0] > 0.01).all()
    frames = envs.render()
    assert len(frames) == 3 and frames[0].shape == (32, 32, 3)
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 2\)"):
        envs.step(np.zeros((2, 2), np.float32))
