"""Checkpoints of a full training state (orbax) with the frozen config saved beside them as JSON.

Layout of a run directory::

    runs/<name>/config.json            # {"algo": ..., "config": {...}, "loop": {...}, ...} of the run
    runs/<name>/checkpoints/<step>/    # orbax StandardSave of the whole training-state pytree

Orbax writes each checkpoint to a temporary folder and renames it when complete, so a run killed mid-save
(SIGKILL) leaves only complete checkpoints behind (and a temporary folder, removed when training goes on);
``latest_checkpoint`` returns the newest complete one. A checkpoint damaged afterwards (a truncated file, a disk
error) is skipped on restore for the newest one that reads back whole (``Checkpointer.restore``).
Training states must be pytrees of arrays (use raw ``uint32`` PRNG keys, not typed keys).
"""

from __future__ import annotations

import dataclasses
import gc
import json
import logging
import os
import sys
import types
import typing
from collections.abc import Callable
from typing import Any, TypeVar

import jax
import numpy as np
import orbax.checkpoint as ocp

from mjxcath.fileio import atomic_open

T = TypeVar("T")
CONFIG_FILE = "config.json"
CHECKPOINT_DIR = "checkpoints"
#: Where a training run moves checkpoints that cannot be read (``checkpoints.corrupt/<step>``).
CORRUPT_SUFFIX = ".corrupt"


def config_to_dict(config: Any) -> dict[str, Any]:
    """A (nested) dataclass config as a JSON-able dict (tuples become lists)."""
    return dataclasses.asdict(config)


def config_from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Rebuild a (nested, frozen) dataclass config from ``config_to_dict`` output; unknown keys raise."""
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields in saved config: {sorted(unknown)}")
    for name, value in data.items():
        hint = hints[name]
        origin = typing.get_origin(hint)
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = config_from_dict(hint, value)  # type: ignore[arg-type]
        elif (origin is tuple or hint is tuple) and isinstance(value, list):
            value = tuple(value)
        elif origin in (typing.Union, types.UnionType) and isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def _read_json(path: str) -> dict[str, Any]:
    with open(path) as f:
        return json.load(f)


def save_config(run_dir: str, config: Any, algo: str, loop: Any = None) -> str:
    """Record ``{"algo": algo, "config": {...}}`` (and ``"loop"``) in ``<run_dir>/config.json``, keeping the
    file's other entries (the CLI records the env and probe there too); returns its path."""
    os.makedirs(run_dir, exist_ok=True)
    path = os.path.join(run_dir, CONFIG_FILE)
    data = _read_json(path) if os.path.exists(path) else {}
    data.update({"algo": algo, "config": config_to_dict(config)})
    if loop is not None:
        data["loop"] = config_to_dict(loop)
    with atomic_open(path) as f:
        json.dump(data, f, indent=2, sort_keys=True)
    return path


#: Fields that configs written before the loop/algorithm split held and that no config has any more.
STALE_FIELDS = ("num_timesteps", "num_eval_envs")


def split_configs(data: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(algorithm fields, loop fields)`` of a saved config: its ``config`` and ``loop`` entries, or for a run
    written before they were split, its ``config`` entry divided by the fields of ``LoopConfig``."""
    from mjxcath.algos.config import LoopConfig

    cfg = {k: v for k, v in data["config"].items() if k not in STALE_FIELDS}
    if "loop" in data:
        return cfg, data["loop"]
    names = {f.name for f in dataclasses.fields(LoopConfig)}
    return {k: v for k, v in cfg.items() if k not in names}, {k: v for k, v in cfg.items() if k in names}


def load_config(run_dir: str, cls: type[T] | None = None) -> tuple[str, T | dict[str, Any]]:
    """``(algo, config)`` from ``<run_dir>/config.json``: the algorithm's hyper-parameters as ``cls`` if given,
    else a dict."""
    data = _read_json(os.path.join(run_dir, CONFIG_FILE))
    cfg = split_configs(data)[0]
    return data["algo"], (config_from_dict(cls, cfg) if cls is not None else cfg)


def load_loop_config(run_dir: str) -> Any:
    """The ``LoopConfig`` recorded in ``<run_dir>/config.json``."""
    from mjxcath.algos.config import LoopConfig

    return config_from_dict(LoopConfig, split_configs(_read_json(os.path.join(run_dir, CONFIG_FILE)))[1])


def _leaf_key(i: int) -> str:
    return f"leaf{i:06d}"


def _nonempty_leaves(tree: Any) -> dict[str, Any]:
    """The pytree's leaves by position, without zero-size arrays (orbax cannot save those; physics data has
    several, e.g. ``act`` of a model without activations). Restoring takes them from the target."""
    return {_leaf_key(i): leaf for i, leaf in enumerate(jax.tree.leaves(tree)) if np.size(leaf) > 0}


def _top_field(path: tuple[Any, ...]) -> str | None:
    """The top-level field name of a leaf's key path (a dataclass attribute or a dict key)."""
    if not path:
        return None
    key = path[0]
    for attr in ("name", "key"):
        if hasattr(key, attr):
            return str(getattr(key, attr))
    return None


