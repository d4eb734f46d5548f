"""Name -> phantom factory registry."""

from __future__ import annotations

from collections.abc import Callable

from mjxcath.sim.phantoms.base import Phantom

_REGISTRY: dict[str, Callable[..., Phantom]] = {}


def register_phantom(name: str, factory: Callable[..., Phantom]) -> None:
    """Register a phantom factory under ``name`` (a zero-argument call must build the default phantom)."""
    _REGISTRY[name] = factory


def list_phantoms() -> list[str]:
    """Names of the registered phantoms."""
    return sorted(_REGISTRY)


def get_phantom(phantom: str | Phantom, **kwargs) -> Phantom:
    """A phantom by name (keyword arguments go to its factory), or the phantom itself if one is given."""
    if isinstance(phantom, Phantom):
        return phantom
    if phantom not in _REGISTRY:
        raise ValueError(f"unknown phantom {phantom!r}; registered phantoms: {list_phantoms()}")
    return _REGISTRY[phantom](**kwargs)
