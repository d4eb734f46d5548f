"""Vessel phantoms: the Phantom interface, geometry helpers and the registry of named phantoms."""

from mjxcath.phantoms.base import Phantom, WallGeoms
from mjxcath.phantoms.registry import get_phantom, list_phantoms, register_phantom
from mjxcath.phantoms.tube import TubeParams, make_tube

register_phantom("tube", make_tube)

__all__ = ["Phantom", "TubeParams", "WallGeoms", "get_phantom", "list_phantoms", "make_tube", "register_phantom"]
