"""Texture-space diffusion with translucent shadow maps (d'Eon & Luebke, GPU Gems 3 ch. 14,
"Advanced Techniques for Realistic Real-Time Skin Rendering", its section on modified
translucent shadow maps; after Dachsbacher & Stamminger 2003): the light that enters on the lit side is carried
through the object by the light's depth map and diffused in texture space — instead of the
``combined`` model's independent sum of TSD and a thickness-only transmission.

Per light:

1. texture-space diffusion exactly as :mod:`difftrans.render.tsd` (its ``texel_irradiance``,
   ``prepare_blur``, ``blur_texture`` and ``shade_light_map``): the shadowed texel irradiance E,
   blurred by the kernel into the light map B, looked up at each sample's uv and mixed with the
   sharp irradiance;
2. the kernel as J separable Gaussian components — ``gauss``: J = 1, σ_c; ``gaussians``: J = N,
   σ_j = √v_j, weights w_jc — each with its own blurred light map B_j (for ``gauss`` B_1 = B);
3. the translucent shadow map at each shaded sample C: the thickness d(C) = distance(light, C) −
   depth(proj C) − bias (bilinear taps, ≥ 0) and the entry point's atlas uv u_A(C), read from the
   map's ``uv`` at proj C with the nearest texel (an entry point's uv is not interpolable across
   chart seams); where that texel saw nothing (depth = far) there is no entry point and T = 0;
4. the chapter's step: light that entered around A reaches C through the thickness d, so the
   profile is evaluated at √(r² + d²); for a Gaussian G(v, √(r² + d²)) = e^{−d²/2v}·G(v, r), so
   the diffused light at C is Σ_j w_jc e^{−d²/2v_j} B_j(u_A). It is faded in over 6σ_j of the
   distance from A to C, so that on the lit side (A ≈ C) the light already in the TSD term is not
   counted twice:

    T_c = τ_c · Σ_j w_jc · exp(−(k_c·d)² / 2σ_jc²) · saturate(d / 6σ_jc) · B_j,c(u_A)
    L   = L_tsd + (albedo/π) · T,       k_c = σ_max,c / ℓ_c

with σ_max,c the widest component's σ in channel c. Fitted beside TSD's albedo,
kernel and mix: the **transmission** τ_c ∈ (0, 1) (τ = 0 is ``tsd`` exactly) and the per-channel
**falloff** length ℓ_c through the thickness (mm): k_c scales the map thickness (the chapter's
"depth scale", per channel) so that the widest component attenuates as exp(−d²/2ℓ_c²) whatever
the kernel's width, and the narrower ones faster, in the profile's own ratios; ℓ = σ_max is the
chapter's unscaled attenuation. (A width-free length keeps the thickness falloff fittable while
the fit narrows the kernel for the lit side: a scale k alone would shut the light off with σ.)

Differences from the chapter, stated: it stores the thickness in the irradiance textures' alpha
so the blur smooths it, and reads only the wider Gaussians; here d is read per sample from the
depth map (as :mod:`difftrans.render.depthmap` does) and every component is included (the
narrow ones vanish by their own attenuation). It fades the term in with the *atlas* distance
between C's and A's uvs; here with their distance through the object, which is d itself (A is
the light's first hit on the ray through C): an atlas distance jumps across chart seams (two
neighbouring surface points in different charts are far apart in uv), so the fade would follow
the atlas layout rather than the surface. Burley's profile does not factor this way
(R(√(r² + d²)) is no e^{f(d)}·R(r)), so the kind takes only the Gaussian kernels.

Conventions: σ, d, ℓ in mm, v in mm²; τ, k unitless; uv in [0, 1]²; output [Hk, Wk, 3] radiance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from . import shadowmap
from .constraints import Positive, Unit
from .diffuse import BIAS_OPTION
from .model import SHADOW_BIAS, Prior
from .nesting import NestError
from .numerics import saturate
from .profiles import error, field, rounded
from .sampling import bilinear, nearest, uv_to_texel
from .term import GLNeeds, Nesting, Option, Param, Term, TermKind
from .tsd import (
    EDGES,
    TSD,
    GaussTSD,
    blur_texture,
    prepare_blur,
    shade_light_map,
    shader_lookup,
    shader_passes,
    texel_irradiance,
    tsd_term,
)

__all__ = ["GaussTSM", "GaussiansTSM", "tsd_tsm_term", "kernel_components", "entry_uv",
           "component_preps", "component_light_maps", "component_pass", "tsm_transmission", "transmission_curve",
           "TSM_KERNELS",
           "TSD_TSM"]

TSM_KERNELS = ("gauss", "gaussians")
#: the chapter fades the TSM light in over this many σ of distance between exit and entry
GATE_SIGMAS = 6.0


class GaussTSM(NamedTuple):
    albedo: jax.Array  # [3]
    sigma: jax.Array  # [3] mm
    mix: jax.Array  # [3] or [0]
    transmission: jax.Array  # [3] τ
    falloff: jax.Array  # [3] ℓ, mm


class GaussiansTSM(NamedTuple):
    albedo: jax.Array  # [3]
    variances: jax.Array  # [N] mm²
    weights: jax.Array  # [N, 3]
    mix: jax.Array  # [3] or [0]
    transmission: jax.Array  # [3]
    falloff: jax.Array  # [3]


def kernel_components(p, kernel: str):
    """(σ [J, 3] mm, w [J, 3]) of the kernel's separable Gaussian components."""
    if kernel == "gauss":
        return p.sigma[None, :], jnp.ones((1, 3), p.sigma.dtype)
    sd = jnp.sqrt(p.variances)
    return sd[:, None] * jnp.ones((1, 3), sd.dtype), p.weights


