"""Top-view greyscale image observation in pure JAX, pixel-compatible with MuJoCo's renderer.

The image is what a pinhole camera of the MjModel (by default ``top_camera``) sees: the vessel lumen (light)
on darker surroundings, like a contrast fluoroscopy, with the catheter drawn dark on top and an optional
target marker. The vessel is static, so its silhouette is rasterised once (numpy) into a background image;
only the catheter is drawn every step, from its capsules.

Geometry (exact, the same rule as OpenGL rasterisation): a pixel belongs to a capsule iff the ray through the
pixel centre passes within the capsule radius of the capsule's axis segment. For a unit ray direction ``d``
from the camera centre ``o`` and the segment ``a + s (b - a)``, the ray-to-point distance is ``|(p - o) x
d|``, a quadratic in ``s``: ``|u + s w|`` with ``u = (a - o) x d`` and ``w = (b - a) x d``, minimised at ``s*
= clip(-u.w / w.w, 0, 1)``. This is the exact silhouette of the sphere-swept segment under perspective (no
approximation of the projected ellipses). A pixel lands where MuJoCo puts it: the camera's vertical ``fovy``,
square pixels, pixel centres at half-integers, row 0 at the top.

Cost: rather than evaluating every (pixel, capsule) pair (16384 x 84 per 128x128 image), each capsule is
evaluated only on a small fixed ``P x P`` pixel patch around its projected centre, and patches are merged into
the image with one scatter-max. ``P`` is derived once from the capsule size, the camera focal length and the
nearest depth the catheter can reach (the phantom's nearest vertex), so the patch always holds the whole
capsule (with the antialiasing ramp): the result equals the dense evaluation (``method="dense"``, kept as the
reference). For the CathSim-sized wire at 128x128 ``P = 7``: 84 x 49 = 4116 evaluations per image instead of
1.38 million.

Two stages, so a replay buffer can keep a compact state and re-render later: ``render_state(geom_xpos,
geom_xmat) -> float16 (n_caps, 6)`` (capsule endpoints relative to a point in front of the camera) and
``draw(render_state, target_pos) -> uint8 (H, W)``. Both are pure, jittable and vmappable.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxcath.sim.phantoms.base import Phantom


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """How the top-view image is drawn."""

    width: int = 128
    """Image width in pixels."""
    height: int = 128
    """Image height in pixels."""
    camera: str = "top_camera"
    """Name of the MjModel camera to render from (perspective, ``fovy``-defined)."""
    catheter_prefix: str = "cath_geom"
    """Geoms whose names start with this are the catheter capsules (unless geom ids are given explicitly)."""
    phantom_geom: str = "phantom_visual"
    """Name of the vessel's visual mesh geom in the model (used when no Phantom is given)."""
    lumen_level: float = 190.0
    """Grey level (0-255) of the vessel lumen."""
    surround_level: float = 60.0
    """Grey level of everything outside the vessel."""
    catheter_level: float = 10.0
    """Grey level of the catheter."""
    target_level: float = 255.0
    """Grey level of the target marker."""
    target_radius_px: float = 1.5
    """Radius of the target marker disc in pixels (drawn only when ``draw`` gets a target position)."""
    antialias: bool = True
    """Blend catheter edges over one pixel (distance ramp); the mask ``coverage > 0.5`` is unchanged."""
    min_radius_px: float = 0.0
    """Draw the catheter at least this thick (radius, pixels); 0 keeps the physical radius."""
    background_supersample: int = 3
    """Samples per pixel side when rasterising the vessel background (edge antialiasing); 1: pixel centres."""
    min_depth: float | None = None
    """Nearest camera depth (m) the catheter can reach, sizing the patches; None: from the phantom mesh."""
    method: Literal["patch", "dense"] = "patch"
    """``patch``: per-capsule pixel patches + scatter-max (fast); ``dense``: every pixel (reference)."""


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """A static perspective camera in MuJoCo's convention (looks along its local -z, +y up).

    Attributes:
      pos: (3,) camera centre in world coordinates.
      mat: (3, 3) camera-to-world rotation; columns are the camera's x (image right), y (image up), z
        (backwards).
      focal: focal length in pixels (same for both axes; MuJoCo pixels are square).
      width: image width in pixels.
      height: image height in pixels.
    """

    pos: np.ndarray
    mat: np.ndarray
    focal: float
    width: int
    height: int

    @classmethod
    def from_model(cls, model: mujoco.MjModel, camera: str, width: int, height: int) -> PinholeCamera:
        """The camera's pose at ``qpos0`` (forward kinematics), and its focal length from ``fovy`` and
        ``height``."""
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise ValueError(f"model has no camera named {camera!r}")
        if int(model.cam_projection[cam_id]) != int(mujoco.mjtProjection.mjPROJ_PERSPECTIVE):
            raise NotImplementedError(
                f"camera {camera!r} is orthographic; only perspective cameras are supported"
            )
        if np.any(model.cam_sensorsize[cam_id] > 0):
            raise NotImplementedError(f"camera {camera!r} uses sensorsize/intrinsics; only fovy is supported")
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        fovy = np.deg2rad(float(model.cam_fovy[cam_id]))
        focal = 0.5 * height / math.tan(0.5 * fovy)
        return cls(
            pos=data.cam_xpos[cam_id].copy(),
            mat=data.cam_xmat[cam_id].reshape(3, 3).copy(),
            focal=focal,
            width=width,
            height=height,
        )

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> camera-frame points (..., 3) (visible points have z < 0)."""
        return (np.asarray(points, np.float64) - self.pos) @ self.mat

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (..., 3) -> pixel coordinates (..., 2) as (column, row) and depth (...,) along the
        view axis.

        Continuous coordinates: the pixel ``[i, j]`` (row i from the top, column j) covers
        ``j <= column < j + 1`` and ``i <= row < i + 1``; its centre is at ``(j + 0.5, i + 0.5)``.
        """
        pc = self.to_camera(points)
        depth = -pc[..., 2]
        col = 0.5 * self.width + self.focal * pc[..., 0] / depth
        row = 0.5 * self.height - self.focal * pc[..., 1] / depth
        return np.stack([col, row], axis=-1), depth


