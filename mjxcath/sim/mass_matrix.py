"""The factorisation of the mass matrix under MJX ``impl="warp"``, as an explicit setting of the physics layer.

``PhysicsConfig.mass_matrix`` (``"auto"``, ``"sparse"``, ``"dense_tile"``) and ``PhysicsConfig.tile_block_dim``
choose how MuJoCo Warp factorises M; ``put_model_warp`` and ``make_data_warp`` apply them where the MJX model and
data are made (instead of ``mjx.put_model(m, impl="warp")`` / ``mjx.make_data(m, impl="warp", ...)``), and
``check_layout`` verifies that a model and a data were made with the same choice::

    mx = put_model_warp(scene.model, physics)
    data0 = make_data_warp(scene.model, physics, num_envs)
    check_layout(mx, data0)

Nothing happens at import: the layout is chosen per call, inside a scoped change of two MuJoCo Warp constants
that is restored afterwards (``block_layout``).

What MuJoCo Warp does (the copy vendored in mujoco-mjx 3.17.0 at ``mujoco/mjx/third_party/mujoco_warp/_src``,
warp-lang 1.19.0; ``check_mujoco_warp`` fails loudly when that code changes):

* **Blocks.** ``io.m_block_layout(mjm)`` splits M into its diagonal blocks, the kinematic trees
  (``tree_dofadr``/``tree_dofnum``), and gives each block a path from two module constants of ``types.py``:
  up to ``M_BLOCK_SCALAR_MAX`` (6) DOFs a scalar Cholesky (one thread per block), up to ``M_BLOCK_DENSE_MAX``
  (64; "dense tile-Cholesky beats sparse LDL (wins to ~64, degrades past ~80)") a dense tile Cholesky, beyond
  that the sparse L'DL of the ``nC``-entry CSR matrix. The layout is data of the model and the data: ``put_model``
  stores ``qLD_block_total`` (packed length of the dense factors), ``qLD_block_adr`` (per DOF: offset of its
  block's factor, or -1 for sparse) and ``M_tiles`` (a ``TileSet`` per tile size with precomputed CSR gather
  indices); ``make_data`` / ``put_data`` size ``d.qLD`` as the packed dense region plus ``nC`` if any block is
  sparse. Both call ``m_block_layout``, which reads the constants as ``types.M_BLOCK_DENSE_MAX`` at call time;
  nothing reads them during a step (tile sizes become compile-time tile shapes of kernels cached per size).
* **The catheter.** The CathSim wire is one tree of 168 DOFs (84 links x 2 hinges), so today it takes the
  sparse path: ``smooth._factor_i_sparse`` launches one ``_qLD_acc`` kernel per tree level (167 for the chain,
  14,028 (row, ancestor) updates), each update an ``atomic_sub`` per entry of the row in global memory: 790,244
  atomic updates (n^3/6) per world and factorisation; the solve ``_solve_LD_sparse_fused`` walks the same levels.
  The tiny test wire (8 links, 16 DOFs) is a dense tile already; ``links42`` (84 DOFs) is sparse.
* **Who factorises.** The same layout serves every factorisation of a step. ``forward.forward`` skips
  ``factor_m`` in ``fwd_position`` (``factorize=False``) and calls ``smooth.factor_solve_i`` on M in
  ``fwd_acceleration`` (smooth acceleration); ``forward.implicit`` (implicitfast) calls it on ``M - dt qDeriv``
  (scratch factor ``wp.empty_like(d.qLD)``), ``forward.euler`` on ``M + dt D`` (implicit damping); ``solve_m``
  (the CG solver) and ``derivative`` (``qHLD``, discrete integrator) use the layout too. One setting therefore
  switches both factorisations of an implicitfast step (and the one of ``stiff_euler``).
* **The dense tile kernels.** ``smooth._tile_cholesky_factorize_solve_block`` (and ``_factorize_block``) runs one
  thread block per (world, tile) with ``BlockDim.cholesky_factorize(_solve)`` = 32 threads: it loads the tile's
  gather indices (n^2 int32) and the gathered matrix (n^2 float32) into shared memory, ``wp.tile_cholesky_inplace``
  (cuSolverDx ``potrf`` through libmathdx on CUDA, a cooperative scalar loop on CPU), then
  ``wp.tile_cholesky_solve`` with the right-hand side and solution (n float32 each). Warp reserves shared memory
  for every tile of a kernel (no reuse), so the fused kernel needs ``8 n^2 + 8 n`` bytes
  (``dense_tile_shared_bytes``; the figure warp stores in the kernel's ``*_smem_bytes`` metadata, tested), the
  solve-only kernel ``4 n^2 + 8 n``.
* **168 DOFs in float32**: 168^2 x 4 B = 112,896 B per tile; the fused kernel needs 227,136 B (221.8 KiB), the
  factor-only kernel 225,792 B, the solve 114,240 B. An H100 or H200 (sm_90) has 228 KB of shared memory per SM
  and lets one block use at most 227 KB = 232,448 B, so **the 168-DOF tile fits, with 5.3 KB to spare, but only
  one block (one warp at the default 32 threads) runs per SM**: 132 worlds at a time on an H100. Half of it is the
  int32 gather index tile that serves only to densify the CSR M. The largest tile that fits is 169 DOFs on
  sm_90 and 180 on CPU (warp's 256 KiB ``WP_MAX_CPU_SHARED`` arena); ``put_model_warp`` raises beyond.
  ``tile_block_dim`` raises the threads per block (``dataclasses.replace`` of the model's ``BlockDim``).
* **The constraint Jacobian.** MuJoCo Warp's ``put_model`` refuses ``jacobian="dense"`` beyond 60 DOFs ("Dense is
  unsupported for nv > 60") and takes ``auto`` as sparse beyond 32, so the 84- and 168-DOF wires have only the
  sparse Jacobian: there is no dense-vs-sparse comparison to make for them.
* **Hooks for a factorisation of our own: none that is clean.** MJX runs MuJoCo Warp's whole ``step`` as one XLA
  FFI call (``warp.jax_callable``): JAX never sees M between ``crb`` and the solve, so a batched XLA
  ``jnp.linalg.cholesky`` / ``jax.scipy.linalg.cho_solve`` cannot be inserted. Inside MuJoCo Warp the only way to
  swap kernels is to monkeypatch ``smooth._factor_blocks`` / ``_factor_solve_blocks`` / ``_solve_blocks`` for the
  whole process, because MJX executes MuJoCo Warp's Python when it captures a CUDA graph (the first call for each
  set of buffer addresses) and on every call on CPU, long after ``put_model`` returned; a scoped patch would not
  reach the step. This module does not do that. The candidate kernel exists: ``block_cholesky.
  create_blocked_cholesky_factorize_solve_func`` (16x16 tiles, little shared memory), with which MuJoCo Warp's
  Newton solver already factorises the padded 176x176 Hessian of this wire in every solver iteration of every
  world (the whole Newton solve is 8 % of a ``nofluid_stiff`` step on an H200, docs/BENCHMARKS.md). Making the
  dense limit a model option, or using that blocked Cholesky for blocks beyond the tile limit, belongs in MuJoCo
  Warp.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import inspect
import threading
from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from mjxcath.sim.physics import MASS_MATRIX_OPTIONS, PhysicsConfig

EXPECTED_M_BLOCK_DENSE_MAX = 64
"""``types.M_BLOCK_DENSE_MAX`` of the MuJoCo Warp this module was written against."""
EXPECTED_M_BLOCK_SCALAR_MAX = 6
"""``types.M_BLOCK_SCALAR_MAX`` of the same."""
EXPECTED_SOURCES: dict[str, str] = {
    "io.m_block_layout": "b282c39828e8c69a",
    "smooth._factor_blocks": "db77f0592534a64e",
    "smooth._factor_solve_blocks": "d706ba2eb7d7df7a",
    "smooth._tile_cholesky_factorize_block": "83f29be6f0bb74e5",
    "smooth._tile_cholesky_factorize_solve_block": "cfa620889b98a691",
    "smooth._tile_cholesky_solve_block": "047104470fe5aaaf",
}
"""``module.function`` under ``mujoco.mjx.third_party.mujoco_warp._src`` -> first 16 hex digits of the SHA-256
of its ``inspect.getsource``: the function that reads the patched constants and the kernels whose shared memory
``dense_tile_shared_bytes`` describes (mujoco-mjx 3.17.0)."""

CPU_SHARED_BYTES = 256 * 1024
"""Warp's per-block "shared memory" arena on CPU (``WP_MAX_CPU_SHARED`` in ``warp/native/tile.h``)."""

