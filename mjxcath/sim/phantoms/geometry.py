"""Vessel geometry from centerlines: smooth polylines, transport frames, capsule-stave walls, lumen meshes.

A vessel segment is a centerline (P, 3) with a lumen radius per point. Its wall is a cage of capsule "staves":
``n_around`` capsules per centerline segment, each joining the wall points of two consecutive rings. Capsules are
swept spheres, so consecutive staves meet without gaps at any bend, and capsule-capsule collision is the cheapest
primitive pair in both MJX backends (margins supported). Openings (branch ostia) are made by dropping the staves that
lie inside another segment's lumen.
"""

from __future__ import annotations

import numpy as np

from mjxcath.sim.phantoms.base import WallGeoms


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


# --- additions for branching trees with closed ends and clipped ostia (used by the aortic arch phantoms) ---


def cap_end(points: np.ndarray, radii: np.ndarray, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Close the far end of a segment with a hemispherical dome.

    Args:
      points: (P, 3) centerline.
      radii: (P,) lumen radii.
      n: number of dome points appended.

    Returns:
      ((P + n, 3) points, (P + n,) radii): the centerline extended by the end radius along its last direction,
      with radii ``r cos(theta)`` falling to 0, so the stave rings converge to a point and close the lumen.
    """
    points = np.asarray(points, float)
    radii = np.asarray(radii, float)
    t = points[-1] - points[-2]
    t = t / np.linalg.norm(t)
    theta = np.linspace(0.0, np.pi / 2, n + 1)[1:]
    ext = points[-1] + radii[-1] * np.sin(theta)[:, None] * t
    rad = radii[-1] * np.cos(theta)
    rad[-1] = 0.0
    return np.concatenate([points, ext]), np.concatenate([radii, rad])


def resample_segment(points: np.ndarray, radii: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a centerline (P, 3) and its radii (P,) at (almost) uniform arc-length ``spacing``."""
    points = np.asarray(points, float)
    s_old = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    new = resample_polyline(points, spacing)
    s_new = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(new, axis=0), axis=1))])
    return new, np.interp(s_new, s_old, np.asarray(radii, float))


def _outside_all(x: np.ndarray, others: list[tuple[np.ndarray, np.ndarray]], pad: float) -> np.ndarray:
    """(Q,) whether each point lies outside every tube (points, radii + pad) of ``others``."""
    out = np.ones(len(x), bool)
    for pts, rad in others:
        out &= ~inside_lumen(x, pts, rad + pad)
    return out


