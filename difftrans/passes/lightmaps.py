"""Light-space depth maps rendered by Mitsuba ray casts (the depth-map scattering technique and
shadow mapping); their JAX lookups are :mod:`difftrans.render.shadowmap`.

A map is rendered once per light from the light's point of view: a perspective frustum for point
and spot lights (aimed at the object's bounding sphere, which it just encloses), an orthographic
box for directional lights. Each texel stores the nearest-surface distance (radial for
perspective, from the near plane for orthographic), the surface normal and the atlas uv of that
surface point (the entry point a translucent shadow map looks up; d'Eon & Luebke, GPU Gems 3
ch. 14).

Conventions: NumPy in and out; lengths in mm; map texel (i, j) has row i from the top of the
light's view; ``view_proj`` maps homogeneous world points to clip space with w = view depth
(perspective) or 1.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import FieldError
from ..scene import Light, Scene
from .gbuffer import interpolate, occluder_sphere
from .raycast import RayCaster

__all__ = ["render_light_map", "light_frame", "texel_rays"]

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


def texel_rays(fr: dict, res: int):
    """Rays [res², 3] (origins, unit directions) through the texel centres of a map frame, row 0 top."""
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
        raise FieldError("shadow_resolution", f"texels per side must be 2..8192, got {resolution!r}.")
    fr = light_frame(rc.scene, light)
    o, d = texel_rays(fr, int(resolution))
    hv = rc.first_hit(o, d, target="volume")
    t = hv.t.copy()
    nrm = interpolate(rc.scene.mesh, rc.scene.mesh.normals, hv.prim, hv.bary)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)
    uv = interpolate(rc.scene.mesh, rc.scene.mesh.uvs, hv.prim, hv.bary)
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
        uv = np.where(closer[:, None], 0.0, uv)  # an opaque solid has no atlas
    elif occluders not in ("volume", "all"):
        raise FieldError("occluders", f"use 'volume' or 'all', got {occluders!r}.")
    hit = np.isfinite(t)
    depth = np.where(hit, t, fr["far"])
    nrm = np.where(hit[:, None], nrm, 0.0)
    uv = np.where(hit[:, None], uv, 0.0)
    res = int(resolution)
    return {"depth": depth.reshape(res, res).astype(np.float32),
            "normal": nrm.reshape(res, res, 3).astype(np.float32),
            "view_proj": fr["view_proj"].astype(np.float32),
            "origin": np.asarray(fr["origin"], np.float32),
            "axis": np.asarray(fr["axis"], np.float32),
            "ortho": np.asarray(fr["ortho"], np.float32),
            "far": np.asarray(fr["far"], np.float32),
            "uv": uv.reshape(res, res, 2).astype(np.float32)}
