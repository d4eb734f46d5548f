"""Write a deterministic policy built from ``mjxcath.algos.networks.PolicyNetwork`` to ``policy.npz``.

File format (``mjxcath-policy-v1``), read by ``mjxcath.numpy_policy.NumpyPolicy`` with numpy only:
  * ``meta``: a JSON string ``{"format", "network": NetworkConfig fields, "action_size", "output_size",
    "obs_spec": {key: {"shape", "dtype"}}, "dict_obs": bool}``;
  * ``p/<module path>/<param>``: float32 arrays of the flax params (``p/encoder/cnn_obs/conv_0/kernel``, ...).
The action is ``tanh(policy_out[..., :action_size])`` (DDPG's actor; PPO's deterministic action tanh(mean)).
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import jax
import numpy as np

from mjxcath.algos.fileio import atomic_open
from mjxcath.algos.networks import NetworkConfig, obs_leaves

FORMAT = "mjxcath-policy-v1"
PARAM_PREFIX = "p/"


def flatten_params(params: Any, prefix: str = "") -> dict[str, np.ndarray]:
    """Flatten a nested param dict to ``{"a/b/kernel": array}`` (a leading ``"params"`` level is dropped)."""
    if isinstance(params, dict) and set(params) == {"params"}:
        params = params["params"]
    out: dict[str, np.ndarray] = {}
    for key, value in params.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) or hasattr(value, "items"):
            out.update(flatten_params(dict(value), path + "/"))
        else:
            out[path] = np.asarray(jax.device_get(value), dtype=np.float32)
    return out


def obs_spec_of(example_obs: Any) -> tuple[dict[str, dict[str, Any]], bool]:
    """``({key: {"shape": [...], "dtype": str}}, is_dict)`` of ONE unbatched observation."""
    spec = {
        k: {"shape": [int(d) for d in np.shape(v)], "dtype": str(np.asarray(v).dtype)}
        for k, v in obs_leaves(example_obs).items()
    }
    return spec, isinstance(example_obs, dict)


def export_policy(
    path: str,
    network: NetworkConfig,
    params: Any,
    action_size: int,
    example_obs: Any,
    output_size: int | None = None,
) -> str:
    """Write ``policy.npz`` for a ``PolicyNetwork(network, output_size)`` with ``params``.

    Args:
      path: file to write (``.npz`` appended by numpy if missing) or a directory (``<dir>/policy.npz``).
      network: the policy's architecture.
      params: the policy's flax params (``{"params": {...}}`` or the inner dict).
      action_size: A; actions are ``tanh(out[..., :A])``.
      example_obs: one unbatched observation (array or dict) fixing shapes/dtypes.
      output_size: the head width O >= A (default A).
    Returns:
      the path written.
    """
    if os.path.isdir(path):
        path = os.path.join(path, "policy.npz")
    spec, is_dict = obs_spec_of(example_obs)
    meta = {
        "format": FORMAT,
        "network": dataclasses.asdict(network),
        "action_size": int(action_size),
        "output_size": int(output_size or action_size),
        "obs_spec": spec,
        "dict_obs": is_dict,
    }
    arrays = {PARAM_PREFIX + k: v for k, v in flatten_params(params).items()}
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    path = path if path.endswith(".npz") else path + ".npz"
    with atomic_open(path, "wb") as f:  # a reader never sees half a policy.npz
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
    return path
