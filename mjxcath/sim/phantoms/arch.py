"""Procedural aortic arch phantoms: Type-I, Type-II and Type-III arches with BCA, LCCA and LSA.

Layout (world frame, metres): the arch lies in the plane z = 0, which the top camera (looking down -z, image
right = +x, up = +y) sees face on, like a left-anterior-oblique angiogram. +y is cranial. The catheter enters
the descending aorta at ``insertion_pos`` = (0, ``insertion_y``, 0) going +y (transfemoral route), climbs over
the arch (which bends towards -x) and reaches the left subclavian (LSA), left common carotid (LCCA) and
finally
the brachiocephalic (BCA) ostia, in that order. The ascending aorta comes back down at x = -``arch_width`` and
ends in a dome (the aortic root); the great vessels leave the top of the arch cranially (+y), the BCA leaning
to the patient's right (-x), the LSA to the left (+x). Branches end in domes; the descending aorta is open
below the insertion point.

Anatomical sizes in ``ArchParams`` are life size (adult) and are multiplied by ``scale``: with the 4 mm wall
contact margin of CathSim a 1 mm catheter needs lumen radii > 4.5 mm, which adult branch arteries (LCCA
~3.5 mm) do not have, so the phantoms are ``scale`` = 1.8 times life size, like CathSim's (1.5-2.5x). Layout
and discretisation fields (insertion, target depth, staves) are in simulation metres and are not scaled.

Walls: capsule staves cut where they enter another vessel's lumen (``clipped_tree_walls``): open ostia of the
full branch radius, overlapping walls at the seams, rings of overlapping staves (no gap at all), closed domes.

Arch type (Madhwal et al. 2008; Casserly et al. 2005), from the height ``drop`` of the BCA origin (where the
BCA
centerline leaves the aortic lumen) below the top of the outer curvature of the arch:
  Type I: all great vessels arise at the level of the outer curvature (drop < 1 LCCA diameter);
  Type II: the BCA arises between the outer and the inner curvature (1 LCCA diameter <= drop < depth of the
  arch lumen at its top, outer minus inner curvature);
  Type III: the BCA arises below the inner curvature.
The diameter-multiple variant (I: < 1, II: 1-2, III: >= 2 LCCA diameters) is reported as well; the presets
and the
sampler's arches are unambiguous (both rules agree).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjxcath.sim.phantoms.base import Phantom
from mjxcath.sim.phantoms.geometry import (
    cap_end,
    clipped_tree_walls,
    inside_lumen,
)
from mjxcath.sim.phantoms.registry import register_phantom

CATHETER_RADIUS = 0.0005
"""Catheter radius (m) the anatomy is sized for."""
WALL_MARGIN = 0.004
"""Wall contact margin (m): contacts act when the catheter is this close to a wall geom (CathSim 2024)."""
BRANCHES = ("lsa", "lcca", "bca")
"""Great vessels in the order the catheter meets them from the descending aorta."""


@dataclasses.dataclass(frozen=True)
class ArchParams:
    """Parameters of a procedural aortic arch.

    Anatomical fields (lengths ``r_*``, ``arch_*``, ``ascending_length``, ``*_length``) are life size in
    metres and
    are multiplied by ``scale``; angles are in degrees; layout and discretisation fields are simulation
    metres.
    ``*_at`` gives a branch origin as the ellipse parameter angle of the arch centerline: 0 at the descending
    limb, 90 at the top of the arch, 180 at the ascending limb. ``*_angle`` tilts a branch from cranial (+y)
    towards the patient's right (-x, positive) or left (+x, negative); ``*_elevation`` tilts it out of the
    arch
    plane towards the camera (+z).
    """

    scale: float = 1.8
    """Global size factor applied to the anatomical fields (1.8x life size keeps the branches enterable
    and the route to the BCA within the 0.2 m slider range)."""
    r_ascending: float = 0.014
    """Lumen radius of the ascending aorta (life size; adult diameter ~28-33 mm)."""
    r_arch: float = 0.0125
    """Lumen radius at the top of the arch (life size; ~25 mm diameter)."""
    r_descending: float = 0.011
    """Lumen radius of the descending aorta (life size; ~22-25 mm diameter)."""
    arch_width: float = 0.04
    """Distance between the ascending and descending centerlines (life size)."""
    arch_height: float = 0.022
    """Height of the arch-top centerline above the level where both limbs become straight (life size)."""
    ascending_length: float = 0.01
    """Straight ascending aorta below that level, down to the aortic root dome (life size)."""
    r_bca: float = 0.006
    """BCA lumen radius (life size; ~12 mm diameter)."""
    r_lcca: float = 0.0036
    """LCCA lumen radius (life size; ~7 mm diameter)."""
    r_lsa: float = 0.0045
    """LSA lumen radius (life size; ~9 mm diameter)."""
    bca_at: float = 96.0
    """BCA origin on the arch (ellipse parameter angle, degrees; 96 rather than the first layout's 108 puts
    the BCA ostium where the stiff wire, pivoting on the inner curvature, meets the outer wall:
    ``scripts/scripted_bca.py`` then reaches the target, see docs/PHANTOMS.md)."""
    lcca_at: float = 86.0
    """LCCA origin on the arch (degrees)."""
    lsa_at: float = 50.0
    """LSA origin on the arch (degrees)."""
    bca_angle: float = 30.0
    """BCA tilt from cranial towards the patient's right (-x), degrees."""
    lcca_angle: float = -15.0
    """LCCA tilt from cranial towards -x, degrees."""
    lsa_angle: float = -50.0
    """LSA tilt from cranial towards -x (negative: towards +x), degrees."""
    bca_elevation: float = 0.0
    """BCA tilt out of the arch plane towards +z, degrees."""
    lcca_elevation: float = 0.0
    """LCCA tilt towards +z, degrees."""
    lsa_elevation: float = 0.0
    """LSA tilt towards +z, degrees."""
    bca_length: float = 0.03
    """BCA length modelled past its origin (life size; truncated before the bifurcation, ~35-45 mm)."""
    lcca_length: float = 0.026
    """LCCA length modelled past its origin (life size, truncated)."""
    lsa_length: float = 0.026
    """LSA length modelled past its origin (life size, truncated)."""
    insertion_y: float = 0.0185
    """y of the insertion point (catheter tip at reset) on the descending centerline x = z = 0 (sim
    metres)."""
    insertion_to_arch: float = 0.005
    """Straight descending aorta from the insertion point up to the start of the arch (sim metres)."""
    inlet_behind: float = 0.03
    """Length of open descending aorta behind (below) the insertion point (sim metres)."""
    target_depth: float = 0.02
    """Distance of each target past its branch origin, along the branch centerline (sim metres)."""
    n_around_aorta: int = 40
    """Staves per ring of the aorta."""
    n_around_branch: int = 20
    """Staves per ring of each branch."""
    stave_radius: float = 0.0025
    """Capsule radius of the wall staves (sim metres)."""
    spacing: float = 0.008
    """Centerline step between stave rings (sim metres)."""


