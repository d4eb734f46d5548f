"""Networks shared by the learners: NatureCNN, MLP, an observation encoder that dispatches on the obs type,
a deterministic/Gaussian-head policy network and a Q network.

Observation dispatch (per pytree leaf, decided by dtype):
  * ``uint8`` leaf of shape ``(..., H, W, C)``: an image -> ``/255`` -> NatureCNN -> ``cnn_dense`` features.
  * float leaf of shape ``(..., D)``: a state vector -> MLP ``state_hidden`` (identity when empty).
  * dict: every key is encoded as above (sorted key order) and the features are concatenated.

``NetworkConfig.obs_keys`` restricts a network to some keys of a dict observation (an actor on the pixels and
proprioception, a critic on the privileged state: the asymmetric actor-critic).

Any number of leading batch dimensions is accepted. Parameter names are fixed (``encoder/cnn_<key>/conv_<i>``,
``encoder/cnn_<key>/dense``, ``encoder/mlp_<key>/dense_<i>``, ``torso/dense_<i>``, ``torso/ln_<i>``, ``head``)
so that ``mjxcath.numpy_policy.NumpyPolicy`` can recompute a ``PolicyNetwork`` with numpy only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

Obs = jax.Array | dict[str, jax.Array]

#: Key used for a non-dict observation inside the encoder (param names ``cnn_obs`` / ``mlp_obs``).
SINGLE_KEY = "obs"

#: LayerNorm's epsilon (the NumPy runtime uses the same).
LAYER_NORM_EPS = 1e-6

#: ``NetworkConfig.init`` values.
INITS = ("lecun", "orthogonal")

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu,
    "tanh": jnp.tanh,
    "elu": nn.elu,
    "silu": nn.silu,
}


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Architecture of one network (policy or critic); saved in checkpoints and in ``policy.npz``."""

    cnn_channels: tuple[int, ...] = (32, 64, 64)
    """Output channels of the conv layers (NatureCNN: 32, 64, 64)."""
    cnn_kernels: tuple[int, ...] = (8, 4, 3)
    """Square kernel size of each conv layer."""
    cnn_strides: tuple[int, ...] = (4, 2, 1)
    """Stride of each conv layer (padding is VALID)."""
    cnn_dense: int = 512
    """Width of the dense layer (followed by ReLU) after the flattened conv features."""
    state_hidden: tuple[int, ...] = ()
    """Hidden sizes of the MLP applied to each state-vector leaf before concatenation; () = identity."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden sizes of the torso MLP after the encoder (for a Q network: after concatenating the action)."""
    activation: str = "relu"
    """Activation of the MLP layers: relu | tanh | elu | silu (the CNN always uses ReLU)."""
    head_init_scale: float = 0.01
    """Variance-scaling factor of the output layer's initialiser (small = near-zero initial outputs)."""
    layer_norm: bool = False
    """LayerNorm after every hidden dense layer of the MLPs, before the activation (keeps critics from
    exploding at high replay ratios)."""
    obs_keys: tuple[str, ...] = ()
    """Keys of a dict observation this network reads (sorted order); () = all."""
    init: Literal["lecun", "orthogonal"] = "lecun"
    """Weight initialisation (the forward pass is the same either way; biases start at 0): ``lecun`` (flax's
    default: lecun-normal conv and hidden kernels, the head variance-scaled by ``head_init_scale``) or
    ``orthogonal`` (cleanrl / OpenAI baselines: orthogonal kernels of gain sqrt(2) in the conv and hidden
    layers, gain ``head_init_scale`` in the head; cleanrl uses 0.01 for a policy head, 1.0 for a value head)."""

    def __post_init__(self) -> None:
        if not len(self.cnn_channels) == len(self.cnn_kernels) == len(self.cnn_strides):
            raise ValueError("cnn_channels, cnn_kernels and cnn_strides must have the same length")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if self.init not in INITS:
            raise ValueError(f"init must be one of {list(INITS)}, got {self.init!r}")


