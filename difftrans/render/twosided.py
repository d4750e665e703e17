"""Two-sided wrap lighting for thin surfaces: Unreal Substrate's slab sub-surface type
``MSS_TwoSidedWrap`` ("approximation using wrap-lighting and handling thin surface (e.g.
foliage)", Unreal's ``EMaterialSubSurfaceType`` documentation), the Substrate form of the legacy
Two Sided Foliage shading model.

Epic's shader source (``SubstrateEvaluation.ush``, ``ShadingModels.ush`` ``TwoSidedBxDF``) is not
public, so this kind implements the documented behaviour as the legacy model is publicly
described: the lit side is energy-normalised wrap lighting, and light arriving from behind wraps
through the thin surface, tinted by a transmission colour and shaped by a GGX forward-scattering
lobe around the direction to the light seen through the surface:

    front = (albedo/π) · E · max((n·l + w)/(1 + w)², 0) · V          (Substrate's wrap; V: shadow
                                                                       map, lit side only)
    back  = T · E · max((−n·l + w)/(1 + w)², 0) · S(saturate(v·(−l)))
    S(c)  = α²/(π((c·α² − c)·c + 1)²)  (``lobe = ggx``: Unreal's D_GGX with a² = α², α = 0.6)
    S     = 1/π                       (``lobe = lambert``: the back side a Lambertian transmitter)

Unreal fixes the wrap at w = 0.5; here w is fitted **per channel** (the colour shift of wrap
lighting), so w = 0.5 in every channel is Unreal's exactly. The back term is not shadowed: a
shadow map reports a thin surface's back as occluded by the surface itself (Unreal gives
transmission its own shadow term).

This is one concept — wrap lighting with a transmitted back side — but it adds a parameter (the
transmission colour) and a view-dependent lobe, so it is its own kind, not a ``wrap`` variant.

Conventions: albedo, wrap and transmission colour in [0, 1] per RGB channel; E in W/mm²; output
[Hk, Wk, 3] radiance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from .constraints import Unit
from .diffuse import ALBEDO, BIAS_OPTION, albedo_guess, shadows_option
from .model import SHADOW_BIAS, Prior, front_visibility
from .numerics import dot, saturate
from .profiles import engine_block, error, field, rounded
from .term import GLNeeds, Nesting, Option, Param, Term, TermKind

__all__ = ["TwoSidedParams", "twosided_term", "wrap_lobes", "ggx_lobe", "LOBES", "TWOSIDED",
           "UNREAL_WRAP", "UNREAL_LOBE_ALPHA"]

LOBES = ("ggx", "lambert")
#: Unreal's fixed wrap of the (legacy foliage / Substrate two-sided) wrap lighting
UNREAL_WRAP = 0.5
#: the GGX α of Unreal's two-sided foliage scattering lobe (D_GGX with a² = 0.36)
UNREAL_LOBE_ALPHA = 0.6


class TwoSidedParams(NamedTuple):
    albedo: jax.Array  # [3] diffuse albedo of the lit side
    wrap: jax.Array  # [3] per-channel wrap w
    transmission: jax.Array  # [3] transmission colour of the back side


def wrap_lobes(n_dot_l, wrap):
    """(front, back) energy-normalised wrap max((±n·l + w)/(1 + w)², 0), broadcast per channel."""
    den = (1.0 + wrap) * (1.0 + wrap)
    return jnp.maximum((n_dot_l + wrap) / den, 0.0), jnp.maximum((wrap - n_dot_l) / den, 0.0)


def ggx_lobe(cos, alpha: float):
    """Unreal's D_GGX(a², c) = a²/(π((c·a² − c)·c + 1)²) at c = saturate(v·(−l)), a² = α²."""
    a2 = float(alpha) ** 2
    d = (cos * a2 - cos) * cos + 1.0
    return a2 / (jnp.pi * d * d)


def _guess(prior: Prior):
    albedo = albedo_guess(prior)
    # light spreads about a few Burley d past the terminator (as the wrap kind's guess)
    wrap = np.clip(3.0 * prior.burley_d / prior.radius, 0.02, 0.95)
    # what comes through crossed the surface twice (in, and out on the far side): albedo²
    trans = np.clip(np.asarray(albedo) ** 2, 0.02, 0.98)
    return TwoSidedParams(albedo, jnp.asarray(wrap, jnp.float32), jnp.asarray(trans, jnp.float32))


