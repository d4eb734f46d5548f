"""Vessel phantoms: the Phantom interface, geometry helpers and the registry of named phantoms."""

from mjxcath.sim.phantoms.arch import ArchParams, arch_type, make_arch, sample_arch_params, validate_arch
from mjxcath.sim.phantoms.base import Phantom, WallGeoms
from mjxcath.sim.phantoms.cathsim_import import load_cathsim_phantom
from mjxcath.sim.phantoms.registry import get_phantom, list_phantoms, register_phantom
from mjxcath.sim.phantoms.tube import TubeParams, make_tube

register_phantom("tube", make_tube)  # arch1 / arch2 / arch3 register themselves in mjxcath.sim.phantoms.arch

__all__ = [
    "ArchParams",
    "Phantom",
    "TubeParams",
    "WallGeoms",
    "arch_type",
    "get_phantom",
    "list_phantoms",
    "load_cathsim_phantom",
    "make_arch",
    "make_tube",
    "register_phantom",
    "sample_arch_params",
    "validate_arch",
]