def clip_staves(
    ends: np.ndarray,
    others: list[tuple[np.ndarray, np.ndarray]],
    pad: float,
    n_samples: int = 17,
    n_bisect: int = 12,
) -> np.ndarray:
    """Cut capsule staves where they enter other tubes, keeping the pieces outside.

    A stave crossing another segment's tube (radius + ``pad``) is shortened to end on that tube's surface; a
    stave entirely inside is dropped. With ``pad`` = stave radius the cut ends' caps touch the other lumen's
    surface, so ostia are open to the full branch radius while the two walls still overlap at the seam.

    Args:
      ends: (S, 2, 3) stave axis end points.
      others: tubes (centerline (P, 3), radii (P,)) that cut the staves.
      pad: added to the radii of ``others``.
      n_samples: samples per stave used to find the crossings.
      n_bisect: bisection steps refining each crossing.

    Returns:
      (S', 2, 3) end points of the kept pieces (pieces of zero length are kept as spheres of tiny length).
    """
    if not others or len(ends) == 0:
        return ends
    t = np.linspace(0.0, 1.0, n_samples)
    a, b = ends[:, 0], ends[:, 1]
    x = a[:, None] + t[None, :, None] * (b - a)[:, None]
    out = _outside_all(x.reshape(-1, 3), others, pad).reshape(len(ends), n_samples)
    full = out.all(axis=1)
    pieces = [ends[full]]
    for i in np.nonzero(~full & out.any(axis=1))[0]:
        o = out[i]
        # runs of outside samples; each run's boundaries are refined towards the true crossing
        edges = np.flatnonzero(np.diff(np.concatenate([[0], o.astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            lo_t, hi_t = t[start], t[stop - 1]
            if start > 0:  # crossing between t[start - 1] (inside) and t[start] (outside)
                lo_t = _bisect(a[i], b[i], t[start - 1], t[start], others, pad, n_bisect)
            if stop < n_samples:  # crossing between t[stop - 1] (outside) and t[stop] (inside)
                hi_t = _bisect(a[i], b[i], t[stop], t[stop - 1], others, pad, n_bisect)
            p0 = a[i] + lo_t * (b[i] - a[i])
            p1 = a[i] + hi_t * (b[i] - a[i])
            pieces.append(np.stack([p0, p1])[None])
    return np.concatenate(pieces)


def _bisect(
    a: np.ndarray,
    b: np.ndarray,
    t_in: float,
    t_out: float,
    others: list[tuple[np.ndarray, np.ndarray]],
    pad: float,
    n: int,
) -> float:
    """Parameter (on segment a-b) of the crossing between an inside parameter and an outside one; returns the
    outside side of the final bracket."""
    for _ in range(n):
        mid = 0.5 * (t_in + t_out)
        if _outside_all((a + mid * (b - a))[None], others, pad)[0]:
            t_out = mid
        else:
            t_in = mid
    return t_out


def clipped_tree_walls(
    segments: dict[str, tuple[np.ndarray, np.ndarray, int]],
    *,
    stave_radius: float,
    spacing: float,
) -> tuple[WallGeoms, tuple[np.ndarray, np.ndarray], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Walls and lumen mesh of a tree of tubes, each with its own number of staves per ring.

    Unlike ``vessel_tree_walls`` (which drops whole staves whose centre lies in another lumen), staves are cut
    where they enter another segment's tube of radius (lumen + stave radius): the ostium is open to the full
    branch lumen and the two walls overlap along the seam, which leaves no slit at the junction.

    Args:
      segments: name -> (centerline (P, 3), radii (P,), staves per ring); branches start inside their parent.
      stave_radius: capsule radius of each stave (m).
      spacing: centerline resampling step (m).

    Returns:
      (wall geoms, (visual vertices, faces), resampled segments name -> (points, radii)).
    """
    resampled = {name: resample_segment(p, r, spacing) for name, (p, r, _) in segments.items()}
    all_ends, meshes = [], []
    for name, (_, _, n_around) in segments.items():
        pts, rad = resampled[name]
        ends, _ = stave_wall(pts, rad, n_around, stave_radius)
        others = [v for k, v in resampled.items() if k != name]
        all_ends.append(clip_staves(ends, others, stave_radius))
        meshes.append(tube_mesh(pts, rad, n_around))
    ends = np.concatenate(all_ends)
    # capsules need a positive half-length: stretch degenerate pieces to 1 micrometre along any direction
    short = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1) < 2e-6
    ends[short, 1] = ends[short, 0] + np.array([0.0, 0.0, 2e-6])
    walls = capsules_to_geoms(ends, np.full(len(ends), stave_radius))
    return walls, merge_meshes(meshes), resampled


def capsule_ends(walls: WallGeoms) -> np.ndarray:
    """(N, 2, 3) axis end points of a block of capsule geoms (inverse of ``capsules_to_geoms``)."""
    if walls.type != "capsule":
        raise ValueError(f"capsule_ends needs capsule geoms, got {walls.type!r}")
    w, x, y, z = walls.quat.T
    # third column of the rotation matrix: the capsule axis (local +z) in world coordinates
    axis = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
    half = walls.size[:, 1:2] * axis
    return np.stack([walls.pos - half, walls.pos + half], axis=1)


def distance_to_capsules(
    x: np.ndarray, ends: np.ndarray, radius: np.ndarray | float, chunk: int = 1024
) -> np.ndarray:
    """(Q,) distance from each query point (Q, 3) to the nearest capsule surface (negative inside a capsule).

    Args:
      x: (Q, 3) query points.
      ends: (S, 2, 3) capsule axis end points.
      radius: (S,) capsule radii, or one radius for all.
      chunk: query points per batch (memory: chunk * S * 3 floats).
    """
    x = np.asarray(x, float)
    a, ab = ends[:, 0], ends[:, 1] - ends[:, 0]
    ab2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    rad = np.broadcast_to(np.asarray(radius, float), (len(ends),))
    out = np.empty(len(x))
    for i in range(0, len(x), chunk):
        q = x[i : i + chunk]
        d = q[:, None, :] - a[None]
        t = np.clip(np.einsum("qsk,sk->qs", d, ab) / ab2, 0.0, 1.0)
        dist = np.linalg.norm(d - t[..., None] * ab[None], axis=2) - rad[None]
        out[i : i + chunk] = dist.min(axis=1)
    return out


def wall_midsurface_samples(
    segments: dict[str, tuple[np.ndarray, np.ndarray]], stave_radius: float, step: float
) -> np.ndarray:
    """(N, 3) points on the boundary of the union of tubes (lumen radius + stave radius), spaced ~``step``.

    This surface runs through the middle of the stave wall and encloses the lumen (except at open ends). A
    ball leaving the lumen must cross it, so if every point of it lies within ``r`` of a stave surface, no
    ball of radius > ``r`` (+ the sampling error, at most ~``step`` / sqrt(2)) can get out between the staves.
    """
    out = []
    for name, (pts, rad) in segments.items():
        p, r = resample_segment(pts, rad, step)
        n_around = max(int(np.ceil(2 * np.pi * (r.max() + stave_radius) / step)), 8)
        x = rings(p, r + stave_radius, n_around).reshape(-1, 3)
        others = [v for k, v in segments.items() if k != name]
        out.append(x[_outside_all(x, others, stave_radius)])
    return np.concatenate(out)


def distance_to_capsules_near(
    x: np.ndarray, ends: np.ndarray, radius: np.ndarray | float, cutoff: float
) -> np.ndarray:
    """Like ``distance_to_capsules``, but only exact below ``cutoff``: (Q,) distances, ``cutoff`` where larger.

    Uses a k-d tree over the capsule centres, so it scales to ~1e5 query points and thousands of capsules.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(x, float)
    rad = np.broadcast_to(np.asarray(radius, float), (len(ends),))
    centre = ends.mean(axis=1)
    reach = 0.5 * np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1).max() + rad.max() + cutoff
    cand = cKDTree(centre).query_ball_point(x, reach)
    counts = np.array([len(c) for c in cand])
    out = np.full(len(x), cutoff)
    if counts.sum() == 0:
        return out
    qi = np.repeat(np.arange(len(x)), counts)
    si = np.concatenate([np.asarray(c, dtype=np.int64) for c in cand if c])
    a, ab = ends[si, 0], ends[si, 1] - ends[si, 0]
    d = x[qi] - a
    t = np.clip(np.sum(d * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-18), 0.0, 1.0)
    dist = np.linalg.norm(d - t[:, None] * ab, axis=1) - rad[si]
    np.minimum.at(out, qi, dist)
    return np.minimum(out, cutoff)
