"""Video and filmstrip export."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np

from mjxcath.eval.media import has_ffmpeg, tile_grid, write_filmstrip, write_video


def _episode(t: int = 6, h: int = 16, w: int = 20) -> np.ndarray:
    f = np.zeros((t, h, w), np.uint8)
    for k in range(t):
        f[k, :, 3 * k : 3 * k + 3] = 200  # a bar moving right
    return f


def test_tile_grid_layout():
    batch = np.stack([_episode() + 10 * b for b in range(5)])  # (5, 6, 16, 20)
    grid = tile_grid(batch, ncols=3, pad=2)
    assert grid.shape == (6, 2 * 16 + 2, 3 * 20 + 4)
    np.testing.assert_array_equal(grid[:, 18:34, 22:42], batch[4])  # row 1, column 1
    assert (grid[:, 18:, 44:] == 255).all()  # empty sixth cell


def test_write_video_roundtrip(tmp_path):
    ep = _episode()
    out = write_video(str(tmp_path / "ep.mp4"), ep, fps=10, scale=2)
    assert out.endswith(".mp4" if has_ffmpeg() else ".gif")
    back = iio.imread(out)
    assert back.shape[0] == len(ep)
    grey = back if back.ndim == 3 else back[..., :3].mean(axis=-1)
    assert grey.shape[1:3] == (32, 40)
    # the moving bar is where it was drawn (lossy codecs: compare coarsely)
    assert grey[3, :, 18:24].mean() > 150 and grey[3, :, 30:].mean() < 50


def test_write_video_batch_gif(tmp_path):
    batch = np.stack([_episode(), _episode()])
    out = write_video(str(tmp_path / "grid.gif"), batch, scale=1)
    back = iio.imread(out)
    assert back.shape[0] == 6 and back.shape[1:3] == (16, 42)


def test_filmstrip(tmp_path):
    ep = _episode(t=10)
    strip = write_filmstrip(str(tmp_path / "strip.png"), ep, num=4, scale=1, pad=2)
    assert strip.shape == (16, 4 * 20 + 3 * 2)
    np.testing.assert_array_equal(iio.imread(tmp_path / "strip.png"), strip)
    np.testing.assert_array_equal(strip[:, :20], ep[0])
    np.testing.assert_array_equal(strip[:, -20:], ep[-1])
