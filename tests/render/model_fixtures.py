"""Synthetic model inputs for the JAX model tests (no Mitsuba, milliseconds to build), and
independent NumPy re-implementations of the lookups the models rely on.

Two kinds of inputs:

* *random* buffers: random-but-valid G-buffer samples (unit normals, zeros off the mask), a random
  UV atlas (rectangular charts, brute-force gutter dilation, a random texel density), random
  light-space depth maps behind a real perspective / orthographic projection, random exact
  thicknesses, view thickness and backdrop. Good for comparing a model with a NumPy formula.
* *analytic sphere* buffers: a sphere of radius 10 mm seen from (0, 0, 60) with its exact G-buffer
  and an exact light-space depth map (ray–sphere intersection), for physics checks.

Conventions follow :mod:`difftrans.render.buffers`: lengths in mm, channels last, screen buffers
[H·k, W·k, ...], UV texel (i, j) centred at uv = ((j + ½)/N, (i + ½)/N).
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from difftrans.materials import preset
from difftrans.render.buffers import (
    Buffers,
    LightExact,
    LightInput,
    LightMap,
    Screen,
    UVMaps,
    ViewThickness,
)
from difftrans.render.lights import DIRECTIONAL, POINT, SPOT, LightArrays
from difftrans.render.model import Prior
from tests.configs import RENDER

F32 = np.float32
CENTER = np.zeros(3)
RADIUS = 10.0
CAMERA = np.array([0.0, 0.0, 60.0])
PRIOR = Prior(preset("skin1"), radius=RADIUS, thickness_scale=2.0 * RADIUS)

#: the model configurations of the JAX model tests (the shared registry, tests/configs.py)
CONFIGS = RENDER


def make(config: str, prior: Prior = PRIOR):
    from difftrans.render.registry import make_model

    name, opts = CONFIGS[config]
    return make_model(name, prior, **opts)


def one_per_constraint() -> list[str]:
    """The first configuration holding each kind of constraint (random_init itself is
    model-independent): its class and options (a unit monotone ramp, a Positive floor, …), and
    an empty (switched-off) leaf."""
    first = {}
    for label in CONFIGS:
        m = make(label)
        for t in m.terms:
            for f in t.fields().values():
                key = repr(f.constraint) if 0 not in tuple(f.shape) else "empty"
                first.setdefault(key, label)
    return sorted(set(first.values()))


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------


def unit(v):
    v = np.asarray(v, float)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-30)


def to_f64(tree):
    """Floating leaves to float64 (call inside ``jax.enable_x64(True)``)."""
    return jax.tree.map(lambda x: x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating)
                        else x, tree)


def light_index(lights: LightInput, i: int) -> LightInput:
    return jax.tree.map(lambda x: x[i], lights)


def stack(items):
    return jax.tree.map(lambda *x: jnp.stack(x), *items)


def light_arrays(kind: str = "point", position=(0.0, 30.0, 50.0), direction=(0.0, -0.5, -1.0),
                 intensity=(4000.0, 3000.0, 2000.0), cutoff_deg=25.0, beam_deg=15.0) -> LightArrays:
    code = {"point": POINT, "spot": SPOT, "directional": DIRECTIONAL}[kind]
    return LightArrays(kind=jnp.asarray(code, jnp.int32),
                       position=jnp.asarray(position, jnp.float32),
                       direction=jnp.asarray(unit(direction), jnp.float32),
                       intensity=jnp.asarray(intensity, jnp.float32),
                       cutoff=jnp.asarray(math.radians(cutoff_deg), jnp.float32),
                       beam=jnp.asarray(math.radians(beam_deg), jnp.float32))


# ---------------------------------------------------------------------------------------------
# light-space projection (my own construction of a shadow-map frustum around a sphere)
# ---------------------------------------------------------------------------------------------


def _basis(axis):
    helper = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.99 else np.array([1.0, 0.0, 0.0])
    right = unit(np.cross(axis, helper))
    return right, np.cross(right, axis)


def map_frame(light: LightArrays, center=CENTER, radius=RADIUS, margin=1.05) -> dict:
    """A frustum (point/spot) or box (directional) that encloses the sphere (center, radius)."""
    r = radius * margin
    if int(light.kind) == DIRECTIONAL:
        axis = unit(np.asarray(light.direction, float))
        right, up = _basis(axis)
        origin = center - axis * (r + 1.0)
        view = np.eye(4)
        view[:3, :3] = np.stack([right, up, axis])
        view[:3, 3] = -view[:3, :3] @ origin
        proj = np.diag([1.0 / r, 1.0 / r, 1.0, 1.0])
        return {"origin": origin, "axis": axis, "right": right, "up": up, "half": r, "ortho": 1.0,
                "view_proj": proj @ view, "far": 2.0 * r + 2.0}
    pos = np.asarray(light.position, float)
    dist = float(np.linalg.norm(center - pos))
    axis = (center - pos) / dist
    right, up = _basis(axis)
    tanh = math.tan(math.asin(min(r / dist, 0.995)))
    view = np.eye(4)
    view[:3, :3] = np.stack([right, up, axis])
    view[:3, 3] = -view[:3, :3] @ pos
    proj = np.array([[1 / tanh, 0, 0, 0], [0, 1 / tanh, 0, 0], [0, 0, 1, 0], [0, 0, 1, 0]], float)
    return {"origin": pos, "axis": axis, "right": right, "up": up, "half": tanh, "ortho": 0.0,
            "view_proj": proj @ view, "far": dist + 4.0 * r}


def _light_map(fr: dict, depth, normal, uv=None) -> LightMap:
    return LightMap(depth=jnp.asarray(depth, jnp.float32), normal=jnp.asarray(normal, jnp.float32),
                    view_proj=jnp.asarray(fr["view_proj"], jnp.float32),
                    origin=jnp.asarray(fr["origin"], jnp.float32),
                    axis=jnp.asarray(fr["axis"], jnp.float32),
                    ortho=jnp.asarray(fr["ortho"], jnp.float32),
                    far=jnp.asarray(fr["far"], jnp.float32),
                    uv=None if uv is None else jnp.asarray(uv, jnp.float32))


def sphere_uv(n):
    """The atlas uv :func:`sphere_screen` gives a unit normal n [..., 3] (longitude, colatitude)."""
    n = np.asarray(n, float)
    return np.stack([np.arctan2(n[..., 0], n[..., 2]) / (2 * np.pi) + 0.5,
                     np.arccos(np.clip(n[..., 1], -1, 1)) / np.pi], -1)


def random_light_map(rng, light: LightArrays, res: int = 16) -> LightMap:
    """Random depths around the sphere's distance range, random unit entry normals and random
    entry uvs."""
    fr = map_frame(light)
    if fr["ortho"]:
        mid = RADIUS * 1.05 + 1.0
    else:
        mid = float(np.linalg.norm(fr["origin"] - CENTER))
    # thickness |p − light| − depth then spans 0 … beyond a 20 mm ramp for points near the sphere
    depth = rng.uniform(mid - 1.8 * RADIUS, mid + RADIUS, (res, res))
    normal = unit(rng.normal(size=(res, res, 3)))
    # the entry uvs from their own stream, so the other draws of ``rng`` are what they always were
    uv_rng = np.random.default_rng(zlib.crc32(np.asarray(depth, np.float64).tobytes()))
    return _light_map(fr, depth, normal, uv_rng.uniform(0.02, 0.98, (res, res, 2)))


def sphere_light_map(light: LightArrays, res: int = 32, center=CENTER, radius=RADIUS) -> LightMap:
    """The exact light-space depth map of a sphere (ray–sphere intersection per texel centre);
    entry uvs as :func:`sphere_screen` parametrises the sphere (0 on a miss)."""
    fr = map_frame(light, center, radius)
    g = (np.arange(res) + 0.5) / res * 2.0 - 1.0
    xs, ys = np.meshgrid(g, -g, indexing="xy")
    side = xs[..., None] * fr["right"] + ys[..., None] * fr["up"]
    if fr["ortho"]:
        o = fr["origin"] + fr["half"] * side
        d = np.broadcast_to(fr["axis"], o.shape)
    else:
        d = unit(fr["axis"] + fr["half"] * side)
        o = np.broadcast_to(fr["origin"], d.shape)
    oc = o - center
    b = np.sum(oc * d, -1)
    c = np.sum(oc * oc, -1) - radius**2
    disc = b * b - c
    hit = disc > 0
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit &= t > 0
    depth = np.where(hit, t, fr["far"])
    normal = np.where(hit[..., None], unit(o + t[..., None] * d - center), 0.0)
    return _light_map(fr, depth, normal, np.where(hit[..., None], sphere_uv(normal), 0.0))


# ---------------------------------------------------------------------------------------------
# per-view buffers
# ---------------------------------------------------------------------------------------------


#: focal length (sub-pixels) of the random screens: a 3 mm kernel then spans several pixels
RANDOM_FOCAL = 120.0


def random_screen(rng, h=12, w=12, k=1, coverage=0.75, box=9.0) -> Screen:
    hk, wk = h * k, w * k
    mask = (rng.random((hk, wk)) < coverage).astype(float)
    pos = rng.uniform(-box, box, (hk, wk, 3))
    nrm = unit(rng.normal(size=(hk, wk, 3)))
    geo = unit(nrm + 0.2 * rng.normal(size=(hk, wk, 3)))
    uv = rng.uniform(0.02, 0.98, (hk, wk, 2))
    view = unit(CAMERA - pos)
    dist = np.linalg.norm(CAMERA - pos, axis=-1)
    curv = rng.uniform(-0.1, 0.6, (hk, wk))  # beyond both ends of kappa ∈ [0, 0.5]
    # the local-thickness map from its own stream, so the other draws of ``rng`` stay as they were
    tau = np.random.default_rng(zlib.crc32(np.asarray(pos, np.float64).tobytes())).uniform(0, 1, (hk, wk))
    m, m3 = mask, mask[..., None]
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    # the camera at CAMERA looks down −z: linear depth = CAMERA_z − p_z
    return Screen(mask=f(m), position=f(pos * m3), normal=f(nrm * m3), geo_normal=f(geo * m3),
                  uv=f(uv * m3), view=f(view * m3), distance=f(dist * m), curvature=f(curv * m),
                  depth=f((CAMERA[2] - pos[..., 2]) * m), focal=f(RANDOM_FOCAL * k),
                  local_thickness=f(tau * m), supersample=k)


#: the local-thickness pass's value on a sphere with the occlusion distance = its radius: τ = a²/3
#: for a = D / 2R = ½ (passes/thickness.py's closed form)
SPHERE_LOCAL_THICKNESS = 1.0 / 12.0


def sphere_screen(h=12, w=12, k=1, radius=RADIUS, camera=CAMERA, fov_deg=24.0) -> Screen:
    """Exact G-buffer of a sphere at the origin seen from ``camera`` looking down −z."""
    hk, wk = h * k, w * k
    t = math.tan(math.radians(fov_deg) / 2)
    x = ((np.arange(wk) + 0.5) / wk * 2 - 1) * t
    y = (1 - (np.arange(hk) + 0.5) / hk * 2) * t
    xs, ys = np.meshgrid(x, y, indexing="xy")
    d = unit(np.stack([xs, ys, -np.ones_like(xs)], -1))
    o = np.asarray(camera, float)
    b = d @ o
    c = o @ o - radius**2
    disc = b * b - c
    hit = disc > 0
    dist = -b - np.sqrt(np.maximum(disc, 0))
    p = o + dist[..., None] * d
    n = unit(p)
    uv = sphere_uv(n)
    m = hit.astype(float)
    m3 = m[..., None]
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Screen(mask=f(m), position=f(p * m3), normal=f(n * m3), geo_normal=f(n * m3),
                  uv=f(uv * m3), view=f(-d * m3), distance=f(dist * m),
                  curvature=f(m / radius), depth=f(dist * -d[..., 2] * m), focal=f(0.5 * wk / t),
                  local_thickness=f(m * SPHERE_LOCAL_THICKNESS), supersample=k)


DEFAULT_CHARTS = ((1, 1, 8, 7), (2, 9, 14, 15), (10, 2, 15, 7))  # (row0, col0, row1, col1) on 16²


def random_uv(rng, n=16, charts=DEFAULT_CHARTS, texel_ref=2.0, density=(0.7, 1.5),
              normal=None, box=9.0) -> UVMaps:
    """A random atlas: rectangular charts (given for a 16² atlas, scaled to n), brute-force nearest
    chart texel as the gutter dilation, random texel density around ``texel_ref``, one chart
    group per chart (a valid partition for ``edge = "chart"``).

    ``normal``: a fixed unit normal for every texel (None: random normals)."""
    s = n / 16
    mask = np.zeros((n, n))
    chart = -np.ones((n, n), int)
    for cid, (r0, c0, r1, c1) in enumerate(charts):
        r0, c0, r1, c1 = (int(round(v * s)) for v in (r0, c0, r1, c1))
        mask[r0:r1, c0:c1] = 1.0
        chart[r0:r1, c0:c1] = cid
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    inside = np.flatnonzero(mask.reshape(-1))
    if inside.size:
        d2 = ((ii.reshape(-1, 1) - ii.reshape(-1)[inside][None]) ** 2
              + (jj.reshape(-1, 1) - jj.reshape(-1)[inside][None]) ** 2)
        dil = inside[np.argmin(d2, axis=1)]
    else:
        dil = np.arange(n * n)
    pos = rng.uniform(-box, box, (n * n, 3))[dil]
    if normal is None:
        nrm = unit(rng.normal(size=(n * n, 3)))[dil]
    else:
        nrm = np.broadcast_to(unit(normal), (n * n, 3))
    ratio = np.exp(rng.uniform(np.log(density[0]), np.log(density[1]), n * n))[dil]
    tpm = texel_ref * ratio
    on = mask.reshape(-1) > 0
    ref = float(np.median(tpm[on])) if on.any() else texel_ref
    rr = tpm[on] / ref if on.any() else np.ones(1)
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return UVMaps(mask=f(mask), position=f(pos.reshape(n, n, 3)), normal=f(nrm.reshape(n, n, 3)),
                  chart=jnp.asarray(chart, jnp.int32), dilate=jnp.asarray(dil.reshape(n, n), jnp.int32),
                  texels_per_mm=f(tpm.reshape(n, n)),
                  stretch=f(np.stack([tpm, tpm], -1).reshape(n, n, 2)), texel_ref=f(ref),
                  density_range=f([np.percentile(rr, 2), np.percentile(rr, 98)]),
                  groups=f(np.stack([chart == c for c in range(max(len(charts), 1))])),
                  curvature=f(rng.uniform(0, 0.2, (n, n))))


def random_view_thickness(rng, shape) -> ViewThickness:
    t = rng.uniform(0.0, 30.0, shape)  # beyond a 20 mm ramp too
    t[rng.random(shape) < 0.1] = 0.0
    valid = (rng.random(shape) < 0.9).astype(float)
    return ViewThickness(thickness=jnp.asarray(t, jnp.float32),
                         opaque_depth=jnp.full(shape, 1e4, jnp.float32),
                         valid=jnp.asarray(valid, jnp.float32))


def random_exact(rng, shape) -> LightExact:
    t = rng.uniform(0.0, 25.0, shape)
    t[rng.random(shape) < 0.1] = 0.0
    inside = t * rng.uniform(0.5, 1.0, shape)
    return LightExact(entry_thickness=jnp.asarray(t, jnp.float32),
                      inside_length=jnp.asarray(inside, jnp.float32),
                      visible=jnp.asarray(t < 1.0, jnp.float32))


def random_light(rng, kind: str = "point") -> LightArrays:
    dirn = unit(rng.normal(size=3) + np.array([0.0, 0.5, 1.0]))
    if kind == "directional":
        return light_arrays("directional", direction=-dirn, intensity=rng.uniform(0.5, 1.5, 3))
    pos = dirn * rng.uniform(45.0, 60.0)
    return light_arrays(kind, position=pos, direction=-dirn + 0.1 * rng.normal(size=3),
                        intensity=rng.uniform(2000.0, 4000.0, 3), cutoff_deg=16.0, beam_deg=8.0)


def random_light_input(rng, screen_shape, kind="point", map_res=16, light=None) -> LightInput:
    light = random_light(rng, kind) if light is None else light
    return LightInput(light=light, depth_map=random_light_map(rng, light, map_res),
                      shadow_map=random_light_map(rng, light, map_res),
                      exact=random_exact(rng, screen_shape),
                      backdrop=jnp.asarray(rng.uniform(0.0, 0.5, screen_shape + (3,)), jnp.float32))


def random_case(seed=0, h=12, w=12, k=1, n_uv=16, kind="point", n_lights=None, map_res=16,
                specular=False):
    """(Buffers, LightInput) with every pass present; ``n_lights``: stack that many lights."""
    rng = np.random.default_rng(seed)
    scr = random_screen(rng, h, w, k)
    shape = scr.mask.shape
    buf = Buffers(screen=scr, view_thickness=random_view_thickness(rng, shape),
                  uv=random_uv(rng, n_uv), eta=1.4, roughness=0.3, specular=specular)
    if n_lights is None:
        return buf, random_light_input(rng, shape, kind, map_res)
    kinds = [kind] * n_lights if isinstance(kind, str) else list(kind)
    return buf, stack([random_light_input(rng, shape, kd, map_res) for kd in kinds])


def sphere_case(h=12, w=12, k=1, n_uv=16, light=None, map_res=32, seed=0):
    """Analytic sphere G-buffer and depth/shadow maps; random UV maps and fog layers."""
    rng = np.random.default_rng(seed)
    scr = sphere_screen(h, w, k)
    shape = scr.mask.shape
    light = light_arrays("point", position=(0.0, 20.0, 50.0)) if light is None else light
    lm = sphere_light_map(light, map_res)
    buf = Buffers(screen=scr, view_thickness=random_view_thickness(rng, shape),
                  uv=random_uv(rng, n_uv), eta=1.4)
    li = LightInput(light=light, depth_map=lm, shadow_map=lm, exact=random_exact(rng, shape),
                    backdrop=jnp.asarray(rng.uniform(0.0, 0.5, shape + (3,)), jnp.float32))
    return buf, li


def strip_passes(model, buffers: Buffers, light: LightInput):
    """Set every pass the model (or a set of pass names) did not declare to None."""
    p = model if isinstance(model, frozenset | set) else model.passes
    scr = buffers.screen
    if "curvature" not in p:
        scr = Screen(**{f: getattr(scr, f) for f in ("mask", "position", "normal", "geo_normal",
                                                     "uv", "view", "distance", "depth", "focal")},
                     curvature=None, local_thickness=scr.local_thickness, supersample=scr.supersample)
    if "local_thickness" not in p and scr.local_thickness is not None:
        scr = dataclasses.replace(scr, local_thickness=None)
    uv = buffers.uv if "uv" in p else None
    if uv is not None and "curvature" not in p:
        uv = UVMaps(**{f: getattr(uv, f) for f in ("mask", "position", "normal", "chart", "dilate",
                                                   "texels_per_mm", "stretch", "texel_ref",
                                                   "density_range", "groups")}, curvature=None)
    b = Buffers(screen=scr, view_thickness=buffers.view_thickness if "view_thickness" in p else None,
                uv=uv, eta=buffers.eta, roughness=buffers.roughness, specular=buffers.specular)
    li = LightInput(light=light.light, depth_map=light.depth_map if "depth_map" in p else None,
                    shadow_map=light.shadow_map if "shadow_map" in p else None,
                    exact=light.exact if "exact" in p else None,
                    backdrop=light.backdrop if "backdrop" in p else None)
    return b, li


# ---------------------------------------------------------------------------------------------
# NumPy references of the light and texture lookups (written from the docstrings)
# ---------------------------------------------------------------------------------------------


def np_light(light: LightArrays) -> dict:
    return {k: np.asarray(v, float) for k, v in light._asdict().items()}


def np_incident(light: LightArrays, p):
    """(wi, E) at points p [..., 3] for a point / spot / directional light."""
    L = np_light(light)
    kind = int(L["kind"])
    if kind == DIRECTIONAL:
        wi = np.broadcast_to(-L["direction"], p.shape)
        return wi, np.broadcast_to(L["intensity"], p.shape)
    v = L["position"] - p
    d = np.linalg.norm(v, axis=-1, keepdims=True)
    wi = v / np.maximum(d, 1e-30)
    e = L["intensity"] / np.maximum(d, 1e-30) ** 2
    if kind == SPOT:
        th = np.arccos(np.clip(np.sum(-wi * L["direction"], -1, keepdims=True), -1, 1))
        cut, beam = L["cutoff"], L["beam"]
        fall = np.where(th <= beam, 1.0, np.clip((cut - th) / (cut - beam), 0.0, 1.0))
        e = e * np.where(th < cut, fall, 0.0)
    return wi, e


def np_project(lm: LightMap, p):
    vp = np.asarray(lm.view_proj, float)
    res = lm.depth.shape[0]
    clip = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], -1) @ vp.T
    w = np.where(np.abs(clip[..., 3]) > 1e-12, clip[..., 3], np.inf)
    nx, ny = clip[..., 0] / w, clip[..., 1] / w
    return np.stack([(nx + 1) / 2 * res - 0.5, (1 - ny) / 2 * res - 0.5], -1)


def np_light_distance(lm: LightMap, p):
    v = p - np.asarray(lm.origin, float)
    if float(lm.ortho) > 0.5:
        return v @ np.asarray(lm.axis, float)
    return np.linalg.norm(v, axis=-1)


def _np_fetch(tex, ix, iy, mode, fill):
    rows, cols = tex.shape[:2]
    inside = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
    val = tex[np.clip(iy, 0, rows - 1), np.clip(ix, 0, cols - 1)]
    if mode == "border":
        m = inside.reshape(inside.shape + (1,) * (val.ndim - inside.ndim))
        val = np.where(m, val, fill)
    return val


def np_bilinear(tex, xy, mode="clamp", fill=0.0):
    tex = np.asarray(tex, float)
    x, y = xy[..., 0], xy[..., 1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    if tex.ndim == 3:
        fx, fy = fx[..., None], fy[..., None]
    return (_np_fetch(tex, x0, y0, mode, fill) * (1 - fx) * (1 - fy)
            + _np_fetch(tex, x0 + 1, y0, mode, fill) * fx * (1 - fy)
            + _np_fetch(tex, x0, y0 + 1, mode, fill) * (1 - fx) * fy
            + _np_fetch(tex, x0 + 1, y0 + 1, mode, fill) * fx * fy)


def np_nearest(tex, xy, mode="clamp", fill=0.0):
    ix = np.floor(xy[..., 0] + 0.5).astype(int)
    iy = np.floor(xy[..., 1] + 0.5).astype(int)
    return _np_fetch(np.asarray(tex, float), ix, iy, mode, fill)


def np_texel_size(lm: LightMap, p):
    """World size of one map texel at p: 2·tan(half fov)/R × distance (perspective), 2·half/R
    (orthographic), with tan(half fov) (half size) read back from the projection's first row."""
    res = lm.depth.shape[0]
    half = 1.0 / np.linalg.norm(np.asarray(lm.view_proj, float)[0, :3])
    size = 2.0 * half / res
    return size * (1.0 if float(lm.ortho) > 0.5 else np_light_distance(lm, p))


