"""The critic-calibration check along whole episodes (``evaluation.make_value_profile``, ``value_profile_table``,
scripts/critic_check.py): return-to-go by hand on a three-step probe, agreement with the evaluator's reset-state
check, and the script on a trained run."""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import load_script

from mjxcath.algos import ddpg
from mjxcath.algos.ddpg import DDPGConfig, Learner
from mjxcath.algos.evaluation import make_evaluator, make_value_profile, value_profile_table
from mjxcath.algos.loop import make_policy_apply
from mjxcath.algos.networks import NetworkConfig
from mjxcath.cli import train
from mjxcath.envs.base import State
from mjxcath.envs.probes import PointMassEnv, ProbeEnv


class ThreeSteps(ProbeEnv):
    """Rewards -1, -1, +10, then termination; obs = the step count (float (1,)); the action is ignored."""

    ACTION_SIZE = 1
    OBSERVATION_SHAPE = (1,)

    def reset(self, rng: jax.Array) -> State:
        zero = jnp.zeros((), jnp.float32)
        info = {"rng": rng, "steps": zero, "truncation": zero, "terminated": zero, "final_obs": jnp.zeros(1)}
        return State(None, jnp.zeros(1), zero, zero, {"success": zero}, info)

    def step(self, state: State, action: jax.Array) -> State:
        steps = state.info["steps"] + 1.0
        done = (steps >= 3).astype(jnp.float32)
        reward = jnp.where(done > 0, 10.0, -1.0)
        info = {**state.info, "steps": steps * (1 - done), "terminated": done, "final_obs": steps[None]}
        return State(None, (steps * (1 - done))[None], reward, done, {"success": done}, info)


def test_return_to_go_and_table_by_hand() -> None:
    env = ThreeSteps()
    apply = lambda params, obs: jnp.zeros((obs.shape[0], 1))  # noqa: E731
    value = lambda scale, obs: scale * obs[:, 0]  # noqa: E731 (value = scale * step count)
    out = jax.device_get(make_value_profile(env, apply, value, 2, 5, 0.5)(None, jax.random.PRNGKey(0), 2.0))
    # G_2 = 10, G_1 = -1 + 0.5 * 10 = 4, G_0 = -1 + 0.5 * 4 = 1; nothing after the first episode's end
    np.testing.assert_allclose(out["return_to_go"][:, 0], [1.0, 4.0, 10.0, 0.0, 0.0])
    np.testing.assert_allclose(out["alive"][:, 1], [1, 1, 1, 0, 0])
    np.testing.assert_allclose(out["value"][:3, 0], [0.0, 2.0, 4.0])
    rows = value_profile_table(out, every=2)
    assert [r["step"] for r in rows] == [0.0, 2.0]  # step 4: no episode runs
    assert rows[1]["value"] == 4.0 and rows[1]["return_to_go"] == 10.0 and rows[1]["calibration"] == -0.6
    assert rows[0]["episodes"] == 2.0 and rows[0]["calibration"] == -1.0
    assert rows[0]["calibration_se"] == 0.0  # the two episodes are the same
    with pytest.raises(ValueError, match="every must be >= 1"):
        value_profile_table(out, every=0)
    # the standard error of the per-episode differences: values 1 and 3 against returns 2 and 2 differ by -1 and
    # +1, so the calibration is 0 and its standard error std(ddof=1) / sqrt(2) / |2| = 0.5
    (row,) = value_profile_table({"value": [[1.0, 3.0]], "return_to_go": [[2.0, 2.0]], "alive": [[1, 1]]}, 1)
    assert row["calibration"] == 0.0 and row["calibration_se"] == pytest.approx(0.5) and row["gap"] == 0.0
    (one,) = value_profile_table({"value": [[1.0, 3.0]], "return_to_go": [[2.0, 2.0]], "alive": [[1, 0]]}, 1)
    assert np.isnan(one["calibration_se"]) and one["calibration"] == -0.5 and one["gap"] == -1.0


def test_step_zero_is_the_evaluators_check() -> None:
    """Same resets and learner: the profile's step 0 is ``eval/value_reset`` and ``eval/discounted_return``."""
    env = PointMassEnv(episode_length=20)
    cfg = DDPGConfig(actor_network=NetworkConfig(hidden=(8,)), critic_network=NetworkConfig(hidden=(8,)))
    learner = Learner.create(env, cfg, 4)
    ts = jax.jit(learner.init)(jax.random.PRNGKey(1))
    apply = make_policy_apply(learner.policy_network, learner.policy_output_size, env.action_size)
    key = jax.random.PRNGKey(7)
    params = learner.policy_params(ts)
    ev = make_evaluator(env, apply, 6, 20, gamma=cfg.gamma, value_fn=learner.value)(params, key, ts)
    out = make_value_profile(env, apply, learner.value, 6, 20, cfg.gamma)(params, key, ts)
    row = value_profile_table(jax.device_get(out), every=5)[0]
    np.testing.assert_allclose(row["value"], float(ev["eval/value_reset"]), rtol=1e-5)
    np.testing.assert_allclose(row["return_to_go"], float(ev["eval/discounted_return"]), rtol=1e-5)
    np.testing.assert_allclose(row["calibration"], float(ev["eval/critic_calibration"]), rtol=1e-4)


def test_script_on_a_trained_run(tmp_path: os.PathLike, capsys: pytest.CaptureFixture) -> None:
    runs = str(tmp_path)
    flags = [
        "ddpg", "--probe", "pointmass", "--num-envs", "4", "--total-steps", "32", "--no-progress-bar",
        "--updates-per-iteration", "1", "--warmup-steps", "8", "--learning-starts", "8", "--batch-size", "8",
        "--replay-size", "128", "--eval-episodes", "0", "--actor-network.hidden", "8",
        "--critic-network.hidden", "8", "--runs-dir", runs, "--name", "pm",
    ]  # fmt: skip
    assert train.main(flags) == 0
    main = load_script("critic_check").main
    out = os.path.join(runs, "check.json")
    assert (
        main(
            [os.path.join(runs, "pm"), "--episodes", "3", "--max-steps", "30", "--every", "10", "--json", out]
        )
        == 0
    )
    printed = capsys.readouterr().out
    # the learner's part of the state only: what is sized by the env batch is not read
    learner, ts = ddpg.restore_learner(os.path.join(runs, "pm"), PointMassEnv())
    assert ts.buffer is None and ts.env_state is None and ts.noise is None and ts.stats is None
    assert int(ts.env_steps) == 32 and learner.policy_params(ts) is not None
    assert (
        "| step | episodes running | value | return-to-go | value - return | calibration ± its standard error |"
        in printed
    )
    row0 = next(line for line in printed.splitlines() if line.startswith("| 0 |")).split("|")
    value, ret, gap = float(row0[3]), float(row0[4]), float(row0[5])
    assert gap == pytest.approx(value - ret, abs=2e-3)  # the gap in the return's units
    saved = json.load(open(out))
    assert saved["rows"][0]["step"] == 0.0 and saved["rows"][0]["episodes"] == 3.0
    assert all(np.isfinite(r["value"]) and np.isfinite(r["return_to_go"]) for r in saved["rows"])
    # a folder that is no run: one line naming it, exit status 2
    assert main([os.path.join(runs, "nothing")]) == 2
    assert "cannot restore the run" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([os.path.join(runs, "pm"), "--every", "0"])
