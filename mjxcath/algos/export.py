"""Export a deterministic ``mjxcath.algos.networks.PolicyNetwork`` to ``policy.npz`` (format:
``mjxcath.policy_file``), for ``mjxcath.numpy_policy.NumpyPolicy`` and ``mjxcath.eval.load_policy``."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from mjxcath.algos.networks import NetworkConfig, obs_leaves
from mjxcath.policy_file import write_policy


def obs_spec_of(example_obs: Any) -> tuple[dict[str, dict[str, Any]], bool]:
    """``({key: {"shape": [...], "dtype": str}}, is_dict)`` of ONE unbatched observation (arrays or
    ``jax.ShapeDtypeStruct`` leaves)."""
    spec = {
        k: {
            "shape": [int(d) for d in np.shape(v)],
            "dtype": str(np.dtype(v.dtype if hasattr(v, "dtype") else type(v))),
        }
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
    env: dict[str, Any] | None = None,
) -> str:
    """Write ``policy.npz`` for a ``PolicyNetwork(network, output_size)`` with ``params``.

    Args:
      path: file to write (``.npz`` appended if missing) or a directory (``<dir>/policy.npz``).
      network: the policy's architecture.
      params: the policy's flax params (``{"params": {...}}`` or the inner dict).
      action_size: A; actions are ``tanh(out[..., :A])``.
      example_obs: one unbatched observation (array or dict; ``acting.example_obs(env)``) fixing shapes/dtypes.
      output_size: the head width O >= A (default A).
      env: the env config the policy was trained on (JSON-able), recorded in the file's meta.
    Returns:
      the path written.
    """
    if network.obs_keys and isinstance(example_obs, dict):  # the policy reads only these keys
        example_obs = {k: example_obs[k] for k in network.obs_keys}
    spec, is_dict = obs_spec_of(example_obs)
    meta = {
        "network": dataclasses.asdict(network),
        "action_size": int(action_size),
        "output_size": int(output_size or action_size),
        "obs_spec": spec,
        "dict_obs": is_dict,
    }
    if env is not None:
        meta["env"] = env
    return write_policy(path, meta, jax.device_get(params))