ARCH1 = ArchParams()
"""Type-I arch: the great vessels arise from the top of the arch."""
ARCH2 = dataclasses.replace(
    ArchParams(),
    arch_width=0.046,
    arch_height=0.028,
    bca_at=115.0,
    lcca_at=92.0,
    lsa_at=50.0,
    bca_angle=60.0,
    lcca_angle=-15.0,
    lsa_angle=-50.0,
    lcca_elevation=-20.0,
    lsa_elevation=20.0,
)
"""Type-II arch: elongated arch, the BCA arises between the outer and inner curvature (drop 14.4 mm, 1.11 LCCA
diameters). Adjusted for reachability by the stiff CathSim wire (first layout: BCA at 142 deg tilted 25 deg,
LCCA 106, LSA 62, all in plane, which ``scripts/scripted_bca.py`` could not reach): the BCA leaves nearer the
arch top and more laterally (take-off ~60 deg from cranial), so its ostium lies where the wire, pivoting on the
inner curvature, meets the outer wall; LCCA and LSA lean 20 deg out of the arch plane so the wire sliding along
the outer wall in the plane passes their ostia (see docs/PHANTOMS.md)."""
ARCH3 = dataclasses.replace(
    ArchParams(),
    arch_width=0.05,
    arch_height=0.036,
    ascending_length=0.004,
    bca_at=168.0,
    lcca_at=122.0,
    lsa_at=75.0,
    bca_angle=45.0,
    lcca_angle=-15.0,
    lsa_angle=-50.0,
)
"""Type-III arch: very elongated arch, the BCA arises below the inner curvature."""
PRESETS = {1: ARCH1, 2: ARCH2, 3: ARCH3}
"""Arch type -> preset parameters."""


