"""Texture-space diffusion's blur as a game runs it: separable Gaussian passes over the light map.

The JAX model blurs with an FFT and the kernel's analytic frequency response (exact for any width,
but tied to the atlas resolution). The exported blur is what a game does instead: the kernel is a
sum of J *components*, each a per-channel Gaussian, so each component blurs separably (a
horizontal then a vertical pass), and the components are combined with per-channel weights:

    blur(E)_c = Σ_j c_jc · (G_σjc ⊛ E)_c / Σ_j c_jc · (G_σjc ⊛ a)_c

with ``a`` the normalisation weight (1 inside the map for the ``dilate`` / ``none`` edges, the
chart mask for ``normalize``; zero outside the map), exactly the JAX model's normalisation.

* ``gauss``: J = 1, σ_1c = the fitted σ_c — exact (a Gaussian is separable);
* ``gaussians``: J = N, σ_jc = √v_j for every channel, c_jc = the fitted weights — exact
  (d'Eon & Luebke: each Gaussian separably, combined per channel);
* ``burley``: Burley's normalised diffusion is *not* separable, so it is exported as the
  5-Gaussian fit below of the unit-d profile, scaled by the fitted d_c (σ_jc = s_j·d_c,
  c_jc = a_j); the fit matches Burley's radial energy CDF to 0.5 % (absolute) everywhere.

Taps sit on whole texels (``texelFetch``): the shader converts σ from mm to texels with the
uniform ``texels_per_mm``, samples w_k = exp(−k²/2σ²) for |k| ≤ r = min(⌈4·max_c σ⌉, 64) and
normalises by Σ_k w_k, so a width → 0 is the identity. A sampled Gaussian equals the FFT blur's
band-limited kernel to ~1e-5 once σ ≳ 1.5 texels; narrower kernels (sub-texel blurs at a coarse
atlas) differ by up to a few percent of the local contrast — see :func:`tap_blur_error`.
:func:`tap_blur` is the NumPy reference of the exported passes (float64) and
:func:`jax_light_map` the JAX model's own blurred light map.

Conventions: σ in mm (×texels_per_mm → texels); images [N, M, 3], row i at v = (i + ½)/N.
"""

from __future__ import annotations

import numpy as np

from ..errors import FieldError
from ..render.separable import (
    BURLEY_GAUSS_SIGMAS,
    BURLEY_GAUSS_WEIGHTS,
    MAX_RADIUS,
    RADIUS_SIGMAS,
    BlurKernel,
    blur_kernel,
    burley_gauss_cdf_error,
    tap_radius,
)

__all__ = ["BURLEY_GAUSS_SIGMAS", "BURLEY_GAUSS_WEIGHTS", "RADIUS_SIGMAS", "MAX_RADIUS",
           "BlurKernel", "blur_kernel", "tap_radius", "tap_blur", "texel_source", "jax_light_map",
           "jax_texel_irradiance", "jax_component_maps", "tap_blur_error", "burley_gauss_cdf_error"]

def _pass(img: np.ndarray, sigma_texels: np.ndarray, r: int, axis: int) -> np.ndarray:
    """One normalised 1D pass of per-channel Gaussians along ``axis`` (zero outside the map)."""
    k = np.arange(-r, r + 1, dtype=np.float64)
    s2 = np.maximum(sigma_texels.astype(np.float64) ** 2, 1e-12)
    w = np.exp(-0.5 * k[:, None] ** 2 / s2[None, :])  # [2r+1, 3]
    w = w / w.sum(0, keepdims=True)
    out = np.zeros_like(img, dtype=np.float64)
    n = img.shape[axis]
    for i, off in enumerate(range(-r, r + 1)):
        lo, hi = max(0, -off), min(n, n - off)
        if lo >= hi:
            continue
        dst = [slice(None)] * img.ndim
        src = [slice(None)] * img.ndim
        dst[axis] = slice(lo, hi)
        src[axis] = slice(lo + off, hi + off)
        out[tuple(dst)] += w[i] * img[tuple(src)]
    return out


def tap_blur(rgb: np.ndarray, a: np.ndarray, kernel: BlurKernel, texels_per_mm: float) -> np.ndarray:
    """The exported separable blur in NumPy (float64): ``rgb`` [N, M, 3] numerator input, ``a``
    [N, M] normalisation weight -> [N, M, 3] blurred light map."""
    rgb = np.asarray(rgb, np.float64)
    a3 = np.repeat(np.asarray(a, np.float64)[..., None], 3, axis=-1)
    num = np.zeros_like(rgb)
    den = np.zeros_like(rgb)
    for j in range(kernel.components):
        sig = np.asarray(kernel.sigma_mm[j], np.float32) * np.float32(texels_per_mm)
        r = tap_radius(kernel.sigma_mm[j], texels_per_mm)
        nj = _pass(_pass(rgb, sig, r, axis=1), sig, r, axis=0)
        dj = _pass(_pass(a3, sig, r, axis=1), sig, r, axis=0)
        num += kernel.weight[j] * nj
        den += kernel.weight[j] * dj
    return np.where(np.abs(den) > 1e-8, num / np.where(np.abs(den) > 1e-8, den, 1.0), 0.0)


