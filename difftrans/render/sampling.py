"""Texture sampling in JAX: bilinear and nearest lookups, as a GPU's sampler does them.

Conventions: a texture is ``[R, C, ...]`` (row, column, channels); lookup coordinates are
continuous *texel* coordinates ``(x, y)`` = (column, row) with texel centres at integers, so
uv ∈ [0, 1]² maps to ``x = u·C − ½``, ``y = v·R − ½``. Taps outside the texture either clamp to
the edge (``"clamp"``) or read ``fill`` (``"border"``). Gradients flow to the texture values (and to
the fractional weights); the integer tap indices are constants.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["uv_to_texel", "bilinear", "nearest", "bilinear_taps", "flat_lookup"]


def uv_to_texel(uv, rows: int, cols: int):
    """uv [..., 2] in [0, 1]² -> continuous texel coords (x, y) [..., 2]."""
    return jnp.stack([uv[..., 0] * cols - 0.5, uv[..., 1] * rows - 0.5], axis=-1)


def flat_lookup(tex, iy, ix):
    """``tex[iy, ix]`` for in-range integer indices, as a gather from the flattened texture
    (the same values; XLA's CPU backend runs a one-index gather about twice as fast)."""
    rows, cols = tex.shape[0], tex.shape[1]
    return tex.reshape((rows * cols,) + tex.shape[2:])[iy * cols + ix]


def _tap(tex, ix, iy, mode, fill):
    rows, cols = tex.shape[0], tex.shape[1]
    inside = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
    cx = jnp.clip(ix, 0, cols - 1)
    cy = jnp.clip(iy, 0, rows - 1)
    val = flat_lookup(tex, cy, cx)
    if mode == "border":
        m = inside.reshape(inside.shape + (1,) * (val.ndim - inside.ndim))
        val = jnp.where(m, val, fill)
    return val


def bilinear(tex, xy, *, mode: str = "clamp", fill: float = 0.0):
    """Bilinearly filtered lookup.

    Args:
        tex: [R, C] or [R, C, K] texture.
        xy: [..., 2] continuous texel coordinates (column, row).
        mode: ``clamp`` or ``border``.
        fill: the value outside the texture in ``border`` mode.

    Returns:
        [...] or [..., K] filtered values.
    """
    x, y = xy[..., 0], xy[..., 1]
    x0f, y0f = jnp.floor(x), jnp.floor(y)
    fx, fy = x - x0f, y - y0f
    x0, y0 = x0f.astype(jnp.int32), y0f.astype(jnp.int32)
    t00 = _tap(tex, x0, y0, mode, fill)
    t10 = _tap(tex, x0 + 1, y0, mode, fill)
    t01 = _tap(tex, x0, y0 + 1, mode, fill)
    t11 = _tap(tex, x0 + 1, y0 + 1, mode, fill)
    if tex.ndim == 3:
        fx, fy = fx[..., None], fy[..., None]
    return (t00 * (1 - fx) * (1 - fy) + t10 * fx * (1 - fy) + t01 * (1 - fx) * fy + t11 * fx * fy)


def bilinear_taps(xy):
    """The four integer taps and weights of a bilinear lookup: ((ix, iy) [..., 4] each, w [..., 4])."""
    x, y = xy[..., 0], xy[..., 1]
    x0f, y0f = jnp.floor(x), jnp.floor(y)
    fx, fy = x - x0f, y - y0f
    x0, y0 = x0f.astype(jnp.int32), y0f.astype(jnp.int32)
    ix = jnp.stack([x0, x0 + 1, x0, x0 + 1], -1)
    iy = jnp.stack([y0, y0, y0 + 1, y0 + 1], -1)
    w = jnp.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], -1)
    return ix, iy, w


def nearest(tex, xy, *, mode: str = "clamp", fill: float = 0.0):
    """Nearest-texel lookup (same arguments as :func:`bilinear`)."""
    ix = jnp.floor(xy[..., 0] + 0.5).astype(jnp.int32)
    iy = jnp.floor(xy[..., 1] + 0.5).astype(jnp.int32)
    return _tap(tex, ix, iy, mode, fill)
