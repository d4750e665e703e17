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

from ..errors import FieldError, InputError
from . import kernels, shadowmap
from .constraints import Positive, Simplex, Unit
from .diffuse import ALBEDO, BIAS_OPTION, albedo_guess, shadows_option
from .lights import incident
from .model import SHADOW_BIAS, Prior, screen_visibility
from .numerics import dot, safe_div
from .profiles import kernel_profile, kernel_profile_blocks, rounded
from .sampling import bilinear, uv_to_texel
from .separable import MAX_RADIUS, RADIUS_SIGMAS, blur_kernel
from .term import GLNeeds, Nesting, Option, Param, Term, TermKind

__all__ = ["GaussTSD", "GaussiansTSD", "BurleyTSD", "tsd_term", "texel_irradiance",
           "prepare_blur", "blur_texture", "shade_light_map", "shader_lookup", "shader_passes",
           "KERNELS", "EDGES", "TSD"]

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
        raise FieldError("edge", f"use one of {EDGES}, got {edge!r}.")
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


def shade_light_map(p, buffers, light, sh, light_map, *, mix: bool, shadows: bool, bias: float):
    """[Hk, Wk, 3] the TSD radiance of one light from its blurred light map [N, N, 3]:
    (albedo/π)·[(1 − m)·light_map(uv) + m·E·max(n·l, 0)·V] (bilinear, clamped lookup at each
    sample's uv; the sharp mix only when ``mix``)."""
    n = buffers.uv.mask.shape[0]
    diffuse = bilinear(light_map, uv_to_texel(buffers.screen.uv, n, n), mode="clamp")
    if mix:
        vis = screen_visibility(buffers, light, bias) if shadows else 1.0
        sharp = sh.irradiance * jnp.maximum(sh.n_dot_l, 0.0) * vis
        m = p.mix
        diffuse = (1.0 - m) * diffuse + m * sharp
    return sh.mask * (p.albedo / jnp.pi) * diffuse


def _guess(prior: Prior, kernel: str, n_gauss: int):
    return _kernel_guess(albedo_guess(prior), np.asarray(prior.burley_d, float),
                         jnp.full(3, 0.15, jnp.float32), kernel, n_gauss)


def _kernel_guess(albedo, d, mix, kernel: str, n_gauss: int):
    """The parameters of a kernel about as wide as a Burley profile of shape d [3] (mm)."""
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
        raise InputError(f"tsd kernel: use one of {KERNELS}, got {kernel!r}.")
    if edge not in EDGES:
        raise FieldError("edge", f"use one of {EDGES}, got {edge!r}.")
    if kernel == "gaussians" and n_gauss < 1:
        raise FieldError("n_gauss", f"need >= 1 Gaussian, got {n_gauss}.")
    if stretch and levels < 2:  # one level spans no density range (0/0 in the level weights)
        raise FieldError("levels", f"the stretch correction needs >= 2 density levels, got {levels}.")
    mix_p = Param((3,) if mix else (0,), Unit(), "unitless",
                  "share of the sharp irradiance mixed back in")
    if kernel == "gauss":
        cons = GaussTSD(ALBEDO, Param((3,), Positive(), "mm", "Gaussian standard deviation per channel"),
                        mix_p)
    elif kernel == "gaussians":
        cons = GaussiansTSD(ALBEDO, Param((n_gauss,), Positive(floor=1e-6), "mm^2", "Gaussian variances"),
                            Param((n_gauss, 3), Simplex(), "unitless",
                                  "per-channel mixture weights (columns sum to 1)"), mix_p)
    else:
        cons = BurleyTSD(ALBEDO, Param((3,), Positive(), "mm", "Burley shape parameter d"), mix_p)

    def prepare(p, buffers):
        return prepare_blur(p, kernel, buffers.uv, stretch=stretch, edge=edge, levels=levels)

    def render(p, buffers, light, sh, aux=None):
        uv = buffers.uv
        aux = prepare(p, buffers) if aux is None else aux
        irr = texel_irradiance(uv, light, shadows, bias)
        blurred = blur_texture(irr, uv, aux, edge)
        return shade_light_map(p, buffers, light, sh, blurred, mix=mix, shadows=shadows, bias=bias)

    def init(prior):
        g = _guess(prior, kernel, n_gauss)
        # without the mix the parameter is an empty array: it counts as 0 parameters
        return g if mix else g._replace(mix=jnp.zeros((0,), jnp.float32))

    passes = {"uv"} | ({"shadow_map"} if shadows else set())
    return Term(spec=TSD, name=name, params=cons, init=init, render=render, prepare=prepare,
                passes=frozenset(passes),
                options={"kernel": kernel, "n_gauss": n_gauss if kernel == "gaussians" else 0,
                         "mix": mix, "stretch": stretch, "edge": edge, "shadows": shadows,
                         "bias": bias, "levels": levels}, shadow_bias=bias if shadows else None)


