"""Run an exported mjxcath policy (``policy.npz``) with numpy only: no jax, flax or mujoco needed.

    policy = NumpyPolicy("runs/my_run/policy.npz")
    action = policy(obs)          # obs: uint8 (H, W, C) image, float (D,) vector, or a dict of them
    actions = policy(batch_obs)   # any number of leading batch dimensions
    pre_tanh = policy.raw(obs)    # the head output before the tanh (PPO: [loc, std_raw])

It recomputes ``tanh(PolicyNetwork(obs)[..., :action_size])`` exactly as ``mjxcath.algos.networks`` does:
images ``/255`` -> VALID convs + ReLU -> flatten (HWC) -> dense + ReLU; vectors -> optional MLP; dict keys
concatenated in sorted order; torso MLP; linear head; tanh.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mjxcath.policy_file import read_policy

LAYER_NORM_EPS = 1e-6  # flax LayerNorm's epsilon as mjxcath.algos.networks uses it

_ACTS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "silu": lambda x: x / (1.0 + np.exp(-x)),
}


def _conv_valid(x: np.ndarray, kernel: np.ndarray, bias: np.ndarray, stride: int) -> np.ndarray:
    """VALID 2-D convolution. ``x (B, H, W, Cin), kernel (k, k, Cin, Cout) -> (B, Ho, Wo, Cout)``."""
    k = kernel.shape[0]
    win = np.lib.stride_tricks.sliding_window_view(x, (k, k), axis=(1, 2))[:, ::stride, ::stride]
    # win: (B, Ho, Wo, Cin, k, k)
    return np.einsum("bhwcij,ijco->bhwo", win, kernel, optimize=True) + bias


class NumpyPolicy:
    """A deterministic policy loaded from ``policy.npz``; ``__call__(obs) -> actions (..., A)`` in [-1, 1]."""

    def __init__(self, path: str) -> None:
        self.meta: dict[str, Any]
        self.params: dict[str, np.ndarray]
        self.meta, self.params = read_policy(path)
        self.net: dict[str, Any] = self.meta["network"]
        self.action_size: int = int(self.meta["action_size"])
        self.obs_spec: dict[str, dict[str, Any]] = self.meta["obs_spec"]
        self._act = _ACTS[self.net["activation"]]

    def _dense(self, name: str, x: np.ndarray) -> np.ndarray:
        return x @ self.params[f"{name}/kernel"] + self.params[f"{name}/bias"]

    def _mlp(self, name: str, x: np.ndarray, n: int) -> np.ndarray:
        for i in range(n):
            x = self._dense(f"{name}/dense_{i}", x)
            if self.net.get("layer_norm"):
                mean = x.mean(axis=-1, keepdims=True)
                var = ((x - mean) ** 2).mean(axis=-1, keepdims=True)
                x = (x - mean) / np.sqrt(var + LAYER_NORM_EPS)
                x = x * self.params[f"{name}/ln_{i}/scale"] + self.params[f"{name}/ln_{i}/bias"]
            x = self._act(x)
        return x

    def _cnn(self, name: str, image: np.ndarray) -> np.ndarray:
        x = image.astype(np.float32) / np.float32(255.0)
        for i, stride in enumerate(self.net["cnn_strides"]):
            p = f"{name}/conv_{i}"
            x = np.maximum(_conv_valid(x, self.params[f"{p}/kernel"], self.params[f"{p}/bias"], stride), 0.0)
        x = x.reshape((x.shape[0], -1))
        return np.maximum(self._dense(f"{name}/dense", x), 0.0)

    def __call__(self, obs: Any) -> np.ndarray:
        """Actions for one observation or a batch. ``obs (..., *obs_shape) -> (..., A)`` float32."""
        return np.tanh(self.raw(obs)[..., : self.action_size])

    def raw(self, obs: Any) -> np.ndarray:
        """The network's head output before the tanh, ``(..., output_size)`` float32: the pre-tanh actions (DDPG), or
        ``[loc, std_raw]`` (PPO). Shows a saturated actor (``|pre-tanh| >> 1``, where tanh has no gradient left)."""
        leaves = obs if isinstance(obs, dict) else {"obs": obs}
        feats = []
        lead: tuple[int, ...] = ()
        for key in sorted(self.obs_spec):
            x = np.asarray(leaves[key])
            nd = len(self.obs_spec[key]["shape"])
            lead = x.shape[: x.ndim - nd]
            flat = x.reshape((-1, *x.shape[x.ndim - nd :]))
            if self.obs_spec[key]["dtype"] == "uint8":
                f = self._cnn(f"encoder/cnn_{key}", flat)
            else:
                f = self._mlp(f"encoder/mlp_{key}", flat.astype(np.float32), len(self.net["state_hidden"]))
            feats.append(f)
        h = np.concatenate(feats, axis=-1) if len(feats) > 1 else feats[0]
        h = self._mlp("torso", h, len(self.net["hidden"]))
        out = self._dense("head", h).astype(np.float32)
        return out.reshape((*lead, out.shape[-1]))
