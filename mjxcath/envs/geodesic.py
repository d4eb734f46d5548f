"""Geodesic distance to a target along a vessel centerline (the potential of the optional reward shaping).

The straight-line distance of eq. (1) has basins: a neighbouring branch (arch1's LCCA) comes within a few cm of
the BCA target, and around the arch the straight-line distance barely changes while the head travels far. The
distance along the centerline that leads to the target has neither: for a head position ``p``, with ``q`` its
nearest point on the centerline polyline and ``s(q)`` the arc length of ``q``,

    geodesic(p) = |s(target) - s(q)| + |p - q|

so moving along the path towards the target lowers it, and entering a wrong branch raises it (the lateral term
grows while ``q`` stays at the branching point).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _project(a, ab, length, s0, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(arc length of the nearest point, distance to it)`` of ``p`` (3,) on the polyline of segments starting
    at ``a`` (S, 3) with vectors ``ab``, lengths ``length`` and start arc lengths ``s0``."""
    t = jnp.clip(jnp.sum((p - a) * ab, axis=1) / jnp.maximum(length**2, 1e-18), 0.0, 1.0)
    d = jnp.linalg.norm(p - (a + t[:, None] * ab), axis=1)
    i = jnp.argmin(d)
    return s0[i] + t[i] * length[i], d[i]


class GeodesicPath:
    """A centerline polyline (P, 3) from the insertion point to (or past) a target."""

    def __init__(self, points: np.ndarray, target: np.ndarray) -> None:
        pts = np.asarray(points, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise ValueError(f"GeodesicPath needs (P >= 2, 3) points, got shape {pts.shape}")
        seg = pts[1:] - pts[:-1]
        length = np.linalg.norm(seg, axis=1)
        keep = length > 1e-9  # drop repeated points
        self._a = jnp.asarray(pts[:-1][keep], jnp.float32)
        self._ab = jnp.asarray(seg[keep], jnp.float32)
        self._len = jnp.asarray(length[keep], jnp.float32)
        self._s0 = jnp.asarray(np.concatenate([[0.0], np.cumsum(length[keep])[:-1]]), jnp.float32)
        self.length = float(length[keep].sum())
        self.target_arc = float(self.project(jnp.asarray(target, jnp.float32))[0])

    def project(self, p: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(arc length of the nearest point, distance to it)`` of a point ``p`` (3,)."""
        return _project(self._a, self._ab, self._len, self._s0, p)

    def point_at(self, s: jax.Array) -> jax.Array:
        """The point (3,) of the path at arc length ``s`` (clamped to the path's ends)."""
        i = jnp.clip(jnp.searchsorted(self._s0, s, side="right") - 1, 0, self._s0.shape[0] - 1)
        t = jnp.clip((s - self._s0[i]) / self._len[i], 0.0, 1.0)
        return self._a[i] + t * self._ab[i]

    def distance(self, p: jax.Array) -> jax.Array:
        """Geodesic distance (m) of ``p`` (3,) to the target along the path."""
        s, lateral = self.project(p)
        return jnp.abs(self.target_arc - s) + lateral


class GeodesicPaths:
    """The centerline paths of several phantoms (a pool), stacked: ``distance(p, k)`` is path ``k``'s
    ``GeodesicPath.distance(p)``. Shorter paths are padded by segments far from every phantom, which are never
    the nearest."""

    FAR = 1e3
    """Where the padding segments lie (m)."""

    def __init__(self, paths: list[GeodesicPath]) -> None:
        if not paths:
            raise ValueError("GeodesicPaths needs at least one path")
        n = max(p._a.shape[0] for p in paths)

        def pad(x: jax.Array, value: float) -> np.ndarray:
            x = np.asarray(x)
            extra = np.full((n - x.shape[0], *x.shape[1:]), value, np.float32)
            return np.concatenate([x, extra]).astype(np.float32)

        self._a = jnp.asarray(np.stack([pad(p._a, self.FAR) for p in paths]))
        self._ab = jnp.asarray(np.stack([pad(p._ab, 0.0) for p in paths]))
        self._len = jnp.asarray(np.stack([pad(p._len, 1.0) for p in paths]))
        self._s0 = jnp.asarray(np.stack([pad(p._s0, 0.0) for p in paths]))
        self.target_arc = jnp.asarray([p.target_arc for p in paths], jnp.float32)

    def distance(self, p: jax.Array, k: jax.Array) -> jax.Array:
        """Geodesic distance (m) of ``p`` (3,) to the target along path ``k``."""
        s, lateral = _project(self._a[k], self._ab[k], self._len[k], self._s0[k], p)
        return jnp.abs(self.target_arc[k] - s) + lateral
