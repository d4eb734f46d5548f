"""Train skrl's JAX PPO on ``CathNavVectorEnv`` (state observations) through skrl's gymnasium wrapper.

An example of the gymnasium adapter used as a third-party learner would use it: the vector env is wrapped by
``skrl.envs.wrappers.jax.wrap_env``, a flax Gaussian policy and a value MLP are trained by skrl's PPO with a
``RandomMemory`` and the ``SequentialTrainer``; the script prints the mean step reward of the first and the
last rollout, and the wall time. Needs ``pip install 'skrl[jax]'`` besides the gymnasium extra.

    python scripts/skrl_ppo.py                                             # arch1, nofluid_stiff, 16 envs
    python scripts/skrl_ppo.py --sim tiny --impl c --max-episode-steps 20 --timesteps 1000   # a quick check
"""

from __future__ import annotations

import argparse
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from skrl import config
from skrl.agents.jax.ppo import PPO, PPO_CFG
from skrl.envs.wrappers.jax import wrap_env
from skrl.memories.jax import RandomMemory
from skrl.models.jax import DeterministicMixin, GaussianMixin, Model
from skrl.resources.preprocessors.jax import RunningStandardScaler
from skrl.trainers.jax import SequentialTrainer
from skrl.utils import set_seed

from mjxcath.adapters.gymnasium import CathNavVectorEnv


def mlp(x: jax.Array, width: int = 64) -> jax.Array:
    """Two tanh hidden layers."""
    return nn.tanh(nn.Dense(width)(nn.tanh(nn.Dense(width)(x))))


class Policy(GaussianMixin, Model):
    """Gaussian policy: tanh-squashed mean from an MLP, a learned state-independent log std."""

    def __init__(self, observation_space, action_space, device=None, **kwargs):
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space, device=device, **kwargs
        )
        GaussianMixin.__init__(self, clip_actions=True)

    @nn.compact
    def __call__(self, inputs, role=""):
        mean = nn.tanh(nn.Dense(self.num_actions)(mlp(inputs["observations"])))
        log_std = self.param("log_std", lambda _: jnp.full(self.num_actions, -0.5))
        return mean, {"log_std": log_std}


class Value(DeterministicMixin, Model):
    """State-value MLP."""

    def __init__(self, observation_space, action_space, device=None, **kwargs):
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space, device=device, **kwargs
        )
        DeterministicMixin.__init__(self)

    @nn.compact
    def __call__(self, inputs, role=""):
        return nn.Dense(1)(mlp(inputs["observations"])), {}


class LoggedPPO(PPO):
    """skrl's PPO that also counts its updates and keeps the mean env reward of every step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.updates, self.step_rewards = 0, []

    def record_transition(self, *, rewards, **kwargs):
        self.step_rewards.append(float(jnp.mean(rewards)))
        super().record_transition(rewards=rewards, **kwargs)

    def update(self, **kwargs):
        super().update(**kwargs)
        self.updates += 1


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--timesteps", type=int, default=2000, help="vector-env steps (each steps every env)")
    p.add_argument("--rollouts", type=int, default=16, help="vector-env steps per PPO update")
    p.add_argument("--phantom", default="arch1")
    p.add_argument("--sim", default="nofluid_stiff")
    p.add_argument("--impl", default=None, help="c, warp or jax; default: warp on a GPU, C otherwise")
    p.add_argument(
        "--max-episode-steps", type=int, default=None, help="episode cap; default: the training cap"
    )
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    config.jax.device = jax.devices()[0]  # JAX's default device (skrl's own default is cuda:0)
    set_seed(args.seed)  # skrl's PRNG key (models, sampling), NumPy's (minibatches) and the env's reset seed
    # a training env ends its episodes at train_episode_steps (max_episode_steps is the evaluation cap)
    n = args.max_episode_steps
    cap = {} if n is None else dict(max_episode_steps=n, train_episode_steps=n)
    env_kw = dict(phantom=args.phantom, sim=args.sim, impl=args.impl, obs_type="state", training=True)
    vec = CathNavVectorEnv(args.num_envs, **env_kw, **cap)
    env = wrap_env(vec, wrapper="gymnasium", verbose=False)

    models = {
        "policy": Policy(env.observation_space, env.action_space, env.device),
        "value": Value(env.observation_space, env.action_space, env.device),
    }
    for role, model in models.items():
        model.init_state_dict(role=role)
    initial = jax.tree.map(np.array, models["policy"].state_dict.params)

    cfg = PPO_CFG(
        rollouts=args.rollouts,
        learning_epochs=4,
        mini_batches=2,
        learning_rate=3e-4,
        observation_preprocessor=RunningStandardScaler,
        observation_preprocessor_kwargs={"size": env.observation_space, "device": env.device},
        experiment={"write_interval": 0, "checkpoint_interval": 0},  # no TensorBoard files, no checkpoints
    )
    memory = RandomMemory(memory_size=args.rollouts, num_envs=env.num_envs, device=env.device)
    spaces = dict(observation_space=env.observation_space, action_space=env.action_space, device=env.device)
    agent = LoggedPPO(models=models, memory=memory, cfg=cfg, **spaces)
    trainer_cfg = dict(
        timesteps=args.timesteps, headless=True, disable_progressbar=True, close_environment_at_exit=False
    )
    trainer = SequentialTrainer(env=env, agents=agent, cfg=trainer_cfg)

    t0 = time.perf_counter()  # the wall time includes the first steps' jit compilation
    trainer.train()
    wall = time.perf_counter() - t0
    env.close()

    changed = jax.tree.map(lambda a, b: not np.array_equal(a, b), initial, agent.policy.state_dict.params)
    r = agent.step_rewards  # the mean env reward of each vector step, as skrl received it
    first, last = float(np.mean(r[: args.rollouts])), float(np.mean(r[-args.rollouts :]))
    print(
        f"skrl PPO on CathNavVectorEnv({args.num_envs}, phantom={args.phantom}, sim={args.sim}, impl={vec.env.impl})"
        f": {args.timesteps} steps x {args.num_envs} envs, {agent.updates} updates in {wall:.1f} s"
    )
    print(f"mean step reward: first rollout {first:+.4f}, last rollout {last:+.4f}")
    return {
        "timesteps": args.timesteps,
        "updates": agent.updates,
        "first_rewards_mean": first,
        "last_rewards_mean": last,
        "params_changed": any(jax.tree.leaves(changed)),
        "wall_s": wall,
    }


if __name__ == "__main__":
    main()
