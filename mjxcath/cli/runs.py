"""Run directories as the entry points write and read them.

Layout of ``runs/<name>/``::

    config.json     # {"algo": "ddpg", "config": {hyper-parameters}, "loop": {LoopConfig},
                    #  "env": {NavConfig} | null, "probe": "bandit" | null}: the whole config tree of the run
    checkpoints/    # orbax checkpoints of the full training state (mjxcath.algos.checkpoint)
    policy.npz      # the deterministic policy (mjxcath.policy_file), with the NavConfig in its meta
    progress.csv    # one row per logged interval: step, time, train/*, eval/* (read_progress, by_step)
    tb/, eval.json, eval.md

Runs written before the config tree kept the env settings in ``run_args.json`` (``env``, ``phantom``,
``target``, ``obs_type``, ``env_kw``) and the run settings inside ``config``; ``read_run`` reads both forms.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from typing import Any

from mjxcath.algos.checkpoint import CONFIG_FILE, config_from_dict, split_configs
from mjxcath.fileio import atomic_open

LEGACY_ENV_FILE = "run_args.json"
PROGRESS_FILE = "progress.csv"
EVAL_KEY = "eval/success_rate"
"""The column every evaluation row of a progress.csv fills (the trainer's in-training evaluations)."""


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """What a run directory says about its run (plain JSON values; ``env`` is a NavConfig as a dict)."""

    algo: str
    """Algorithm name (``ddpg``, ``ppo``)."""
    config: dict[str, Any]
    """The algorithm's hyper-parameters."""
    loop: dict[str, Any]
    """The ``LoopConfig`` fields."""
    env: dict[str, Any] | None
    """The navigation env's ``NavConfig`` fields (None for a probe run)."""
    probe: str | None
    """The probe env trained on instead of the navigation env, if any."""

    @property
    def env_label(self) -> dict[str, Any]:
        """The env settings that tell runs apart (the probe, or the NavConfig without ``num_envs``)."""
        if self.probe is not None:
            return {"probe": self.probe}
        return {k: v for k, v in (self.env or {}).items() if k != "num_envs"}

    def nav_config(self) -> Any:
        """The run's ``NavConfig``: the recorded one, or, for a probe run (none recorded), the training default,
        whose observation type then shapes an image probe (``nav_config_from``)."""
        return nav_config_from(self.env)


def nav_config_from(env: dict[str, Any] | None) -> Any:
    """The ``NavConfig`` of recorded env fields (a run's ``config.json``, a policy's or demonstrations' meta), or
    the training default ``NavConfig()`` (``mjxcath.cli.train.TRAIN_ENV``) where none is recorded. Raises
    TypeError / ValueError for fields that do not make a NavConfig."""
    from mjxcath.envs import NavConfig

    return NavConfig() if env is None else config_from_dict(NavConfig, env)


def legacy_env(run_args: dict[str, Any]) -> tuple[dict[str, Any] | None, str | None]:
    """``(NavConfig fields, probe)`` of an old ``run_args.json`` (its ``env_kw`` were NavConfig fields)."""
    name = run_args.get("env", "navigate")
    if name != "navigate":
        return None, name
    env = {k: run_args[k] for k in ("phantom", "target", "obs_type") if k in run_args}
    return {**env, **run_args.get("env_kw", {})}, None


def read_run(run_dir: str) -> RunRecord:
    """The ``RunRecord`` of ``run_dir`` (its ``config.json``; ``run_args.json`` for an older run)."""
    path = os.path.join(run_dir, CONFIG_FILE)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir} has no {CONFIG_FILE}: not a run directory")
    with open(path) as f:
        data = json.load(f)
    config, loop = split_configs(data)
    if "env" in data or "probe" in data:
        env, probe = data.get("env"), data.get("probe")
    else:
        legacy = os.path.join(run_dir, LEGACY_ENV_FILE)
        env, probe = (None, None)
        if os.path.exists(legacy):
            with open(legacy) as f:
                env, probe = legacy_env(json.load(f))
    return RunRecord(data["algo"], config, loop, env, probe)


def write_run(run_dir: str, record: RunRecord) -> str:
    """Write ``<run_dir>/config.json`` from ``record`` (atomically); returns its path."""
    os.makedirs(run_dir, exist_ok=True)
    path = os.path.join(run_dir, CONFIG_FILE)
    data = {"algo": record.algo, "config": record.config, "loop": record.loop, "env": record.env}
    data["probe"] = record.probe
    with atomic_open(path) as f:
        json.dump(data, f, indent=2, sort_keys=True)
    return path


def env_of_eval(result: dict[str, Any]) -> dict[str, Any] | None:
    """The env label (``RunRecord.env_label``) an ``eval.json`` was made with (older ones: ``run_args``)."""
    if "env_label" in result:
        return result["env_label"]
    if "run_args" in result:
        env, probe = legacy_env(result["run_args"])
        return RunRecord("", {}, {}, env, probe).env_label
    return None


def make_env(env: Any, probe: str | None, num_envs: int, training: bool = False) -> Any:
    """The env of a run: ``probe`` (``mjxcath.envs.probes``) if given, else the navigation env of ``env`` (a
    ``NavConfig``) sized for ``num_envs`` parallel copies (``training``: the training env, with its own episode
    cap and staggered starts). A pixel ``imageprobe`` when ``env.obs_type`` is ``pixels``, a ``{"pixels",
    "state"}`` one when it is ``both``."""
    if probe is not None:
        from mjxcath.envs.probes import make_probe

        if probe == "imageprobe":
            return make_probe(
                probe, obs_type="dict" if getattr(env, "obs_type", None) == "both" else "pixels"
            )
        return make_probe(probe)
    from mjxcath.envs import CatheterNavigation

    return CatheterNavigation(dataclasses.replace(env, num_envs=num_envs), training=training)


def read_progress(path: str) -> list[dict[str, str]]:
    """The rows of a progress.csv as written (strings; an empty cell is a column not logged in that row). ``path``:
    the file, or a run directory holding one."""
    if os.path.isdir(path):
        path = os.path.join(path, PROGRESS_FILE)
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def number(value: str | None) -> float:
    """A progress.csv cell as a float (NaN for an empty cell)."""
    return float(value) if value not in ("", None) else math.nan


def by_step(rows: list[dict[str, str]], key: str = EVAL_KEY) -> list[dict[str, str]]:
    """The rows (``read_progress``) with a finite ``key``, one per step, sorted by step: of a step logged more than
    once (a resumed run logs its resume step again) the last. The default ``key``: the evaluation rows."""
    last: dict[float, dict[str, str]] = {}
    for row in rows:
        if math.isfinite(number(row.get(key))):
            last[number(row["step"])] = row
    return [last[s] for s in sorted(last)]
