"""Small shared builders for the tests (cheap scenes that compile fast on CPU)."""

from __future__ import annotations

import functools

import mjxcath
from mjxcath.phantoms import TubeParams, make_tube


@functools.cache
def small_tube():
    """The test tube with fewer, coarser staves: fewer collision candidates, faster impl="jax" compiles."""
    return make_tube(TubeParams(n_around=8, spacing=0.012, stave_radius=0.002))


def tiny_jax_env(**overrides) -> mjxcath.CatheterNavigation:
    """Tiny catheter (8 links) in the small tube, impl="jax", CathSim options without fluid."""
    kw = dict(impl="jax", catheter="tiny", physics="cathsim_nofluid", phantom_obj=small_tube())
    kw.update(overrides)
    return mjxcath.make("navigate", **kw)
