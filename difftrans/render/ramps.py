"""Colour ramps: 1D lookup tables with linear interpolation, as a game samples an N×1 texture.

Conventions: a ramp is ``[K, C]`` (K texels, C channels) spanning ``[lo, hi]`` with texel k at
lo + k·(hi − lo)/(K − 1) (texel centres at both ends, like a texture sampled with
``coord = (x − lo)/(hi − lo)·(K − 1)/K + ½/K``, which :func:`texture_coord` gives for shaders).
Inputs beyond the range clamp to the end texels (the "thickness beyond the ramp" edge case).
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["ramp_lookup", "ramp_positions", "texture_coord", "lut2d_lookup"]


def ramp_lookup(values, x, lo=0.0, hi=1.0):
    """Linearly interpolated ramp value at x.

    Args:
        values: [K, C] ramp texels (K ≥ 1).
        x: [...] lookup positions (any unit; the ramp spans [lo, hi]).

    Returns:
        [..., C].
    """
    k = values.shape[0]
    if k == 1:
        return jnp.broadcast_to(values[0], x.shape + values.shape[1:])
    s = jnp.clip((x - lo) / (hi - lo), 0.0, 1.0) * (k - 1)
    i0 = jnp.clip(jnp.floor(s).astype(jnp.int32), 0, k - 2)
    f = (s - i0)[..., None]
    return values[i0] * (1.0 - f) + values[i0 + 1] * f


def ramp_positions(k: int, lo=0.0, hi=1.0):
    """[K] input value at each ramp texel."""
    return jnp.linspace(lo, hi, k)


def texture_coord(x, k: int, lo=0.0, hi=1.0):
    """Normalised texture coordinate that makes a GPU's linear filter reproduce :func:`ramp_lookup`."""
    s = jnp.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return (s * (k - 1) + 0.5) / k


def lut2d_lookup(table, x, y, x_range=(0.0, 1.0), y_range=(0.0, 1.0)):
    """Bilinear lookup in a [Kx, Ky, C] table spanning x_range × y_range (clamped) -> [..., C]."""
    kx, ky = table.shape[0], table.shape[1]
    sx = jnp.clip((x - x_range[0]) / (x_range[1] - x_range[0]), 0.0, 1.0) * (kx - 1)
    sy = jnp.clip((y - y_range[0]) / (y_range[1] - y_range[0]), 0.0, 1.0) * (ky - 1)
    i0 = jnp.clip(jnp.floor(sx).astype(jnp.int32), 0, max(kx - 2, 0))
    j0 = jnp.clip(jnp.floor(sy).astype(jnp.int32), 0, max(ky - 2, 0))
    fx = (sx - i0)[..., None]
    fy = (sy - j0)[..., None]
    i1 = jnp.minimum(i0 + 1, kx - 1)
    j1 = jnp.minimum(j0 + 1, ky - 1)
    return (table[i0, j0] * (1 - fx) * (1 - fy) + table[i1, j0] * fx * (1 - fy)
            + table[i0, j1] * (1 - fx) * fy + table[i1, j1] * fx * fy)