def twosided_term(lobe: str = "ggx", lobe_alpha: float = UNREAL_LOBE_ALPHA, shadows: bool = True,
                  bias: float = SHADOW_BIAS, name: str = "twosided") -> Term:
    """Two-sided wrap (see the module docstring).

    Args:
        lobe: ``ggx`` (Unreal's forward-scattering lobe) or ``lambert`` (1/π).
        lobe_alpha: GGX α of the lobe (Unreal: 0.6).
        shadows: shadow-map visibility of the lit side.
        bias: shadow-map depth bias, mm.
    """
    if lobe not in LOBES:
        raise FieldError("lobe", f"use one of {', '.join(LOBES)}, got {lobe!r}.")
    if not 0.0 < lobe_alpha <= 1.0:
        raise FieldError("lobe_alpha", f"the GGX alpha must be in (0, 1], got {lobe_alpha!r}.")
    cons = TwoSidedParams(
        ALBEDO, Param((3,), Unit(), "unitless", "per-channel wrap w (Unreal: 0.5 in every channel)"),
        Param((3,), Unit(), "unitless", "transmission colour of the back side, linear RGB (0..1)"))

    def render(p: TwoSidedParams, buffers, light, sh, aux=None):
        s = buffers.screen
        front, back = wrap_lobes(sh.n_dot_l, p.wrap)
        vis = front_visibility(buffers, light, bias, sh.n_dot_l) if shadows else 1.0
        if lobe == "ggx":
            scatter = ggx_lobe(saturate(dot(s.view, -sh.wi)), lobe_alpha)
        else:
            scatter = 1.0 / jnp.pi
        out = p.albedo / jnp.pi * front * vis + p.transmission * back * scatter
        return sh.mask * out * sh.irradiance

    return Term(spec=TWOSIDED, name=name, params=cons, init=_guess, render=render,
                passes=frozenset({"shadow_map"} if shadows else set()),
                options={"lobe": lobe, "lobe_alpha": lobe_alpha if lobe == "ggx" else 0.0,
                         "shadows": shadows, "bias": bias},
                shadow_bias=bias if shadows else None)


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _shader(b, t, p):
    o = t.options
    T = t.name
    b.vec(T, "albedo", "diffuse albedo of the lit side, linear RGB (0..1)")
    b.vec(T, "wrap", "per-channel wrap w (Unreal: 0.5)")
    b.vec(T, "transmission", "transmission colour of the back side, linear RGB (0..1)")
    b.const("float", b.upper(T, "bias"), o["bias"], "shadow-map depth bias, mm")
    vis = b.visibility(o["shadows"], b.upper(T, "bias"), front=True)
    if o["lobe"] == "ggx":
        b.const("float", b.upper(T, "lobe_a2"), float(o["lobe_alpha"]) ** 2,
                "GGX a^2 of the forward-scattering lobe (Unreal: 0.36)")
        scatter = b.r("""\
    float c = $saturate(dot(s.view, -inc.wi));
    float A2 = ${A2};
    float dd = (c * A2 - c) * c + 1.0;
    float scatter = A2 / (DT_PI * dd * dd);
""", A2=b.upper(T, "lobe_a2"))
    else:
        scatter = "    float scatter = 1.0 / DT_PI;\n"
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // two-sided wrap (Unreal Substrate MSS_TwoSidedWrap): E [albedo/pi max((n.l + w)/(1 + w)^2, 0) V
    //                                                       + T max((w - n.l)/(1 + w)^2, 0) S]
    float nl = dot(s.normal, inc.wi);
    $f3 w = ${W};
    $f3 den = ($v3(1.0) + w) * ($v3(1.0) + w);
    $f3 front = max(($v3(nl) + w) / den, $v3(0.0));
    $f3 back = max((w - $v3(nl)) / den, $v3(0.0));
