"""Texture-space diffusion (Borshukov & Lewis; Green, GDC 2004; d'Eon & Luebke, GPU Gems 3).

Per light: the irradiance E·max(n·l, 0)·V (V: shadow-map visibility) is evaluated at every texel of
the UV atlas, dilated into the gutter, blurred with a **per-channel** diffusion kernel whose width
is a parameter in millimetres (converted with the atlas's texel density), looked up at each pixel's
UV with bilinear filtering, mixed with a share of the sharp irradiance (the artists' "blur and add
a percentage of the original" trick) and multiplied by albedo/π:

    L = (albedo/π) · [(1 − m) · blur(E_texel)(uv) + m · E_pixel]

Kernels (see :mod:`difftrans.render.kernels`): ``gauss`` (one Gaussian per channel, σ_rgb mm, the
seed), ``gaussians`` (N Gaussians with shared variances and per-channel weights on the simplex,
d'Eon & Luebke), ``burley`` (normalised diffusion, d_rgb mm). Blurs are FFTs with the kernel's
analytic frequency response, so a width → 0 is the identity and gradients are exact.

Edges (``edge``): ``dilate`` (default) reads the nearest chart texel in the gutter (the classic game
set-up; kernels wider than the gutter then pull in the light of charts that are neighbours in the
atlas but not on the surface); ``chart`` blurs each group of charts that lie far apart in the atlas
as a normalised convolution of its own texels, so no light leaks between charts (light does not
cross UV seams either) — about G times the cost for G groups; ``normalize`` blurs E·mask and
divides by the blurred mask; ``none`` lets black in (the naive version, for the study).
``stretch = True`` corrects for UV stretch: the blur
is computed at a few widths spanning the atlas's range of texel densities and each texel
interpolates (in log width) the one matching its own density; ``False`` uses the median density
everywhere. Anisotropic stretch is not corrected (isotropic density only).

Conventions: widths σ, d in mm, variances in mm²; texel densities in texels/mm; [Hk, Wk, 3] out.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..fit.transforms import Positive, Simplex, Unit
from . import kernels, shadowmap
from .diffuse import _albedo_guess
from .lights import incident
from .model import SHADOW_BIAS, Prior, Term, screen_visibility
from .numerics import dot, safe_div
from .sampling import bilinear, uv_to_texel

__all__ = ["GaussTSD", "GaussiansTSD", "BurleyTSD", "tsd_term", "texel_irradiance",
           "prepare_blur", "blur_texture", "KERNELS", "EDGES"]

KERNELS = ("gauss", "gaussians", "burley")
EDGES = ("chart", "dilate", "normalize", "none")


class GaussTSD(NamedTuple):
    albedo: jax.Array  # [3]
    sigma: jax.Array  # [3] Gaussian standard deviation per channel, mm
    mix: jax.Array  # [3] share of the sharp irradiance, (0, 1); [0] when the mix is off


class GaussiansTSD(NamedTuple):
    albedo: jax.Array  # [3]
    variances: jax.Array  # [N] mm², shared by the channels
    weights: jax.Array  # [N, 3] per-channel weights, each column sums to 1
    mix: jax.Array  # [3]


class BurleyTSD(NamedTuple):
    albedo: jax.Array  # [3]
    d: jax.Array  # [3] Burley shape parameter, mm
    mix: jax.Array  # [3]


def texel_irradiance(uv, light, shadows: bool, bias: float):
    """[N, N, 3] irradiance E·max(n·l, 0)·V at every texel (gutter texels hold dilated points)."""
    wi, e, _ = incident(light.light, uv.position)
    irr = e * jnp.maximum(dot(uv.normal, wi), 0.0)
    if shadows:
        vis = shadowmap.shadow_visibility(light.shadow_map, uv.position, bias, normal=uv.normal)
        irr = irr * vis[..., None]
    return irr


def _response(params, kernel: str, scale, fy, fx):
    """Per-channel frequency response [2N, N+1, 3] of the kernel sampled at texel centres, for a
    texel density ``scale`` (texels/mm)."""
    if kernel == "gauss":
        return kernels.sampled_gaussian_response(params.sigma * scale, fy, fx)
    if kernel == "gaussians":
        return kernels.sampled_gaussians_response(params.variances * scale**2, params.weights, fy, fx)
    return kernels.burley_response(params.d * scale, jnp.sqrt(fy**2 + fx**2)[..., None])


def _scales(uv, stretch: bool, levels: int):
    """Texel densities the blur is computed at [M], and each texel's interpolation weights [M, N, N]."""
    ref = uv.texel_ref
    if not stretch:
        return ref[None], jnp.ones((1,) + uv.mask.shape, jnp.float32)
    lo, hi = uv.density_range[0], uv.density_range[1]
    logs = jnp.linspace(jnp.log(lo), jnp.log(hi) + 1e-6, levels)
    ratio = jnp.maximum(uv.texels_per_mm, 1e-6) / ref
    pos = (jnp.clip(jnp.log(ratio), logs[0], logs[-1]) - logs[0]) / (logs[-1] - logs[0]) * (levels - 1)
    hat = jnp.maximum(1.0 - jnp.abs(pos[None] - jnp.arange(levels)[:, None, None]), 0.0)
    return ref * jnp.exp(logs), hat