def _capsule_alpha(
    a_c: jax.Array,
    b_c: jax.Array,
    radius: jax.Array,
    ray: jax.Array,
    focal: float,
    antialias: bool,
    min_radius_px: float,
) -> jax.Array:
    """Coverage of pixel rays by capsules, all broadcast together.

    Args:
      a_c, b_c: (..., 3) capsule axis endpoints in the camera frame.
      radius: (...,) capsule radii (m).
      ray: (..., 3) unnormalised ray directions in the camera frame, ``((col - W/2) / f, (H/2 - row) / f,
        -1)``.
      focal: focal length in pixels.
      antialias: linear ramp over one pixel across the edge, else a hard 0/1 mask.
      min_radius_px: lower bound on the drawn radius in pixels.

    Returns:
      (...,) coverage in [0, 1]; ``> 0.5`` exactly where the ray passes within ``radius`` of the segment.
    """
    inv_norm = jax.lax.rsqrt(jnp.sum(ray * ray, axis=-1, keepdims=True))
    d = ray * inv_norm
    u = jnp.cross(a_c, d)
    w = jnp.cross(b_c - a_c, d)
    ww = jnp.sum(w * w, axis=-1)
    s = jnp.clip(-jnp.sum(u * w, axis=-1) / jnp.maximum(ww, 1e-30), 0.0, 1.0)
    dist = jnp.linalg.norm(u + s[..., None] * w, axis=-1)
    # metres per pixel at the closest point (its depth along the view axis)
    depth = -(a_c[..., 2] + s * (b_c[..., 2] - a_c[..., 2]))
    m_per_px = jnp.maximum(depth, 1e-6) / focal
    r = jnp.maximum(radius, min_radius_px * m_per_px) if min_radius_px > 0 else radius
    visible = depth > 0
    if antialias:
        alpha = jnp.clip(0.5 + (r - dist) / m_per_px, 0.0, 1.0)
    else:
        alpha = (dist < r).astype(jnp.float32)
    return jnp.where(visible, alpha, 0.0)


