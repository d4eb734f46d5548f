"""Optional dependencies: what the ``pyproject.toml`` extras install, and a clear ``ImportError`` naming the extra
when one is missing.

| extra | installs | needed by |
|---|---|---|
| ``media`` | imageio, matplotlib | ``mjxcath-eval --media`` (filmstrips, GIFs), ``mjxcath.eval.media``, ``scripts/plot_training.py``, ``scripts/show_phantom.py``, ``scripts/scripted_bca.py`` |
| ``render-compare`` | opencv-python-headless, imageio | ``scripts/render_compare.py`` |
| ``tensorboard`` | tensorboard | viewing a run's ``tb/`` folder (``tensorboard --logdir runs``); nothing imports it |
| ``gymnasium`` | gymnasium | ``mjxcath.adapters.gymnasium`` |
| ``playground`` | playground (MuJoCo Playground) | ``mjxcath.adapters.playground`` |
| ``warp`` | mujoco-warp | the standalone MuJoCo Warp package (MJX vendors its own copy) |
| ``test`` | pytest, pytest-xdist, ruff, packaging, skrl and the ``media``, ``gymnasium``, ``playground`` extras | the test suite |
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

#: Import name -> (distribution, the extra that installs it).
OPTIONAL: dict[str, tuple[str, str]] = {
    "imageio": ("imageio", "media"),
    "matplotlib": ("matplotlib", "media"),
    "cv2": ("opencv-python-headless", "render-compare"),
    "gymnasium": ("gymnasium", "gymnasium"),
    "mujoco_playground": ("playground", "playground"),
}


def missing_message(module: str, purpose: str) -> str:
    """What to install for ``module`` (an import name in ``OPTIONAL``), for ``purpose``."""
    dist, extra = OPTIONAL[module.split(".")[0]]
    return f"{purpose} needs {dist}, which is not installed: pip install 'mjxcath[{extra}]' (or pip install {dist})"


def require(module: str, purpose: str) -> ModuleType:
    """``import module``, or an ``ImportError`` saying which extra installs it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(missing_message(module, purpose)) from exc


def check_extra(extra: str, purpose: str) -> None:
    """``ImportError`` (naming the extra) unless every module of ``extra`` can be imported; imports nothing."""
    for module, (_, name) in OPTIONAL.items():
        if name != extra:
            continue
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):  # a module set to None in sys.modules, or a broken install
            found = False
        if not found:
            raise ImportError(missing_message(module, purpose))


def pyplot(purpose: str) -> ModuleType:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (``ImportError`` naming the ``media`` extra)."""
    matplotlib = require("matplotlib", purpose)
    matplotlib.use("Agg")
    return importlib.import_module("matplotlib.pyplot")
