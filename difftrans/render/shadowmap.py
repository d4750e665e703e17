"""Light-space depth maps (the depth-map scattering technique and shadow mapping).

A map is rendered once per light with Mitsuba ray casts from the light's point of view: a
perspective frustum for point and spot lights (aimed at the object's bounding sphere, which it just
encloses), an orthographic box for directional lights. Each texel stores the nearest-surface
distance (radial for perspective, from the near plane for orthographic) and the surface normal.

The *lookup* is JAX, as in a game's pixel shader: project a shaded point, sample the map
(bilinear or nearest), thickness = distance(light, point) − sampled depth − bias, so map
resolution, bias and filtering are real, testable properties. Shadowing uses percentage-closer
filtering (compare per tap, then filter the results).

Conventions: lengths in mm; map texel (i, j) has row i from the top of the light's view;
``view_proj`` maps homogeneous world points to clip space with w = view depth (perspective) or 1.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ..scene import Light, Scene
from .buffers import LightMap
from .gbuffer import interpolate, occluder_sphere
from .numerics import safe_div, safe_norm
from .raycast import RayCaster
from .sampling import bilinear, flat_lookup, nearest

__all__ = ["render_light_map", "light_frame", "project", "light_distance", "sample_depth",
           "depth_thickness", "shadow_visibility", "entry_normal", "texel_footprint"]

_MARGIN = 1.05


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.99 else np.array([1.0, 0.0, 0.0])
    right = np.cross(axis, helper)
    right /= np.linalg.norm(right)
    up = np.cross(right, axis)
    return right, up


def light_frame(scene: Scene, light: Light) -> dict:
    """The map's projection for ``light``: origin, axis, right, up, tan(half fov) or half size,
    ortho flag, view_proj [4, 4] and far distance."""
    c, r = scene.mesh.bounding_sphere
    r = r * _MARGIN
    if light.type == "directional":
        axis = np.asarray(light.direction, float)
        right, up = _basis(axis)
        origin = c - axis * (r + 1.0)
        view = np.eye(4)
        view[:3, :3] = np.stack([right, up, axis])
        view[:3, 3] = -view[:3, :3] @ origin
        proj = np.diag([1.0 / r, 1.0 / r, 1.0, 1.0])
        far = 2.0 * r + 2.0
        return {"origin": origin, "axis": axis, "right": right, "up": up, "half": r, "ortho": 1.0,
                "view_proj": proj @ view, "far": far}
    pos = np.asarray(light.position, float)
    to_c = c - pos
    dist = float(np.linalg.norm(to_c))
    axis = to_c / dist
    right, up = _basis(axis)
    half = math.asin(min(r / dist, 0.995)) if dist > r else math.radians(80.0)
    tanh = math.tan(half)
    view = np.eye(4)
    view[:3, :3] = np.stack([right, up, axis])
    view[:3, 3] = -view[:3, :3] @ pos
    proj = np.array([[1 / tanh, 0, 0, 0], [0, 1 / tanh, 0, 0], [0, 0, 1, 0], [0, 0, 1, 0]], float)
    far = dist + 4.0 * r
    return {"origin": pos, "axis": axis, "right": right, "up": up, "half": tanh, "ortho": 0.0,
            "view_proj": proj @ view, "far": far}


def _texel_rays(fr: dict, res: int):
    g = (np.arange(res) + 0.5) / res * 2.0 - 1.0
    xs, ys = np.meshgrid(g, -g, indexing="xy")  # row 0 = top (+up)
    if fr["ortho"]:
        o = (fr["origin"] + fr["half"] * (xs[..., None] * fr["right"] + ys[..., None] * fr["up"]))
        o = o.reshape(-1, 3)
        d = np.broadcast_to(fr["axis"], o.shape).copy()
    else:
        d = fr["axis"] + fr["half"] * (xs[..., None] * fr["right"] + ys[..., None] * fr["up"])
        d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)
        o = np.broadcast_to(fr["origin"], d.shape).copy()
    return o, d


def render_light_map(rc: RayCaster, light: Light, resolution: int = 512, *,
                     occluders: str = "volume") -> dict[str, np.ndarray]:
    """Render a light-space depth map with Mitsuba ray casts.

    Args:
        resolution: texels per side (≥ 2).
        occluders: ``volume`` (the translucent object only: the thickness map) or ``all``
            (object and opaque solids: the shadow map).

    Returns:
        Arrays of a :class:`~difftrans.render.buffers.LightMap`.
    """
    if not isinstance(resolution, int | np.integer) or resolution < 2 or resolution > 8192:
        raise ValueError(f"shadow_resolution: texels per side must be 2..8192, got {resolution!r}.")
    fr = light_frame(rc.scene, light)
    o, d = _texel_rays(fr, int(resolution))
    hv = rc.first_hit(o, d, target="volume")
    t = hv.t.copy()
    nrm = interpolate(rc.scene.mesh, rc.scene.mesh.normals, hv.prim, hv.bary)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)
    if occluders == "all" and rc.has_solids:
        lead = 0.0
        if fr["ortho"]:
            # solids may lie before the near plane (towards the light): start their rays outside
            # every occluder; depth stays measured from the near plane (negative before it)
            c, r = occluder_sphere(rc.scene)
            lead = max(0.0, r + 1.0 - float(np.dot(c - fr["origin"], fr["axis"])))
        hs = rc.first_hit(o - fr["axis"] * lead if lead else o, d, target="solids")
        hs.t = hs.t - lead
        closer = hs.t < t
        t = np.where(closer, hs.t, t)
        nrm = np.where(closer[:, None], hs.n_geo, nrm)
    elif occluders not in ("volume", "all"):
        raise ValueError(f"occluders: use 'volume' or 'all', got {occluders!r}.")
    hit = np.isfinite(t)
    depth = np.where(hit, t, fr["far"])
    nrm = np.where(hit[:, None], nrm, 0.0)
    res = int(resolution)
    return {"depth": depth.reshape(res, res).astype(np.float32),
            "normal": nrm.reshape(res, res, 3).astype(np.float32),
            "view_proj": fr["view_proj"].astype(np.float32),
            "origin": np.asarray(fr["origin"], np.float32),
            "axis": np.asarray(fr["axis"], np.float32),
            "ortho": np.asarray(fr["ortho"], np.float32),
            "far": np.asarray(fr["far"], np.float32)}


# ---------------------------------------------------------------------------------------------
# JAX lookups (one map, points of any leading shape)
# ---------------------------------------------------------------------------------------------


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
    raise ValueError(f"filtering: use 'bilinear' or 'nearest', got {filtering!r}.")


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