class CheckpointError(RuntimeError):
    """No checkpoint of a run could be restored (every candidate is named with the reason it was skipped)."""


def _closed_loop_callback(unraisable: Any) -> bool:
    """Whether an unraisable exception is a TensorStore read finishing after orbax closed its event loop."""
    exc = unraisable.exc_value
    return isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"


class _UnretrievedReadFilter(logging.Filter):
    """Drops asyncio's "... exception was never retrieved" records of failed TensorStore reads (their messages
    carry a ``tensorstore_spec``): the sibling reads of a checkpoint that failed to restore, printed as pages of
    JSON whenever they are garbage-collected, at exit too. Every other asyncio record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        unretrieved = "exception was never retrieved" in str(record.msg)
        return not (unretrieved and exc is not None and "tensorstore_spec" in str(exc))


def _install_read_failure_filters() -> None:
    """From now on, keep the side effects of failed checkpoint reads quiet (once per process): drop
    ``_closed_loop_callback`` exceptions from ``sys.unraisablehook`` (reads that finish in TensorStore's threads
    after the failure) and ``_UnretrievedReadFilter``'s records from asyncio's logger."""
    log = logging.getLogger("asyncio")
    if not any(isinstance(f, _UnretrievedReadFilter) for f in log.filters):
        log.addFilter(_UnretrievedReadFilter())
    previous = sys.unraisablehook
    if getattr(previous, "_mjxcath_filter", False):
        return

    def hook(unraisable: Any) -> None:
        if not _closed_loop_callback(unraisable):
            previous(unraisable)

    hook._mjxcath_filter = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def _reason(exc: BaseException) -> str:
    """A one-line account of why a checkpoint could not be read (orbax/TensorStore messages run to pages)."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:200]}{'...' if len(text) > 200 else ''}"


#: Phrases of orbax's errors for a checkpoint that reads fine but holds a training state of another layout than
#: the target's (other fields, other shapes: another mjxcath version or another config), not a damaged one.
LAYOUT_MISMATCH = ("tree structures do not match", "Requested shape")


def _layout_mismatch(exc: BaseException) -> bool:
    """Whether ``exc`` says the checkpoint holds another layout (left in place) rather than damaged files."""
    text = " ".join(str(exc).split())
    return any(phrase in text for phrase in LAYOUT_MISMATCH)


