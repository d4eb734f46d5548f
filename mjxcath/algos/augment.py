"""Image augmentation for off-policy learning from pixels: DrQ's random shift."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mjxcath.algos.networks import is_image


def random_shift(images: jax.Array, key: jax.Array, pad: int) -> jax.Array:
    """Each image padded by ``pad`` pixels (edge replicate) and cropped back to its size at a random offset.
    ``(B, H, W, C) -> (B, H, W, C)``, same dtype."""
    if pad <= 0:
        return images
    b, h, w, _ = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (b, 2), 0, 2 * pad + 1)

    def crop(img: jax.Array, off: jax.Array) -> jax.Array:
        return jax.lax.dynamic_slice(img, (off[0], off[1], 0), (h, w, img.shape[-1]))

    return jax.vmap(crop)(padded, offsets)


def shift_observations(obs: Any, key: jax.Array, pad: int) -> Any:
    """``random_shift`` of every image leaf of a batched observation (other leaves unchanged)."""
    if pad <= 0:
        return obs
    leaves, treedef = jax.tree.flatten(obs)
    keys = jax.random.split(key, len(leaves))
    out = [
        random_shift(x, k, pad) if is_image(x) and x.ndim == 4 else x
        for x, k in zip(leaves, keys, strict=True)
    ]
    return jax.tree.unflatten(treedef, out)
