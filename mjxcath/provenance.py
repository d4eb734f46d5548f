"""Provenance of a measurement: the commit, library versions, GPU and command line a figure came from."""

from __future__ import annotations

import datetime
import json
import os
import shlex
import subprocess
import sys
from importlib import metadata

from mjxcath.fileio import atomic_open


def commit() -> str:
    """``$MJXCATH_COMMIT`` when set (a source copy without ``.git`` on a GPU host), else the short commit of the
    checkout holding this package (``+dirty`` with uncommitted changes to tracked files), else ``unknown``."""
    if os.environ.get("MJXCATH_COMMIT"):
        return os.environ["MJXCATH_COMMIT"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True, cwd=root
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, cwd=root
        )
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def versions(
    packages: tuple[str, ...] = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "warp-lang"),
) -> dict[str, str]:
    """Installed version of each distribution (``missing`` when not installed)."""
    out = {}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def versions_text(packages: tuple[str, ...] | None = None) -> str:
    """``versions()`` as one line: ``jax 0.11.2, jaxlib 0.11.2, ...``."""
    found = versions() if packages is None else versions(packages)
    return ", ".join(f"{k} {v}" for k, v in found.items())


def jax_device() -> str:
    """JAX's first device and backend, e.g. ``NVIDIA H200 (gpu)`` or ``cpu (cpu)``."""
    import jax

    return f"{jax.devices()[0].device_kind} ({jax.default_backend()})"


def gpus() -> list[str]:
    """``name, memory, driver`` of each NVIDIA GPU as ``nvidia-smi`` reports it; empty without one."""
    try:
        out = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        return []
    return [line.strip() for line in out.stdout.splitlines() if line.strip()]


def command_line(argv: list[str] | None = None) -> str:
    """The command that ran, as a shell line (``python script args...``)."""
    args = sys.argv if argv is None else argv
    return "python " + " ".join(shlex.quote(a) for a in args)


PROVENANCE_FILE = "provenance.json"


def record_start(run_dir: str, argv: list[str], step: int) -> str:
    """Append this start of a training run (fresh or resumed at env step ``step``) to
    ``<run_dir>/provenance.json``: UTC time, command line, commit, library versions, JAX device and GPUs. Returns
    the path. Every start is kept, so a run resumed on another machine or commit says so."""
    path = os.path.join(run_dir, PROVENANCE_FILE)
    starts: list[dict] = []
    if os.path.exists(path):
        try:
            with open(path) as f:
                starts = list(json.load(f).get("starts", []))
        except (OSError, ValueError, AttributeError):
            starts = []  # a damaged record is replaced, never a reason to stop a run
    starts.append(
        {
            "utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "from_step": int(step),
            "command": "mjxcath-train " + " ".join(shlex.quote(a) for a in argv),
            "commit": commit(),
            "versions": versions(),
            "device": jax_device(),
            "gpus": gpus(),
            "cpus": os.cpu_count(),
        }
    )
    with atomic_open(path) as f:
        json.dump({"starts": starts}, f, indent=1)
    return path