def entry_uv(lm, p):
    """([..., 2] the atlas uv of the entry point the map saw first for points p, [...] 1 where
    that texel saw a surface): the nearest texel, (0, 0) and 0 outside the map or on a miss."""
    xy, _ = shadowmap.project(lm, p)
    hit = nearest(lm.depth, xy, mode="border", fill=lm.far) < lm.far
    return nearest(lm.uv, xy, mode="border", fill=0.0), hit.astype(jnp.float32)


def component_preps(p, kernel: str, uv, *, stretch: bool, edge: str, levels: int) -> list:
    """tsd's :func:`~difftrans.render.tsd.prepare_blur` of each kernel component (one Gaussian)."""
    sig, _ = kernel_components(p, kernel)
    return [prepare_blur(GaussTSD(p.albedo, sig[j], p.mix), "gauss", uv, stretch=stretch, edge=edge,
                         levels=levels) for j in range(sig.shape[0])]


def component_light_maps(p, kernel: str, uv, irradiance, *, stretch: bool, edge: str,
                         levels: int) -> list:
    """One blurred light map [N, N, 3] per kernel component (tsd's blur, one Gaussian each)."""
    return [blur_texture(irradiance, uv, prep, edge)
            for prep in component_preps(p, kernel, uv, stretch=stretch, edge=edge, levels=levels)]


def tsm_transmission(p, kernel: str, buffers, light, maps, bias: float):
    """[Hk, Wk, 3] T (the light carried through the object, before albedo/π; module docstring)
    from the component light maps ``maps`` (J × [N, N, 3])."""
    s, uv, lm = buffers.screen, buffers.uv, light.depth_map
    d = shadowmap.depth_thickness(lm, s.position, bias)[..., None]
    ua, hit = entry_uv(lm, s.position)
    n = uv.mask.shape[0]
    xy = uv_to_texel(ua, n, n)
    sig, w = kernel_components(p, kernel)
    smax2 = jnp.max(sig, axis=0) ** 2 + 1e-12
    a = 0.5 * (d / p.falloff) * (d / p.falloff)  # the widest component's exponent, d²/2ℓ²
    total = jnp.zeros(d.shape[:-1] + (3,), jnp.float32)
    for j, m in enumerate(maps):
        # +1e-12 / +1e-6: a zero width keeps the ratio finite (exactly 1 for the widest) and opens
        # the gate, gradients finite
        fade = jnp.exp(-a * (smax2 / (sig[j] * sig[j] + 1e-12)))
        gate = saturate(d / (GATE_SIGMAS * sig[j] + 1e-6))
        total = total + w[j] * fade * gate * bilinear(m, xy, mode="clamp")
    return p.transmission * (hit[..., None] * total)


