"""The top-view renderer: pure-JAX greyscale images of the catheter in its vessel phantom (see ``topview``)."""

from mjxcath.render.topview import (
    PinholeCamera,
    RenderConfig,
    TopViewRenderer,
    catheter_geom_ids,
    init_stack,
    rasterize_triangles,
    stack_frames,
)

__all__ = [
    "PinholeCamera",
    "RenderConfig",
    "TopViewRenderer",
    "catheter_geom_ids",
    "init_stack",
    "rasterize_triangles",
    "stack_frames",
]