def np_pcf(lm: LightMap, p, bias, normal=None, offset=1.5):
    """2×2 percentage-closer filtering: compare each bilinear tap, then weight the results.
    ``normal``: normal-offset shadows, the lookup point first moves ``offset`` texels along it."""
    if normal is not None:
        p = p + normal * (offset * np_texel_size(lm, p))[..., None]
    xy = np_project(lm, p)
    d = np_light_distance(lm, p)
    depth = np.asarray(lm.depth, float)
    far = float(lm.far)
    x, y = xy[..., 0], xy[..., 1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    out = np.zeros(d.shape)
    for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        z = _np_fetch(depth, x0 + dx, y0 + dy, "border", far)
        out += wt * (d - bias <= z)
    return out


def np_depth_thickness(lm: LightMap, p, bias, filtering="bilinear"):
    xy = np_project(lm, p)
    look = np_bilinear if filtering == "bilinear" else np_nearest
    z = look(lm.depth, xy, "border", float(lm.far))
    return np.maximum(np_light_distance(lm, p) - z - bias, 0.0)


def np_entry_normal(lm: LightMap, p):
    n = np_bilinear(lm.normal, np_project(lm, p), "border", 0.0)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12) * (
        np.linalg.norm(n, axis=-1, keepdims=True) > 1e-12)


