"""Load a user's own CathSim phantom folder as a ``Phantom`` (nothing of CathSim is shipped with mjxcath).

Folder format (CathSim's phantoms, see docs/PHANTOMS.md): ``<name>.xml`` with ``<mesh name=... file=...>``
assets
(paths relative to the compiler's ``meshdir``, default ``meshes``), a body holding one visual mesh geom
(``contype="0" conaffinity="0"``) and one collision geom per convex hull, and sites (``bca``, ``lcca``); the
hulls
are binary STL files ``meshes/<name>/hull_<i>.stl`` and the lumen surface is ``meshes/<name>/visual.stl``.

The hulls become one ``WallGeoms`` block of type ``mesh`` (vertices centred on their mean, geom ``pos`` = that
mean, so MuJoCo's re-centring of mesh assets puts them back in place), which MuJoCo Warp (``impl="warp"``) and
MuJoCo C (``impl="c"``) simulate with CathSim's 4 mm wall margin and MJX's ``impl="jax"`` cannot: the phantom says
so in ``requires_impl``. ``get_phantom("PATH/phantomN.xml")`` (and ``--env.phantom PATH/phantomN.xml``) loads one.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np

from mjxcath.sim.phantoms.base import Phantom, WallGeoms

CATHSIM_INSERTION_POS = (0.0, 0.0185, 0.0)
"""Where CathSim's catheter tip sits at reset (descending aorta), metres."""
CATHSIM_INSERTION_DIR = (0.0, 1.0, 0.0)
"""CathSim's insertion direction."""
CATHSIM_CAMERA_POS = (-0.03, 0.125, 0.25)
"""CathSim's top camera position (looking down -z, fovy 45 degrees)."""

