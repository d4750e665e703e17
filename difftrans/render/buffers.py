"""The typed pytrees the JAX models read: per-view buffers and per-light inputs.

Conventions: channels last; screen buffers are at the supersampled resolution
``[H·k, W·k]`` (row 0 at the top, k = ``supersample``) and models box-filter their output with
:func:`resolve`; UV-space maps are ``[N, N]`` with texel (i, j) centred at
uv = ((j + ½)/N, (i + ½)/N); lengths in mm; empty pixels hold zeros and ``mask = 0``.
Integer sizes and flags are static pytree metadata (changing them recompiles); arrays are data.
Optional passes are ``None`` when a model did not ask for them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from .lights import LightArrays

__all__ = ["Screen", "ViewThickness", "UVMaps", "LightMap", "LightExact", "LightInput", "Buffers",
           "resolve", "pytree_dataclass"]


def pytree_dataclass(cls=None, *, static: tuple[str, ...] = ()):
    """Frozen dataclass registered as a JAX pytree; fields named in ``static`` are metadata."""

    def wrap(c):
        c = dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in static]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(static))

    return wrap if cls is None else wrap(cls)


@pytree_dataclass(static=("supersample",))
class Screen:
    """Screen G-buffer of one view (supersampled).

    Attributes:
        mask: [Hk, Wk] float32, 1 where the first hit is the translucent object.
        position: [Hk, Wk, 3] world position, mm.
        normal: [Hk, Wk, 3] unit shading normal (interpolated vertex normals).
        geo_normal: [Hk, Wk, 3] unit geometric (face) normal.
        uv: [Hk, Wk, 2] atlas coordinates in [0, 1]².
        view: [Hk, Wk, 3] unit vector from the point towards the camera.
        distance: [Hk, Wk] distance to the camera, mm.
        curvature: [Hk, Wk] mean curvature 1/r, mm⁻¹ (None unless asked for).
        depth: [Hk, Wk] view depth along the camera's axis, mm (a game's linear depth buffer;
            screen-space post stages such as separable SSS), 0 off the object.
        focal: [] the camera's focal length in sub-sample pixels, (W·k/2) / tan(fov_x/2): a
            length L at view depth z spans L·focal/z sub-pixels.
        local_thickness: [Hk, Wk] the baked local-thickness map τ ∈ [0, 1] of Barré-Brisebois &
            Bouchard 2011 (1 − AO of the inverted normals, bright = thin; per vertex,
            interpolated; :mod:`difftrans.passes.thickness`), unitless (None unless asked for).
        supersample: k, sub-samples per pixel side.
    """

    mask: jax.Array
    position: jax.Array
    normal: jax.Array
    geo_normal: jax.Array
    uv: jax.Array
    view: jax.Array
    distance: jax.Array
    curvature: jax.Array | None = None
    depth: jax.Array | None = None
    focal: jax.Array | None = None
    local_thickness: jax.Array | None = None
    supersample: int = 1


@pytree_dataclass
class ViewThickness:
    """Thickness along each camera ray (the volume-fog technique).

    Attributes:
        thickness: [Hk, Wk] Σ back-face − Σ front-face distances, each clamped to the opaque
            depth, mm (a camera inside the volume starts at 0).
        opaque_depth: [Hk, Wk] distance to the nearest opaque surface, mm (inf: none).
        valid: [Hk, Wk] float32, 0 where entries and exits did not pair up (open mesh).
        back_sum / front_sum: [Hk, Wk] Σ back-face and Σ front-face depths (clamped), mm — the two
            additively blended targets the technique renders; thickness = back_sum − front_sum.
    """

    thickness: jax.Array
    opaque_depth: jax.Array
    valid: jax.Array
    back_sum: jax.Array | None = None
    front_sum: jax.Array | None = None


@pytree_dataclass
class UVMaps:
    """Texture-space maps of the mesh's UV atlas at N×N texels.

    Attributes:
        mask: [N, N] float32, 1 on texels whose centre lies in a chart.
        position: [N, N, 3] world position, mm (dilated into the gutter).
        normal: [N, N, 3] unit normal (dilated).
        chart: [N, N] int32 chart id (−1 outside every chart).
        dilate: [N, N] int32 flat index of the nearest chart texel (itself inside a chart): the
            gutter dilation, so blurs do not pull black in from outside the charts.
        texels_per_mm: [N, N] isotropic texel density √(texel area / surface area), texels/mm.
        stretch: [N, N, 2] texels per mm along u and v.
        texel_ref: [] the median texel density over the charts, texels/mm.
        density_range: [2] the 2nd and 98th percentile of texels_per_mm / texel_ref.
        groups: [G, N, N] masks partitioning the charts into groups of charts far apart in the
            atlas (see :func:`difftrans.passes.uvmaps.chart_groups`).
        curvature: [N, N] mean curvature, mm⁻¹ (None unless asked for).
    """

    mask: jax.Array
    position: jax.Array
    normal: jax.Array
    chart: jax.Array
    dilate: jax.Array
    texels_per_mm: jax.Array
    stretch: jax.Array
    texel_ref: jax.Array
    density_range: jax.Array
    groups: jax.Array | None = None
    curvature: jax.Array | None = None


@pytree_dataclass
class LightMap:
    """A depth map rendered from a light (shadow-map style).

    Attributes:
        depth: [R, R] distance from the light to the nearest surface, mm (``far`` on a miss):
            radial distance for perspective maps, distance from the near plane for orthographic
            (negative for a shadow map's solid lying before that plane, towards the light).
        normal: [R, R, 3] unit normal at that surface (for Fresnel at the entry point).
        view_proj: [4, 4] world → clip matrix; texel coords = ((ndc.x+1)/2·R, (1−ndc.y)/2·R).
        origin: [3] light position (perspective) or a point on the near plane (orthographic), mm.
        axis: [3] the map's viewing direction (unit).
        ortho: [] 1.0 for orthographic (directional light), 0.0 for perspective.
        far: [] depth stored on a miss, mm.
        uv: [R, R, 2] atlas uv of that surface point, in [0, 1]² (the entry point of a
            translucent shadow map; 0 where the map saw nothing or an opaque solid); None when
            the map was built without it.
    """

    depth: jax.Array
    normal: jax.Array
    view_proj: jax.Array
    origin: jax.Array
    axis: jax.Array
    ortho: jax.Array
    far: jax.Array
    uv: jax.Array | None = None


@pytree_dataclass
class LightExact:
    """Ray-cast references for one light at every screen sample (no sampling error).

    Attributes:
        entry_thickness: [Hk, Wk] distance from the first entry point on the light→point segment
            to the point, mm: what an infinitely fine depth map measures.
        inside_length: [Hk, Wk] length of that segment that lies inside the medium, mm (differs
            from ``entry_thickness`` on concave shapes: gaps are not medium).
        visible: [Hk, Wk] 1 where the point is directly lit (nothing between it and the light).
    """

    entry_thickness: jax.Array
    inside_length: jax.Array
    visible: jax.Array


@pytree_dataclass
class LightInput:
    """Everything one model evaluation needs about one light (stack with a leading L axis).

    Attributes:
        light: the light's arrays.
        depth_map: light-space depth of the translucent object (None unless asked for).
        shadow_map: light-space depth of every occluder, object and solids (None unless asked).
        exact: ray-cast references (None unless asked for).
        backdrop: [Hk, Wk, 3] radiance behind the volume with this light, W·mm⁻²·sr⁻¹ (fog scenes).
        cached: {term cache key: pytree} per-light results of terms that do not depend on their
            parameters (:attr:`~difftrans.render.term.Term.light_cache`), and {visibility key:
            [Hk, Wk, 1]} the screen shadow-map visibility at each declared bias
            (:func:`~difftrans.render.model.visibility_key`), filled by
            :meth:`~difftrans.render.model.Model.with_light_cache` for a fit's lights (None: each
            term computes them itself); never built by the pass builder.
    """

    light: LightArrays
    depth_map: LightMap | None = None
    shadow_map: LightMap | None = None
    exact: LightExact | None = None
    backdrop: jax.Array | None = None
    cached: dict | None = None


@pytree_dataclass(static=("eta", "roughness", "specular"))
class Buffers:
    """Per-view inputs of every model.

    Attributes:
        screen: the screen G-buffer (always present).
        view_thickness: fog thickness pass (None unless asked for).
        uv: texture-space maps (None unless asked for).
        eta: boundary index of refraction (static).
        roughness: GGX α of a rough dielectric boundary (static; ignored unless ``specular``).
        specular: whether the boundary reflects specularly (rough dielectric scenes).
    """

    screen: Screen
    view_thickness: ViewThickness | None = None
    uv: UVMaps | None = None
    eta: float = 1.3
    roughness: float = 0.3
    specular: bool = False


def resolve(image: jax.Array, supersample: int) -> jax.Array:
    """Box-filter a supersampled image [Hk, Wk, C] to [H, W, C] (Mitsuba's box film)."""
    k = int(supersample)
    if k == 1:
        return image
    hk, wk = image.shape[:2]
    return image.reshape(hk // k, k, wk // k, k, *image.shape[2:]).mean(axis=(1, 3))


def to_jax(tree):
    """Convert every NumPy leaf to a JAX array (float64 -> float32, int64 -> int32)."""
    def conv(x):
        a = jnp.asarray(x)
        if a.dtype == jnp.float64:
            a = a.astype(jnp.float32)
        if a.dtype == jnp.int64:
            a = a.astype(jnp.int32)
        return a
    return jax.tree.map(conv, tree)
