"""Build (and cache) exactly the passes a model declares, as JAX pytrees.

Pass names (a model's ``passes`` is a set of these):

============== ======================================================================
``screen``      screen G-buffer (always built)
``curvature``   mean curvature per pixel (and per texel with ``uv``)
``view_thickness`` view-ray thickness through the volume, opaque depth
``depth_map``   per light: light-space depth of the translucent object (thickness)
``shadow_map``  per light: light-space depth of every occluder (visibility)
``exact``       per light: ray-cast entry thickness, in-medium length and visibility
``uv``          texture-space maps of the atlas
``backdrop``    per light: Mitsuba radiance of the scene without the volume (fog's L0)
``local_thickness`` the baked local-thickness map (1 − AO of the inverted normals), per pixel
============== ======================================================================

Geometry is fixed during a fit, so every pass is computed once per (scene geometry, view, light,
options) and stored in the array cache (:class:`~difftrans.cache.ArrayCache`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .. import defaults
from ..cache import ArrayCache, make_key
from ..errors import FieldError
from ..render.buffers import (
    Buffers,
    LightExact,
    LightInput,
    LightMap,
    Screen,
    UVMaps,
    ViewThickness,
)
from ..render.lights import light_arrays
from ..scene import Light, Scene
from . import gbuffer, lightmaps, thickness, uvmaps
from .raycast import raycaster

__all__ = ["PASSES", "PER_LIGHT_PASSES", "PassOptions", "build_buffers", "build_light_inputs",
           "build_inputs", "SceneInputs", "check_passes", "build_coverage"]

PASSES = frozenset({"screen", "curvature", "view_thickness", "depth_map", "shadow_map", "exact",
                    "uv", "backdrop", "local_thickness"})
PER_LIGHT_PASSES = frozenset({"depth_map", "shadow_map", "exact", "backdrop"})
THICKNESS_PASSES = frozenset({"view_thickness", "depth_map", "exact", "local_thickness"})


@dataclass(frozen=True)
class PassOptions:
    """Resolutions and sampling of the passes.

    Attributes:
        supersample: k×k camera rays per pixel (models box-filter; 1 = pixel centres only).
        shadow_resolution: light-space map texels per side.
        uv_resolution: texture-space map texels per side.
        backdrop_spp: samples per pixel of the fog backdrop layer.
        max_hits: most volume crossings followed along one ray.
        thickness_rays: rays per vertex of the local-thickness pass.
        thickness_distance: its occlusion distance D, mm (0: the object's bounding radius).
    """

    supersample: int = defaults.SUPERSAMPLE
    shadow_resolution: int = defaults.SHADOW_RESOLUTION
    uv_resolution: int = defaults.UV_RESOLUTION
    backdrop_spp: int = defaults.BACKDROP_SPP
    max_hits: int = defaults.MAX_HITS
    thickness_rays: int = defaults.THICKNESS_RAYS
    thickness_distance: float = defaults.THICKNESS_DISTANCE


def check_passes(passes) -> frozenset:
    passes = frozenset(passes) | {"screen"}
    unknown = passes - PASSES
    if unknown:
        raise FieldError("passes", f"unknown pass(es) {', '.join(sorted(unknown))}; known: "
                         f"{', '.join(sorted(PASSES))}.")
    return passes


def _check_watertight(scene: Scene, passes: frozenset):
    if passes & THICKNESS_PASSES and not scene.mesh.watertight and not scene.allow_open:
        raise FieldError(
            "mesh", f"{scene.mesh.source} is not watertight, so thickness passes "
            f"({', '.join(sorted(passes & THICKNESS_PASSES))}) would be meaningless. Repair the mesh, "
            "or set mesh.allow_open = true to get them with an explicit validity mask "
            "(view_thickness.valid = 0 where entries and exits do not pair up).")


def _cached(kind: str, key_fields: dict, compute):
    cache = ArrayCache("passes")
    key = make_key(kind=kind, **key_fields)
    hit = cache.get(key)
    if hit is not None:
        return hit
    arrays = compute()
    cache.put(key, arrays)
    return arrays


def _screen(scene, opts, curvature):
    return _cached("screen", {"scene": scene.hash(), "k": opts.supersample, "curv": curvature,
                              "rev": 3},  # rev 2: distances from the camera centre; 3: depth, focal
                   lambda: gbuffer.screen_buffers(raycaster(scene), opts.supersample, curvature))


def build_coverage(scene: Scene, supersample: int = 4) -> np.ndarray:
    """[H, W] the film's coverage of the translucent object: the share of k×k sub-pixel camera
    rays whose first hit is the object (the box filter of the ground truth's film), cached."""
    def compute():
        rc = raycaster(scene)
        o, d = rc.camera_rays(supersample)
        hv = rc.first_hit(o, d, target="volume")
        hit = hv.hit & (hv.t < rc.opaque_depth(o, d))
        w, h = scene.resolution
        k = int(supersample)
        return {"coverage": hit.reshape(h, k, w, k).mean(axis=(1, 3)).astype(np.float32)}

    return _cached("coverage", {"scene": scene.hash(), "k": int(supersample)}, compute)["coverage"]


def _local_thickness(scene: Scene, opts: PassOptions) -> np.ndarray:
    """[Hk, Wk] the local-thickness map: per vertex once per mesh (rays, distance), interpolated
    once per view (:mod:`difftrans.passes.thickness`)."""
    _, radius = scene.mesh.bounding_sphere
    dist = float(opts.thickness_distance) if opts.thickness_distance > 0 else float(radius)
    vert = _cached("local_thickness_vertex", {"mesh": scene.mesh.hash(), "rays": opts.thickness_rays,
                                              "dist": dist, "rev": 1},
                   lambda: {"tau": thickness.vertex_local_thickness(raycaster(scene), opts.thickness_rays,
                                                                    dist)})["tau"]
    return _cached("local_thickness", {"scene": scene.hash(), "k": opts.supersample,
                                       "rays": opts.thickness_rays, "dist": dist, "rev": 1},
                   lambda: {"tau": thickness.screen_local_thickness(raycaster(scene), vert,
                                                                    opts.supersample)})["tau"]


def build_buffers(scene: Scene, passes, opts: PassOptions = PassOptions()) -> Buffers:
    """Per-view buffers for ``passes`` (per-light passes are ignored here).

    Raises:
        ValueError: unknown pass, or a thickness pass on an open mesh without ``allow_open``.
    """
    passes = check_passes(passes)
    _check_watertight(scene, passes)
    curv = "curvature" in passes
    scr = _screen(scene, opts, curv)
    screen = Screen(**{k: jnp.asarray(v) for k, v in scr.items()}, supersample=opts.supersample)
    if "local_thickness" in passes:
        screen = dataclasses.replace(screen, local_thickness=jnp.asarray(_local_thickness(scene, opts)))
    vt = None
    if "view_thickness" in passes:
        a = _cached("view_thickness", {"scene": scene.hash(), "k": opts.supersample, "hits": opts.max_hits,
                                        "rev": 3},  # rev 2: holes invalid, slipped rays retried; 3: depth sums
                    lambda: gbuffer.view_thickness(raycaster(scene), opts.supersample, opts.max_hits))
        vt = ViewThickness(**{k: jnp.asarray(v) for k, v in a.items()})
    uv = None
    if "uv" in passes:
        a = _cached("uv", {"mesh": scene.mesh.hash(), "res": opts.uv_resolution, "curv": curv,
                           "rev": 2},  # rev 2: chart groups
                    lambda: uvmaps.uv_maps(scene.mesh, opts.uv_resolution, curv))
        uv = UVMaps(**{k: jnp.asarray(v) for k, v in a.items()})
    spec = scene.boundary.type == "rough_dielectric"
    return Buffers(screen=screen, view_thickness=vt, uv=uv, eta=float(scene.eta),
                   roughness=float(scene.boundary.roughness), specular=spec)


def _light_map(scene: Scene, light: Light, opts: PassOptions, occluders: str) -> LightMap:
    a = _cached("light_map", {"scene": scene.hash(), "light": light.hash(),
                              "res": opts.shadow_resolution, "occ": occluders,
                              "rev": 2},  # rev 2: the entry point's atlas uv (translucent shadow maps)
                lambda: lightmaps.render_light_map(raycaster(scene), light, opts.shadow_resolution,
                                                   occluders=occluders))
    return LightMap(**{k: jnp.asarray(v) for k, v in a.items()})


def _light_input(scene: Scene, light: Light, passes: frozenset, opts: PassOptions) -> LightInput:
    dm = _light_map(scene, light, opts, "volume") if "depth_map" in passes else None
    sm = None
    if "shadow_map" in passes:
        sm = dm if (dm is not None and not scene.solids) else _light_map(
            scene, light, opts, "all" if scene.solids else "volume")
    ex = None
    if "exact" in passes:
        def compute():
            scr = _screen(scene, opts, False)
            return gbuffer.light_exact(raycaster(scene), light, scr, max_hits=opts.max_hits)
        a = _cached("exact", {"scene": scene.hash(), "light": light.hash(), "k": opts.supersample},
                    compute)
        ex = LightExact(**{k: jnp.asarray(v) for k, v in a.items()})
    bd = None
    if "backdrop" in passes:
        from ..truth.render import render_light

        img, _, _ = render_light(scene, light, opts.backdrop_spp, seed=defaults.BACKDROP_SEED,
                                 layer="no_volume")
        k = opts.supersample
        rgb = np.repeat(np.repeat(img[..., :3], k, axis=0), k, axis=1)
        bd = jnp.asarray(rgb)
    return LightInput(light=light_arrays(light), depth_map=dm, shadow_map=sm, exact=ex, backdrop=bd)


def build_light_inputs(scene: Scene, lights, passes, opts: PassOptions = PassOptions()) -> LightInput:
    """Per-light inputs for ``lights`` (names or Lights), stacked along a leading axis."""
    passes = check_passes(passes)
    _check_watertight(scene, passes)
    lights = [scene.light(lt) if isinstance(lt, str) else lt for lt in lights]
    if not lights:
        raise FieldError("lights", "need at least one light to build per-light inputs.")
    items = [_light_input(scene, lt, passes, opts) for lt in lights]
    return jax.tree.map(lambda *x: jnp.stack(x), *items)


@dataclass
class SceneInputs:
    """Buffers and per-light inputs of one scene view, ready for a model."""

    buffers: Buffers
    lights: LightInput
    light_names: tuple[str, ...]
    passes: frozenset
    options: PassOptions

    def subset(self, names) -> LightInput:
        idx = jnp.asarray([self.light_names.index(n) for n in names])
        return jax.tree.map(lambda x: x[idx], self.lights)

    def describe(self) -> dict:
        return {"passes": sorted(self.passes), "options": asdict(self.options),
                "lights": list(self.light_names)}


def build_inputs(scene: Scene, passes, opts: PassOptions = PassOptions(), lights=None) -> SceneInputs:
    """:func:`build_buffers` and :func:`build_light_inputs` for ``lights`` (default: all)."""
    lights = list(scene.lights if lights is None else lights)
    names = tuple(lt if isinstance(lt, str) else lt.name for lt in lights)
    passes = check_passes(passes)
    return SceneInputs(build_buffers(scene, passes, opts),
                       build_light_inputs(scene, lights, passes, opts), names, passes, opts)
