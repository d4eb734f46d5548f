"""Pictures of episodes: videos, filmstrips (grids and titled rows) and MuJoCo 3-D views.

MP4 through imageio's ffmpeg plugin when ``imageio-ffmpeg`` is installed, otherwise an animated GIF (imageio's
Pillow plugin) next to the requested path. Frames are uint8 arrays: one episode ``(T, H, W)`` / ``(T, H, W,
3)`` or a batch ``(B, T, H, W[, 3])``, tiled into a grid.
"""

from __future__ import annotations

import importlib.util
import math
import os
from typing import Any

import numpy as np

from mjxcath.extras import pyplot, require


def has_ffmpeg() -> bool:
    """Whether imageio can write MP4 (the ``imageio-ffmpeg`` package is installed)."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def _as_uint8(frames: np.ndarray) -> np.ndarray:
    """Frames to uint8 (floats in [0, 1] are scaled to [0, 255])."""
    a = np.asarray(frames)
    if a.dtype == np.uint8:
        return a
    if np.issubdtype(a.dtype, np.floating) and a.size and a.max() <= 1.0:
        a = a * 255.0
    return np.clip(np.round(a), 0, 255).astype(np.uint8)


def tile_grid(frames: np.ndarray, ncols: int | None = None, pad: int = 2, pad_value: int = 255) -> np.ndarray:
    """Tile a batch of episodes into one.

    Args:
      frames: (B, T, H, W) or (B, T, H, W, C) uint8.
      ncols: grid columns (default ``ceil(sqrt(B))``).
      pad: pixels between tiles.
      pad_value: grey level of the padding (and of empty cells).

    Returns:
      (T, rows * (H + pad) - pad, ncols * (W + pad) - pad[, C]) uint8.
    """
    f = _as_uint8(frames)
    b, t, h, w = f.shape[:4]
    ncols = ncols or math.ceil(math.sqrt(b))
    nrows = math.ceil(b / ncols)
    out = np.full((t, nrows * (h + pad) - pad, ncols * (w + pad) - pad, *f.shape[4:]), pad_value, np.uint8)
    for k in range(b):
        i, j = divmod(k, ncols)
        out[:, i * (h + pad) : i * (h + pad) + h, j * (w + pad) : j * (w + pad) + w] = f[k]
    return out


def _upscale(frames: np.ndarray, scale: int) -> np.ndarray:
    """Nearest-neighbour upscaling of (T, H, W[, C]) by an integer factor."""
    if scale == 1:
        return frames
    return np.repeat(np.repeat(frames, scale, axis=1), scale, axis=2)


def _episode_frames(frames: np.ndarray, ncols: int | None, scale: int) -> np.ndarray:
    """(T, H, W[, C]) or a batch (B, T, H, W[, C]) -> one (T, H', W'[, C]) uint8 sequence, upscaled."""
    f = _as_uint8(frames)
    batched = f.ndim == 5 or (f.ndim == 4 and f.shape[-1] not in (1, 3))
    if batched:
        f = tile_grid(f, ncols)
    if f.ndim == 4 and f.shape[-1] == 1:
        f = f[..., 0]
    return _upscale(f, scale)


def write_video(
    path: str, frames: np.ndarray, fps: float = 25.0, ncols: int | None = None, scale: int = 2
) -> str:
    """Write an episode, or a batch of episodes as a grid, to MP4 (or GIF when ffmpeg is unavailable).

    Args:
      path: output path; ``.mp4`` needs imageio-ffmpeg, else the video is written as ``<stem>.gif``; ``.gif``
        always writes a GIF.
      frames: (T, H, W), (T, H, W, 3), (B, T, H, W) or (B, T, H, W, 3); uint8 or floats in [0, 1].
      fps: frames per second.
      ncols: grid columns for a batch.
      scale: integer nearest-neighbour upscaling (128 px frames are small).

    Returns:
      The path actually written.
    """
    iio = require("imageio.v3", "writing videos and pictures")

    f = _episode_frames(frames, ncols, scale)
    # codecs want even sizes
    f = f[:, : f.shape[1] // 2 * 2, : f.shape[2] // 2 * 2]
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    stem, ext = os.path.splitext(path)
    if ext.lower() == ".mp4" and has_ffmpeg():
        iio.imwrite(path, f, fps=fps)
        return path
    out = path if ext.lower() == ".gif" else stem + ".gif"
    iio.imwrite(out, f, duration=1000.0 / fps, loop=0)
    return out


def write_filmstrip(
    path: str, frames: np.ndarray, num: int = 8, scale: int = 2, pad: int = 2, ncols: int | None = None
) -> np.ndarray:
    """Save ``num`` evenly spaced frames of an episode side by side as a PNG.

    Args:
      path: output PNG path.
      frames: (T, H, W[, 3]) or a batch (B, T, H, W[, 3]) (tiled into a grid per frame).
      num: frames in the strip (at most T).
      scale: integer upscaling.
      pad: white pixels between frames.
      ncols: grid columns for a batch.

    Returns:
      The strip image (H', W'[, 3]) uint8 that was written.
    """
    iio = require("imageio.v3", "writing videos and pictures")

    f = _episode_frames(frames, ncols, scale)
    idx = np.unique(np.linspace(0, len(f) - 1, min(num, len(f))).round().astype(int))
    strip = tile_grid(f[idx][:, None], ncols=len(idx), pad=pad)[0]
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    iio.imwrite(path, strip)
    return strip


def strip_indices(length: int, num: int) -> np.ndarray:
    """``num`` evenly spaced indices in [0, length - 1] (fewer if the episode is shorter). ``-> (n,)`` int."""
    return np.unique(np.linspace(0, max(length - 1, 0), max(1, min(num, length))).round().astype(int))


def save_filmstrip(path: str, images: np.ndarray, times: np.ndarray, title: str = "") -> str:
    """A row of images with ``t = ... s`` under each, as a PNG (matplotlib).

    Args:
      path: PNG path.
      images: (n, H, W) greyscale or (n, H, W, 3) RGB uint8 (a trailing channel of 1 is dropped).
      times: (n,) seconds.
      title: figure title.
    """
    plt = pyplot("a filmstrip")

    imgs = np.asarray(images)
    if imgs.ndim == 4 and imgs.shape[-1] == 1:
        imgs = imgs[..., 0]
    n = len(imgs)
    fig, axes = plt.subplots(1, n, figsize=(2.1 * n, 2.5), squeeze=False)
    for ax, img, t in zip(axes[0], imgs, times, strict=True):
        ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=255)
        ax.set_title(f"t = {t:.2f} s", fontsize=9)
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def render_3d(
    model: Any,
    qpos: np.ndarray,
    mocap_pos: np.ndarray,
    lookat: np.ndarray,
    distance: float = 0.32,
    azimuth: float = 135.0,
    elevation: float = -35.0,
    size: int = 320,
    geom_rgba: dict[int, tuple[float, float, float, float]] | None = None,
) -> np.ndarray:
    """MuJoCo offscreen renders of recorded states from an oblique free camera.

    Args:
      model: the env's ``mujoco.MjModel``.
      qpos: (n, nq) recorded joint positions.
      mocap_pos: (nmocap, 3) mocap positions of the episode (the insertion point).
      lookat: (3,) point the camera looks at.
      distance, azimuth, elevation: free-camera placement (m, degrees).
      size: image side (pixels).
      geom_rgba: geom id -> RGBA used for this rendering only (e.g. a translucent vessel wall).
    Returns:
      (n, size, size, 3) uint8 RGB.
    """
    import mujoco

    saved = model.geom_rgba.copy(), model.geom_matid.copy()
    for g, rgba in (geom_rgba or {}).items():
        model.geom_rgba[g] = rgba
        model.geom_matid[g] = -1  # a material's colour would override geom_rgba
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    out = []
    try:
        with mujoco.Renderer(model, size, size) as renderer:
            for q in qpos:
                data.qpos[:] = q
                data.mocap_pos[:] = mocap_pos
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam)
                out.append(renderer.render().copy())
    finally:
        model.geom_rgba[:], model.geom_matid[:] = saved
    return np.stack(out)


def view_of(
    model: Any, geoms: np.ndarray, qpos: np.ndarray, mocap_pos: np.ndarray
) -> tuple[np.ndarray, float]:
    """``(lookat (3,), distance)`` framing the given geoms (e.g. the vessel walls) at a recorded state."""
    import mujoco

    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    data.mocap_pos[:] = mocap_pos
    mujoco.mj_forward(model, data)
    g = np.asarray(geoms, int)
    r = model.geom_rbound[g][:, None]
    lo = (data.geom_xpos[g] - r).min(axis=0)
    hi = (data.geom_xpos[g] + r).max(axis=0)
    return (lo + hi) / 2.0, 0.9 * float(np.linalg.norm(hi - lo))
