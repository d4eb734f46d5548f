"""The timing tree of one MuJoCo Warp step: the stage functions ``forward.step`` reaches (``PROBES``), their
categories (``CATEGORIES``), a host tracer that times each with device synchronisation, MuJoCo Warp's own event
traces merged into the same tree, and the flattening into rows and category sums."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator
from typing import Any


@dataclasses.dataclass
class Node:
    """One timed function in the call tree: total seconds and calls over all profiled steps."""

    seconds: float = 0.0
    calls: int = 0
    children: dict[str, Node] = dataclasses.field(default_factory=dict)


# (module name under mujoco_warp._src, attribute): the functions ``forward.step`` reaches, wrapped where the
# caller looks them up (module globals, so calls through ``smooth.crb`` and bare ``fwd_position`` both see them)
PROBES: tuple[tuple[str, str], ...] = (
    ("forward", "step"),
    ("forward", "forward"),
    ("forward", "fwd_position"),
    ("forward", "fwd_kinematics"),
    ("forward", "fwd_velocity"),
    ("forward", "fwd_actuation"),
    ("forward", "fwd_acceleration"),
    ("forward", "implicit"),
    ("forward", "euler"),
    ("forward", "rungekutta4"),
    ("forward", "_advance"),
    ("forward", "xfrc_accumulate"),
    ("smooth", "kinematics"),
    ("smooth", "com_pos"),
    ("smooth", "camlight"),
    ("smooth", "flex"),
    ("smooth", "tendon"),
    ("smooth", "crb"),
    ("smooth", "tendon_armature"),
    ("smooth", "factor_m"),
    ("smooth", "factor_solve_i"),
    ("smooth", "solve_m"),
    ("smooth", "transmission"),
    ("smooth", "com_vel"),
    ("smooth", "rne"),
    ("smooth", "tendon_bias"),
    ("smooth", "rne_postconstraint"),
    ("collision_driver", "collision"),
    ("collision_driver", "nxn_broadphase"),
    ("collision_driver", "sap_broadphase"),
    ("collision_driver", "_narrowphase"),
    ("collision_driver", "primitive_narrowphase"),
    ("collision_driver", "convex_narrowphase"),
    ("collision_driver", "sdf_narrowphase"),
    ("constraint", "make_constraint"),
    ("passive", "passive"),
    ("solver", "solve"),
    ("derivative", "deriv_smooth_vel"),
    ("sensor", "sensor_pos"),
    ("sensor", "sensor_vel"),
    ("sensor", "sensor_acc"),
)

CATEGORIES: dict[str, str] = {
    "kinematics": "kinematics",
    "com_pos": "kinematics",
    "camlight": "kinematics",
    "flex": "kinematics",
    "tendon": "kinematics",
    "fwd_kinematics": "kinematics",
    "crb": "inertia (crb)",
    "tendon_armature": "inertia (crb)",
    "factor_m": "factorisation (M, M - dt D)",
    "factor_solve_i": "factorisation (M, M - dt D)",
    "solve_m": "factorisation (M, M - dt D)",
    "nxn_broadphase": "collision: broadphase",
    "sap_broadphase": "collision: broadphase",
    "_narrowphase": "collision: narrowphase",
    "primitive_narrowphase": "collision: narrowphase",
    "convex_narrowphase": "collision: narrowphase",
    "sdf_narrowphase": "collision: narrowphase",
    "collision": "collision: other",
    "make_constraint": "constraint rows (make_constraint)",
    "transmission": "transmission",
    "com_vel": "velocity (com_vel, rne)",
    "rne": "velocity (com_vel, rne)",
    "tendon_bias": "velocity (com_vel, rne)",
    "fwd_velocity": "velocity (com_vel, rne)",
    "passive": "passive: springs, damping, fluid",
    "fwd_actuation": "actuation",
    "fwd_acceleration": "smooth acceleration",
    "xfrc_accumulate": "smooth acceleration",
    "solve": "constraint solve",
    "_linesearch": "constraint solve",
    "_solver_iteration": "constraint solve",
    "deriv_smooth_vel": "integration: velocity derivatives (incl. fluid)",
    "implicit": "integration",
    "euler": "integration",
    "rungekutta4": "integration",
    "discrete": "integration",
    "_advance": "integration",
}
"""Function name -> stage category of the issue's breakdown; others go to ``other``."""