def transmission_curve(p, kernel: str, t) -> np.ndarray:
    """[T, 3] τ_c Σ_j w_jc exp(−(k_c t)²/2σ_jc²), k_c = σ_max,c/ℓ_c, at thicknesses t [T] mm
    (NumPy, float64): the thickness falloff of the carried light (gate 1, unit light at the
    entry point)."""
    sig, w = (np.asarray(x, np.float64) for x in kernel_components(p, kernel))
    k2 = (sig.max(0) ** 2 + 1e-12) / np.asarray(p.falloff, np.float64) ** 2
    tt = np.asarray(t, np.float64)[:, None, None]
    fade = np.exp(-0.5 * k2 * tt**2 / (sig[None] ** 2 + 1e-12))
    return np.asarray(p.transmission, np.float64) * (w[None] * fade).sum(1)


def _guess(prior: Prior, inner: Term, kernel: str):
    g = inner.init(prior)
    # the widest component's attenuation through a radius matches diffusion theory's exp(−σ_tr r):
    # r²/2ℓ² = σ_tr r
    ell = np.sqrt(0.5 * prior.radius / np.maximum(np.asarray(prior.material.sigma_tr), 1e-6))
    extra = (jnp.full(3, 0.5, jnp.float32), jnp.asarray(np.clip(ell, 0.05, 1e3), jnp.float32))
    return (GaussTSM if kernel == "gauss" else GaussiansTSM)(*g, *extra)


def tsd_tsm_term(kernel: str = "gauss", n_gauss: int = 2, mix: bool = True, stretch: bool = True,
                 edge: str = "dilate", shadows: bool = True, bias: float = SHADOW_BIAS,
                 levels: int = 3, trans_bias: float = SHADOW_BIAS, name: str = "tsd_tsm") -> Term:
    """TSD with translucent shadow maps (module docstring); the TSD options are tsd's,
    ``trans_bias`` the depth-map bias of the thickness (mm)."""
    if kernel not in TSM_KERNELS:
        raise FieldError("kernel", f"translucent shadow maps need a sum of Gaussians (use one of "
                         f"{', '.join(TSM_KERNELS)}), got {kernel!r}.")
    inner = tsd_term(kernel=kernel, n_gauss=n_gauss, mix=mix, stretch=stretch, edge=edge,
                     shadows=shadows, bias=bias, levels=levels, name=name)
    trans = Param((3,), Unit(), "unitless", "share of the light carried through the object (0 = tsd)")
    falloff = Param((3,), Positive(floor=1e-3), "mm",
                    "falloff length l through the thickness: the widest component attenuates as "
                    "exp(-d^2 / 2 l^2), the others in the profile's ratios")
    cons = (GaussTSM if kernel == "gauss" else GaussiansTSM)(*inner.params, trans, falloff)

    def prepare(p, buffers):
        out = {"tsd": inner.prepare(p, buffers)}
        if kernel == "gaussians":  # (``gauss``: the one component is tsd's own blur)
            out["components"] = component_preps(p, kernel, buffers.uv, stretch=stretch, edge=edge,
                                                levels=levels)
        return out

    def render(p, buffers, light, sh, aux=None):
        uv = buffers.uv
        aux = prepare(p, buffers) if aux is None else aux
        irr = texel_irradiance(uv, light, shadows, bias)
        blurred = blur_texture(irr, uv, aux["tsd"], edge)
        front = shade_light_map(p, buffers, light, sh, blurred, mix=mix, shadows=shadows, bias=bias)
        if kernel == "gauss":
            maps = [blurred]
        else:
            maps = [blur_texture(irr, uv, c, edge) for c in aux["components"]]
        trans = tsm_transmission(p, kernel, buffers, light, maps, trans_bias)
        return front + sh.mask * (p.albedo / jnp.pi) * trans

    options = dict(inner.options) | {"trans_bias": trans_bias}
    return Term(spec=TSD_TSM, name=name, params=cons, init=lambda prior: _guess(prior, inner, kernel),
                render=render, prepare=prepare, passes=inner.passes | {"depth_map"}, options=options,
                shadow_bias=inner.shadow_bias)