@dataclasses.dataclass(frozen=True)
class ArchMeasures:
    """Arch-type measurements of a built arch (sim metres, y is cranial).

    Attributes:
      outer_top: y of the top of the outer curvature of the arch lumen.
      inner_top: y of the top of the inner curvature.
      bca_origin: (3,) where the BCA centerline leaves the aortic lumen.
      lcca_diameter: LCCA lumen diameter.
      drop: ``outer_top - bca_origin[1]``.
    """

    outer_top: float
    inner_top: float
    bca_origin: np.ndarray
    lcca_diameter: float
    drop: float

    @property
    def drop_in_lcca_diameters(self) -> float:
        """The drop in LCCA diameters."""
        return self.drop / self.lcca_diameter

    @property
    def arch_type(self) -> int:
        """Type by curvature levels: I within one LCCA diameter of the outer curvature, III below the
        inner."""
        if self.drop < self.lcca_diameter:
            return 1
        return 2 if self.bca_origin[1] > self.inner_top else 3

    @property
    def arch_type_by_diameters(self) -> int:
        """Type by LCCA-diameter multiples: I < 1, II in [1, 2), III >= 2."""
        return 1 if self.drop_in_lcca_diameters < 1 else (2 if self.drop_in_lcca_diameters < 2 else 3)


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Centerlines of a built arch (internal)."""

    aorta: np.ndarray  # (P, 3) from the open inlet to the aortic root (before the dome)
    aorta_r: np.ndarray  # (P,)
    arch_phi: np.ndarray  # (P,) ellipse angle per aorta point (-1 on the descending limb, 4 on the ascending)
    branches: dict[str, tuple[np.ndarray, np.ndarray, float]]  # name -> (points, radii, origin distance)
    insertion_index: int


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _branch_direction(angle_deg: float, elevation_deg: float) -> np.ndarray:
    a, e = np.deg2rad(angle_deg), np.deg2rad(elevation_deg)
    return np.array([-np.sin(a) * np.cos(e), np.cos(a) * np.cos(e), np.sin(e)])


def _arch_point(p: ArchParams, phi_deg: float) -> np.ndarray:
    """Arch centerline point at ellipse angle ``phi_deg`` (half axes: width / 2 along x, height along y)."""
    a, b = 0.5 * p.arch_width * p.scale, p.arch_height * p.scale
    y0 = p.insertion_y + p.insertion_to_arch
    phi = np.deg2rad(phi_deg)
    return np.array([-a + a * np.cos(phi), y0 + b * np.sin(phi), 0.0])


def _aorta_radius(p: ArchParams, phi_deg: np.ndarray) -> np.ndarray:
    """Lumen radius along the arch: descending -> arch top -> ascending, linear in the ellipse angle."""
    s = p.scale
    return np.interp(phi_deg, [0.0, 90.0, 180.0], [p.r_descending * s, p.r_arch * s, p.r_ascending * s])


def _layout(p: ArchParams) -> _Layout:
    s = p.scale
    y0 = p.insertion_y + p.insertion_to_arch
    y_in = p.insertion_y - p.inlet_behind
    n_desc = max(int(np.ceil((y0 - y_in) / 0.002)), 2)
    desc = np.stack(
        [np.zeros(n_desc), np.linspace(y_in, y0, n_desc, endpoint=False), np.zeros(n_desc)], axis=1
    )
    phis = np.linspace(0.0, 180.0, 181)
    arch = np.stack([_arch_point(p, f) for f in phis])
    asc_len = p.ascending_length * s
    n_asc = max(int(np.ceil(asc_len / 0.002)), 2)
    asc = arch[-1] + np.linspace(0.0, asc_len, n_asc + 1)[1:, None] * np.array([0.0, -1.0, 0.0])
    aorta = np.concatenate([desc, arch, asc])
    arch_phi = np.concatenate([np.full(n_desc, -1.0), phis, np.full(n_asc, 181.0)])
    aorta_r = np.concatenate(
        [np.full(n_desc, p.r_descending * s), _aorta_radius(p, phis), np.full(n_asc, p.r_ascending * s)]
    )
    insertion_index = int(np.argmin(np.abs(desc[:, 1] - p.insertion_y)))
    branches = {}
    for name in BRANCHES:
        at, angle, elev = (getattr(p, f"{name}_{k}") for k in ("at", "angle", "elevation"))
        r = getattr(p, f"r_{name}") * s
        start = _arch_point(p, at)
        d = _branch_direction(angle, elev)
        # origin: where the branch centerline leaves the aortic lumen (bisection along the branch)
        lo, hi = 0.0, 4.0 * p.r_ascending * s
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if inside_lumen((start + mid * d)[None], aorta, aorta_r)[0]:
                lo = mid
            else:
                hi = mid
        origin = hi
        length = origin + getattr(p, f"{name}_length") * s
        n = max(int(np.ceil(length / 0.002)), 2)
        pts = start + np.linspace(0.0, length, n + 1)[:, None] * d
        branches[name] = (pts, np.full(len(pts), r), origin)
    return _Layout(aorta, aorta_r, arch_phi, branches, insertion_index)


def arch_measures(params: ArchParams) -> ArchMeasures:
    """Arch-type measurements (heights in sim metres) of the arch built from ``params``."""
    lay = _layout(params)
    on_arch = (lay.arch_phi >= 0) & (lay.arch_phi <= 180)
    pts, r, phi = lay.aorta[on_arch], lay.aorta_r[on_arch], np.deg2rad(lay.arch_phi[on_arch])
    a, b = 0.5 * params.arch_width * params.scale, params.arch_height * params.scale
    # outward normal of the ellipse (x = -a + a cos phi, y = y0 + b sin phi): (b cos phi, a sin phi)
    # normalised
    nrm = np.stack([b * np.cos(phi), a * np.sin(phi)], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    outer = float(np.max(pts[:, 1] + r * nrm[:, 1]))
    inner = float(np.max(pts[:, 1] - r * nrm[:, 1]))
    bpts, _, origin = lay.branches["bca"]
    d = _unit(bpts[-1] - bpts[0])
    bca_origin = bpts[0] + origin * d
    return ArchMeasures(
        outer_top=outer,
        inner_top=inner,
        bca_origin=bca_origin,
        lcca_diameter=2 * params.r_lcca * params.scale,
        drop=outer - float(bca_origin[1]),
    )


def arch_type(params: ArchParams) -> int:
    """Clinical arch type (1, 2 or 3) of the arch built from ``params`` (see the module docstring)."""
    return arch_measures(params).arch_type


def arch_segments(params: ArchParams) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Lumen tubes of the arch: name (``aorta``, ``lsa``, ``lcca``, ``bca``) -> (centerline (P, 3), radii
    (P,)),
    including the closing domes; the lumen is the union of these tubes."""
    lay = _layout(params)
    segs = {"aorta": cap_end(lay.aorta, lay.aorta_r)}
    for name, (pts, rad, _) in lay.branches.items():
        segs[name] = cap_end(pts, rad)
    return segs


