"""Named simulation presets: a catheter config and a physics config that go together.

``exact`` is CathSim 2024 (the ``cathsim()`` wire on the ``"cathsim"`` physics options). The fast presets
trade fidelity for speed along the axes that matter for cost: the fluid model (in MuJoCo C, implicitfast +
ellipsoid fluid derivatives cost ~20x), the number of links (a coarser chain of longer links, see
``coarsen_catheter``), the physics step (the control step stays 12 ms) and the constraint solver's iteration
cap and tolerance.

Their fidelity against ``exact`` is measured by ``mjxcath.sim.fidelity`` (``scripts/fidelity.py``; results in
``docs/FIDELITY.md``). A fast preset is acceptable when its mean head deviation from ``exact`` is below 2 mm.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from mjxcath.sim.catheter import CatheterConfig, cathsim, tiny
from mjxcath.sim.physics import PHYSICS_PRESETS, PhysicsConfig

TRAINING_DEFAULT = "nofluid_stiff"
"""The training default: CathSim 2024 physics without the fluid model and with the stiffest wall contacts MuJoCo
allows at a 4 ms step (wall ``solref`` 8 ms instead of 20 ms). It is the only preset found that holds the wall in
the adversarial wall check (``mjxcath.sim.fidelity.wall_check``: full push with full rotation into the wall of tube,
arch1 and arch2; docs/FIDELITY.md, "Wall check"), the trained DDPG policy's head stays in the lumen with it (0 of 4
episodes outside, like ``nofluid``; ``nofluid_dt12``: 4 of 4), and its mean head deviation from ``exact`` is
0.49 mm. Same MuJoCo C cost per control step as ``nofluid``. ``nofluid`` (default 20 ms contacts) lets full push +
rotation through the tube's wall; ``nofluid_dt12`` and ``stiff_dt6`` are faster but do not hold the wall."""


def coarsen_catheter(
    base: CatheterConfig, num_links: int, num_tip_links: int, *, scale_armature: bool = False
) -> CatheterConfig:
    """The same wire discretised with fewer (or more), longer links.

    Kept: the length from the base link centre to the head (``base.length``), the 0.5 mm overlap of
    neighbouring capsules, the hinges halfway between link centres, the continuum bending stiffness ``EI ~ k *
    pitch`` along the body (hinge stiffness ``k' = k(s) * p / p'`` at the same arc length ``s``, so the
    0.995-per-link decay becomes ``0.995 ** (p' / p)`` per new link), the tip's bending stiffness and damping
    per length, its total pre-curvature (the sum of rest angles, ``num_tip_links * tip_springref``) and the
    mass per length. Per-joint armature is kept unless ``scale_armature`` (then it scales with the pitch,
    keeping the rotational inertia per length).

    Args:
      base: the wire to coarsen (normally ``cathsim()``).
      num_links: body links of the new wire, the base link included.
      num_tip_links: tip links of the new wire (>= 1 when the base has a tip).
      scale_armature: scale each hinge's armature by ``p' / p``.

    Returns:
      The new config (``length`` equal to ``base.length``).
    """
    if base.num_tip_links > 0 and num_tip_links < 1:
        raise ValueError("coarsen_catheter needs num_tip_links >= 1 when the base wire has a tip")
    total = num_links + num_tip_links
    pitch = base.length / (total - 1)
    ratio = pitch / base.pitch  # p' / p
    overlap = 2 * (base.half_length + base.radius) - base.pitch
    half_length = 0.5 * (pitch + overlap) - base.radius
    if half_length <= 0:
        raise ValueError(f"pitch {pitch} too short for radius {base.radius} and overlap {overlap}")
    # body link n' sits at arc length n' p' = (n' ratio) p: the original link index n = n' * ratio
    stiffness = base.stiffness * base.stiffness_decay ** (ratio - 1.0) / ratio
    decay = base.stiffness_decay**ratio
    tip_ratio = (base.num_tip_links / num_tip_links) if num_tip_links else 1.0
    return dataclasses.replace(
        base,
        num_links=num_links,
        num_tip_links=num_tip_links,
        pitch=pitch,
        half_length=half_length,
        hinge_offset=base.hinge_offset * ratio,
        stiffness=stiffness,
        stiffness_decay=decay,
        damping=base.damping / ratio,
        armature=base.armature * ratio if scale_armature else base.armature,
        tip_stiffness=base.tip_stiffness / ratio,
        tip_damping=base.tip_damping / ratio,
        tip_springref=base.tip_springref * tip_ratio,
        mass=base.mass * ratio,
    )


_NOFLUID = PHYSICS_PRESETS["cathsim_nofluid"]