_Q_LD_BLOCK_SPARSE = -1  # qLD_block_adr of a DOF in a sparse block (types.Q_LD_BLOCK_SPARSE)
_PATCH_LOCK = threading.RLock()


class MuJoCoWarpChanged(RuntimeError):
    """The vendored MuJoCo Warp differs from the code this module was checked against."""


def _mjw_src() -> tuple[Any, Any, Any]:
    """MuJoCo Warp's ``io``, ``smooth`` and ``types`` modules (the copy MJX ``impl="warp"`` runs)."""
    from mujoco.mjx.third_party.mujoco_warp._src import io, smooth, types

    return io, smooth, types


def source_hash(qualname: str) -> str:
    """First 16 hex digits of the SHA-256 of ``inspect.getsource`` of ``module.function`` in MuJoCo Warp."""
    io, smooth, _ = _mjw_src()
    mod_name, fn_name = qualname.split(".")
    fn = getattr({"io": io, "smooth": smooth}[mod_name], fn_name, None)
    if fn is None:
        raise MuJoCoWarpChanged(
            f"mujoco_warp._src.{qualname} no longer exists; mjxcath.sim.mass_matrix was written against "
            "mujoco-mjx 3.17.0: re-read the function and update EXPECTED_SOURCES"
        )
    return hashlib.sha256(inspect.getsource(fn).encode()).hexdigest()[:16]