# ---------------------------------------------------------------------------------------------
# export hooks: the screen term, the three atlas passes that make its light map, engine settings
# ---------------------------------------------------------------------------------------------

TSD_TEXEL_AND_H = """\
$f4 dt_tsd_texel($f3 p, $f3 n, float chart, DtLight L) {
    // pass 1, per atlas texel (p, n: the texel's surface point, dilated into the gutter;
    // chart: 1 inside a chart): rgb = E max(n.l, 0) V (edge mode ${edge}), a = normalisation weight
    DtIncident inc = dt_incident(L, p);
    $f3 irr = inc.irradiance * (max(dot(n, inc.wi), 0.0) * $vis);
    return $src;
}

$f3 dt_tsd_gauss($f3 k2, $f3 sigma) {
    return exp(-0.5 * k2 / max(sigma * sigma, $v3(1e-12)));
}

int dt_tsd_radius($f3 sigma) {
    return min(int(ceil(DT_TSD_RADIUS_SIGMAS * max(max(sigma.x, sigma.y), sigma.z))), DT_TSD_MAX_RADIUS);
}

void dt_tsd_blur_h(int j, $i2 ij, out $f3 num, out $f3 den) {
    // pass 2 (once per component j): normalised Gaussian taps along u; zero outside the map
    $f3 sigma = DT_TSD_SIGMA_MM[j] * dt_tsd_texels_per_mm;
    int r = dt_tsd_radius(sigma);
    $i2 size = dt_tsd_irradiance_size();
    $f3 norm = $v3(0.0);
    num = $v3(0.0);
    den = $v3(0.0);
    for (int k = -r; k <= r; ++k) {
        $f3 w = dt_tsd_gauss($v3($float(k * k)), sigma);
        norm += w;
        int x = ij.x + k;
        if (x >= 0 && x < size.x) {
            $f4 src = dt_tsd_irradiance_fetch($i2(x, ij.y));
            num += w * src.rgb;
            den += w * src.a;
        }
    }
    num /= norm;
    den /= norm;
}
"""

TSD_V_COMPONENT = """\
void dt_tsd_blur_v${j}($i2 ij, inout $f3 num, inout $f3 den) {
    $f3 sigma = DT_TSD_SIGMA_MM[${j}] * dt_tsd_texels_per_mm;
    int r = dt_tsd_radius(sigma);
    $i2 size = dt_tsd_num${j}_size();
    $f3 norm = $v3(0.0);
    $f3 n = $v3(0.0);
    $f3 dd = $v3(0.0);
    for (int k = -r; k <= r; ++k) {
        $f3 w = dt_tsd_gauss($v3($float(k * k)), sigma);
        norm += w;
        int y = ij.y + k;
        if (y >= 0 && y < size.y) {
            n += w * dt_tsd_num${j}_fetch($i2(ij.x, y)).rgb;
            dd += w * dt_tsd_den${j}_fetch($i2(ij.x, y)).rgb;
        }
    }
    num += DT_TSD_WEIGHT[${j}] * n / norm;
    den += DT_TSD_WEIGHT[${j}] * dd / norm;
}
"""

TSD_V = """\
$f3 dt_tsd_blur_v($i2 ij) {
    // pass 3: along v for every component, combined per channel; the blurred light map texel
    $f3 num = $v3(0.0);
    $f3 den = $v3(0.0);
$calls
    return $f3(abs(den.x) > 1e-8 ? num.x / den.x : 0.0, abs(den.y) > 1e-8 ? num.y / den.y : 0.0,
               abs(den.z) > 1e-8 ? num.z / den.z : 0.0);
}
"""