def _weights(uv, edge: str):
    """[G, N, N, 1] normalisation weights: one group of all texels (dilate, none), the chart mask
    (normalize), or one mask per group of far-apart charts (chart)."""
    if edge == "chart":
        if uv.groups is None:
            raise ValueError("edge = 'chart' needs the chart groups of the uv pass (rebuild it).")
        return uv.groups[..., None]
    if edge == "normalize":
        return uv.mask[None, ..., None]
    return jnp.ones((1,) + uv.mask.shape + (1,), jnp.float32)


def prepare_blur(params, kernel: str, uv, *, stretch: bool = True, edge: str = "dilate",
                 levels: int = 3) -> dict:
    """The light-independent part of the blur: kernel spectra per density level [M, 2N, N+1, 3],
    the blurred normalisation weights [M, G, N, N, 3] and each texel's level weights [M, N, N]."""
    if edge not in EDGES:
        raise ValueError(f"edge: use one of {EDGES}, got {edge!r}.")
    n = uv.mask.shape[0]
    fy, fx = kernels.frequency_axes(n)
    scales, hat = _scales(uv, stretch, levels)
    resp = jax.vmap(lambda sc: _response(params, kernel, sc, fy, fx))(scales)  # [M, 2N, N+1, 3]
    weight = _weights(uv, edge)
    # the blurred weight also undoes the zero padding at the atlas border
    den = jax.vmap(lambda h: jax.vmap(lambda w: kernels.fft_blur(w, h))(weight))(resp)
    return {"response": resp, "den": den, "hat": hat}


def blur_texture(image, uv, prep: dict, edge: str = "dilate"):
    """Blur a texture-space image [N, N, 3] with prepared kernels (see :func:`prepare_blur`).

    ``chart``: each group of far-apart charts is blurred as a normalised convolution of its own
    texels (no light leaks between charts that only touch in the atlas) and the result is dilated
    into the gutter for the bilinear lookup; ``dilate``: the image is dilated into the gutter
    first; ``normalize``: one normalised convolution over all chart texels; ``none``: black gutter.
    """
    n, m = image.shape[0], image.shape[1]
    if edge == "dilate":
        src = image.reshape(-1, image.shape[-1])[uv.dilate.reshape(-1)].reshape(image.shape)[None]
    elif edge == "chart":
        src = image[None] * uv.groups[..., None]  # [G, N, N, 3]
    else:
        src = (image * uv.mask[..., None])[None]
    spec = jnp.fft.rfft2(src, s=(2 * n, 2 * m), axes=(1, 2))  # [G, 2N, M+1, 3]

    def level(h, den):
        out = jnp.fft.irfft2(spec * h, s=(2 * n, 2 * m), axes=(1, 2))[:, :n, :m]
        # den is a blurred [0, 1] mask: below 1e-4 no texel of the group is within reach, and
        # float32 FFT round-off (~1e-7) would make num/den garbage there
        return safe_div(out, den, 1e-4)  # [G, N, N, 3]

    out = jax.vmap(level)(prep["response"], prep["den"])  # [M, G, N, N, 3]
    if edge == "chart":
        out = jnp.sum(out * uv.groups[None, ..., None], axis=1)
    else:
        out = out[:, 0]
    out = jnp.sum(out * prep["hat"][..., None], axis=0)
    if edge == "chart":  # gutter texels read their nearest chart texel (for bilinear lookups)
        out = out.reshape(-1, out.shape[-1])[uv.dilate.reshape(-1)].reshape(out.shape)
    return out