def check_mujoco_warp() -> None:
    """Raise ``MuJoCoWarpChanged`` naming what changed if MuJoCo Warp's block constants or the functions that
    use them are not the ones this module was checked against (see ``EXPECTED_*``)."""
    _, _, types = _mjw_src()
    for name, expected in (
        ("M_BLOCK_DENSE_MAX", EXPECTED_M_BLOCK_DENSE_MAX),
        ("M_BLOCK_SCALAR_MAX", EXPECTED_M_BLOCK_SCALAR_MAX),
    ):
        value = getattr(types, name, None)
        if value != expected:
            raise MuJoCoWarpChanged(
                f"mujoco_warp._src.types.{name} is {value!r}, expected {expected} (mujoco-mjx 3.17.0): "
                "mjxcath.sim.mass_matrix patches it; re-read io.m_block_layout and update the module"
            )
    for qualname, expected in EXPECTED_SOURCES.items():
        got = source_hash(qualname)
        if got != expected:
            raise MuJoCoWarpChanged(
                f"the source of mujoco_warp._src.{qualname} changed (sha256 {got}, expected {expected}, "
                "mujoco-mjx 3.17.0): re-read it, check mjxcath.sim.mass_matrix (block limits, shared-memory "
                "formula), run tests/test_mass_matrix.py and update EXPECTED_SOURCES"
            )


def tree_sizes(mj_model: mujoco.MjModel) -> list[int]:
    """DOFs of each kinematic tree of ``mj_model`` (the diagonal blocks of M), trees without DOFs left out."""
    return [int(n) for n in mj_model.tree_dofnum if n > 0]


def dense_tile_shared_bytes(n: int) -> int:
    """Shared memory (bytes) of MuJoCo Warp's fused tile factorise+solve kernel for an ``n``-DOF tile in float32:
    gather indices (n^2 int32) + matrix (n^2) + right-hand side and solution (n each)."""
    return 8 * n * n + 8 * n


