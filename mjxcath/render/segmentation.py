"""MuJoCo's own renderer as the reference of the top-view renderer: a segmentation image of chosen geoms (or one
site) from the model's ``top_camera``, with no multisampling (ids are not blended) and fine tessellation."""

from __future__ import annotations

import copy
import os

import mujoco
import numpy as np

HIDDEN_GROUP = 5
"""Geom (and site) group the geoms not drawn are moved to; it is switched off in the scene options."""


class OffscreenGLError(RuntimeError):
    """MuJoCo's offscreen renderer could not be created (no GL context for ``MUJOCO_GL`` on this machine)."""


def mujoco_segmentation(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    size: int | tuple[int, int],
    show: np.ndarray,
    site: int | None = None,
) -> np.ndarray:
    """MuJoCo's segmentation image (H, W) of geom ids (-1: none), only the geoms in ``show`` drawn
    (or, with ``site``, only that site: its ids, -1 elsewhere).

    Args:
      model: a model with a ``top_camera`` (not changed: the groups are set on a copy).
      data: the state to draw (after ``mj_forward``).
      size: image side, or (height, width).
      show: ids of the geoms to draw.
      site: draw this site alone instead of the geoms.

    Raises:
      OffscreenGLError: no offscreen GL context.
    """
    height, width = (size, size) if isinstance(size, int) else size
    m = copy.copy(model)
    m.vis.quality.offsamples = 0  # no multisampling: ids must not be blended
    m.vis.quality.numslices, m.vis.quality.numstacks = 128, 64  # finer sphere/capsule tessellation
    m.geom_group[:] = HIDDEN_GROUP
    m.geom_group[show] = 0
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as e:  # noqa: BLE001 - mujoco raises several kinds when no GL context can be made
        raise OffscreenGLError(f"no offscreen OpenGL (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}") from e
    try:
        renderer.enable_segmentation_rendering()
        opt = mujoco.MjvOption()
        opt.geomgroup[HIDDEN_GROUP] = 0
        opt.sitegroup[:] = 0
        if site is not None:  # draw only this site (every geom hidden)
            opt.geomgroup[:] = 0
            m.site_group[:] = HIDDEN_GROUP
            m.site_group[site] = 0
            opt.sitegroup[0] = 1
        renderer.update_scene(data, camera="top_camera", scene_option=opt)
        seg = renderer.render()
    finally:
        renderer.close()
    kind = mujoco.mjtObj.mjOBJ_GEOM if site is None else mujoco.mjtObj.mjOBJ_SITE
    return np.where(seg[..., 1] == int(kind), seg[..., 0], -1)
