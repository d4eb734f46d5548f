"""Render the shipped aortic arches to PNG: top view (as the agent's camera sees it) and side view.

Usage: ``python scripts/show_phantom.py [--names arch1 arch2 arch3] [--out docs/img]``. Drawn with matplotlib
from the Phantom geometry: wall staves (capsules) as thick segments, the lumen centerlines to each target, the
targets and the insertion point (arrow: pushing direction).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import tyro

from mjxcath.extras import pyplot
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.phantoms.arch import PRESETS, arch_measures
from mjxcath.sim.phantoms.geometry import capsule_ends

plt = pyplot("scripts/show_phantom.py")


@dataclasses.dataclass(frozen=True)
class Args:
    """Command line."""

    names: tuple[str, ...] = ("arch1", "arch2", "arch3")
    """Registered phantoms to draw."""
    out: str = "docs/img"
    """Output folder (one ``<name>.png`` each)."""


def draw(name: str, path: str) -> None:
    """Draw phantom ``name`` (top view x-y and side view x-z) into ``path``."""
    ph = get_phantom(name)
    ends = capsule_ends(ph.walls[0]) * 1e3
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2), gridspec_kw=dict(width_ratios=[1.25, 1]))
    for ax, (i, j), title in zip(
        axes, ((0, 1), (0, 2)), ("top view (camera: -z)", "side view (-y)"), strict=True
    ):
        order = np.argsort(ends[:, :, 3 - i - j].mean(axis=1))  # draw far staves first
        for e in ends[order]:
            ax.plot(e[:, i], e[:, j], color="0.55", lw=1.2, alpha=0.5, solid_capstyle="round")
        for t, cl in ph.centerlines.items():
            ax.plot(cl[:, i] * 1e3, cl[:, j] * 1e3, lw=1.5, label=f"centerline to {t}")
            p = ph.targets[t] * 1e3
            ax.plot(p[i], p[j], "o", ms=7)
            ax.annotate(t, (p[i], p[j]), xytext=(6, 6), textcoords="offset points", fontsize=11)
        ins = ph.insertion_pos * 1e3
        if j == 1:
            ax.annotate(
                "", xy=(ins[i], ins[j] + 12), xytext=(ins[i], ins[j] - 15), arrowprops=dict(arrowstyle="->")
            )
        else:
            ax.plot(ins[i], ins[j], "kx", ms=9)
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[i] + " (mm)")
        ax.set_ylabel("xyz"[j] + " (mm)")
        ax.set_title(title)
    axes[0].legend(loc="lower left", fontsize=8)
    subtitle = ""
    base = {"arch1": 1, "arch2": 2, "arch3": 3}.get(name)
    if base is not None:
        m = arch_measures(PRESETS[base])
        subtitle = (
            f" - Type {m.arch_type}: BCA origin {m.drop * 1e3:.1f} mm below the outer curvature "
            f"({m.drop_in_lcca_diameters:.2f} LCCA diameters)"
        )
    fig.suptitle(f"{name}: {ph.num_wall_geoms} capsule staves{subtitle}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(args: Args) -> None:
    """Draw every requested phantom."""
    os.makedirs(args.out, exist_ok=True)
    for name in args.names:
        path = os.path.join(args.out, f"{name}.png")
        draw(name, path)
        print(f"wrote {path}")


if __name__ == "__main__":
    main(tyro.cli(Args))