def shared_memory_limit() -> tuple[int, str]:
    """(bytes one thread block may use, what it is) on the device JAX computes on: the smallest CUDA device's
    opt-in maximum when JAX runs on GPU, warp's CPU arena otherwise."""
    import jax

    if jax.default_backend() == "gpu":
        import warp as wp

        devices = wp.get_cuda_devices()
        if devices:
            dev = min(devices, key=lambda d: d.max_shared_memory_per_block)
            return int(dev.max_shared_memory_per_block), f"{dev.name} ({dev.alias})"
    return CPU_SHARED_BYTES, "warp's CPU tile arena"


def block_limits(mass_matrix: str, mj_model: mujoco.MjModel) -> tuple[int, int]:
    """``(M_BLOCK_DENSE_MAX, M_BLOCK_SCALAR_MAX)`` that give ``mass_matrix`` for ``mj_model``."""
    if mass_matrix not in MASS_MATRIX_OPTIONS:
        raise ValueError(f"mass_matrix must be one of {MASS_MATRIX_OPTIONS}, got {mass_matrix!r}")
    if mass_matrix == "auto":
        return EXPECTED_M_BLOCK_DENSE_MAX, EXPECTED_M_BLOCK_SCALAR_MAX
    if mass_matrix == "sparse":
        return 0, 0
    return max([EXPECTED_M_BLOCK_DENSE_MAX, *tree_sizes(mj_model)]), EXPECTED_M_BLOCK_SCALAR_MAX


@contextlib.contextmanager
def block_layout(mass_matrix: str, mj_model: mujoco.MjModel) -> Iterator[None]:
    """Within the block, MuJoCo Warp's ``put_model`` / ``make_data`` / ``put_data`` of ``mj_model`` (also through
    ``mujoco.mjx`` with ``impl="warp"``) lay M out as ``mass_matrix`` asks; the constants are restored after.

    Raises ``MuJoCoWarpChanged`` (before patching) if MuJoCo Warp is not the checked version, and ``ValueError``
    if ``dense_tile`` needs more shared memory than a thread block may use here."""
    check_mujoco_warp()
    dense_max, scalar_max = block_limits(mass_matrix, mj_model)
    if mass_matrix == "dense_tile":
        n = max(tree_sizes(mj_model), default=0)
        need = dense_tile_shared_bytes(n)
        limit, where = shared_memory_limit()
        if n > EXPECTED_M_BLOCK_DENSE_MAX and need > limit:
            raise ValueError(
                f"mass_matrix='dense_tile': the {n}-DOF tree needs {need} bytes of shared memory per thread "
                f"block, {where} allows {limit}; use mass_matrix='auto'"
            )
    _, _, types = _mjw_src()
    with _PATCH_LOCK:
        saved = types.M_BLOCK_DENSE_MAX, types.M_BLOCK_SCALAR_MAX
        types.M_BLOCK_DENSE_MAX, types.M_BLOCK_SCALAR_MAX = dense_max, scalar_max
        try:
            yield
        finally:
            types.M_BLOCK_DENSE_MAX, types.M_BLOCK_SCALAR_MAX = saved


def describe_layout(mjx_model: Any) -> dict[str, Any]:
    """The factorisation layout of an MJX ``impl="warp"`` model: dense tile sizes, DOFs on the sparse L'DL path,
    packed dense length and the ``qLD`` width its data must have."""
    impl = mjx_model._impl
    adr = np.asarray(impl.qLD_block_adr)
    sparse = int(np.sum(adr == _Q_LD_BLOCK_SPARSE))
    tiles = [int(t.size) for t in impl.M_tiles for _ in range(np.asarray(t.adr).size)]
    total = int(impl.qLD_block_total)
    return {
        "tiles": tiles,
        "sparse_dofs": sparse,
        "dense_length": total,
        "qLD_width": total + (int(mjx_model.nC) if sparse else 0),
        "block_dim": {
            "cholesky_factorize": int(impl.block_dim.cholesky_factorize),
            "cholesky_factorize_solve": int(impl.block_dim.cholesky_factorize_solve),
        },
    }