def _guess(prior: Prior, kernel: str, n_gauss: int):
    albedo = _albedo_guess(prior)
    d = np.asarray(prior.burley_d, float)
    mix = jnp.full(3, 0.15, jnp.float32)
    if kernel == "gauss":
        return GaussTSD(albedo, jnp.asarray(np.maximum(d, 0.01), jnp.float32), mix)
    if kernel == "burley":
        return BurleyTSD(albedo, jnp.asarray(np.maximum(d, 0.01), jnp.float32), mix)
    # N variances geometrically spaced around d (mm²), weights favouring wide kernels for red
    v = (np.geomspace(0.25, 2.0, n_gauss) * d.mean()) ** 2 if n_gauss > 1 else np.array([d.mean() ** 2])
    w = np.ones((n_gauss, 3)) / n_gauss
    return GaussiansTSD(albedo, jnp.asarray(v, jnp.float32), jnp.asarray(w, jnp.float32), mix)


def tsd_term(kernel: str = "gauss", n_gauss: int = 2, mix: bool = True, stretch: bool = True,
             edge: str = "dilate", shadows: bool = True, bias: float = SHADOW_BIAS,
             levels: int = 3, name: str = "tsd") -> Term:
    """The texture-space diffusion term (see the module docstring for the options)."""
    if kernel not in KERNELS:
        raise ValueError(f"tsd kernel: use one of {KERNELS}, got {kernel!r}.")
    if edge not in EDGES:
        raise ValueError(f"edge: use one of {EDGES}, got {edge!r}.")
    if kernel == "gaussians" and n_gauss < 1:
        raise ValueError(f"n_gauss: need >= 1 Gaussian, got {n_gauss}.")
    if stretch and levels < 2:  # one level spans no density range (0/0 in the level weights)
        raise ValueError(f"levels: the stretch correction needs >= 2 density levels, got {levels}.")
    if kernel == "gauss":
        cons = GaussTSD(Unit(), Positive(), Unit())
    elif kernel == "gaussians":
        cons = GaussiansTSD(Unit(), Positive(floor=1e-6), Simplex(), Unit())
    else:
        cons = BurleyTSD(Unit(), Positive(), Unit())

    def prepare(p, buffers):
        return prepare_blur(p, kernel, buffers.uv, stretch=stretch, edge=edge, levels=levels)

    def render(p, buffers, light, sh, aux=None):
        uv = buffers.uv
        aux = prepare(p, buffers) if aux is None else aux
        irr = texel_irradiance(uv, light, shadows, bias)
        blurred = blur_texture(irr, uv, aux, edge)
        n = uv.mask.shape[0]
        diffuse = bilinear(blurred, uv_to_texel(buffers.screen.uv, n, n), mode="clamp")
        if mix:
            vis = screen_visibility(buffers, light, bias) if shadows else 1.0
            sharp = sh.irradiance * jnp.maximum(sh.n_dot_l, 0.0) * vis
            m = p.mix
            diffuse = (1.0 - m) * diffuse + m * sharp
        return sh.mask * (p.albedo / jnp.pi) * diffuse

    def init(prior):
        g = _guess(prior, kernel, n_gauss)
        # without the mix the parameter is an empty array: it counts as 0 parameters
        return g if mix else g._replace(mix=jnp.zeros((0,), jnp.float32))

    passes = {"uv"} | ({"shadow_map"} if shadows else set())
    return Term(name=name, init=init, constraints=cons, render=render, prepare=prepare,
                passes=frozenset(passes),
                options={"kernel": kernel, "n_gauss": n_gauss if kernel == "gaussians" else 0,
                         "mix": mix, "stretch": stretch, "edge": edge, "shadows": shadows,
                         "bias": bias, "levels": levels})
