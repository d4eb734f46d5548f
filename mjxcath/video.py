"""Episode videos and filmstrips from greyscale (or RGB) frames.

MP4 through imageio's ffmpeg plugin when ``imageio-ffmpeg`` is installed, otherwise an animated GIF (imageio's
Pillow plugin) next to the requested path. Frames are uint8 arrays: one episode ``(T, H, W)`` / ``(T, H, W,
3)`` or a batch ``(B, T, H, W[, 3])``, tiled into a grid.
"""

from __future__ import annotations

import importlib.util
import math
import os

import numpy as np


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
    import imageio.v3 as iio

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
    import imageio.v3 as iio

    f = _episode_frames(frames, ncols, scale)
    idx = np.unique(np.linspace(0, len(f) - 1, min(num, len(f))).round().astype(int))
    strip = tile_grid(f[idx][:, None], ncols=len(idx), pad=pad)[0]
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    iio.imwrite(path, strip)
    return strip
