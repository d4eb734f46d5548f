"""Vessel geometry from centerlines: smooth polylines, transport frames, capsule-stave walls, lumen meshes.

A vessel segment is a centerline (P, 3) with a lumen radius per point. Its wall is a cage of capsule "staves":
``n_around`` capsules per centerline segment, each joining the wall points of two consecutive rings. Capsules are
swept spheres, so consecutive staves meet without gaps at any bend, and capsule-capsule collision is the cheapest
primitive pair in both MJX backends (margins supported). Openings (branch ostia) are made by dropping the staves that
lie inside another segment's lumen.
"""

from __future__ import annotations

import numpy as np

from mjxcath.phantoms.base import WallGeoms


def resample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a (P, 3) polyline at (almost) uniform arc-length ``spacing``; keeps both end points."""
    points = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(np.ceil(s[-1] / spacing)), 1)
    t = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(t, s, points[:, k]) for k in range(3)], axis=1)


def arc(center: np.ndarray, start: np.ndarray, axis: np.ndarray, angle: float, n: int) -> np.ndarray:
    """(n + 1, 3) points on a circular arc: ``start`` rotated about ``axis`` through ``center`` by up to ``angle``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    r = np.asarray(start, float) - np.asarray(center, float)
    out = []
    for a in np.linspace(0.0, angle, n + 1):
        c, s = np.cos(a), np.sin(a)
        out.append(center + r * c + np.cross(axis, r) * s + axis * np.dot(axis, r) * (1 - c))
    return np.asarray(out)


def transport_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangents and two normals (each (P, 3)) along a polyline by parallel transport (no twisting)."""
    points = np.asarray(points, dtype=float)
    d = np.gradient(points, axis=0)
    t = d / np.linalg.norm(d, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(t[0], ref)
    n /= np.linalg.norm(n)
    normals = [n]
    for i in range(1, len(points)):
        n = normals[-1] - np.dot(normals[-1], t[i]) * t[i]
        norm = np.linalg.norm(n)
        n = n / norm if norm > 1e-9 else np.cross(t[i], ref) / np.linalg.norm(np.cross(t[i], ref))
        normals.append(n)
    normals = np.asarray(normals)
    return t, normals, np.cross(t, normals)


def rings(points: np.ndarray, radii: np.ndarray, n_around: int) -> np.ndarray:
    """(P, n_around, 3) wall points: a circle of the given radius around each centerline point."""
    _, n, b = transport_frames(points)
    theta = 2 * np.pi * np.arange(n_around) / n_around
    offs = np.cos(theta)[None, :, None] * n[:, None, :] + np.sin(theta)[None, :, None] * b[:, None, :]
    return points[:, None, :] + np.asarray(radii, float)[:, None, None] * offs


def _quat_z_to(v: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) rotating +z onto each row of ``v`` (N, 3)."""
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0])
    w = 1.0 + v @ z
    xyz = np.cross(np.broadcast_to(z, v.shape), v)
    q = np.concatenate([w[:, None], xyz], axis=1)
    flip = w < 1e-9  # v = -z: rotate by pi about x
    q[flip] = np.array([0.0, 1.0, 0.0, 0.0])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def stave_wall(
    points: np.ndarray, radii: np.ndarray, n_around: int, stave_radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Capsule staves for one vessel segment: (S, 2, 3) end points and (S,) their radii.

    The stave axes lie ``stave_radius`` outside the lumen radius, so the lumen surface is the staves' inner side.
    """
    ring = rings(points, np.asarray(radii, float) + stave_radius, n_around)
    p0 = ring[:-1].reshape(-1, 3)
    p1 = ring[1:].reshape(-1, 3)
    return np.stack([p0, p1], axis=1), np.full(len(p0), stave_radius)


def capsules_to_geoms(ends: np.ndarray, radius: np.ndarray) -> WallGeoms:
    """WallGeoms of capsules from (S, 2, 3) end points and (S,) radii."""
    centre = ends.mean(axis=1)
    axis = ends[:, 1] - ends[:, 0]
    half = 0.5 * np.linalg.norm(axis, axis=1)
    size = np.stack([radius, half, np.zeros_like(half)], axis=1)
    return WallGeoms(type="capsule", size=size, pos=centre, quat=_quat_z_to(axis))


def distance_to_polyline(x: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each query point (Q, 3) to a polyline (P, 3), and the index of the nearest segment."""
    a, b = points[:-1], points[1:]
    ab = b - a
    t = np.einsum("qsk,sk->qs", x[:, None, :] - a[None], ab) / np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    t = np.clip(t, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(x[:, None, :] - closest, axis=2)
    return dist.min(axis=1), dist.argmin(axis=1)


def inside_lumen(x: np.ndarray, points: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Whether each query point (Q, 3) lies inside the tube (points, radii) (radius of the nearest segment)."""
    dist, seg = distance_to_polyline(x, points)
    r = 0.5 * (np.asarray(radii)[seg] + np.asarray(radii)[seg + 1])
    return dist < r


def tube_mesh(points: np.ndarray, radii: np.ndarray, n_around: int) -> tuple[np.ndarray, np.ndarray]:
    """Lumen surface of one segment: (P * n_around, 3) vertices and (F, 3) triangles (open at both ends)."""
    ring = rings(points, radii, n_around)
    verts = ring.reshape(-1, 3)
    faces = []
    for i in range(len(points) - 1):
        for j in range(n_around):
            a, b = i * n_around + j, i * n_around + (j + 1) % n_around
            c, d = a + n_around, b + n_around
            faces += [(a, b, d), (a, d, c)]
    return verts, np.asarray(faces, dtype=np.int32)


def merge_meshes(meshes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (vertices, faces) meshes into one."""
    verts, faces, off = [], [], 0
    for v, f in meshes:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces).astype(np.int32)


def vessel_tree_walls(
    segments: dict[str, tuple[np.ndarray, np.ndarray]],
    *,
    n_around: int,
    stave_radius: float,
    spacing: float,
    opening_clearance: float = 0.0,
) -> tuple[WallGeoms, tuple[np.ndarray, np.ndarray], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Walls and lumen mesh of a tree of tubes.

    Args:
      segments: name -> (centerline (P, 3), radii (P,)); branches should start inside their parent's lumen.
      n_around: staves per ring.
      stave_radius: capsule radius of each stave (m).
      spacing: centerline resampling step (m).
      opening_clearance: staves whose centre is within this distance inside another segment's lumen (radius +
        clearance) are dropped as well, widening the ostia.

    Returns:
      (wall geoms, (visual vertices, faces), resampled segments name -> (points, radii)).
    """
    resampled = {}
    for name, (pts, rad) in segments.items():
        pts = np.asarray(pts, float)
        s_old = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        new = resample_polyline(pts, spacing)
        s_new = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(new, axis=0), axis=1))])
        resampled[name] = (new, np.interp(s_new, s_old, np.asarray(rad, float)))
    all_ends, all_rad, meshes = [], [], []
    for name, (pts, rad) in resampled.items():
        ends, srad = stave_wall(pts, rad, n_around, stave_radius)
        centre = ends.mean(axis=1)
        keep = np.ones(len(ends), bool)
        for other, (opts, orad) in resampled.items():
            if other != name:
                keep &= ~inside_lumen(centre, opts, orad + opening_clearance)
        all_ends.append(ends[keep])
        all_rad.append(srad[keep])
        meshes.append(tube_mesh(pts, rad, n_around))
    walls = capsules_to_geoms(np.concatenate(all_ends), np.concatenate(all_rad))
    return walls, merge_meshes(meshes), resampled
