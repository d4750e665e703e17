"""Render the exported GLSL in a real GL driver and compare it with the JAX model, pixel by pixel.

:func:`check_model` sets the exported shader up in the shared GL harness
(:class:`~difftrans.export.gl.GLScene`: the *written* shader file and tables, the very G-buffer,
maps and lights the JAX model reads), renders one light at the sub-sample resolution, box-filters
like the model and compares with ``model(params, buffers, light)``.

Texture-space diffusion: with ``tsd_blur = "jax"`` the blurred light map is the JAX model's own
(FFT) blur uploaded as a float texture, so the GL image checks the final lookup, mix and every
other term to float precision; with ``tsd_blur = "gl"`` the exported passes run as GL passes
(texel irradiance → per-component horizontal pass → vertical pass) and the result also reports
(a) the GL blur against the NumPy reference of the same taps (:func:`~difftrans.export.blur.
tap_blur`, float precision) and (b) the taps against the JAX FFT blur (the kernel approximation).

Discontinuities: a shadow comparison within ``tie_mm`` of its threshold (or a nearest-filter tap
within 1e-4 texel of a tie) may flip between two float implementations; such pixels are counted
in ``excluded`` and left out of ``max_rel`` (``max_rel_all`` keeps them).

Differences are relative to the JAX image's maximum: ``max_rel`` over the pixels, ``mean_rel``
over the covered pixels (every pixel for fog).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import FieldError
from ..paramsfile import LoadedParams
from .blur import (
    jax_component_maps,
    jax_light_map,
    jax_texel_irradiance,
    tap_blur,
    tap_blur_error,
    texel_source,
)
from .gl import GLScene, gl_context, texture

__all__ = ["GLCheckResult", "gl_context", "check_model", "reference_model"]


@dataclass
class GLCheckResult:
    """One GL-vs-JAX comparison (see the module docstring for the measures)."""

    model: str
    label: str
    textures: str
    tsd_blur: str
    max_rel: float
    mean_rel: float
    max_rel_all: float
    excluded: int
    pixels: int
    image_max: float
    renderer: str
    extra: dict = field(default_factory=dict)
    gl: np.ndarray | None = None
    jax: np.ndarray | None = None

    def row(self) -> dict:
        return {"model": self.model, "label": self.label, "textures": self.textures,
                "tsd_blur": self.tsd_blur, "max_rel": self.max_rel, "mean_rel": self.mean_rel,
                "max_rel_all": self.max_rel_all, "excluded": self.excluded, "pixels": self.pixels,
                "image_max": self.image_max, "renderer": self.renderer, **self.extra}


def _shadow_margin(lm, p, n, bias) -> np.ndarray:
    """Smallest |distance − bias − stored depth| over the taps a PCF lookup weighs (mm)."""
    import jax.numpy as jnp

    from ..render import shadowmap
    from ..render.sampling import bilinear_taps

    q = p + n * (1.5 * shadowmap.texel_footprint(lm, p))[..., None]
    xy, _ = shadowmap.project(lm, q)
    d = np.asarray(shadowmap.light_distance(lm, q))[..., None]
    ix, iy, w = (np.asarray(x) for x in bilinear_taps(jnp.asarray(xy)))
    depth = np.asarray(lm.depth)
    res = depth.shape[0]
    inside = (ix >= 0) & (ix < res) & (iy >= 0) & (iy < res)
    z = np.where(inside, depth[np.clip(iy, 0, res - 1), np.clip(ix, 0, res - 1)], float(lm.far))
    return np.where(w > 0, np.abs(d - bias - z), np.inf).min(-1)


def _ties(lp: LoadedParams, buffers, light, tie_mm: float) -> np.ndarray:
    """[Hk, Wk] samples whose shadow test or nearest depth tap sits on a tie (what each term's
    :class:`~difftrans.render.term.GLNeeds` says its shader compares)."""
    from ..render import shadowmap

    s = buffers.screen
    p, n = s.position, s.normal
    tie = np.zeros(np.asarray(s.mask).shape, bool)
    for t in lp.model.terms:
        needs = t.spec.gl(t)
        if needs.shadow_ties and light.shadow_map is not None:
            tie |= _shadow_margin(light.shadow_map, p, n, t.options["bias"]) < tie_mm
        if needs.nearest_depth_ties and light.depth_map is not None:
            xy, _ = shadowmap.project(light.depth_map, p)
            frac = np.asarray(xy) - np.floor(np.asarray(xy))
            tie |= (np.abs(frac - 0.5) < 1e-4).any(-1)
    return tie & (np.asarray(s.mask) > 0)


def reference_model(model):
    """The JAX model the shader reproduces: the fitted one, with each term rebuilt with the
    options a game's shader implies (its kind's ``GLNeeds.game_options``, e.g. ray-cast thickness
    → the depth map)."""
    terms = []
    for t in model.terms:
        game = t.spec.gl(t).game_options
        terms.append(t.rebuild(**game) if game else t)
    if all(a is b for a, b in zip(terms, model.terms, strict=True)):
        return model
    return model.with_terms(terms)


def _resolve(img: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return img
    h, w = img.shape[0] // k, img.shape[1] // k
    return img.reshape(h, k, w, k, -1).mean(axis=(1, 3))


def check_model(lp: LoadedParams, inputs, light_index: int = 0, *, textures: str = "exr",
                tsd_blur: str = "jax", label: str = "", tie_mm: float = 1e-3,
                keep_images: bool = False) -> GLCheckResult:
    """Render the exported GLSL of ``lp`` in GL on ``inputs`` (a :class:`~difftrans.passes.
    SceneInputs` with the model's passes) for one light and compare with the JAX model.

    Args:
        textures: ``exr`` (float tables) or ``png`` (16-bit tables × scale).
        tsd_blur: ``jax`` (upload the JAX blurred light map) or ``gl`` (run the exported passes).
    """
    if tsd_blur not in ("jax", "gl"):
        raise FieldError("tsd_blur", f"use 'jax' or 'gl', got {tsd_blur!r}.")
    scene = GLScene(lp, inputs, textures)
    buffers = inputs.buffers
    light = scene.lights[light_index]
    extra: dict = {}
    light_map = components = None
    if scene.tsd is not None:
        term = scene.tsd["term"]
        tp = lp.params[term.name]
        if tsd_blur == "jax":
            light_map = texture(scene.ctx, jax_light_map(term, tp, buffers, light), linear=True)
            if scene.tsd["comps"]:  # the shader also reads each component's light map
                components = [texture(scene.ctx, c, linear=True)
                              for c in jax_component_maps(term, tp, buffers, light)]
        else:
            tpm = scene.tsd["texels_per_mm"]
            res = scene.atlas(light_index, read=True)
            jirr = jax_texel_irradiance(term, tp, buffers, light)
            rgb, a = texel_source(jirr, np.asarray(buffers.uv.mask), res["kernel"].edge)
            girr = res["irradiance"]
            isc = max(float(np.abs(rgb).max()), 1e-30)
            extra["texel_irradiance_max_rel"] = float(np.abs(girr[..., :3] - rgb).max() / isc)
            taps = tap_blur(girr[..., :3], girr[..., 3], res["kernel"], tpm)
            bsc = max(float(np.abs(taps).max()), 1e-30)
            extra["blur_gl_vs_taps_max_rel"] = float(np.abs(res["blurred"] - taps).max() / bsc)
            extra["blur_gl_vs_taps_mean_rel"] = float(np.abs(res["blurred"] - taps).mean() / bsc)
            err = tap_blur_error(term, tp, buffers, light, tpm)
            extra.update({f"taps_vs_jax_{kk}": v for kk, v in err.items()})
    scene.clear()
    scene.draw(light_index, light_map, components=components)
    k = scene.supersample
    gl_img = _resolve(scene.read().astype(np.float64), k)
    ref_model = reference_model(lp.model)
    ref = np.asarray(ref_model(lp.params, buffers, light), np.float64)
    if ref_model is not lp.model:  # the fit read ray-cast thickness; the shader has the depth map
        fitted = np.asarray(lp.model(lp.params, buffers, light), np.float64)
        extra["reference"] = "the same parameters with thickness = 'map' (what the shader computes)"
        extra["thickness_source_max_rel"] = float(np.abs(fitted - ref).max() / max(float(np.abs(fitted).max()), 1e-30))

    tie = _resolve(_ties(lp, buffers, light, tie_mm)[..., None].astype(np.float64), k)[..., 0] > 0
    scale = max(float(np.abs(ref).max()), 1e-30)
    diff = np.abs(gl_img - ref).max(-1) / scale
    mask = np.asarray(buffers.screen.mask, np.float32)
    covered = np.ones_like(diff, bool) if scene.is_fog else _resolve(mask[..., None], k)[..., 0] > 0
    keep = ~tie
    out = GLCheckResult(
        model=lp.name, label=label or lp.name, textures=textures,
        tsd_blur=tsd_blur if scene.tsd is not None else "",
        max_rel=float(diff[keep].max()) if keep.any() else 0.0,
        mean_rel=float(np.abs(gl_img - ref)[covered].mean() / scale) if covered.any() else 0.0,
        max_rel_all=float(diff.max()), excluded=int(tie.sum()), pixels=int(diff.size),
        image_max=scale, renderer=scene.renderer, extra=extra,
        gl=gl_img if keep_images else None, jax=ref if keep_images else None)
    scene.release()
    return out
