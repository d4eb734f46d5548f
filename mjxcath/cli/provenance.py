"""Provenance of a measurement: the commit being run."""

from __future__ import annotations

import os
import subprocess


def commit() -> str:
    """Short commit of the working tree (``+dirty`` with uncommitted changes to tracked files).

    A copy without ``.git`` (e.g. a source archive unpacked on a GPU host) reports ``$MJXCATH_COMMIT`` when it is set,
    else ``unknown``.
    """
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
        )
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return os.environ.get("MJXCATH_COMMIT", "unknown")
