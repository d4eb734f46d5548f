"""Behaviour cloning: fit a policy network to demonstrations, and start a learner's actor from a policy file.

``fit`` regresses a ``PolicyNetwork``'s deterministic action ``tanh(out[..., :A])`` onto the demonstrations'
actions (the expert's own where recorded: ``extras["expert_action"]``), over the steps of episodes that reached
the target (``demos.successful``) unless told otherwise, with DDPG's pre-tanh penalty (an expert that pushes
at 1.0 would otherwise drive the output to infinity) and the same random-shift augmentation of images. Its
result is exported like any policy (``policy.npz``) and ``load_actor_params`` puts it into DDPG's actor or PPO's
policy (``--init-actor``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjxcath.algos import augment, demos
from mjxcath.algos.acting import ObsCodec
from mjxcath.algos.config import check_at_least
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, deterministic_action, dummy_obs
from mjxcath.algos.optim import make_optimizer
from mjxcath.policy_file import PolicyFileError, read_policy, unflatten_params

PyTree = Any


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Behaviour cloning's settings."""

    steps: int = 3000
    """Gradient steps."""
    batch_size: int = 256
    """Demonstration steps per gradient step."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    max_grad_norm: float = 0.0
    """Global gradient-norm clip (0 = off)."""
    preact_penalty: float = 1e-3
    """Coefficient of ``mean(sum(u^2))`` over the pre-tanh outputs u (DDPG's ``actor_preact_penalty``)."""
    augment_shift: int = 4
    """Random-shift augmentation of images (DDPG's ``augment_shift``; 0 = off)."""
    successful_only: bool = True
    """Fit only the steps of episodes that reached the target."""
    seed: int = 0
    """Seed of the initial parameters and the batches."""
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """The policy's architecture: DDPG's ``actor_network`` (or PPO's ``policy_network``) it will start."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("steps", "batch_size"):
            check_at_least(owner, name, getattr(self, name), 1)
        for name in ("learning_rate", "preact_penalty", "max_grad_norm"):
            check_at_least(owner, name, getattr(self, name), 0.0)
        check_at_least(owner, "augment_shift", self.augment_shift, 0)


def dataset(
    loaded: list[tuple[Any, dict[str, Any]]], successful_only: bool = True
) -> tuple[PyTree, np.ndarray, dict[str, Any]]:
    """``(stored observations, target actions, meta)`` of the demonstrations ``demos.load_demos`` returned,
    flattened to leaves ``(N, ...)`` over the steps kept (all, or those of successful episodes). Their stored
    forms must agree (all render states, or all as observed)."""
    if not loaded:
        raise ValueError("behaviour cloning needs at least one demonstration")
    forms = {m.get("stored_obs") for _, m in loaded}
    if len(forms) > 1:
        raise ValueError(
            f"the demonstrations store observations in different forms: {sorted(map(str, forms))}"
        )
    obs_parts, act_parts = [], []
    for demo, _ in loaded:
        keep = demos.successful(demo) > 0 if successful_only else np.ones(np.shape(demo.done), bool)
        target = demo.extras.get("expert_action", demo.action)
        obs_parts.append(jax.tree.map(lambda x, k=keep: np.asarray(x)[k], demo.obs))
        act_parts.append(np.asarray(target, np.float32)[keep])
    obs = jax.tree.map(lambda *xs: np.concatenate(xs, axis=0), *obs_parts)
    actions = np.concatenate(act_parts, axis=0)
    if len(actions) == 0:
        raise ValueError(
            "no demonstration step is left to fit: no episode reached the target (pass successful_only=False to "
            "fit them all)"
        )
    return obs, actions, loaded[0][1]


def fit(
    config: BCConfig,
    obs: PyTree,
    actions: np.ndarray,
    codec: ObsCodec,
    output_size: int | None = None,
    log_every: int = 100,
) -> tuple[PyTree, list[dict[str, float]]]:
    """Fit ``PolicyNetwork(config.network, output_size or A)`` to ``(obs, actions)`` (stored observations, leaves
    ``(N, ...)``, decoded for the network by ``codec``; actions ``(N, A)``). Returns the params and the logged
    losses (``step``, ``loss`` (MSE of the actions), ``preact_abs``), every ``log_every`` steps and at the end."""
    action_size = actions.shape[-1]
    net = PolicyNetwork(config.network, output_size or action_size)
    first = jax.tree.map(lambda x: jnp.asarray(x[:1]), obs)
    k_init, k_batches = jax.random.split(jax.random.PRNGKey(config.seed))
    params = net.init(k_init, dummy_obs(None, jax.tree.map(lambda x: x[0], codec.decode(first))))
    opt = make_optimizer(config.learning_rate, config.max_grad_norm)
    data = jax.tree.map(jnp.asarray, obs), jnp.asarray(actions)
    n = actions.shape[0]

    def loss_fn(p: PyTree, o: PyTree, a: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        out = net.apply(p, o)
        u = out[..., :action_size]
        mse = jnp.mean(jnp.sum((deterministic_action(out, action_size) - a) ** 2, axis=-1))
        penalty = config.preact_penalty * jnp.mean(jnp.sum(u**2, axis=-1))
        return mse + penalty, {"loss": mse, "preact_abs": jnp.mean(jnp.abs(u))}

    @jax.jit
    def step(p: PyTree, opt_state: PyTree, key: jax.Array) -> tuple[PyTree, PyTree, dict[str, jax.Array]]:
        k_idx, k_aug = jax.random.split(key)
        idx = jax.random.randint(k_idx, (config.batch_size,), 0, n)
        o = augment.shift_observations(
            codec.decode(jax.tree.map(lambda x: x[idx], data[0])), k_aug, config.augment_shift
        )
        (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, o, data[1][idx])
        upd, opt_state = opt.update(grads, opt_state, p)
        return optax.apply_updates(p, upd), opt_state, aux

    opt_state = opt.init(params)
    history = []
    for i, key in enumerate(jax.random.split(k_batches, config.steps), start=1):
        params, opt_state, aux = step(params, opt_state, key)
        if i % log_every == 0 or i == config.steps:
            history.append({"step": i, **{k: float(v) for k, v in aux.items()}})
    return params, history


def network_differences(meta: dict[str, Any], network: NetworkConfig) -> list[str]:
    """``"field: file X, run Y"`` for each ``NetworkConfig`` field where a policy file's network (its ``meta``)
    computes otherwise than ``network`` (the initialisation fields aside)."""
    theirs = meta.get("network", {})
    return [
        f"{f.name}: file {theirs.get(f.name)}, run {getattr(network, f.name)}"
        for f in dataclasses.fields(NetworkConfig)
        if f.name not in ("init", "head_init_scale")  # how a network starts, not what it computes
        and demos.json_form(theirs.get(f.name)) != demos.json_form(getattr(network, f.name))
    ]


def load_actor_params(path: str, network: NetworkConfig, output_size: int, fresh: PyTree) -> PyTree:
    """The params of the policy file ``path`` shaped as ``fresh`` (a learner's newly initialised
    ``PolicyNetwork(network, output_size)`` params): same architecture required; a file with fewer outputs
    (a deterministic actor, for PPO's mean-and-scale policy) fills the first outputs of the head and keeps the
    fresh rest (PPO's scale starts where a fresh policy's does); a file with more (PPO's, for DDPG's actor) gives
    its action outputs."""
    meta, flat = read_policy(path)
    differ = network_differences(meta, network)
    if differ:
        raise PolicyFileError(
            f"{path}: its network differs from the one it should start ({'; '.join(differ)})"
        )
    loaded = unflatten_params(flat)
    loaded = loaded.get("params", loaded)
    ours = fresh.get("params", fresh)
    flat_ours = jax.tree_util.tree_flatten_with_path(ours)[0]
    by_path = {jax.tree_util.keystr(p): v for p, v in jax.tree_util.tree_flatten_with_path(loaded)[0]}
    theirs_out, action_size = int(meta["output_size"]), int(meta["action_size"])
    leaves = []
    for p, fresh_leaf in flat_ours:
        key = jax.tree_util.keystr(p)
        if key not in by_path:
            raise PolicyFileError(f"{path}: has no parameter {key} (the run's network has it)")
        leaf = np.asarray(by_path[key], np.float32)
        shape = np.shape(fresh_leaf)
        if leaf.shape != shape:
            head = len(shape) >= 1 and shape[-1] == output_size and leaf.shape[:-1] == shape[:-1]
            if not (head and leaf.shape[-1] == theirs_out and theirs_out >= action_size):
                raise PolicyFileError(f"{path}: parameter {key} has shape {leaf.shape}, the run's {shape}")
            if theirs_out < output_size:  # the file's actions, the fresh rest (PPO's scale)
                leaf = np.concatenate([leaf, np.asarray(fresh_leaf)[..., theirs_out:]], axis=-1)
            else:  # a wider file (PPO's mean and scale) into a deterministic actor: its action outputs
                leaf = leaf[..., :output_size]
        leaves.append(jnp.asarray(leaf, np.asarray(fresh_leaf).dtype))
    extra = set(by_path) - {jax.tree_util.keystr(p) for p, _ in flat_ours}
    if extra:
        raise PolicyFileError(f"{path}: has parameters the run's network lacks: {sorted(extra)}")
    params = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(ours), leaves)
    return {"params": params} if "params" in fresh else params