def hidden_init(init: str) -> Callable[..., jax.Array]:
    """Kernel initialiser of the conv and hidden dense layers for ``NetworkConfig.init``: lecun-normal (flax's
    default) or orthogonal with gain sqrt(2)."""
    if init == "orthogonal":
        return nn.initializers.orthogonal(math.sqrt(2.0))
    return nn.initializers.lecun_normal()


def head_init(init: str, scale: float) -> Callable[..., jax.Array]:
    """Kernel initialiser of an output layer: variance scaling by ``scale`` (fan-in, uniform) for ``lecun``,
    orthogonal with gain ``scale`` for ``orthogonal``."""
    if init == "orthogonal":
        return nn.initializers.orthogonal(scale)
    return nn.initializers.variance_scaling(scale, "fan_in", "uniform")


def obs_leaves(obs: Obs, keys: Sequence[str] = ()) -> dict[str, jax.Array]:
    """The observation as a ``{key: array}`` dict (a single array becomes ``{"obs": array}``), restricted to
    ``keys`` of a dict observation when given."""
    if isinstance(obs, dict):
        missing = sorted(set(keys) - set(obs))
        if missing:
            raise KeyError(f"observation has no keys {missing}; it has {sorted(obs)}")
        return {k: obs[k] for k in sorted(keys or obs)}
    return {SINGLE_KEY: obs}


def is_image(x: Any) -> bool:
    """Whether an observation leaf is an image (dtype uint8)."""
    return jnp.dtype(x.dtype) == jnp.uint8


class MLP(nn.Module):
    """Dense layers ``dense_<i>`` (each optionally followed by LayerNorm ``ln_<i>``), then the activation.
    ``(..., D) -> (..., sizes[-1])``."""

    sizes: Sequence[int]
    activation: str = "relu"
    layer_norm: bool = False
    init: str = "lecun"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        for i, size in enumerate(self.sizes):
            x = nn.Dense(size, kernel_init=hidden_init(self.init), name=f"dense_{i}")(x)
            if self.layer_norm:
                x = nn.LayerNorm(epsilon=LAYER_NORM_EPS, name=f"ln_{i}")(x)
            x = act(x)
        return x


class NatureCNN(nn.Module):
    """Conv stack + ReLU, flatten (HWC order), dense + ReLU. ``uint8 (B, H, W, C) -> float32 (B, dense)``."""

    channels: Sequence[int] = (32, 64, 64)
    kernels: Sequence[int] = (8, 4, 3)
    strides: Sequence[int] = (4, 2, 1)
    dense: int = 512
    init: str = "lecun"

    @nn.compact
    def __call__(self, image: jax.Array) -> jax.Array:
        x = image.astype(jnp.float32) / 255.0
        kinit = hidden_init(self.init)
        for i, (c, k, s) in enumerate(zip(self.channels, self.kernels, self.strides, strict=True)):
            conv = nn.Conv(c, (k, k), strides=(s, s), padding="VALID", kernel_init=kinit, name=f"conv_{i}")
            x = nn.relu(conv(x))
        x = x.reshape((x.shape[0], -1))
        return nn.relu(nn.Dense(self.dense, kernel_init=kinit, name="dense")(x))


class ObsEncoder(nn.Module):
    """Encodes an observation pytree to a feature vector. ``obs (..., *leaf_shape) -> (..., F)``."""

    config: NetworkConfig

    @nn.compact
    def __call__(self, obs: Obs) -> jax.Array:
        cfg = self.config
        feats = []
        batch_shape: tuple[int, ...] | None = None
        for key, x in obs_leaves(obs, cfg.obs_keys).items():
            if is_image(x):
                lead = x.shape[:-3]
                flat = x.reshape((-1, *x.shape[-3:]))
                f = NatureCNN(
                    cfg.cnn_channels,
                    cfg.cnn_kernels,
                    cfg.cnn_strides,
                    cfg.cnn_dense,
                    cfg.init,
                    name=f"cnn_{key}",
                )(flat)
                f = f.reshape((*lead, f.shape[-1]))
            else:
                lead = x.shape[:-1]
                f = x.astype(jnp.float32)
                if cfg.state_hidden:
                    f = MLP(cfg.state_hidden, cfg.activation, cfg.layer_norm, cfg.init, name=f"mlp_{key}")(f)
            if batch_shape is None:
                batch_shape = lead
            elif lead != batch_shape:
                raise ValueError(f"observation leaves have different batch shapes: {batch_shape} vs {lead}")
            feats.append(f)
        return jnp.concatenate(feats, axis=-1) if len(feats) > 1 else feats[0]