def np_resolve(img, k):
    hk, wk = img.shape[:2]
    return img.reshape(hk // k, k, wk // k, k, -1).mean(axis=(1, 3))


def np_fresnel(cos_i, eta):
    """Unpolarised dielectric Fresnel reflectance from outside (index 1) into index eta."""
    c = np.clip(cos_i, 0.0, 1.0)
    ct = np.sqrt(1 - (1 - c * c) / eta**2)
    rs = (c - eta * ct) / (c + eta * ct)
    rp = (eta * c - ct) / (eta * c + ct)
    return 0.5 * (rs**2 + rp**2)


def np_ramp(values, x, lo, hi):
    """Linear interpolation of K texels spanning [lo, hi] (clamped), by np.interp per channel."""
    values = np.asarray(values, float)
    k = values.shape[0]
    xs = np.linspace(lo, hi, k)
    if k == 1:
        return np.broadcast_to(values[0], x.shape + values.shape[1:])
    return np.stack([np.interp(x, xs, values[:, c]) for c in range(values.shape[1])], -1)


def np_screen(buffers: Buffers) -> dict:
    s = buffers.screen
    out = {f: np.asarray(getattr(s, f), float) for f in ("mask", "position", "normal", "geo_normal",
                                                          "uv", "view", "distance")}
    if s.curvature is not None:
        out["curvature"] = np.asarray(s.curvature, float)
    return out


# ---------------------------------------------------------------------------------------------
# compiled evaluations shared by the test modules (same shapes -> compiled once per process)
# ---------------------------------------------------------------------------------------------

_COMPILED: dict = {}


def loss_weights(shape, dtype=jnp.float32):
    """Fixed, signed per-value weights that turn an image into a scalar for gradients."""
    n = int(np.prod(shape))
    return jnp.cos(0.7 * jnp.arange(n, dtype=dtype)).reshape(shape) + 0.3


def weighted(model):
    """params, buffers, light -> Σ image · loss_weights (a scalar to differentiate)."""
    def f(params, buffers, light):
        img = model(params, buffers, light)
        return jnp.sum(img * loss_weights(img.shape, img.dtype)), img
    return f


def compiled(config: str):
    """Jitted (params, buffers, light) -> ((loss, image), d loss / d params) for a config."""
    if config not in _COMPILED:
        _COMPILED[config] = jax.jit(jax.value_and_grad(weighted(make(config)), has_aux=True))
    return _COMPILED[config]


def render(config: str, params, buffers, light):
    """The image of one light through the shared compiled function."""
    (_, img), _ = compiled(config)(params, buffers, light)
    return img


_PARAMS: dict = {}


def params_of(config: str, seed: int = 0, scale: float = 0.4):
    """A random valid parameter set (``random_init``), cached: eager init is slow to warm up."""
    key = (config, seed, scale)
    if key not in _PARAMS:
        _PARAMS[key] = make(config).random_init(jax.random.key(seed), PRIOR, scale)
    return _PARAMS[key]
