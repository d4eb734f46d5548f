"""skrl's JAX PPO trains on ``CathNavVectorEnv`` through skrl's gymnasium wrapper (``scripts/skrl_ppo.py``)."""

from __future__ import annotations

import math

import pytest
from helpers import load_script

pytest.importorskip("gymnasium")
pytest.importorskip("skrl")
pytest.importorskip("flax")


@pytest.mark.slow  # tests/test_adapters.py (gymnasium's env checker) is the fast one
def test_skrl_ppo_trains_on_the_vector_env() -> None:
    main = load_script("skrl_ppo").main
    # the tiny wire on MuJoCo C, 5-step episodes: 24 steps of 4 envs, a PPO update every 8 steps
    argv = ["--sim", "tiny", "--impl", "c", "--max-episode-steps", "5", "--num-envs", "4"]
    out = main([*argv, "--timesteps", "24", "--rollouts", "8", "--seed", "1"])
    assert out["timesteps"] == 24 and out["updates"] == 3
    assert math.isfinite(out["first_rewards_mean"]) and math.isfinite(out["last_rewards_mean"])
    assert out["params_changed"]
