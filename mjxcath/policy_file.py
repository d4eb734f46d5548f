"""The ``policy.npz`` file format (``mjxcath-policy-v1``), with NumPy alone.

A policy file holds a deterministic policy network ``tanh(PolicyNetwork(obs)[..., :action_size])``:
  * ``meta``: a JSON string ``{"format", "network": NetworkConfig fields, "action_size", "output_size",
    "obs_spec": {key: {"shape", "dtype"}}, "dict_obs": bool}`` and, for navigation policies, ``"env"`` (the
    env config it was trained on, so evaluation can rebuild the same physics);
  * ``p/<module path>/<param>``: float32 arrays of the flax params (``p/encoder/cnn_obs/conv_0/kernel``, ...).
The action is ``tanh(policy_out[..., :action_size])`` (DDPG's actor; PPO's deterministic action tanh(mean)).

Writers: ``mjxcath.algos.export``; readers: ``mjxcath.numpy_policy.NumpyPolicy`` (NumPy only) and
``mjxcath.eval.policy.load_policy`` (JAX).
"""

from __future__ import annotations

import json
import os
import zipfile
from typing import Any

import numpy as np

from mjxcath.fileio import atomic_open

FORMAT = "mjxcath-policy-v1"
PARAM_PREFIX = "p/"
#: Entries every policy's meta record has.
REQUIRED_META = ("network", "action_size", "output_size", "obs_spec")


class PolicyFileError(ValueError):
    """A file that is not a readable ``mjxcath-policy-v1`` policy, or params that must not be written as one
    (non-finite)."""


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
            out[path] = np.asarray(value, dtype=np.float32)
    return out


def unflatten_params(flat: dict[str, np.ndarray]) -> dict[str, Any]:
    """``{"a/b/kernel": x}`` -> ``{"params": {"a": {"b": {"kernel": x}}}}`` (inverse of ``flatten_params``)."""
    root: dict[str, Any] = {}
    for path, value in flat.items():
        node = root
        *parents, leaf = path.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return {"params": root}


def write_policy(path: str, meta: dict[str, Any], params: Any) -> str:
    """Write ``meta`` (its ``format`` set here) and the params atomically; ``path`` may be a directory
    (``<dir>/policy.npz``). Returns the path written. Non-finite params are refused (``PolicyFileError``) and the
    file, if any, is left as it was."""
    if os.path.isdir(path):
        path = os.path.join(path, "policy.npz")
    path = path if path.endswith(".npz") else path + ".npz"
    arrays = {PARAM_PREFIX + k: v for k, v in flatten_params(params).items()}
    bad = [k[len(PARAM_PREFIX) :] for k, v in arrays.items() if not np.all(np.isfinite(v))]
    if bad:
        raise PolicyFileError(
            f"refusing to write {path}: non-finite parameters in {', '.join(bad[:3])}"
            + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
        )
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_open(path, "wb") as f:  # a reader never sees half a policy.npz
        np.savez(f, meta=np.array(json.dumps({**meta, "format": FORMAT})), **arrays)
    return path


def read_policy(path: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(meta, {param path: float32 array})`` of a policy file; ``PolicyFileError`` names what is wrong (no such
    file, not an npz, no or a foreign meta record, missing meta entries, no or non-finite parameters)."""
    if not os.path.isfile(path):
        raise PolicyFileError(
            f"{path}: no such policy file (expected a policy.npz written by mjxcath-export)"
        )
    if not zipfile.is_zipfile(path):
        raise PolicyFileError(
            f"{path}: not an npz archive (a policy.npz is a zip of arrays); damaged or another file"
        )
    try:
        with np.load(path, allow_pickle=False) as f:
            if "meta" not in f.files:
                raise PolicyFileError(f"{path}: not an {FORMAT} file (no 'meta' record)")
            meta: dict[str, Any] = json.loads(str(f["meta"]))
            flat = {
                k[len(PARAM_PREFIX) :]: f[k].astype(np.float32) for k in f.files if k.startswith(PARAM_PREFIX)
            }
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        if isinstance(e, PolicyFileError):
            raise
        raise PolicyFileError(f"{path}: not a readable policy file ({type(e).__name__}: {e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise PolicyFileError(f"{path}: not an {FORMAT} file (format {found!r})")
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise PolicyFileError(f"{path}: its meta record lacks {missing}: not a policy mjxcath-export wrote")
    if not flat:
        raise PolicyFileError(f"{path}: holds no parameters")
    bad = [k for k, v in flat.items() if not np.all(np.isfinite(v))]
    if bad:
        raise PolicyFileError(f"{path}: non-finite parameters in {', '.join(bad[:3])}")
    return meta, flat


def read_meta(path: str) -> dict[str, Any]:
    """The ``meta`` record of a policy file (format, network, action/output sizes, obs spec, env)."""
    return read_policy(path)[0]


def has_distribution(meta: dict[str, Any]) -> bool:
    """Whether a policy holds an action distribution: output ``[loc, std_raw]`` (``output_size == 2 A``, PPO's
    export), not a deterministic actor alone (``output_size == A``, DDPG's)."""
    return int(meta["output_size"]) == 2 * int(meta["action_size"])


def obs_type_of(meta: dict[str, Any]) -> str:
    """The ``navigate`` env's ``obs_type`` a policy was exported for: ``"both"`` (a dict with image and state),
    ``"pixels"`` (one HWC image, or a dict of image and proprioception) or ``"state"`` (one vector)."""
    if meta.get("dict_obs"):
        return "both" if "state" in meta["obs_spec"] else "pixels"
    return "pixels" if len(next(iter(meta["obs_spec"].values()))["shape"]) == 3 else "state"