${scatter}    return (${A} / DT_PI * front * $vis + ${TR} * back * scatter) * inc.irradiance;
}
""", T=T, W=b.upper(T, "wrap"), A=b.upper(T, "albedo"), TR=b.upper(T, "transmission"),
        vis=vis, scatter=scatter))


def wrap_error(w, w_ref: float = UNREAL_WRAP) -> np.ndarray:
    """[3] the largest |f_w − f_ref| of the energy-normalised wrap over n·l ∈ [−1, 1], relative to
    f_w's peak 1/(1 + w): the radiance error of exporting w as the engine's fixed wrap."""
    x = np.linspace(-1.0, 1.0, 2001)[:, None]
    w = np.asarray(w, np.float64)[None, :]
    f = np.maximum((x + w) / (1.0 + w) ** 2, 0.0)
    g = np.maximum((x + w_ref) / (1.0 + w_ref) ** 2, 0.0)
    return np.abs(f - g).max(0) * (1.0 + w[0])


def _engine(t, p):
    o = t.options
    w = np.asarray(p.wrap, np.float64)
    err = wrap_error(w)
    wrap_exact = bool(np.all(err < 1e-6))
    lobe_exact = o["lobe"] == "ggx" and abs(float(o["lobe_alpha"]) - UNREAL_LOBE_ALPHA) < 1e-9
    slab = {
        "SubSurfaceType": {"value": "MSS_TwoSidedWrap", "exact": True},
        "DiffuseAlbedo": {"value": rounded(p.albedo), "exact": wrap_exact,
                          "error": "exact as a colour; the lit side's wrap differs (see wrap)"},
        "wrap": {"value": rounded(w), "engine_value": UNREAL_WRAP, "exact": wrap_exact,
                 "max_rel_error": rounded(err),
                 "note": "Unreal's two-sided wrap is fixed at 0.5; error = max over n.l of the "
                         "wrap-function difference relative to its peak, per channel"},
        "SubsurfaceColor": {"value": rounded(p.transmission), "exact": wrap_exact and lobe_exact,
                            "via": "legacy Two Sided Foliage SubsurfaceColor; Substrate's legacy "
                                   "conversion turns it into the slab's SSSMFP (not reproduced here)",
                            "lobe": {"kind": o["lobe"], "alpha": o["lobe_alpha"] or None,
                                     "engine": f"ggx alpha {UNREAL_LOBE_ALPHA}"}},
    }
    missing = []
    if not wrap_exact:
        missing.append("twosided: the fitted per-channel wrap has no Unreal setting (fixed 0.5); "
                       "the slab's max relative error is given per channel")
    if not lobe_exact:
        missing.append(f"twosided: the back lobe ({o['lobe']}) is not Unreal's GGX alpha "
                       f"{UNREAL_LOBE_ALPHA} scattering lobe; use the exported shader")
    werr = error("max |wrap(n.l; w) - wrap(n.l; 0.5)| / peak over n.l in [-1, 1], per channel", err)
    lobe_err = (None if lobe_exact else
                f"not quantified: the fitted back lobe ({o['lobe']}, alpha {o['lobe_alpha']}) is not "
                f"Unreal's GGX alpha {UNREAL_LOBE_ALPHA} scattering lobe")
    block = {"SubSurfaceType": field("MSS_TwoSidedWrap", True),
             "DiffuseAlbedo": field(p.albedo, wrap_exact, err=werr,
                                    note="the lit side under Substrate's fixed wrap 0.5"),
             "SSSMFP": field(None, False, unit="cm", err=(
                 "not computed: Substrate's legacy conversion derives the slab's mean free path "
                 "from the Two Sided Foliage SubsurfaceColor (= the fitted transmission colour, "
                 "exact there" + ("" if lobe_exact and wrap_exact else ", up to the wrap and lobe")
                 + "); that conversion is not public"),
                 note=f"legacy input: SubsurfaceColor = {rounded(p.transmission)}")}
    if lobe_err:
        block["SubSurfaceType"] = field("MSS_TwoSidedWrap", False, err=lobe_err)
    engines = {"unreal_substrate_slab": engine_block(
        "unreal_substrate_slab", block, derived="fitted two-sided wrap",
        notes=["set the legacy Two Sided Foliage shading model (BaseColor = DiffuseAlbedo, "
               "SubsurfaceColor = the transmission colour) and let Substrate convert it"]),
        "unreal_subsurface_profile": "a two-sided wrap is a shading model (Two Sided Foliage / "
                                     "Substrate TwoSidedWrap), not a Subsurface Profile",
        "unreal_separable_profile": "a two-sided wrap is not a diffusion profile",
        "unity_hdrp_diffusion_profile": "HDRP's thin-object transmission is a Burley profile of a "
                                        "baked thickness, not a wrapped back side with a GGX lobe",
        "filament_material": "Filament's subsurface model has a different back-side term "
                             "(see the filament model)",
        "godot4_base_material": "Godot's wrap is one scalar for both sides of the front term; it "
                                "has no wrapped back side",
        "gltf": "KHR_materials_diffuse_transmission is a Lambertian back side without the wrap or "
                "the forward lobe"}
    return ({"twosided": {"albedo": rounded(p.albedo), "wrap": rounded(w),
                          "transmission": rounded(p.transmission), "lobe": o["lobe"],
                          "unreal_substrate_slab": slab},
             "engines": engines}, missing)


def _wrap_of_ramp(ramp, x):
    """(albedo [3], wrap [3]) of the energy-normalised wrap a·max((x + w)/(1 + w)², 0) that
    fits a baked ramp [K, 3] at its texels x [K, 1]: a least-squares line through the texels
    above zero (its zero crossing −w, its slope a/(1 + w)²), clipped to the constraints; a ramp
    that does not rise gets w = 1 and the albedo of its mean (a/4 over n·l ∈ [−1, 1])."""
    on = (ramp > 1e-6 * jnp.max(ramp, axis=0, keepdims=True)).astype(ramp.dtype)
    n = jnp.maximum(jnp.sum(on, axis=0), 1.0)
    xm = jnp.sum(on * x, axis=0) / n
    ym = jnp.sum(on * ramp, axis=0) / n
    sxy = jnp.sum(on * (x - xm) * (ramp - ym), axis=0)
    sxx = jnp.sum(on * (x - xm) ** 2, axis=0)
    rises = (sxx > 0) & (sxy > 0)
    slope = jnp.where(rises, sxy / jnp.maximum(sxx, 1e-30), 1.0)
    wrap = jnp.where(rises, jnp.clip(ym / slope - xm, 0.0, 1.0), 1.0)
    albedo = jnp.where(rises, slope * (1.0 + wrap) ** 2, 4.0 * jnp.mean(ramp, axis=0))
    return jnp.clip(albedo, 0.0, 1.0), wrap


def _from_wrap(term: Term, parent: Term, p) -> TwoSidedParams:
    """A black transmission colour (the back term is 0) leaves the front lobe, the energy-
    normalised wrap max((n·l + w)/(1 + w)², 0) with the same lit-side shadow: the ``energy`` wrap
    with the same albedo and wrap exactly; the plain ``wrap`` variant, max((n·l + w)/(1 + w), 0),
    with albedo·(1 + w) (exact while that is ≤ 1, clipped to 1 beyond); a baked ramp through a
    least-squares line (:func:`_wrap_of_ramp`)."""
    o = parent.options
    if o["variant"] == "baked":
        ramp = jnp.asarray(p.ramp, jnp.float32)
        x = jnp.linspace(-1.0, 1.0, ramp.shape[0])[:, None]
        albedo, wrap = _wrap_of_ramp(ramp, x)
    else:
        albedo, wrap = jnp.asarray(p.albedo, jnp.float32), jnp.asarray(p.wrap, jnp.float32)
        if o["variant"] == "wrap":
            albedo = jnp.minimum(albedo * (1.0 + wrap), 1.0)
    return TwoSidedParams(albedo, wrap, jnp.zeros(3, jnp.float32))


TWOSIDED = TermKind(
    name="twosided",
    summary="two-sided wrap: per-channel wrap on the lit side, a transmission colour wrapping "
            "through from behind",
    source="Unreal Substrate slab SubSurfaceType MSS_TwoSidedWrap (legacy Two Sided Foliage), "
           "from its documented behaviour",
    options=(Option("lobe", "ggx", "str", choices=LOBES,
                    help="back-side lobe: ggx (Unreal's forward scattering) | lambert"),
             Option("lobe_alpha", UNREAL_LOBE_ALPHA, "float", lo=0.01, hi=1.0,
                    help="GGX alpha of the back-side lobe (Unreal: 0.6)"),
             shadows_option(), BIAS_OPTION),
    build=twosided_term, shader=_shader, engine=_engine,
    gl=lambda t: GLNeeds(shadow_ties=t.options["shadows"]),
    nest={"wrap": Nesting(_from_wrap, exact=False, note=(
        "exact from the energy-normalised wrap (the two-sided front lobe); from the plain wrap "
        "variant only where albedo (1 + w) <= 1 (the albedo is clipped to 1 beyond), from a baked "
        "ramp through a fitted line"))})