def texel_source(irradiance: np.ndarray, mask: np.ndarray, edge: str):
    """(rgb, a) the blur reads for an edge mode, from the texel irradiance (gutter texels already
    hold their dilated point's irradiance) and the chart mask."""
    irr = np.asarray(irradiance, np.float64)
    m = np.asarray(mask, np.float64)
    if edge == "dilate":
        return irr, np.ones_like(m)
    if edge == "normalize":
        return irr * m[..., None], m
    if edge == "none":
        return irr * m[..., None], np.ones_like(m)
    raise FieldError("edge", f"use one of dilate|normalize|none, got {edge!r}.")


def jax_texel_irradiance(term, params, buffers, light) -> np.ndarray:
    """[N, N, 3] the JAX model's texel irradiance for a TSD term and one light."""
    from difftrans.render.tsd import texel_irradiance

    o = term.options
    return np.asarray(texel_irradiance(buffers.uv, light, o["shadows"], o["bias"]))


def _ladder_maps(term, params, buffers, light) -> list[np.ndarray]:
    """The light maps of a ``ladder`` kernel (fixed widths, each its own map): the term's own
    per-width blurs (its per-light cache, :attr:`~difftrans.render.term.Term.light_cache`)."""
    return list(np.asarray(term.light_cache(buffers, light)))


def jax_light_map(term, params, buffers, light) -> np.ndarray:
    """[N, N, 3] the JAX model's blurred light map (what its render looks up at each pixel's uv;
    a ``ladder`` kernel's terms read only the per-width maps: their mean, as the vertical pass
    with equal weights makes it)."""
    from difftrans.render.tsd import blur_texture, prepare_blur, texel_irradiance

    o = term.options
    if o["kernel"] == "ladder":
        return np.mean(_ladder_maps(term, params, buffers, light), axis=0)
    prep = prepare_blur(params, o["kernel"], buffers.uv, stretch=o["stretch"], edge=o["edge"],
                        levels=o["levels"])
    irr = texel_irradiance(buffers.uv, light, o["shadows"], o["bias"])
    return np.asarray(blur_texture(irr, buffers.uv, prep, o["edge"]))


def jax_component_maps(term, params, buffers, light) -> list[np.ndarray]:
    """The JAX model's blurred light map [N, N, 3] of each Gaussian component of a TSD kernel
    (one per component of :func:`blur_kernel`: what a translucent shadow map reads at the entry
    uv)."""
    from difftrans.render.tsd import texel_irradiance
    from difftrans.render.tsd_tsm import component_light_maps

    o = term.options
    if o["kernel"] == "ladder":
        return _ladder_maps(term, params, buffers, light)
    irr = texel_irradiance(buffers.uv, light, o["shadows"], o["bias"])
    maps = component_light_maps(params, o["kernel"], buffers.uv, irr, stretch=o["stretch"],
                                edge=o["edge"], levels=o["levels"])
    return [np.asarray(m) for m in maps]


def tap_blur_error(term, params, buffers, light, texels_per_mm: float | None = None) -> dict:
    """How far the exported separable blur (NumPy reference) is from the JAX model's FFT blur, on
    this light's texel irradiance: max and mean |Δ| over the chart texels, relative to the JAX
    map's max; plus the component widths in texels."""
    uv = buffers.uv
    tpm = float(uv.texel_ref) if texels_per_mm is None else float(texels_per_mm)
    kernel = blur_kernel(term.options, params)
    irr = jax_texel_irradiance(term, params, buffers, light)
    rgb, a = texel_source(irr, np.asarray(uv.mask), kernel.edge)
    taps = tap_blur(rgb, a, kernel, tpm)
    ref = jax_light_map(term, params, buffers, light)
    m = np.asarray(uv.mask) > 0
    scale = max(float(np.abs(ref[m]).max()), 1e-30)
    diff = np.abs(taps - ref)[m]
    return {"max_rel": float(diff.max() / scale), "mean_rel": float(diff.mean() / scale),
            "sigma_texels_min": float(kernel.sigma_mm.min() * tpm),
            "sigma_texels_max": float(kernel.sigma_mm.max() * tpm), "texels_per_mm": tpm,
            "exact_kernel": kernel.exact, "stretch": bool(term.options["stretch"])}