def _check_model_layout(mjx_model: Any, mj_model: mujoco.MjModel, mass_matrix: str) -> None:
    """Raise ``MuJoCoWarpChanged`` if MuJoCo Warp did not lay M out as ``mass_matrix`` asked."""
    lay = describe_layout(mjx_model)
    if mass_matrix == "sparse":
        ok = lay["sparse_dofs"] == mj_model.nv and not lay["tiles"]
    elif mass_matrix == "dense_tile":
        big = [n for n in tree_sizes(mj_model) if n > EXPECTED_M_BLOCK_SCALAR_MAX]
        ok = lay["sparse_dofs"] == 0 and sorted(
            n for n in lay["tiles"] if n > EXPECTED_M_BLOCK_SCALAR_MAX
        ) == sorted(big)
    else:
        ok = True
    if not ok:
        raise MuJoCoWarpChanged(
            f"mass_matrix={mass_matrix!r}: MuJoCo Warp's put_model ignored the block limits (trees "
            f"{tree_sizes(mj_model)}, layout {lay}); io.m_block_layout must have changed"
        )


def put_model_warp(mj_model: mujoco.MjModel, physics: PhysicsConfig) -> Any:
    """``mujoco.mjx.put_model(mj_model, impl="warp")`` with the factorisation of ``physics.mass_matrix`` and the
    tile threads of ``physics.tile_block_dim``.

    Args:
      mj_model: the scene's model (built with ``physics``; ``physics.jacobian`` is already in its options).
      physics: the physics config whose ``mass_matrix`` / ``tile_block_dim`` apply.

    Returns:
      The MJX model. Its data must come from ``make_data_warp`` with the same ``physics`` (``check_layout``).

    Raises:
      MuJoCoWarpChanged: MuJoCo Warp is not the checked version, or did not apply the layout.
      ValueError: ``dense_tile`` needs more shared memory than a thread block may use on this device.
    """
    from mujoco import mjx

    with block_layout(physics.mass_matrix, mj_model):
        mx = mjx.put_model(mj_model, impl="warp")
    _check_model_layout(mx, mj_model, physics.mass_matrix)
    if physics.tile_block_dim is not None:
        b = physics.tile_block_dim
        block_dim = dataclasses.replace(mx._impl.block_dim, cholesky_factorize=b, cholesky_factorize_solve=b)
        mx = mx.replace(_impl=mx._impl.replace(block_dim=block_dim))
    return mx


def make_data_warp(
    mj_model: mujoco.MjModel, physics: PhysicsConfig, num_envs: int, *, naconmax: int | None = None
) -> Any:
    """``mujoco.mjx.make_data(mj_model, impl="warp", ...)`` for ``num_envs`` envs, with the ``qLD`` layout of
    ``physics.mass_matrix`` and the contact capacities of ``physics``.

    Args:
      mj_model: the scene's model.
      physics: its physics config (``mass_matrix``, ``naconmax_per_env``, ``njmax``).
      num_envs: envs the data will be batched to (MJX sums the contact capacity over all of them).
      naconmax: total contact capacity; None: ``physics.naconmax_per_env * num_envs``.

    Returns:
      One env's MJX data (``vmap`` a function of it to batch it, as the env's reset does).
    """
    from mujoco import mjx

    if num_envs < 1:
        raise ValueError(f"make_data_warp needs num_envs >= 1, got {num_envs}")
    total = physics.naconmax_per_env * num_envs if naconmax is None else naconmax
    with block_layout(physics.mass_matrix, mj_model):
        return mjx.make_data(mj_model, impl="warp", naconmax=total, njmax=physics.njmax)


def check_layout(mjx_model: Any, mjx_data: Any) -> None:
    """Raise ``ValueError`` if ``mjx_data``'s factor storage does not match ``mjx_model``'s layout (a model and a
    data made with different ``mass_matrix`` settings would write past the end of ``qLD`` on the device)."""
    want = describe_layout(mjx_model)["qLD_width"]
    got = int(np.shape(mjx_data._impl.qLD)[-1])
    if got != want:
        raise ValueError(
            f"the MJX data's qLD has {got} entries per env, its model's layout needs {want}: make both with "
            "mjxcath.sim.mass_matrix.put_model_warp / make_data_warp and the same PhysicsConfig.mass_matrix"
        )