def shader_lookup(b, t, p) -> str:
    """Declare a TSD term's constants and light map (albedo, bias, the shadow map, the
    ``dt_<term>_light_map`` texture, the sharp mix) and return the body lines of its screen
    function that set ``$f3 diffuse`` = (1 − m)·light_map(uv) + m·E·max(n·l, 0)·V."""
    o = t.options
    T = t.name
    b.vec(T, "albedo", "diffuse albedo, linear RGB (0..1)")
    b.const("float", b.upper(T, "bias"), o["bias"], "shadow-map depth bias, mm")
    if o["shadows"]:  # the texel irradiance pass is shadowed even without the sharp mix
        b.need("shadow")
    b.texture(f"{T}_light_map", "this light's blurred irradiance in the atlas, W/mm^2 (float RGB, "
              "bilinear, clamp to edge)", {"what": "output of dt_tsd_blur_v for this light (float RGB)",
                                           "filter": "bilinear", "address": "clamp to edge"})
    mix = ""
    if o["mix"]:
        b.vec(T, "mix", "share of the sharp (unblurred) irradiance mixed back in, per channel")
        vis = b.visibility(o["shadows"], b.upper(T, "bias"))
        mix = b.r("""\
    float nl = dot(s.normal, inc.wi);
    $f3 sharp = inc.irradiance * (max(nl, 0.0) * $vis);
    diffuse = ($v3(1.0) - ${M}) * diffuse + ${M} * sharp;
""", vis=vis, M=b.upper(T, "mix"))
    return b.r("    $f3 diffuse = dt_${T}_light_map_sample(s.uv).rgb;\n", T=T) + mix