_STL_DTYPE = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def read_stl(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an STL file (binary, or ASCII as a fallback).

    Returns:
      ((V, 3) float64 unique vertices, (F, 3) int32 triangles).
    """
    with open(path, "rb") as f:
        raw = f.read()
    if len(raw) >= 84:
        n = int(np.frombuffer(raw, "<u4", count=1, offset=80)[0])
        if len(raw) == 84 + 50 * n:
            tri = np.frombuffer(raw, _STL_DTYPE, count=n, offset=84)["v"].astype(float)
            return _index(tri)
    text = raw.decode("ascii", errors="strict")
    if not text.lstrip().startswith("solid"):
        raise ValueError(f"{path}: neither a binary STL (size mismatch) nor an ASCII STL")
    vals = [line.split()[1:4] for line in text.splitlines() if line.strip().startswith("vertex")]
    if len(vals) % 3:
        raise ValueError(f"{path}: ASCII STL with {len(vals)} vertices, not a multiple of 3")
    return _index(np.asarray(vals, float).reshape(-1, 3, 3))


def _index(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3, 3) triangle corners -> unique vertices and (F, 3) indices."""
    verts, inv = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    return verts, inv.reshape(-1, 3).astype(np.int32)


def write_stl(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a binary STL from (V, 3) vertices and (F, 3) triangle indices (normals from the winding)."""
    tri = np.asarray(vertices, float)[np.asarray(faces)]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    rec = np.zeros(len(tri), _STL_DTYPE)
    rec["normal"], rec["v"] = nrm, tri
    with open(path, "wb") as f:
        f.write(b"mjxcath binary STL".ljust(80, b" "))
        f.write(np.uint32(len(tri)).tobytes())
        f.write(rec.tobytes())


def _vec(elem: ET.Element, key: str, default: tuple[float, ...]) -> np.ndarray:
    return np.asarray([float(v) for v in elem.get(key).split()] if elem.get(key) else default, float)


def _quat_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _frame(elem: ET.Element) -> tuple[np.ndarray, np.ndarray]:
    """(pos (3,), rotation (3, 3)) of a body/geom/site element; only ``pos`` and ``quat`` are supported."""
    for key in ("euler", "axisangle", "xyaxes", "zaxis"):
        if elem.get(key) is not None:
            raise NotImplementedError(
                f"<{elem.tag} name={elem.get('name')!r}> uses {key!r}; the importer supports pos/quat only"
            )
    return _vec(elem, "pos", (0.0, 0.0, 0.0)), _quat_mat(_vec(elem, "quat", (1.0, 0.0, 0.0, 0.0)))


def load_cathsim_phantom(
    folder: str | os.PathLike,
    name: str,
    *,
    insertion_pos: tuple[float, float, float] = CATHSIM_INSERTION_POS,
    insertion_dir: tuple[float, float, float] = CATHSIM_INSERTION_DIR,
    camera_pos: tuple[float, float, float] | None = CATHSIM_CAMERA_POS,
) -> Phantom:
    """Load ``<folder>/<name>.xml`` and its meshes as a ``Phantom`` (world frame, metres).

    Args:
      folder: the phantom folder (holding ``<name>.xml`` and ``meshes/``).
      name: phantom name, e.g. ``"phantom3"``.
      insertion_pos: catheter tip position at reset (CathSim's default).
      insertion_dir: pushing direction at the insertion point (normalised here).
      camera_pos: top camera position (CathSim's); None lets the scene place it above the visual mesh.

    Returns:
      A phantom with one ``mesh`` wall block (one geom per hull), the visual mesh (``visual.stl``; the hulls'
      triangles if it is absent), every site as a target (``bca``, ``lcca``, ... in file order) and
      ``requires_impl=("warp", "c")`` (MuJoCo Warp or MuJoCo C: MJX's ``impl="jax"`` rejects the mesh margin).
    Raises:
      FileNotFoundError: no ``<name>.xml``, or a collision hull's mesh file is missing (a missing visual mesh
        falls back as above).
    """
    folder = os.fspath(folder)
    xml_path = os.path.join(folder, f"{name}.xml")
    if not os.path.isfile(xml_path):
        raise FileNotFoundError(f"no CathSim phantom file {xml_path}")
    root = ET.parse(xml_path).getroot()
    compiler = root.find("compiler")
    meshdir = compiler.get("meshdir", "meshes") if compiler is not None else "meshes"
    assets: dict[str, tuple[str | None, np.ndarray]] = {}
    missing: dict[str, list[str]] = {}  # mesh -> the files tried; an error only if a collision geom needs it
    for mesh in root.iter("mesh"):
        file = mesh.get("file")
        if file is None:
            continue
        mname = mesh.get("name") or os.path.splitext(os.path.basename(file))[0]
        cands = [
            os.path.join(folder, meshdir, file),
            os.path.join(folder, "meshes", file),
            os.path.join(folder, file),
        ]
        path = next((c for c in cands if os.path.isfile(c)), None)
        if path is None:
            missing[mname] = cands
        assets[mname] = (path, _vec(mesh, "scale", (1.0, 1.0, 1.0)))

    meshes: dict[str, np.ndarray] = {}
    wall_names, wall_pos = [], []
    visual: tuple[np.ndarray, np.ndarray] | None = None
    hull_tris: list[tuple[np.ndarray, np.ndarray]] = []
    targets: dict[str, np.ndarray] = {}

    def visit(body: ET.Element, pos: np.ndarray, rot: np.ndarray) -> None:
        nonlocal visual
        for site in body.findall("site"):
            p, _ = _frame(site)
            if site.get("name"):
                targets[site.get("name")] = pos + rot @ p
        for geom in body.findall("geom"):
            mname = geom.get("mesh")
            if geom.get("type", "mesh" if mname else "sphere") != "mesh" or mname is None:
                continue
            if mname not in assets:
                raise ValueError(f"geom references unknown mesh {mname!r}")
            gp, gr = _frame(geom)
            path, scale = assets[mname]
            is_visual = geom.get("contype") == "0" and geom.get("conaffinity") == "0"
            if path is None:
                if is_visual:  # a visual mesh only: the fall-backs below stand in for it
                    continue
                raise FileNotFoundError(f"mesh {mname!r}: none of {missing[mname]} exists")
            v, f = read_stl(path)
            world = (pos + rot @ gp) + (v * scale) @ (rot @ gr).T
            if is_visual:
                visual = (world, f)
                continue
            centre = world.mean(axis=0)
            meshes[mname] = world - centre
            wall_names.append(mname)
            wall_pos.append(centre)
            hull_tris.append((world, f))
        for child in body.findall("body"):
            cp, cr = _frame(child)
            visit(child, pos + rot @ cp, rot @ cr)

    worldbody = root.find("worldbody")
    if worldbody is None:
        raise ValueError(f"{xml_path} has no <worldbody>")
    visit(worldbody, np.zeros(3), np.eye(3))
    if not wall_names:
        raise ValueError(f"{xml_path} has no collision mesh geoms")
    if visual is None:
        vis_file = os.path.join(folder, "meshes", name, "visual.stl")
        if os.path.isfile(vis_file):
            visual = read_stl(vis_file)
        else:
            verts, faces, off = [], [], 0
            for v, f in hull_tris:
                verts.append(v)
                faces.append(f + off)
                off += len(v)
            visual = (np.concatenate(verts), np.concatenate(faces).astype(np.int32))
    n = len(wall_names)
    walls = WallGeoms(
        type="mesh",
        size=np.zeros((n, 3)),
        pos=np.asarray(wall_pos),
        quat=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        mesh=tuple(wall_names),
    )
    d = np.asarray(insertion_dir, float)
    return Phantom(
        name=name,
        walls=(walls,),
        visual_vertices=visual[0],
        visual_faces=visual[1],
        insertion_pos=np.asarray(insertion_pos, float),
        insertion_dir=d / np.linalg.norm(d),
        targets=targets,
        meshes=meshes,
        requires_impl=("warp", "c"),
        camera_pos=None if camera_pos is None else np.asarray(camera_pos, float),
    )
