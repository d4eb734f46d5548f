"""Name -> phantom factory registry."""

from __future__ import annotations

import os
from collections.abc import Callable

from mjxcath.sim.phantoms.base import Phantom

_REGISTRY: dict[str, Callable[..., Phantom]] = {}


def register_phantom(name: str, factory: Callable[..., Phantom]) -> None:
    """Register a phantom factory under ``name`` (a zero-argument call must build the default phantom)."""
    _REGISTRY[name] = factory


def list_phantoms() -> list[str]:
    """Names of the registered phantoms."""
    return sorted(_REGISTRY)


def is_phantom_file(phantom: str) -> bool:
    """``phantom`` names a CathSim phantom file (``PATH/phantomN.xml``) rather than a registered phantom."""
    return phantom.endswith(".xml")


def get_phantom(phantom: str | Phantom, **kwargs) -> Phantom:
    """A phantom by name (keyword arguments go to its factory), a CathSim phantom file ``PATH/<name>.xml``
    with its ``meshes/`` folder beside it (keyword arguments go to ``load_cathsim_phantom``), or the phantom
    itself if one is given."""
    if isinstance(phantom, Phantom):
        return phantom
    if is_phantom_file(phantom):
        from mjxcath.sim.phantoms.cathsim_import import load_cathsim_phantom

        folder, file = os.path.split(os.path.expanduser(phantom))
        return load_cathsim_phantom(folder or ".", file[: -len(".xml")], **kwargs)
    if phantom not in _REGISTRY:
        raise ValueError(
            f"unknown phantom {phantom!r}; registered phantoms: {list_phantoms()}, or a CathSim phantom file "
            "PATH/phantomN.xml"
        )
    return _REGISTRY[phantom](**kwargs)