def _shader(b, t, p):
    T = t.name
    lookup = shader_lookup(b, t, p)
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // texture-space diffusion: (albedo / pi) [(1 - m) blur(E)(uv) + m E max(n.l, 0) V]
${lookup}    return ${A} / DT_PI * diffuse;
}
""", T=T, A=b.upper(T, "albedo"), lookup=lookup))
    b.code.append(shader_passes(b, t, p))


def shader_passes(b, t, p) -> str:
    """The three atlas passes that make a TSD term's light map (texel irradiance, one horizontal
    blur per kernel component, the vertical blur combining them), with their constants,
    textures and entry points; returned as code for the caller to place."""
    o = t.options
    k = blur_kernel(o, p)
    J = k.components
    lines = [f"// ---- texture-space diffusion passes ({k.kind} kernel, {J} component(s); {k.note})",
             b.d.const_array("DT_TSD_SIGMA_MM", k.sigma_mm,
                             "per component: Gaussian standard deviation per channel, mm"),
             b.d.const_array("DT_TSD_WEIGHT", k.weight,
                             "per component: weight per channel (each channel sums to 1 over the components)")]
    lines += [b.d.const("int", "DT_TSD_COMPONENTS", J, "Gaussian components (one separable blur each)"),
              b.d.const("float", "DT_TSD_RADIUS_SIGMAS", RADIUS_SIGMAS, "taps reach this many sigma"),
              b.d.const("int", "DT_TSD_MAX_RADIUS", MAX_RADIUS, "taps per side at most")]
    lines.append(b.uniform("float", "dt_tsd_texels_per_mm",
                           "texel density of the light map, texels/mm (difftrans: uv.texel_ref)"))
    lines.append(b.texture("tsd_irradiance", "pass-1 output: rgb = texel irradiance (numerator), "
                           "a = normalisation weight (float RGBA)",
                           {"what": "output of dt_tsd_texel (float RGBA), read by dt_tsd_blur_h",
                            "filter": "any (texelFetch)"}, inline=True))
    for j in range(J):
        lines.append(b.texture(f"tsd_num{j}", f"component {j}: numerator after dt_tsd_blur_h (float RGB)",
                               {"what": f"dt_tsd_blur_h(component {j}) numerator",
                                "filter": "any (texelFetch)"}, inline=True))
        lines.append(b.texture(f"tsd_den{j}", f"component {j}: weight after dt_tsd_blur_h (float RGB)",
                               {"what": f"dt_tsd_blur_h(component {j}) weight",
                                "filter": "any (texelFetch)"}, inline=True))
    vis = f"dt_shadow_visibility(p, n, {b.upper(t.name, 'bias')})" if o["shadows"] else "1.0"
    src = {"dilate": "$f4(irr, 1.0)", "normalize": "$f4(irr * chart, chart)",
           "none": "$f4(irr * chart, 1.0)"}[o["edge"]]
    lines.append(b.r(TSD_TEXEL_AND_H, vis=vis, src=b.r(src), edge=o["edge"]))
    comp = []
    for j in range(J):
        lines.append(b.r(TSD_V_COMPONENT, j=str(j)))
        comp.append(f"    dt_tsd_blur_v{j}(ij, num, den);")
    lines.append(b.r(TSD_V, calls="\n".join(comp)))
    if o["stretch"]:
        b.notes.append("tsd: the fit corrected UV stretch (blur at several texel densities, blended per "
                       "texel); the exported blur uses one density, the uniform dt_tsd_texels_per_mm "
                       "(use the atlas's median density).")
    b.entry("dt_tsd_texel", "atlas pass 1 (per texel): point, normal, chart mask, light -> RGBA")
    b.entry("dt_tsd_blur_h", "atlas pass 2 (per component j): texel -> numerator, weight")
    b.entry("dt_tsd_blur_v", "atlas pass 3: texel -> blurred irradiance (the light map)")
    return "\n".join(lines)


def _engine(t, p):
    o = t.options
    k = blur_kernel(o, p)
    eng = {"tsd_blur": {"kernel": k.kind, "components": k.components, "sigma_mm": rounded(k.sigma_mm),
                        "weight": rounded(k.weight), "edge": k.edge, "exact": k.exact, "note": k.note,
                        "texels_per_mm": "a uniform: the light map's texel density"},
           "subsurface_profile": kernel_profile(o["kernel"], p, o["mix"]),
           "engines": kernel_profile_blocks(o["kernel"], p, o["mix"]) | {
               "filament_material": "Filament has no diffusion blur (its subsurface model is a "
                                    "per-light back-lit lobe)",
               "godot4_base_material": "Godot's screen-space SSS has a fixed kernel (Jimenez's skin "
                                       "kernel or its red channel) whose width is a project-wide "
                                       "screen fraction times subsurf_scatter_strength: no "
                                       "world-space, per-channel width"}}
    missing = []
    if o["stretch"]:
        missing.append("tsd: the fit's UV-stretch correction (blur at several densities blended "
                       "per texel) is not exported; the blur uses one texel density")
    if o["mix"]:
        missing.append("tsd: the sharp mix has no HDRP equivalent (Unreal: Tint = 1 - mix)")
    return eng, missing


def _gl(t) -> GLNeeds:
    o = t.options
    # the screen pass compares the shadow map only for the sharp mix
    return GLNeeds(shadow_ties=o["shadows"] and o["mix"], texture_space=True)


#: the Burley d (mm) the kernel of a term nested from Lambert with the mix on is shaped by (no
#: prior there; at mix 1 it does not reach the image)
NEST_D = 1.0
#: the floor of the Gaussians' variances (mm²): the narrowest kernel without the mix
NEST_VARIANCE = 1e-6


def _from_lambert(term: Term, parent: Term, p) -> GaussTSD | GaussiansTSD | BurleyTSD:
    """With the mix on, mix = 1: (1 − 1)·blur + 1·E·max(n·l, 0)·V, the sharp share with
    Lambert's shadow, is Lambert exactly (the kernel, shaped by :data:`NEST_D`, is left for the
    fit). Without it, the narrowest kernel (σ = 0 and d = 0 are the identity, variances at their
    floor): the light map is the texel irradiance, looked up bilinearly at each sample's uv —
    Lambert sampled at the atlas texels, not at the pixels."""
    o = term.options
    albedo = jnp.asarray(p.albedo, jnp.float32)
    if o["mix"]:
        return _kernel_guess(albedo, np.full(3, NEST_D), jnp.ones(3, jnp.float32), o["kernel"],
                             o["n_gauss"])
    off = jnp.zeros((0,), jnp.float32)
    if o["kernel"] == "gauss":
        return GaussTSD(albedo, jnp.zeros(3, jnp.float32), off)
    if o["kernel"] == "burley":
        return BurleyTSD(albedo, jnp.zeros(3, jnp.float32), off)
    n = o["n_gauss"]
    return GaussiansTSD(albedo, jnp.full((n,), NEST_VARIANCE, jnp.float32),
                        jnp.full((n, 3), 1.0 / n, jnp.float32), off)


TSD = TermKind(
    name="tsd", summary="texture-space diffusion: the light map blurred in UV space, per-channel widths",
    source="Borshukov & Lewis 2003; Green, GDC 2004; d'Eon & Luebke, GPU Gems 3 ch. 14",
    options=(
        Option("kernel", "gauss", "str", choices=KERNELS, help="diffusion kernel"),
        Option("n_gauss", 2, "int", lo=1, hi=8, help="Gaussians of the 'gaussians' kernel"),
        Option("mix", True, "bool", help="mix a share of the sharp irradiance back in"),
        Option("stretch", True, "bool", help="correct the blur width for UV stretch"),
        Option("edge", "dilate", "str", choices=EDGES, help="chart edges"),
        shadows_option(), BIAS_OPTION,
        Option("levels", 3, "int", lo=1, hi=8, help="texel-density levels of the stretch correction"),
    ),
    build=tsd_term, shader=_shader, engine=_engine, gl=_gl,
    nest={"lambert": Nesting(_from_lambert, exact=False, note=(
        "exact with the mix on (mix = 1, the sharp share); without it the light map is Lambert "
        "at the atlas texels, dilated and resampled bilinearly at the pixels' uv"))})
