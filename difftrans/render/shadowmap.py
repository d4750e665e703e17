"""Shadow-map lookups in JAX, as in a game's pixel shader: light-space depth maps (rendered by
:mod:`difftrans.passes.lightmaps`) sampled for translucency thickness and shadowing.

Project a shaded point, sample the map (bilinear or nearest), thickness = distance(light, point) −
sampled depth − bias, so map resolution, bias and filtering are real, testable properties.
Shadowing uses percentage-closer filtering (compare per tap, then filter the results).

Conventions: lengths in mm; map texel (i, j) has row i from the top of the light's view;
``view_proj`` maps homogeneous world points to clip space with w = view depth (perspective) or 1.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..errors import FieldError
from .buffers import LightMap
from .numerics import safe_div, safe_norm
from .sampling import bilinear, flat_lookup, nearest

__all__ = ["project", "light_distance", "sample_depth", "depth_thickness", "shadow_visibility",
           "entry_normal", "texel_footprint"]




def project(lm: LightMap, p):
    """World points p [..., 3] -> continuous texel coords [..., 2] and an in-frustum flag [...]."""
    res = lm.depth.shape[0]
    ph = jnp.concatenate([p, jnp.ones_like(p[..., :1])], axis=-1)
    clip = ph @ lm.view_proj.T
    w = clip[..., 3]
    ndc_x = safe_div(clip[..., 0], w)
    ndc_y = safe_div(clip[..., 1], w)
    x = (ndc_x + 1.0) * 0.5 * res - 0.5
    y = (1.0 - ndc_y) * 0.5 * res - 0.5
    inside = (w > 0) & (jnp.abs(ndc_x) <= 1.0) & (jnp.abs(ndc_y) <= 1.0)
    return jnp.stack([x, y], -1), inside


def light_distance(lm: LightMap, p):
    """Distance [...] of points from the light as the map measures it (radial / planar), mm."""
    v = p - lm.origin
    planar = jnp.sum(v * lm.axis, axis=-1)
    radial = safe_norm(v)[..., 0]
    return jnp.where(lm.ortho > 0.5, planar, radial)


def sample_depth(lm: LightMap, p, filtering: str = "bilinear"):
    """Depth [...] stored in the map at the projection of p (``far`` outside the map)."""
    xy, _ = project(lm, p)
    if filtering == "bilinear":
        return bilinear(lm.depth, xy, mode="border", fill=lm.far)
    if filtering == "nearest":
        return nearest(lm.depth, xy, mode="border", fill=lm.far)
    raise FieldError("filtering", f"use 'bilinear' or 'nearest', got {filtering!r}.")


def depth_thickness(lm: LightMap, p, bias=0.0, filtering: str = "bilinear"):
    """Depth-map thickness [...] mm: max(distance(light, p) − depth(proj p) − bias, 0)."""
    return jnp.maximum(light_distance(lm, p) - sample_depth(lm, p, filtering) - bias, 0.0)


def texel_footprint(lm: LightMap, p):
    """World size [...] (mm) of one map texel at the depth of p."""
    res = lm.depth.shape[0]
    # row 0 of view_proj is (right axis)/tan(half fov), or (right axis)/half size (ortho)
    inv = jnp.sqrt(jnp.sum(lm.view_proj[0, :3] ** 2))
    scale = 2.0 / (res * inv)
    return scale * jnp.where(lm.ortho > 0.5, 1.0, light_distance(lm, p))


def shadow_visibility(lm: LightMap, p, bias=0.05, filtering: str = "bilinear", normal=None,
                      normal_offset: float = 1.5):
    """Shadow-map visibility [...] in [0, 1]: lit where distance − bias ≤ stored depth.

    Args:
        bias: constant depth bias, mm.
        filtering: ``bilinear`` = 2×2 percentage-closer filtering; ``nearest`` = one comparison.
        normal: [..., 3] surface normals; when given, the lookup point moves ``normal_offset``
            map texels along the normal first (normal-offset shadows: curved surfaces compare
            against their neighbours' depths without self-shadowing "acne").
    """
    if normal is not None:
        p = p + normal * (normal_offset * texel_footprint(lm, p))[..., None]
    xy, _ = project(lm, p)
    d = light_distance(lm, p)
    if filtering == "nearest":
        z = nearest(lm.depth, xy, mode="border", fill=lm.far)
        return (d - bias <= z).astype(p.dtype)
    # the four taps of :func:`~difftrans.render.sampling.bilinear_taps` one at a time: stacking
    # them into [..., 4] index arrays first costs XLA's CPU backend more than the lookups
    x, y = xy[..., 0], xy[..., 1]
    x0f, y0f = jnp.floor(x), jnp.floor(y)
    fx, fy = x - x0f, y - y0f
    x0, y0 = x0f.astype(jnp.int32), y0f.astype(jnp.int32)
    res = lm.depth.shape[0]
    db = d - bias

    def tap(ix, iy, w):
        inside = (ix >= 0) & (ix < res) & (iy >= 0) & (iy < res)
        z = jnp.where(inside, flat_lookup(lm.depth, jnp.clip(iy, 0, res - 1), jnp.clip(ix, 0, res - 1)),
                      lm.far)
        return w * (db <= z)

    return (tap(x0, y0, (1 - fx) * (1 - fy)) + tap(x0 + 1, y0, fx * (1 - fy))
            + tap(x0, y0 + 1, (1 - fx) * fy) + tap(x0 + 1, y0 + 1, fx * fy))


def entry_normal(lm: LightMap, p):
    """Unit surface normal [..., 3] at the light's entry point for p (bilinear, renormalised)."""
    xy, _ = project(lm, p)
    n = bilinear(lm.normal, xy, mode="border", fill=0.0)
    return safe_div(n, safe_norm(n))
