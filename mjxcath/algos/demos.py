"""Demonstrations: recorded episodes as ``acting.Transition`` rows, in one ``.npz`` per file.

A demonstration is what a replay buffer holds, time-major with one env column: leaves ``(T, 1, ...)`` of
``obs``, ``action``, ``reward``, ``done``, ``terminated``, ``next_obs`` (the true next observation, before any
reset), so ``replay.replay_insert`` takes it as it is. The file stores each leaf under its path
(``obs/pixels``, ``action``, ...) and a JSON ``meta`` (the env's ``NavConfig``, who or what made it).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from mjxcath.algos.acting import Transition

FIELDS = ("obs", "action", "reward", "done", "terminated", "next_obs")


def stack_steps(steps: Sequence[dict[str, Any]]) -> Transition:
    """Rows ``[{obs, action, reward, done, terminated, next_obs}, ...]`` of one env -> a ``Transition`` with
    leaves ``(T, 1, ...)``."""
    if not steps:
        raise ValueError("a demonstration needs at least one step")

    def col(key: str) -> Any:
        first = steps[0][key]
        if isinstance(first, dict):
            return {k: np.stack([np.asarray(s[key][k]) for s in steps])[:, None] for k in first}
        return np.stack([np.asarray(s[key]) for s in steps])[:, None]

    return Transition(
        obs=col("obs"),
        action=col("action").astype(np.float32),
        reward=col("reward").astype(np.float32),
        done=col("done").astype(np.float32),
        terminated=col("terminated").astype(np.float32),
        next_obs=col("next_obs"),
        extras={},
    )


def save_demo(path: str | os.PathLike, demo: Transition, meta: dict[str, Any] | None = None) -> str:
    """Write ``demo`` (leaves ``(T, 1, ...)``) and ``meta`` to ``path`` (``.npz``); returns the path."""
    arrays: dict[str, np.ndarray] = {}
    for name in FIELDS:
        value = getattr(demo, name)
        if isinstance(value, dict):
            arrays |= {f"{name}/{k}": np.asarray(v) for k, v in value.items()}
        else:
            arrays[name] = np.asarray(value)
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, meta=np.asarray(json.dumps(meta or {})), **arrays)
    os.replace(tmp, path)  # whole or not at all
    return path


def load_demo(path: str | os.PathLike) -> tuple[Transition, dict[str, Any]]:
    """``(demo, meta)`` of a file ``save_demo`` wrote."""
    with np.load(os.fspath(path)) as f:
        keys = set(f.files)
        missing = [n for n in FIELDS if n not in keys and not any(k.startswith(n + "/") for k in keys)]
        if missing or "meta" not in keys:
            raise ValueError(f"{path} is not a demonstration file: it lacks {missing or ['meta']}")
        meta = json.loads(str(f["meta"]))
        parts: dict[str, Any] = {}
        for name in FIELDS:
            if name in keys:
                parts[name] = f[name]
            else:
                parts[name] = {k.split("/", 1)[1]: f[k] for k in keys if k.startswith(name + "/")}
    return Transition(**parts, extras={}), meta
