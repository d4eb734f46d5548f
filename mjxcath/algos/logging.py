"""Progress callbacks ``progress_fn(step, metrics)`` for the learners.

``step`` is the number of environment steps so far (summed over parallel envs); ``metrics`` maps names with
``train/*`` or ``eval/*`` prefixes to floats. Callbacks:
  * ``ProgressBar``: a tqdm bar over env steps with env-steps/s, ETA and a few chosen metrics;
  * ``CSVLogger``: one row per call in ``<run_dir>/progress.csv`` (columns grow as new keys appear);
  * ``TensorBoardLogger``: scalars in ``<run_dir>/tb`` via tensorboardX;
  * ``make_progress_fn``: all of them combined.

Each has ``begin(step)``, which the training loop calls once before the first report with the env step the run
starts or resumes from: the file loggers drop what they hold after it (a run killed after its last checkpoint
logged steps its resume logs again), so ``progress.csv`` and TensorBoard hold each step once, in order.
"""

from __future__ import annotations

import csv
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from mjxcath.fileio import atomic_open

ProgressFn = Callable[[int, Mapping[str, Any]], None]


def to_floats(metrics: Mapping[str, Any]) -> dict[str, float]:
    """Metrics as plain Python floats (device arrays are fetched; non-scalars dropped)."""
    out = {}
    for k, v in metrics.items():
        a = np.asarray(v)
        if a.size == 1:
            out[k] = float(a.reshape(()))
    return out


class ProgressBar:
    """tqdm progress bar over env steps; shows env-steps/s, ETA and the ``show`` metrics in the postfix (a
    metric appears once it has a finite value: never ``nan``)."""

    def __init__(
        self,
        total_steps: int,
        initial_step: int = 0,
        show: Sequence[str] = ("train/episode_reward", "eval/episode_reward", "eval/success_rate"),
        disable: bool = False,
    ) -> None:
        from tqdm.auto import tqdm

        self._bar = tqdm(
            total=total_steps, initial=initial_step, unit="step", unit_scale=True, disable=disable
        )
        self._last = initial_step
        self._show = tuple(show)
        self._post: dict[str, str] = {}

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        vals = to_floats(metrics)
        for k in self._show:
            # NaN = not measured yet (no episode ended since the last report): keep the last value shown, if any
            if k in vals and math.isfinite(vals[k]):
                self._post[k.split("/", 1)[-1] if k.startswith("train/") else k] = f"{vals[k]:.3g}"
        if self._post:
            self._bar.set_postfix(self._post, refresh=False)
        self._bar.update(max(0, step - self._last))
        self._last = step

    def begin(self, step: int) -> None:
        """Start the bar at ``step``."""
        self._bar.n = self._last = step
        self._bar.refresh()

    def close(self) -> None:
        """Close the bar."""
        self._bar.close()


class CSVLogger:
    """Appends one row per call to ``<run_dir>/progress.csv``; rewrites the header when new keys appear.

    A run that goes on in a directory with a ``progress.csv`` (a resume, or a restart after a kill before the first
    checkpoint) keeps only the rows up to the step it goes on from: ``begin(step)`` (or ``resume_step``) drops the
    later rows, logged by the interrupted process whose state was lost, since the run logs those steps again; and
    a row whose step is not after the last one drops the rows from that step on first, whoever calls. ``time``
    goes on from the last kept row: it is the training time behind each row across resumes (the time spent on the
    dropped rows, and between the interruption and the resume, is not counted)."""

    def __init__(self, run_dir: str, filename: str = "progress.csv", resume_step: int | None = None) -> None:
        os.makedirs(run_dir, exist_ok=True)
        self.path = os.path.join(run_dir, filename)
        self._rows: list[dict[str, float]] = []
        self._keys: list[str] = ["step", "time"]
        self._time0: float | None = None  # set by the first row this process logs (or begin)
        if os.path.exists(self.path):
            bad = 0
            with open(self.path, newline="") as f:
                reader = csv.DictReader(f)
                self._keys = list(reader.fieldnames or self._keys)
                for r in reader:
                    try:
                        row = {k: float(v) for k, v in r.items() if k is not None and v not in ("", None)}
                    except (TypeError, ValueError):  # a row cut short by a kill mid-append
                        bad += 1
                        continue
                    if "step" in row:
                        self._rows.append(row)
                    else:
                        bad += 1
            if bad:
                print(f"warning: {self.path}: dropped {bad} unreadable row(s)", file=sys.stderr)
                self._rewrite()
            if resume_step is not None:
                self._drop_after(resume_step)
        self._t0 = time.time()

    def _drop_after(self, step: float) -> None:
        """Keep the rows with ``step <= step``; the time goes on from the last of them."""
        kept = [r for r in self._rows if r.get("step", 0.0) <= step]
        self._time0 = max((r.get("time", 0.0) for r in kept), default=0.0)
        if len(kept) != len(self._rows):
            self._rows = kept
            self._rewrite()

    def begin(self, step: int) -> None:
        """The run goes on from ``step``: drop the rows after it."""
        self._drop_after(step)

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        if self._rows and step <= self._rows[-1].get("step", -math.inf):
            self._drop_after(step - 1)  # a step logged again: the later state it came from was lost
        if self._time0 is None:
            self._time0 = max((r.get("time", 0.0) for r in self._rows), default=0.0)
        row = {"step": float(step), "time": self._time0 + time.time() - self._t0, **to_floats(metrics)}
        new = [k for k in row if k not in self._keys]
        self._rows.append(row)
        if new:
            self._keys += new
            self._rewrite()
        else:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, self._keys).writerow(row)

    def _rewrite(self) -> None:
        with atomic_open(self.path, newline="") as f:
            w = csv.DictWriter(f, self._keys)
            w.writeheader()
            w.writerows(self._rows)

    def close(self) -> None:
        """Nothing to flush (rows are written immediately)."""


