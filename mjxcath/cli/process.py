"""Process-wide settings of the command-line entry points, applied inside their ``main()`` (never at import):
XLA flags on CPU, the GL backend of MuJoCo's renderer, quiet MuJoCo Warp."""

from __future__ import annotations

import os

CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"


def set_cpu_xla_flags() -> None:
    """On a CPU-only machine, turn off XLA-CPU fusion emitters: deep kinematic chains under MJX ``impl="jax"``
    otherwise compile exponentially slowly. GPU builds of jaxlib reject the flag, so it is set only where no
    NVIDIA device is present, and never over a user's own XLA_FLAGS."""
    if "XLA_FLAGS" in os.environ or os.path.exists("/dev/nvidiactl"):
        return
    os.environ["XLA_FLAGS"] = CPU_FLAG


def set_gl(backend: str) -> None:
    """MuJoCo's offscreen GL backend (``egl``, ``osmesa``), unless the user chose one."""
    os.environ.setdefault("MUJOCO_GL", backend)
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def quiet_warp() -> None:
    """Keep MuJoCo Warp from printing a ``Module ... load`` line per compiled kernel module (hundreds on a
    first run): warnings and errors only. MJX imports warp with ``mujoco.mjx``; its modules load lazily, on
    the first warp step, which reads this setting."""
    try:
        import warp
    except (ImportError, RuntimeError):  # warp missing or unusable: nothing prints
        return
    if hasattr(warp, "LOG_WARNING"):  # warp >= 1.10: a log level
        warp.config.log_level = warp.LOG_WARNING
    warp.config.quiet = True  # older warp (and the init banner)


def setup(gl: str = "egl") -> None:
    """Everything above, for an entry point that may simulate on CPU or GPU."""
    set_cpu_xla_flags()
    set_gl(gl)
    quiet_warp()