# ---------------------------------------------------------------------------------------------
# export hooks: tsd's passes and lookup, the entry-uv lookup, per-component light maps
# ---------------------------------------------------------------------------------------------

ENTRY_UV = """\
$f3 dt_depth_entry_uv($f3 p) {
    // translucent shadow map (nearest texel): xy = atlas uv of the surface the light saw first,
    // z = 1 where that texel saw a surface; (0, 0, 0) outside the map or on a miss
    $i2 ij = $i2(floor(dt_depth_project(p) + 0.5));
    $i2 size = dt_depth_uv_size();
    if (ij.x < 0 || ij.y < 0 || ij.x >= size.x || ij.y >= size.y) return $v3(0.0);
    return $f3(dt_depth_uv_fetch(ij).rg, dt_depth_tap(ij) < dt_depth_far ? 1.0 : 0.0);
}
"""

COMPONENT = """\
$f3 dt_tsd_component(int j, $i2 ij) {
    // atlas pass 3b (per component j): the vertical pass of component j alone, normalised: the
    // light map of that Gaussian (what the translucent shadow map reads at the entry uv)
    $f3 num = $v3(0.0);
    $f3 den = $v3(0.0);
$calls
    return $f3(abs(den.x) > 1e-8 ? num.x / den.x : 0.0, abs(den.y) > 1e-8 ? num.y / den.y : 0.0,
               abs(den.z) > 1e-8 ? num.z / den.z : 0.0);
}
"""

TERM = """\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // TSD + translucent shadow map (d'Eon & Luebke, GPU Gems 3 ch. 14): (albedo / pi) [TSD + T],
    // T = tau sum_j w_j exp(-(k d)^2 / 2 sigma_j^2) saturate(d / 6 sigma_j) B_j(uv_entry),
    // k = sigma_max / l (l: the falloff length)
${lookup}    float t = dt_depth_thickness(s.position, ${TB});
    $f3 entry = dt_depth_entry_uv(s.position);
    $f2 uva = entry.xy;
    $f3 td = $v3(t) / ${K};
    $f3 a = 0.5 * td * td;
    $f3 smax2 = ${SMAX} * ${SMAX} + $v3(1e-12);
    $f3 trans = $v3(0.0);
    $f3 sig;
${comps}    return ${A} / DT_PI * (diffuse + ${TAU} * (entry.z * trans));
}
"""

COMPONENT_TERM = """\
    sig = DT_TSD_SIGMA_MM[${j}];
    trans += DT_TSD_WEIGHT[${j}] * exp(-a * (smax2 / (sig * sig + $v3(1e-12))))
           * $saturate($v3(t) / (${G} * sig + $v3(1e-6))) * ${tex}_sample(uva).rgb;
"""


def component_pass(b, n: int, reader: str) -> str:
    """The code of the atlas pass that makes one light map per kernel component
    (``dt_tsd_component``, textures ``dt_tsd_comp<j>``, j < ``n``; ``reader``: who reads them),
    for the caller to place after :func:`~difftrans.render.tsd.shader_passes`."""
    code = [b.texture(f"tsd_comp{j}", f"component {j}'s blurred light map (float RGB, bilinear, "
                      "clamp to edge)", {"what": f"output of dt_tsd_component({j}) for this light",
                                         "filter": "bilinear", "address": "clamp to edge"}, inline=True)
            for j in range(n)]
    calls = "\n".join(f"    {'if' if j == 0 else 'else if'} (j == {j}) dt_tsd_blur_v{j}(ij, num, den);"
                      for j in range(n))
    code.append(b.r(COMPONENT, calls=calls))
    b.entry("dt_tsd_component", f"atlas pass 3b (per component j): texel -> that component's light "
                                f"map ({reader})")
    return "\n".join(code)