class TensorBoardLogger:
    """Scalars to ``<run_dir>/tb`` with tensorboardX (x axis = env steps).

    A run that goes on where event files exist opens its writer with ``purge_step``: TensorBoard hides the earlier
    files' events from that step on, so the steps a resumed run logs again are shown once. The purge step is the
    step after ``begin(step)``'s, or else the first step logged."""

    def __init__(self, run_dir: str) -> None:
        self.directory = os.path.join(run_dir, "tb")
        self._writer: Any = None

    def _open(self, purge_step: int) -> None:
        from tensorboardX import SummaryWriter

        had_events = os.path.isdir(self.directory) and any(
            n.startswith("events.") for n in os.listdir(self.directory)
        )
        # TensorBoard reads a folder's event files in name order, and tensorboardX names them by the second: a
        # suffix in nanoseconds keeps two writers of one second apart and in order
        self._writer = SummaryWriter(
            self.directory,
            purge_step=purge_step if had_events else None,
            filename_suffix=f".{time.time_ns()}",
        )

    def begin(self, step: int) -> None:
        """The run goes on from ``step``: events logged after it before are purged."""
        if self._writer is None:
            self._open(step + 1)

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        if self._writer is None:
            self._open(step)
        for k, v in to_floats(metrics).items():
            if math.isfinite(v):  # NaN = not measured yet (e.g. no episode ended); the CSV keeps it
                self._writer.add_scalar(k, v, step)
        self._writer.flush()

    def close(self) -> None:
        """Close the event file."""
        if self._writer is not None:
            self._writer.close()


class MultiProgress:
    """Calls several progress callbacks in order; ``close`` closes those that have it."""

    def __init__(self, fns: Sequence[ProgressFn]) -> None:
        self.fns = list(fns)

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        for fn in self.fns:
            fn(step, metrics)

    def begin(self, step: int) -> None:
        """``begin(step)`` of the callbacks that have it."""
        for fn in self.fns:
            begin = getattr(fn, "begin", None)
            if begin is not None:
                begin(step)

    def close(self) -> None:
        """Close all callbacks."""
        for fn in self.fns:
            close = getattr(fn, "close", None)
            if close is not None:
                close()


def make_progress_fn(
    run_dir: str | None,
    total_steps: int,
    initial_step: int = 0,
    progress_bar: bool = True,
    tensorboard: bool = True,
    csv_log: bool = True,
) -> MultiProgress:
    """tqdm bar + CSV + TensorBoard logging into ``run_dir`` (file loggers skipped when run_dir is None).

    ``initial_step > 0``: a resume from the checkpoint at that step (see ``CSVLogger``'s ``resume_step``)."""
    fns: list[ProgressFn] = [ProgressBar(total_steps, initial_step, disable=not progress_bar)]
    if run_dir is not None:
        if csv_log:
            fns.append(CSVLogger(run_dir, resume_step=initial_step if initial_step > 0 else None))
        if tensorboard:
            fns.append(TensorBoardLogger(run_dir))
    return MultiProgress(fns)