def _torso(config: NetworkConfig) -> MLP:
    return MLP(config.hidden, config.activation, config.layer_norm, config.init, name="torso")


def _head(config: NetworkConfig, size: int) -> nn.Dense:
    return nn.Dense(size, kernel_init=head_init(config.init, config.head_init_scale), name="head")


class PolicyNetwork(nn.Module):
    """Encoder -> torso MLP -> linear head. ``obs (..., *leaf) -> (..., output_size)``.

    A deterministic policy takes ``tanh(out[..., :action_size])`` (see ``deterministic_action``); a Gaussian
    policy (PPO) may use ``output_size = 2 * action_size`` with ``out[..., :action_size]`` as the mean.
    """

    config: NetworkConfig
    output_size: int

    @nn.compact
    def __call__(self, obs: Obs) -> jax.Array:
        x = ObsEncoder(self.config, name="encoder")(obs)
        return _head(self.config, self.output_size)(_torso(self.config)(x))


class QNetwork(nn.Module):
    """Encoder, concat action, MLP, linear head. ``obs (..., *leaf), action (..., A) -> Q (...)``."""

    config: NetworkConfig

    @nn.compact
    def __call__(self, obs: Obs, action: jax.Array) -> jax.Array:
        x = ObsEncoder(self.config, name="encoder")(obs)
        x = jnp.concatenate([x, action.astype(jnp.float32)], axis=-1)
        return _head(self.config, 1)(_torso(self.config)(x))[..., 0]


class CriticEnsemble(nn.Module):
    """``num_heads`` independent ``QNetwork`` s (``q_<i>``, each with its own encoder): TD3's twin critics.
    ``obs (..., *leaf), action (..., A) -> Q (..., num_heads)``."""

    config: NetworkConfig
    num_heads: int = 1

    @nn.compact
    def __call__(self, obs: Obs, action: jax.Array) -> jax.Array:
        return jnp.stack(
            [QNetwork(self.config, name=f"q_{i}")(obs, action) for i in range(self.num_heads)], -1
        )


class ValueNetwork(nn.Module):
    """Encoder -> MLP -> scalar. ``obs (..., *leaf) -> V (...)`` (for PPO)."""

    config: NetworkConfig

    @nn.compact
    def __call__(self, obs: Obs) -> jax.Array:
        x = ObsEncoder(self.config, name="encoder")(obs)
        return _head(self.config, 1)(_torso(self.config)(x))[..., 0]


def deterministic_action(policy_out: jax.Array, action_size: int) -> jax.Array:
    """The deterministic action ``tanh(out[..., :action_size])`` in [-1, 1]. ``(..., O) -> (..., A)``."""
    return jnp.tanh(policy_out[..., :action_size])


def dummy_obs(observation_shape: Any, example_obs: Obs | None = None) -> Obs:
    """A zero observation with one batch axis, for ``init``.

    Dtypes come from ``example_obs`` (one unbatched observation, arrays or ``jax.ShapeDtypeStruct`` leaves, e.g.
    ``acting.example_obs(env)``) when given; otherwise a leaf named ``pixels`` or of rank >= 3 is a uint8 image
    and any other leaf float32.
    """
    if example_obs is not None:
        return jax.tree.map(lambda x: jnp.zeros((1, *x.shape), x.dtype), example_obs)

    def one(key: str | None, shape: Sequence[int]) -> jax.Array:
        image = key == "pixels" or len(shape) >= 3
        return jnp.zeros((1, *shape), jnp.uint8 if image else jnp.float32)

    if isinstance(observation_shape, dict):
        return {k: one(k, s) for k, s in observation_shape.items()}
    return one(None, observation_shape)