def rasterize_triangles(
    camera: PinholeCamera, vertices: np.ndarray, faces: np.ndarray, supersample: int = 1, chunk: int = 4096
) -> np.ndarray:
    """Silhouette coverage of a triangle mesh, once, in numpy (the GL pixel-centre rule).

    Args:
      camera: the pinhole camera.
      vertices: (V, 3) world-frame vertices (all must lie in front of the camera).
      faces: (F, 3) int vertex indices.
      supersample: samples per pixel side (1: the pixel centre only).
      chunk: triangles processed per vectorised batch.

    Returns:
      (H, W) float32 coverage in [0, 1]: the fraction of sample points covered by at least one triangle.
    """
    s = int(supersample)
    hs, ws = camera.height * s, camera.width * s
    uv, depth = camera.project(vertices)
    if np.any(depth[np.unique(faces)] <= 0):
        raise ValueError("mesh vertices behind the camera are not supported")
    uv = uv * s  # sample grid: sample (i, j) centre at (j + 0.5, i + 0.5) in supersampled pixels
    tri = uv[np.asarray(faces)]  # (F, 3, 2)
    lo = np.floor(tri.min(axis=1) - 0.5).astype(np.int64) + 1  # first sample index whose centre >= min
    hi = np.floor(tri.max(axis=1) - 0.5).astype(np.int64)  # last sample index whose centre <= max
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array([ws - 1, hs - 1]))
    keep = np.all(hi >= lo, axis=1)
    tri, lo, hi = tri[keep], lo[keep], hi[keep]
    mask = np.zeros((hs, ws), bool)
    ext = hi - lo + 1
    small = np.all(ext <= 8, axis=1)

    def inside(t: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Sample centres (px, py) inside triangles t (..., 3, 2), either orientation, edges inclusive."""
        x0, y0 = t[..., 0, 0, None, None], t[..., 0, 1, None, None]
        x1, y1 = t[..., 1, 0, None, None], t[..., 1, 1, None, None]
        x2, y2 = t[..., 2, 0, None, None], t[..., 2, 1, None, None]
        e0 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
        e1 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
        e2 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
        return ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))

    # small triangles: fixed 8x8 sample patches, vectorised
    off = np.arange(8)
    ts, ls = tri[small], lo[small]
    for k in range(0, len(ts), chunk):
        t, lk = ts[k : k + chunk], ls[k : k + chunk]
        cols = lk[:, 0, None, None] + off[None, None, :]  # (n, 1, 8)
        rows = lk[:, 1, None, None] + off[None, :, None]  # (n, 8, 1)
        hit = inside(t, cols + 0.5, rows + 0.5) & (cols < ws) & (rows < hs)
        n_idx, r_idx, c_idx = np.nonzero(hit)
        mask[rows[n_idx, r_idx, 0], cols[n_idx, 0, c_idx]] = True
    # large triangles: one at a time over their bounding box
    for t, lk, hk in zip(tri[~small], lo[~small], hi[~small], strict=True):
        cols = np.arange(lk[0], hk[0] + 1)[None, :]
        rows = np.arange(lk[1], hk[1] + 1)[:, None]
        mask[lk[1] : hk[1] + 1, lk[0] : hk[0] + 1] |= inside(t, cols + 0.5, rows + 0.5)
    cov = mask.reshape(camera.height, s, camera.width, s).mean(axis=(1, 3))
    return cov.astype(np.float32)


def _mesh_geom_world(model: mujoco.MjModel, geom_id: int) -> tuple[np.ndarray, np.ndarray]:
    """World-frame vertices (V, 3) and faces (F, 3) of a mesh geom at ``qpos0``."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mesh_id = int(model.geom_dataid[geom_id])
    va, vn = int(model.mesh_vertadr[mesh_id]), int(model.mesh_vertnum[mesh_id])
    fa, fn = int(model.mesh_faceadr[mesh_id]), int(model.mesh_facenum[mesh_id])
    verts = model.mesh_vert[va : va + vn].astype(np.float64)
    faces = model.mesh_face[fa : fa + fn].astype(np.int64)
    world = data.geom_xpos[geom_id] + verts @ data.geom_xmat[geom_id].reshape(3, 3).T
    return world, faces


def catheter_geom_ids(model: mujoco.MjModel, prefix: str = "cath_geom") -> np.ndarray:
    """Ids of the capsule geoms whose names start with ``prefix``, ordered by name."""
    names = [(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or "", i) for i in range(model.ngeom)]
    ids = [i for name, i in sorted(names) if name.startswith(prefix)]
    if not ids:
        raise ValueError(f"model has no geoms named {prefix}*")
    bad = [i for i in ids if model.geom_type[i] != mujoco.mjtGeom.mjGEOM_CAPSULE]
    if bad:
        raise ValueError(f"catheter geoms must be capsules; geoms {bad} are not")
    return np.asarray(ids, np.int64)


class TopViewRenderer:
    """Draws the greyscale top-view image of one env; pure functions of arrays, jit/vmap friendly.

    Built once from the MjModel: camera, catheter capsule ids and radii, the vessel background image and the
    patch size are precomputed in ``__init__``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        phantom: Phantom | None = None,
        config: RenderConfig | None = None,
        *,
        catheter_geoms: np.ndarray | None = None,
        **overrides: Any,
    ) -> None:
        """Precompute everything.

        Args:
          model: the scene's MjModel (camera, catheter capsules, optionally the ``phantom_visual`` mesh geom).
          phantom: vessel whose ``visual_vertices``/``visual_faces`` make the background; if None the model's
            ``config.phantom_geom`` mesh geom is used, and if that is missing the background is uniform.
          config: image size, grey levels and options (default ``RenderConfig()``).
          catheter_geoms: catheter capsule geom ids; default: every geom named ``config.catheter_prefix*``.
          **overrides: ``RenderConfig`` fields replacing those of ``config``, e.g. ``width=84, height=84``.
        """
        config = dataclasses.replace(config or RenderConfig(), **overrides)
        self.config = config
        self.camera = PinholeCamera.from_model(model, config.camera, config.width, config.height)
        self.geom_ids = (
            catheter_geom_ids(model, config.catheter_prefix)
            if catheter_geoms is None
            else np.asarray(catheter_geoms, np.int64)
        )
        self.radius = model.geom_size[self.geom_ids, 0].astype(np.float32)
        self.half_length = model.geom_size[self.geom_ids, 1].astype(np.float32)

        verts, faces = None, None
        if phantom is not None:
            verts, faces = np.asarray(phantom.visual_vertices), np.asarray(phantom.visual_faces)
        else:
            gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, config.phantom_geom)
            if gid >= 0 and model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH:
                verts, faces = _mesh_geom_world(model, gid)
        h, w = config.height, config.width
        if verts is not None and len(faces):
            self.vessel_mask = rasterize_triangles(self.camera, verts, faces, supersample=1) > 0.5
        else:
            self.vessel_mask = np.zeros((h, w), bool)
        self.background = self.background_of(verts, faces)

        # origin of the compact render state: the point on the view axis at the scene's mean depth
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        cath_depth = -self.camera.to_camera(data.geom_xpos[self.geom_ids])[:, 2]
        depths = (
            cath_depth if verts is None else np.concatenate([cath_depth, -self.camera.to_camera(verts)[:, 2]])
        )
        mean_depth = float(np.mean(depths))
        self.origin = (self.camera.pos - mean_depth * self.camera.mat[:, 2]).astype(np.float32)

        extent = float(np.max(self.half_length + self.radius))
        if config.min_depth is not None:
            zmin = float(config.min_depth)
        else:
            zmin = float(np.min(depths)) - extent
        if zmin <= extent:
            raise ValueError(
                f"catheter may come within {zmin:.4g} m of the camera; set RenderConfig.min_depth"
            )
        self.min_depth = zmin
        # largest offset of a capsule's projection from its centre's projection, in pixels: offsets of size e
        # at depth >= zmin - e move the image by <= f e sqrt(1 + t^2) / (zmin - e), t = tan(half diagonal)
        tan_diag = math.hypot(0.5 * w, 0.5 * h) / self.camera.focal
        radius_px = max(
            float(np.max(self.radius)) * self.camera.focal / (zmin - extent), config.min_radius_px
        )
        half_px = float(np.max(self.half_length)) * self.camera.focal / (zmin - extent)
        reach = (half_px + radius_px + (0.5 if config.antialias else 0.0)) * math.sqrt(1 + tan_diag**2)
        self.patch_half = int(math.ceil(reach + 0.5))
        self.patch_size = 2 * self.patch_half + 1

        col = (np.arange(w) + 0.5 - 0.5 * w) / self.camera.focal
        row = (0.5 * h - (np.arange(h) + 0.5)) / self.camera.focal
        rays = np.stack(np.broadcast_arrays(col[None, :], row[:, None], -np.ones((h, 1))), axis=-1)
        self._rays = rays.reshape(h * w, 3).astype(np.float32)

    @property
    def num_capsules(self) -> int:
        """Number of catheter capsules drawn."""
        return len(self.geom_ids)

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (H, W)."""
        return (self.config.height, self.config.width)

    def project(self, points: jax.Array) -> tuple[jax.Array, jax.Array]:
        """World points (..., 3) -> pixel coordinates (..., 2) as (column, row), and depth (...,); jittable.

        ``floor`` of the coordinates is the pixel index (column, row) the point lands on in MuJoCo's image.
        """
        pc = (jnp.asarray(points, jnp.float32) - self.camera.pos.astype(np.float32)) @ self.camera.mat.astype(
            np.float32
        )
        depth = -pc[..., 2]
        f = self.camera.focal
        col = 0.5 * self.config.width + f * pc[..., 0] / depth
        row = 0.5 * self.config.height - f * pc[..., 1] / depth
        return jnp.stack([col, row], axis=-1), depth

    def render_state(self, geom_xpos: jax.Array, geom_xmat: jax.Array) -> jax.Array:
        """Compact catheter state for the replay buffer.

        Args:
          geom_xpos: (ngeom, 3) geom positions (``mjx.Data.geom_xpos``).
          geom_xmat: (ngeom, 3, 3) or (ngeom, 9) geom orientations (``mjx.Data.geom_xmat``).

        Returns:
          (n_caps, 6) float16: both axis endpoints of every catheter capsule, relative to ``self.origin``
          (about 0.06 mm resolution for points within 12 cm of it).
        """
        pos = geom_xpos[self.geom_ids]
        axis = jnp.reshape(geom_xmat[self.geom_ids], (-1, 3, 3))[:, :, 2]
        return self.capsule_state(pos, axis)

    def capsule_state(self, pos: jax.Array, axis: jax.Array) -> jax.Array:
        """``render_state`` from the catheter capsules alone: centres ``pos`` (n_caps, 3) and unit axes
        ``axis`` (n_caps, 3) (the z column of each capsule's orientation), in ``geom_ids`` order."""
        off = self.half_length[:, None] * axis
        ends = jnp.concatenate([pos - off, pos + off], axis=-1) - jnp.tile(self.origin, 2)
        return ends.astype(jnp.float16)

    def _ends_camera(self, render_state: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Render state (n_caps, 6) -> capsule endpoints (n_caps, 3) each, in the camera frame."""
        ends = render_state.astype(jnp.float32).reshape(-1, 2, 3) + self.origin
        rot = self.camera.mat.astype(np.float32)
        pc = (ends - self.camera.pos.astype(np.float32)) @ rot
        return pc[:, 0], pc[:, 1]

    def coverage(self, render_state: jax.Array) -> jax.Array:
        """Catheter coverage (H, W) float32 in [0, 1] of a render state (n_caps, 6); mask: ``> 0.5``."""
        cfg = self.config
        h, w = cfg.height, cfg.width
        f = self.camera.focal
        a_c, b_c = self._ends_camera(render_state)
        radius = jnp.asarray(self.radius)
        if cfg.method == "dense":
            rays = jnp.asarray(self._rays)

            def body(img: jax.Array, cap: tuple[jax.Array, jax.Array, jax.Array]) -> tuple[jax.Array, None]:
                a, b, r = cap
                return jnp.maximum(
                    img, _capsule_alpha(a, b, r, rays, f, cfg.antialias, cfg.min_radius_px)
                ), None

            img, _ = jax.lax.scan(body, jnp.zeros(h * w, jnp.float32), (a_c, b_c, radius))
            return img.reshape(h, w)
        if cfg.method != "patch":
            raise ValueError(f"unknown render method {cfg.method!r}")
        k = self.patch_half
        mid = 0.5 * (a_c + b_c)
        depth = -mid[:, 2]
        safe = jnp.where(depth > 0, depth, 1.0)
        col_c = jnp.floor(0.5 * w + f * mid[:, 0] / safe).astype(jnp.int32)
        row_c = jnp.floor(0.5 * h - f * mid[:, 1] / safe).astype(jnp.int32)
        off = jnp.arange(-k, k + 1, dtype=jnp.int32)
        cols = jnp.clip(col_c, -2 * k - 1, w + 2 * k)[:, None, None] + off[None, None, :]  # (n, 1, P)
        rows = jnp.clip(row_c, -2 * k - 1, h + 2 * k)[:, None, None] + off[None, :, None]  # (n, P, 1)
        rx = (cols.astype(jnp.float32) + 0.5 - 0.5 * w) / f
        ry = (0.5 * h - rows.astype(jnp.float32) - 0.5) / f
        rx, ry = jnp.broadcast_arrays(rx, ry)
        rays = jnp.stack([rx, ry, -jnp.ones_like(rx)], axis=-1)  # (n, P, P, 3)
        alpha = _capsule_alpha(
            a_c[:, None, None],
            b_c[:, None, None],
            radius[:, None, None],
            rays,
            f,
            cfg.antialias,
            cfg.min_radius_px,
        )
        inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h) & (depth > 0)[:, None, None]
        idx = jnp.where(inside, rows * w + cols, h * w)
        img = jnp.zeros(h * w, jnp.float32).at[idx.reshape(-1)].max(alpha.reshape(-1), mode="drop")
        return img.reshape(h, w)

    def target_coverage(self, target_pos: jax.Array) -> jax.Array:
        """Coverage (H, W) float32 of the target marker, a disc of ``target_radius_px`` around it."""
        cfg = self.config
        uv, depth = self.project(target_pos)
        cols = jnp.arange(cfg.width, dtype=jnp.float32) + 0.5
        rows = jnp.arange(cfg.height, dtype=jnp.float32) + 0.5
        dist = jnp.sqrt((cols[None, :] - uv[0]) ** 2 + (rows[:, None] - uv[1]) ** 2)
        if cfg.antialias:
            alpha = jnp.clip(0.5 + cfg.target_radius_px - dist, 0.0, 1.0)
        else:
            alpha = (dist < cfg.target_radius_px).astype(jnp.float32)
        return jnp.where(depth > 0, alpha, 0.0)

    def background_of(self, verts: np.ndarray | None, faces: np.ndarray | None) -> np.ndarray:
        """(H, W) float32 grey levels of a vessel surface (``verts`` (V, 3), ``faces`` (F, 3)) seen by this
        renderer's camera: the lumen level inside, the surround level outside; uniform without a surface."""
        cfg = self.config
        if verts is not None and faces is not None and len(faces):
            cov = rasterize_triangles(
                self.camera, np.asarray(verts), np.asarray(faces), supersample=cfg.background_supersample
            )
        else:
            cov = np.zeros((cfg.height, cfg.width), np.float32)
        return (cfg.surround_level + (cfg.lumen_level - cfg.surround_level) * cov).astype(np.float32)

    def draw(
        self,
        render_state: jax.Array,
        target_pos: jax.Array | None = None,
        background: jax.Array | None = None,
    ) -> jax.Array:
        """The image: background, then the target marker (if given), then the catheter on top.

        Args:
          render_state: (n_caps, 6) from ``render_state``.
          target_pos: optional (3,) world position of the target marker.
          background: (H, W) grey levels in place of ``self.background`` (another vessel under the same camera,
            ``background_of``).

        Returns:
          (H, W) uint8 greyscale image, row 0 at the top (as MuJoCo's ``Renderer.render``).
        """
        cfg = self.config
        img = jnp.asarray(self.background if background is None else background)
        if target_pos is not None:
            a = self.target_coverage(target_pos)
            img = img + (cfg.target_level - img) * a
        a = self.coverage(render_state)
        img = img + (cfg.catheter_level - img) * a
        return jnp.clip(jnp.round(img), 0, 255).astype(jnp.uint8)

    def __call__(
        self, geom_xpos: jax.Array, geom_xmat: jax.Array, target_pos: jax.Array | None = None
    ) -> jax.Array:
        """``draw(render_state(geom_xpos, geom_xmat), target_pos)``: (H, W) uint8."""
        return self.draw(self.render_state(geom_xpos, geom_xmat), target_pos)


def init_stack(frame: jax.Array, num_frames: int) -> jax.Array:
    """A frame stack (..., H, W, K) holding ``frame`` (..., H, W) K times (start of an episode)."""
    return jnp.repeat(frame[..., None], num_frames, axis=-1)


def stack_frames(prev_stack: jax.Array, new_frame: jax.Array) -> jax.Array:
    """Push ``new_frame`` (..., H, W) into ``prev_stack`` (..., H, W, K): oldest dropped, newest last (channel
    K-1)."""
    return jnp.concatenate([prev_stack[..., 1:], new_frame[..., None].astype(prev_stack.dtype)], axis=-1)