def _physics(**changes) -> PhysicsConfig:
    """The no-fluid CathSim options with ``changes``."""
    return dataclasses.replace(_NOFLUID, **changes)


SimPreset = tuple[CatheterConfig, PhysicsConfig]

SIM_PRESETS: dict[str, Callable[[], SimPreset]] = {
    # CathSim 2024 exactly: 84 links, 4 ms x 3, implicitfast, Newton 100 it, tol 1e-8, ellipsoid fluid
    "exact": lambda: (cathsim(), PHYSICS_PRESETS["cathsim"]),
    # the exact wire without fluid forces (MJX impl="jax" can run these options too)
    "nofluid": lambda: (cathsim(), _NOFLUID),
    # exact wire, no fluid, one 12 ms step per control step, Newton capped at 10 iterations (tol 1e-6)
    "nofluid_dt12": lambda: (cathsim(), _physics(timestep=0.012, substeps=1, iterations=10, tolerance=1e-6)),
    # 42 links (40 body + 2 tip) of ~4 mm, no fluid, 4 ms x 3
    "links42": lambda: (coarsen_catheter(cathsim(), 40, 2), _NOFLUID),
    # 42 links, no fluid, 6 ms x 2, Newton capped at 10 iterations (tol 1e-6)
    "links42_dt6": lambda: (
        coarsen_catheter(cathsim(), 40, 2),
        _physics(timestep=0.006, substeps=2, iterations=10, tolerance=1e-6),
    ),
    # 42 links, no fluid, 12 ms x 1, Newton capped at 10 iterations (tol 1e-6)
    "fast": lambda: (
        coarsen_catheter(cathsim(), 40, 2),
        _physics(timestep=0.012, substeps=1, iterations=10, tolerance=1e-6),
    ),
    # as "fast" with the CG solver (20 iterations)
    "fast_cg": lambda: (
        coarsen_catheter(cathsim(), 40, 2),
        _physics(timestep=0.012, substeps=1, solver="cg", iterations=20, tolerance=1e-6),
    ),
    # exact wire, no fluid, 4 ms x 3, Newton 100 it, wall contacts at the stiffest time constant MuJoCo allows
    # (solref 8 ms = 2 * timestep instead of the default 20 ms). Fidelity: 0.49 mm mean / 5.4 mm max head
    # deviation from exact; holds the wall in the adversarial check (tube, arch1, arch2); DDPG policy replay
    # 0 of 4 episodes outside the lumen. The training default.
    "nofluid_stiff": lambda: (cathsim(), _physics(wall_solref=(0.008, 1.0))),
    # exact wire, no fluid, 6 ms x 2, Newton capped at 10 iterations (tol 1e-6), wall solref 12 ms (= 2 *
    # timestep, the stiffest MuJoCo allows at 6 ms). Fidelity 0.43 mm mean / 5.0 mm max from exact, ~1.5x
    # nofluid_stiff in C, but the wall is marginal: the adversarial check sees short crossings (0.2-2 mm deep;
    # docs/FIDELITY.md, "Wall check"), so it is not the default
    "stiff_dt6": lambda: (
        cathsim(),
        _physics(timestep=0.006, substeps=2, iterations=10, tolerance=1e-6, wall_solref=(0.012, 1.0)),
    ),
    # nofluid_stiff with the explicit Euler integrator and explicit joint damping: one factorisation of the mass
    # matrix per physics step instead of two (on the GPU the two are 84 % of a nofluid_stiff step; docs/BENCHMARKS.md)
    "stiff_euler": lambda: (
        cathsim(),
        _physics(wall_solref=(0.008, 1.0), integrator="euler", eulerdamp=False),
    ),
    # 28 links (26 body + 2 tip) of ~6.1 mm, no fluid, 12 ms x 1, Newton 10 iterations
    "links28_dt12": lambda: (
        coarsen_catheter(cathsim(), 26, 2),
        _physics(timestep=0.012, substeps=1, iterations=10, tolerance=1e-6),
    ),
    # 8 links (6 body + 2 tip) of the CathSim wire's geometry, no fluid: for tests and smoke runs, not training
    "tiny": lambda: (tiny(), _NOFLUID),
}
"""Preset name -> factory of (catheter, physics). Every preset keeps the 12 ms control step."""


def get_sim_preset(name: str) -> SimPreset:
    """The (catheter, physics) configs of a named preset."""
    if name not in SIM_PRESETS:
        raise ValueError(f"unknown sim preset {name!r}; presets: {sorted(SIM_PRESETS)}")
    return SIM_PRESETS[name]()