def _shader(b, t, p):
    o = t.options
    T = t.name
    b.need("depth")
    lookup = shader_lookup(b, t, p)
    b.vec(T, "transmission", "share of the light carried through the object, per channel")
    b.vec(T, "falloff", "falloff length l through the thickness per channel, mm")
    sig_max = np.asarray(kernel_components(p, o["kernel"])[0], np.float32).max(0)
    b.const("f3", b.upper(T, "sigma_max"), sig_max, "the widest component's sigma per channel, mm")
    b.const("float", b.upper(T, "trans_bias"), o["trans_bias"], "depth-map bias of the thickness, mm")
    b.texture("depth_uv", "translucent shadow map: atlas uv of the depth map's first hit (RG float, "
              "stored like dt_depth_map; 0 where nothing was hit)",
              {"what": "entry-point atlas uv per depth-map texel (RG32F)", "filter": "any (texelFetch)"})
    code = [shader_passes(b, t, p), b.r(ENTRY_UV)]
    J = int(np.asarray(kernel_components(p, o["kernel"])[0]).shape[0])
    if o["kernel"] == "gaussians":
        code.append(component_pass(b, J, "read by the translucent shadow map lookup"))
        texs = [f"dt_tsd_comp{j}" for j in range(J)]
    else:
        texs = [f"dt_{T}_light_map"]
    comps = "".join(b.r(COMPONENT_TERM, j=str(j), tex=texs[j], G=f"{GATE_SIGMAS:.1f}") for j in range(J))
    code.append(b.r(TERM, T=T, lookup=lookup, TB=b.upper(T, "trans_bias"), K=b.upper(T, "falloff"),
                    SMAX=b.upper(T, "sigma_max"),
                    comps=comps, A=b.upper(T, "albedo"), TAU=b.upper(T, "transmission")))
    b.code.append("\n".join(code))


def _fit_burley_transmission(curve: np.ndarray, ts: np.ndarray, d: np.ndarray):
    """Per-channel tint (least squares) of (tint/4)(e^{−e t/d} + 3e^{−e t/3d}) against ``curve``
    [T, 3], for e = 1 (HDRP: the profile's own d) and the best scalar e (Unreal's extinction
    scale): ((tint, rel. RMS error), (e, tint, rel. RMS error))."""
    def fit(e):
        h = 0.25 * (np.exp(-e * ts[:, None] / d) + 3.0 * np.exp(-e * ts[:, None] / (3.0 * d)))
        tint = (h * curve).sum(0) / np.maximum((h * h).sum(0), 1e-30)
        err = np.sqrt(((tint * h - curve) ** 2).mean(0)) / np.maximum(np.abs(curve).max(0), 1e-30)
        return tint, err

    best = min((fit(e) + (e,) for e in np.geomspace(1e-2, 1e2, 201)), key=lambda x: float(x[1].max()))
    return fit(1.0), (best[2], best[0], best[1])