class Checkpointer:
    """Saves/restores a training-state pytree under ``<run_dir>/checkpoints/<step>``.

    ``writable=False`` opens the checkpoints only to read them (export, evaluation): nothing is cleaned up or
    moved. A writable one (training) removes the temporary folders of saves that a kill interrupted."""

    def __init__(self, run_dir: str, max_to_keep: int | None = 3, writable: bool = True) -> None:
        self.directory = os.path.abspath(os.path.join(run_dir, CHECKPOINT_DIR))
        self.corrupt_directory = self.directory + CORRUPT_SUFFIX
        self.writable = writable
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=writable, cleanup_tmp_directories=writable
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options)
        self._partial: ocp.CheckpointManager | None = None

    def save(self, step: int, state: Any, wait: bool = True) -> None:
        """Save ``state`` as checkpoint ``step`` (blocks until written when ``wait``)."""
        self._manager.save(int(step), args=ocp.args.StandardSave(_nonempty_leaves(state)), force=True)
        if wait:
            self._manager.wait_until_finished()

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step, or None."""
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        """Steps of the complete checkpoints, oldest first."""
        return sorted(self._manager.all_steps())

    def _restore_step(self, target: Any, step: int, skip: tuple[str, ...] = ()) -> Any:
        leaves, treedef = jax.tree.flatten(target)
        wanted = _nonempty_leaves(target)
        if skip:
            paths = jax.tree_util.tree_flatten_with_path(target)[0]
            dropped = {_leaf_key(i) for i, (path, _) in enumerate(paths) if _top_field(path) in skip}
            wanted = {k: v for k, v in wanted.items() if k not in dropped}
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, wanted)
        _install_read_failure_filters()  # before: a failed read's siblings may finish while it raises
        try:
            if skip:  # a subset of the saved leaves: the plain PyTree handler reads it (partial_restore)
                saved = self._partial_manager().restore(
                    int(step),
                    args=ocp.args.PyTreeRestore(
                        abstract,
                        restore_args=ocp.checkpoint_utils.construct_restore_args(abstract),
                        partial_restore=True,
                    ),
                )
            else:
                saved = self._manager.restore(int(step), args=ocp.args.StandardRestore(abstract))
        except Exception:
            gc.collect()  # the failed sibling reads now (their records are filtered), not at a random later point
            raise
        return jax.tree.unflatten(treedef, [saved.get(_leaf_key(i), leaf) for i, leaf in enumerate(leaves)])

    def _partial_manager(self) -> ocp.CheckpointManager:
        """A read-only manager whose handler restores a subset of a checkpoint's leaves."""
        if self._partial is None:
            options = ocp.CheckpointManagerOptions(create=False, cleanup_tmp_directories=False)
            self._partial = ocp.CheckpointManager(
                self.directory, options=options, item_handlers=ocp.PyTreeCheckpointHandler()
            )
        return self._partial

    def restore(
        self,
        target: Any,
        step: int | None = None,
        log: Callable[[str], None] | None = None,
        skip: tuple[str, ...] = (),
    ) -> Any:
        """Restore checkpoint ``step`` into the structure/dtypes/shardings of ``target``.

        ``skip`` names top-level fields of ``target`` (attributes of a dataclass state, keys of a dict) that
        are not read: their leaves come back as ``target``'s own, whatever shapes the checkpoint holds there
        (a training state restored for its parameters on an env batch of another size).

        ``step=None``: the newest checkpoint that reads back whole. A newer one that does not (truncated or
        corrupt files) is skipped with a message through ``log`` (default: stderr) naming it and why; a writable
        ``Checkpointer`` moves it to ``checkpoints.corrupt/<step>``, so the run saves that step afresh and the
        broken one stays for inspection. One that holds a state of another layout than ``target`` (other fields
        or shapes: ``LAYOUT_MISMATCH``) is skipped too but left in place: it is not damaged, the code or config
        reading it differs. ``CheckpointError`` when no checkpoint can be restored."""
        log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        steps = self.all_steps()
        if step is not None:
            if int(step) not in steps:
                raise CheckpointError(
                    f"no checkpoint {step} in {self.directory}; checkpoints: {steps or 'none'}"
                )
            try:
                return self._restore_step(target, int(step), skip)
            except Exception as exc:  # noqa: BLE001 (orbax/TensorStore raise bare Exceptions)
                raise CheckpointError(
                    f"checkpoint {step} in {self.directory} cannot be read: {_reason(exc)}"
                ) from exc
        if not steps:
            raise CheckpointError(f"no checkpoint in {self.directory}")
        skipped: list[str] = []
        layout = False
        for s in reversed(steps):
            try:
                restored = self._restore_step(target, s, skip)
            except Exception as exc:  # noqa: BLE001
                where = os.path.join(self.directory, str(s))
                if _layout_mismatch(exc):
                    note = (
                        f"skipped checkpoint {s} ({where}): it holds a training state of another layout than "
                        f"this run's ({_reason(exc)}); left in place"
                    )
                    layout = True
                else:
                    note = f"skipped checkpoint {s} ({where}): it cannot be read ({_reason(exc)})"
                    if self.writable:
                        note += "; moved to " + self._quarantine(s)
                log(f"warning: {note}")
                skipped.append(f"{s}: {_reason(exc)}")
                continue
            if skipped:
                log(f"restored checkpoint {s}, the newest one that reads back whole")
            return restored
        hint = (
            " (a training state of another layout: written by another version of mjxcath or under another config;"
            " the run's provenance.json names the commit that wrote it, which can resume it)"
            if layout
            else ""
        )
        raise CheckpointError(f"no checkpoint in {self.directory} can be read{hint}: " + "; ".join(skipped))

    def _quarantine(self, step: int) -> str:
        """Move checkpoint ``step`` out of the manager's folder (to ``checkpoints.corrupt/``); returns where."""
        os.makedirs(self.corrupt_directory, exist_ok=True)
        dest = os.path.join(self.corrupt_directory, str(step))
        n = 1
        while os.path.exists(dest):
            dest = os.path.join(self.corrupt_directory, f"{step}.{n}")
            n += 1
        os.replace(os.path.join(self.directory, str(step)), dest)
        self._manager.reload()
        return dest

    def close(self) -> None:
        """Wait for pending saves and release the manager."""
        self._manager.wait_until_finished()
        self._manager.close()
        if self._partial is not None:
            self._partial.close()


def latest_checkpoint(run_dir: str) -> int | None:
    """Step of the newest complete checkpoint in ``run_dir`` (None if there is none)."""
    directory = os.path.join(run_dir, CHECKPOINT_DIR)
    if not os.path.isdir(directory):
        return None
    steps = [int(d) for d in os.listdir(directory) if d.isdigit()]
    return max(steps) if steps else None


def restore_checkpoint(run_dir: str, target: Any, step: int | None = None, skip: tuple[str, ...] = ()) -> Any:
    """Restore checkpoint ``step`` (default: the newest that reads back whole, see ``Checkpointer.restore``) of
    ``run_dir`` into the structure of ``target``, leaving out the top-level fields ``skip``; nothing in the run
    directory is changed."""
    if not os.path.isdir(os.path.join(run_dir, CHECKPOINT_DIR)):
        raise CheckpointError(f"{run_dir} has no {CHECKPOINT_DIR}/ folder: no checkpoint to restore")
    ckpt = Checkpointer(run_dir, max_to_keep=None, writable=False)
    try:
        return ckpt.restore(target, step, skip=skip)
    finally:
        ckpt.close()