def _path_to(lay: _Layout, params: ArchParams, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(P, 4) centerline from the insertion point to the target of ``name`` and the target (3,)."""
    pts, rad, origin = lay.branches[name]
    at = getattr(params, f"{name}_at")
    keep = (np.arange(len(lay.aorta)) >= lay.insertion_index) & (lay.arch_phi < at)
    main = np.concatenate([lay.aorta[keep], lay.aorta_r[keep, None]], axis=1)
    d = _unit(pts[-1] - pts[0])
    depth = origin + params.target_depth
    target = pts[0] + depth * d
    s = np.linalg.norm(pts - pts[0], axis=1)
    br = np.concatenate([pts[s < depth], target[None]])
    branch = np.concatenate([br, np.full((len(br), 1), rad[0])], axis=1)
    return np.concatenate([main, branch]), target


def validate_arch(params: ArchParams) -> list[str]:
    """Problems that make an arch unusable (empty list: valid).

    Checks: the arch centerline bends no tighter than its lumen radius (+ staves, 2 mm); every branch lumen
    is wider than catheter radius + wall margin + 1 mm; the target lies inside its
    branch, before the closing dome; the branch origins are ordered LSA, LCCA, BCA along the arch; the
    branches'
    lumens (from their origins on) stay apart by at least two stave radii.
    """
    p = params
    problems = []
    need = CATHETER_RADIUS + WALL_MARGIN + 0.001
    a, b = 0.5 * p.arch_width * p.scale, p.arch_height * p.scale
    bend = min(a * a / b, b * b / a)  # smallest radius of curvature of the arch centerline (an ellipse)
    r_max = max(p.r_ascending, p.r_arch, p.r_descending) * p.scale
    if bend < r_max + p.stave_radius + 0.002:
        problems.append(
            f"arch bends too tightly: curvature radius {bend * 1e3:.1f} mm for a {r_max * 1e3:.1f} mm lumen"
        )
    for name in BRANCHES:
        r = getattr(p, f"r_{name}") * p.scale
        if r < need:
            problems.append(f"{name} lumen radius {r * 1e3:.1f} mm < {need * 1e3:.1f} mm")
        if getattr(p, f"{name}_length") * p.scale < p.target_depth + 0.005:
            problems.append(f"{name} is too short for target_depth {p.target_depth}")
    if not 0 < p.lsa_at < p.lcca_at < p.bca_at < 180:
        problems.append("branch origins must satisfy 0 < lsa_at < lcca_at < bca_at < 180")
    lay = _layout(p)
    names = list(BRANCHES)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            pa, ra, oa = lay.branches[a]
            pb, rb, ob = lay.branches[b]
            qa = pa[np.linalg.norm(pa - pa[0], axis=1) >= oa]
            qb = pb[np.linalg.norm(pb - pb[0], axis=1) >= ob]
            gap = np.min(np.linalg.norm(qa[:, None] - qb[None], axis=2)) - ra[0] - rb[0]
            if gap < 2 * p.stave_radius:
                problems.append(f"{a} and {b} lumens are only {gap * 1e3:.1f} mm apart")
    return problems


def make_arch(params: ArchParams = ARCH1, name: str = "arch") -> Phantom:
    """Build an aortic arch phantom from its parameters (deterministic: same params, identical arrays).

    Raises:
      ValueError: if ``validate_arch`` finds problems.
    """
    problems = validate_arch(params)
    if problems:
        raise ValueError(f"invalid arch parameters: {'; '.join(problems)}")
    p = params
    lay = _layout(p)
    segs = arch_segments(p)
    n_around = {"aorta": p.n_around_aorta} | {b: p.n_around_branch for b in BRANCHES}
    walls, (verts, faces), _ = clipped_tree_walls(
        {k: (pts, rad, n_around[k]) for k, (pts, rad) in segs.items()},
        stave_radius=p.stave_radius,
        spacing=p.spacing,
    )
    targets, centerlines = {}, {}
    for b in reversed(BRANCHES):  # bca first: the default target
        centerlines[b], targets[b] = _path_to(lay, p, b)
    return Phantom(
        name=name,
        walls=(walls,),
        visual_vertices=verts,
        visual_faces=faces,
        insertion_pos=lay.aorta[lay.insertion_index].copy(),
        insertion_dir=np.array([0.0, 1.0, 0.0]),
        targets=targets,
        centerlines=centerlines,
        lumen={k: np.concatenate([pts, r[:, None]], axis=1) for k, (pts, r) in segs.items()},
    )


def sample_arch_params(
    rng: np.random.Generator,
    types: tuple[int, ...] = (1, 2, 3),
    base: ArchParams | None = None,
    max_tries: int = 200,
) -> ArchParams:
    """Random valid arch parameters for domain randomisation.

    Picks a type uniformly from ``types``, perturbs that type's preset (sizes +-8 %, branch origins +-5 deg,
    branch tilts +-8 deg, elevations +-10 deg) and redraws until the arch is valid and both type rules give
    the
    chosen type.

    Args:
      rng: numpy random generator (the only source of randomness).
      types: arch types to draw from.
      base: if given, its non-anatomical fields (scale, layout, discretisation) are used instead of the
      preset's.
      max_tries: redraws before giving up.
    """
    kind = int(rng.choice(np.asarray(types)))
    preset = PRESETS[kind]
    if base is not None:
        keep = ("scale", "insertion_y", "insertion_to_arch", "inlet_behind", "target_depth", "n_around_aorta")
        keep += ("n_around_branch", "stave_radius", "spacing")
        preset = dataclasses.replace(preset, **{k: getattr(base, k) for k in keep})
    sizes = ("r_ascending", "r_arch", "r_descending", "arch_width", "arch_height", "r_bca", "r_lcca", "r_lsa")
    for _ in range(max_tries):
        ch: dict[str, float] = {k: getattr(preset, k) * rng.uniform(0.92, 1.08) for k in sizes}
        for b in BRANCHES:
            ch[f"{b}_at"] = getattr(preset, f"{b}_at") + rng.uniform(-5.0, 5.0)
            ch[f"{b}_angle"] = getattr(preset, f"{b}_angle") + rng.uniform(-8.0, 8.0)
            ch[f"{b}_elevation"] = getattr(preset, f"{b}_elevation") + rng.uniform(-10.0, 10.0)
        cand = dataclasses.replace(preset, **ch)
        if validate_arch(cand):
            continue
        m = arch_measures(cand)
        if m.arch_type == kind and m.arch_type_by_diameters == kind:
            return cand
    raise RuntimeError(f"no valid type-{kind} arch found in {max_tries} draws")


def arch1(**overrides: float) -> Phantom:
    """The Type-I arch ``arch1`` (keyword arguments override ``ArchParams`` fields)."""
    return make_arch(dataclasses.replace(ARCH1, **overrides), name="arch1")


def arch2(**overrides: float) -> Phantom:
    """The Type-II arch ``arch2`` (keyword arguments override ``ArchParams`` fields)."""
    return make_arch(dataclasses.replace(ARCH2, **overrides), name="arch2")


def arch3(**overrides: float) -> Phantom:
    """The Type-III arch ``arch3`` (keyword arguments override ``ArchParams`` fields)."""
    return make_arch(dataclasses.replace(ARCH3, **overrides), name="arch3")


register_phantom("arch1", arch1)
register_phantom("arch2", arch2)
register_phantom("arch3", arch3)