def _engine(t, p):
    o = t.options
    eng, missing = TSD.engine(t, p)
    span = float(np.clip(3.0 * np.asarray(p.falloff, np.float64).max(), 1e-3, 1e4))
    ts = np.linspace(0.0, span, 64)
    curve = transmission_curve(p, o["kernel"], ts)
    d = np.maximum(np.asarray(eng["subsurface_profile"]["burley_d_mm"], np.float64), 1e-6)
    (tint, err), (e, tint_e, err_e) = _fit_burley_transmission(curve, ts, d)
    eng["tsm_transmission"] = {
        "transmission": rounded(p.transmission), "falloff_mm": rounded(p.falloff),
        "formula": "T(d) = tau sum_j w_j exp(-(k d)^2 / 2 sigma_j^2), k = sigma_max / falloff, d "
                   "the shadow-map thickness",
        "thickness_mm": [0.0, span], "exact": False,
        "unity_hdrp": {"transmission_mode": "Thick Object (shadow-map thickness)",
                       "transmission_tint": rounded(tint), "max_rel_rms_error": float(err.max()),
                       "note": "HDRP's thick transmission is the profile's Burley curve "
                               "(1/4)(e^{-t/d} + 3e^{-t/3d}) at its scattering distance d; the tint "
                               "is least-squares fitted to T(d) over the thickness span"},
        "unreal": {"transmission_tint_color": rounded(tint_e), "extinction_scale": float(e),
                   "max_rel_rms_error": float(err_e.max()),
                   "note": "Subsurface Profile transmission: the Burley curve with the thickness "
                           "scaled by ExtinctionScale, tinted by TransmissionTintColor (both fitted "
                           "to T(d))"}}
    missing.append("tsd_tsm: engines carry the light through the thickness with a profile curve "
                   "and the light at the exit point, not the blurred light map at the entry uv; "
                   "the transmission settings above fit only T(d) (errors given)")
    # the kernel's profile blocks (tsd's) get the fitted transmission in place of "none"
    blocks = eng.get("engines", {})
    how = "not quantified beyond T(d): the fit carries the blurred light at the entry point"
    hd = blocks.get("unity_hdrp_diffusion_profile")
    if isinstance(hd, dict) and "fields" in hd:
        hd["fields"] |= {
            "Transmission": field(True, True),
            "Transmission Mode": field("Thick Object", False, err=how,
                                       note="the shadow-map thickness, as the fit's depth map"),
            "Transmission Tint": field(tint, False, err=error(
                "relative RMS of tint (1/4)(e^(-t/d) + 3e^(-t/3d)) against the fitted T(t)", err))}
        hd["exact"] = False
    ue = blocks.get("unreal_subsurface_profile")
    if isinstance(ue, dict) and "fields" in ue:
        ue_err = error("relative RMS of the scaled Burley transmission against the fitted T(t)", err_e)
        ue["fields"] |= {"TransmissionTintColor": field(tint_e, False, err=ue_err),
                         "ExtinctionScale": field(float(e), False, err=ue_err)}
        ue["exact"] = False
    return eng, missing


def _gl(t) -> GLNeeds:
    o = t.options
    return GLNeeds(depth_map=True, shadow_ties=o["shadows"] and o["mix"], nearest_depth_ties=True,
                   texture_space=True, entry_uv=True, component_maps=o["kernel"] == "gaussians")


def _tsd_option(name: str) -> Option:
    return TSD.option(name)


#: the falloff length (mm) of a term nested from tsd: about the objects' radius here (no prior
#: there; at zero transmission it does not reach the image)
NEST_FALLOFF = 10.0


def _from_tsd(term: Term, parent: Term, p) -> GaussTSM | GaussiansTSM:
    """Zero transmission τ: the carried light τ·Σ(…) is 0 and the term is its texture-space
    diffusion, the parent's with its parameters (the same options: tsd's own code)."""
    mine = {k: v for k, v in term.options.items() if k != "trans_bias"}
    if mine != dict(parent.options):
        raise NestError(f"{term.name}: a tsd_tsm term takes a tsd term of its own tsd options "
                        f"{mine}, got {dict(parent.options)}.")
    return (GaussTSM if term.options["kernel"] == "gauss" else GaussiansTSM)(
        *p, jnp.zeros(3, jnp.float32), jnp.full((3,), NEST_FALLOFF, jnp.float32))


TSD_TSM = TermKind(
    name="tsd_tsm",
    summary="texture-space diffusion + translucent shadow map: light entering on the lit side "
            "carried through the depth map and diffused in texture space",
    source="d'Eon & Luebke, GPU Gems 3 ch. 14 (modified translucent shadow maps); Dachsbacher & "
           "Stamminger 2003",
    options=(Option("kernel", "gauss", "str", choices=TSM_KERNELS,
                    help="diffusion kernel (a sum of Gaussians)"),
             _tsd_option("n_gauss"), _tsd_option("mix"), _tsd_option("stretch"),
             Option("edge", "dilate", "str", choices=EDGES, help="chart edges"),
             _tsd_option("shadows"), BIAS_OPTION, _tsd_option("levels"),
             Option("trans_bias", SHADOW_BIAS, "float", lo=0.0, hi=100.0,
                    help="depth-map bias of the thickness, mm")),
    build=tsd_tsm_term, shader=_shader, engine=_engine, gl=_gl,
    nest={"tsd": Nesting(_from_tsd)})