class HostTracer:
    """Wraps ``PROBES`` while active: each call is timed with device synchronisation before and after."""

    def __init__(self, device: Any) -> None:
        """``device``: the warp device whose queue is synchronised around every probe."""
        self.device = device
        self.root: dict[str, Node] = {}
        self._stack: list[dict[str, Node]] | None = None

    def _wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        import warp as wp

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if self._stack is None:
                return fn(*args, **kwargs)
            wp.synchronize_device(self.device)
            node = self._stack[-1].setdefault(name, Node())
            self._stack.append(node.children)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                wp.synchronize_device(self.device)
                node.seconds += time.perf_counter() - t0
                node.calls += 1
                self._stack.pop()

        return wrapper

    @contextlib.contextmanager
    def installed(self) -> Iterator[HostTracer]:
        """Install the wrappers for the duration of the block (restored afterwards, also on error)."""
        import importlib

        saved = []
        try:
            for mod_name, attr in PROBES:
                mod = importlib.import_module(f"mujoco.mjx.third_party.mujoco_warp._src.{mod_name}")
                if not hasattr(mod, attr):
                    continue
                fn = getattr(mod, attr)
                saved.append((mod, attr, fn))
                setattr(mod, attr, self._wrap(attr, fn))
            yield self
        finally:
            for mod, attr, fn in reversed(saved):
                setattr(mod, attr, fn)

    @contextlib.contextmanager
    def recording(self) -> Iterator[None]:
        """Record the probes called inside the block into ``self.root``."""
        self._stack = [self.root]
        try:
            yield
        finally:
            self._stack = None


def events_to_nodes(trace: dict[str, Any], into: dict[str, Node]) -> None:
    """Add one ``warp_util.EventTracer.trace()`` result (name -> (elapsed ms per call, sub-trace)) into ``into``."""
    for name, (events, sub) in trace.items():
        node = into.setdefault(name, Node())
        node.seconds += sum(events) / 1e3
        node.calls += len(events)
        events_to_nodes(sub, node.children)


def flatten(tree: dict[str, Node], steps: int, total_ms: float, prefix: str = "") -> list[dict[str, Any]]:
    """Rows (path, ms per step, share of ``total_ms``, calls per step, leaf) depth-first; parents get a
    ``(self)`` row for their time outside their children, so the leaf rows sum to the root's time."""
    rows: list[dict[str, Any]] = []
    for name, node in sorted(tree.items(), key=lambda kv: -kv[1].seconds):
        path = f"{prefix}/{name}" if prefix else name
        ms = 1e3 * node.seconds / steps
        rows.append(
            dict(
                path=path,
                name=name,
                ms=ms,
                share=ms / total_ms,
                calls=node.calls / steps,
                leaf=not node.children,
            )
        )
        if node.children:
            rows.extend(flatten(node.children, steps, total_ms, path))
            self_ms = ms - sum(1e3 * c.seconds / steps for c in node.children.values())
            rows.append(
                dict(
                    path=f"{path}/(self)",
                    name=name,
                    ms=self_ms,
                    share=self_ms / total_ms,
                    calls=0.0,
                    leaf=True,
                )
            )
    return rows


def categorise(rows: list[dict[str, Any]], total_ms: float) -> dict[str, dict[str, float]]:
    """Leaf rows summed per ``CATEGORIES`` entry of their function (``(self)`` rows by their parent's)."""
    out: dict[str, dict[str, float]] = {}
    for r in rows:
        if not r["leaf"]:
            continue
        cat = CATEGORIES.get(r["name"], "other")
        entry = out.setdefault(cat, {"ms": 0.0, "share": 0.0})
        entry["ms"] += r["ms"]
        entry["share"] = entry["ms"] / total_ms
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["ms"]))
