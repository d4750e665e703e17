"""Front-lit diffuse term kinds: Lambert (the "no diffusion" baseline) and wrap lighting.

* ``lambert``: L = (albedo/π) · E · max(n·l, 0) · V (V: shadow-map visibility when ``shadows``).
* ``wrap`` (the seed's lighting-function trick; Green, GDC 2004), with a **per-channel** wrap
  w_rgb (the colour shift):
  ``wrap``:   L = (albedo/π) · E · max((n·l + w)/(1 + w), 0)
  ``energy``: L = (albedo/π) · E · max((n·l + w)/(1 + w)², 0) (energy-normalised: the cosine-
  weighted integral over the sphere of directions equals Lambert's for every w)
  ``baked``:  L = (1/π) · E · ramp(n·l), a K-texel RGB ramp over n·l ∈ [−1, 1] (the "bake the
  function into a texture" variant; albedo folded in, non-decreasing in n·l).
  w = 0 is exactly Lambert; w = 1 lights the whole sphere. With ``shadows`` the shadow map
  attenuates only the side facing the light (n·l > 0): the wrapped zone past the terminator is
  what the trick adds, and a shadow map would report it as self-occluded.

Conventions: albedo and wrap in [0, 1] per RGB channel; E in W/mm²; output [Hk, Wk, 3] radiance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError, InputError
from .constraints import MonotoneIncreasing, Unit
from .model import SHADOW_BIAS, Prior, front_visibility, screen_visibility
from .profiles import ENGINES, engine_block, error, field, gltf_block, opaque_blocks, wrap_fit
from .ramps import ramp_lookup, ramp_positions
from .term import Axis, GLNeeds, Nesting, Option, Param, Term, TermKind

__all__ = ["AlbedoParams", "WrapParams", "RampParams", "lambert_term", "wrap_term",
           "wrap_function", "albedo_guess", "WRAP_VARIANTS", "LAMBERT", "WRAP", "BIAS_OPTION",
           "shadows_option"]

WRAP_VARIANTS = ("wrap", "energy", "baked")
ALBEDO = Param((3,), Unit(), "unitless", "diffuse albedo, linear RGB")


class AlbedoParams(NamedTuple):
    albedo: jax.Array  # [3] diffuse albedo in (0, 1)


class WrapParams(NamedTuple):
    albedo: jax.Array  # [3] in (0, 1)
    wrap: jax.Array  # [3] per-channel wrap w in (0, 1)


class RampParams(NamedTuple):
    ramp: jax.Array  # [K, 3] baked lighting function values (albedo folded in), ≥ 0


def wrap_function(n_dot_l, wrap, variant: str = "wrap"):
    """The wrap lighting function f(n·l; w) (broadcasts n·l [..., 1] against w [3])."""
    if variant == "wrap":
        return jnp.maximum((n_dot_l + wrap) / (1.0 + wrap), 0.0)
    if variant == "energy":
        return jnp.maximum((n_dot_l + wrap) / (1.0 + wrap) ** 2, 0.0)
    raise ValueError(f"wrap variant: use one of {WRAP_VARIANTS}, got {variant!r}.")


def albedo_guess(prior: Prior) -> jnp.ndarray:
    """[3] the dipole diffuse albedo of the prior's material, clipped to (0.02, 0.98)."""
    return jnp.asarray(np.clip(prior.material.diffuse_albedo, 0.02, 0.98), jnp.float32)


def _wrap_guess(prior: Prior) -> jnp.ndarray:
    # light spreads about a few Burley d beyond the terminator: w grows with d / radius
    return jnp.asarray(np.clip(3.0 * prior.burley_d / prior.radius, 0.02, 0.95), jnp.float32)


def lambert_term(shadows: bool = True, bias: float = SHADOW_BIAS, name: str = "lambert") -> Term:
    """Lambert diffuse with an RGB albedo (and shadow-map self-shadowing when ``shadows``)."""

    def render(p: AlbedoParams, buffers, light, sh, aux=None):
        vis = screen_visibility(buffers, light, bias) if shadows else 1.0
        return sh.mask * (p.albedo / jnp.pi) * sh.irradiance * jnp.maximum(sh.n_dot_l, 0.0) * vis

    return Term(spec=LAMBERT, name=name, params=AlbedoParams(ALBEDO),
                init=lambda prior: AlbedoParams(albedo_guess(prior)), render=render,
                passes=frozenset({"shadow_map"} if shadows else set()),
                options={"shadows": shadows, "bias": bias}, linear=True,
                shadow_bias=bias if shadows else None)


def wrap_term(variant: str = "wrap", ramp_size: int = 16, shadows: bool = True,
              bias: float = SHADOW_BIAS, name: str = "wrap") -> Term:
    """Wrap lighting with a per-channel wrap (``wrap``/``energy``) or a baked RGB ramp (``baked``)."""
    if variant not in WRAP_VARIANTS:
        raise InputError(f"wrap variant: use one of {WRAP_VARIANTS}, got {variant!r}.")
    if variant == "baked" and ramp_size < 2:
        raise FieldError("ramp_size", f"a baked wrap ramp needs >= 2 texels, got {ramp_size}.")
    passes = frozenset({"shadow_map"} if shadows else set())

    if variant == "baked":
        def init(prior):
            x = ramp_positions(ramp_size, -1.0, 1.0)[:, None]
            f = wrap_function(x, _wrap_guess(prior), "wrap") * albedo_guess(prior)
            return RampParams(jnp.maximum(f, 1e-3))

        def render(p: RampParams, buffers, light, sh, aux=None):
            vis = front_visibility(buffers, light, bias, sh.n_dot_l) if shadows else 1.0
            f = ramp_lookup(p.ramp, sh.n_dot_l[..., 0], -1.0, 1.0)
            return sh.mask * f / jnp.pi * sh.irradiance * vis

        ramp = Param((ramp_size, 3), MonotoneIncreasing(), "unitless",
                     "baked wrap lighting f(n.l), albedo folded in (radiance = f/pi * E)",
                     axes=(Axis("n_dot_l", "cosine", -1.0, 1.0),))
        return Term(spec=WRAP, name=name, params=RampParams(ramp), init=init, render=render,
                    passes=passes, options={"variant": variant, "ramp_size": ramp_size,
                                            "shadows": shadows, "bias": bias}, linear=True,
                    shadow_bias=bias if shadows else None)

    def render(p: WrapParams, buffers, light, sh, aux=None):
        vis = front_visibility(buffers, light, bias, sh.n_dot_l) if shadows else 1.0
        f = wrap_function(sh.n_dot_l, p.wrap, variant)
        return sh.mask * (p.albedo / jnp.pi) * sh.irradiance * f * vis

    wrap = Param((3,), Unit(), "unitless",
                 "per-channel wrap w (0 = Lambert, 1 = wraps the whole sphere)")
    return Term(spec=WRAP, name=name, params=WrapParams(ALBEDO, wrap),
                init=lambda prior: WrapParams(albedo_guess(prior), _wrap_guess(prior)),
                render=render, passes=passes,
                options={"variant": variant, "shadows": shadows, "bias": bias},
                shadow_bias=bias if shadows else None)


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _lambert_shader(b, t, p):
    o = t.options
    b.vec(t.name, "albedo", "diffuse albedo, linear RGB (0..1)")
    b.const("float", b.upper(t.name, "bias"), o["bias"], "shadow-map depth bias, mm")
    vis = b.visibility(o["shadows"], b.upper(t.name, "bias"))
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // Lambert: (albedo / pi) E max(n.l, 0) V
    float nl = dot(s.normal, inc.wi);
    return ${A} / DT_PI * inc.irradiance * (max(nl, 0.0) * $vis);
}
""", T=t.name, A=b.upper(t.name, "albedo"), vis=vis))


def _wrap_shader(b, t, p):
    o = t.options
    variant = o["variant"]
    b.const("float", b.upper(t.name, "bias"), o["bias"], "shadow-map depth bias, mm")
    vis = b.visibility(o["shadows"], b.upper(t.name, "bias"), front=True)
    if variant == "baked":
        f = b.lookup(f"{t.name}.ramp", "nl", "-1.0", "1.0")
        b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // baked wrap: ramp(n.l) / pi * E * V, ramp over n.l in [-1, 1] (albedo folded in)
    float nl = dot(s.normal, inc.wi);
    $f3 f = ${f};
    return f / DT_PI * inc.irradiance * $vis;
}
""", T=t.name, f=f, vis=vis))
        return
    b.vec(t.name, "albedo", "diffuse albedo, linear RGB (0..1)")
    b.vec(t.name, "wrap", "per-channel wrap w: 0 = Lambert, 1 = light wraps the whole sphere")
    den = "(1.0 + w)" if variant == "wrap" else "((1.0 + w) * (1.0 + w))"
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // wrap lighting (${variant}): (albedo / pi) E max((n.l + w) / $den, 0) V, per channel
    float nl = dot(s.normal, inc.wi);
    $f3 w = ${W};
    $f3 f = max(($v3(nl) + w) / $den, $v3(0.0));
    return ${A} / DT_PI * inc.irradiance * f * $vis;
}
""", T=t.name, A=b.upper(t.name, "albedo"), W=b.upper(t.name, "wrap"), den=den, vis=vis,
        variant=variant))


def _rgb(x) -> list:
    return np.round(np.asarray(x, np.float64), 9).tolist()


def _lambert_engine(t, p):
    return {"lambert": {"base_color_linear": _rgb(p.albedo), "exact": True},
            "engines": opaque_blocks(p.albedo)}, []


#: why a wrap term has no block in these engines
_WRAP_NO_PROFILE = ("wrap lighting is a lighting function, not a diffusion profile: the engine's "
                    "subsurface settings blur or transmit light instead")
_WRAP_REASONS = {
    "unreal_subsurface_profile": _WRAP_NO_PROFILE,
    "unreal_separable_profile": _WRAP_NO_PROFILE,
    "unity_hdrp_diffusion_profile": "HDRP Lit has no wrap lighting (Diffuse Power raises the "
                                    "cosine to a power, it does not wrap past the terminator)",
    "unreal_substrate_slab": "Substrate's MSS_Wrap derives its wrap from the slab's SSS MFP in "
                             "engine code that is not publicly documented; no input sets a wrap "
                             "amount",
}


def _wrap_blocks(t, p) -> dict:
    """Godot's DIFFUSE_LAMBERT_WRAP (w = roughness) and Filament's cloth wrap (w = 0.5), each
    with one scalar wrap fitted to the per-channel one and the colour scale folded into albedo."""
    variant = t.options["variant"]
    albedo = np.asarray(p.albedo, np.float64)
    metric = "max over n.l of |engine - fitted wrap function| / its peak, per channel"
    w_g, k_g, e_g = wrap_fit(p.wrap, variant)
    g_exact = bool(np.all(e_g < 1e-6))
    g_err = error(metric, e_g)
    godot = engine_block("godot4_base_material", {
        "diffuse_mode": field("DIFFUSE_LAMBERT_WRAP", True),
        "roughness": field(w_g, g_exact, err=g_err,
                           note="Godot's wrap is max(0, (n.l + roughness)/(1 + roughness)^2) (brdf_inc "
                                "Diffuse_Lambert_Wrap); roughness also widens the GGX specular"),
        "albedo_color": field(albedo * k_g, g_exact, err=g_err,
                              note="albedo times the colour scale of the fitted wrap"),
        "metallic": field(0.0, True),
        "subsurf_scatter_enabled": field(False, True, overridable=True)},
        derived=f"one scalar wrap fitted to the per-channel wrap (variant {variant})")
    w_f, k_f, e_f = wrap_fit(p.wrap, variant, 0.5)
    f_exact = bool(np.all(e_f < 1e-6))
    f_err = error(metric, e_f)
    filament = engine_block("filament_material", {
        "shadingModel": field("cloth", True),
        "baseColor": field(albedo * k_f, f_exact, err=f_err,
                           note="cloth diffuse = baseColor/pi Fd_Wrap(n.l, 0.5) saturate(subsurfaceColor "
                                "+ n.l) (shading_model_cloth.fs): the wrap is fixed at 0.5"),
        "subsurfaceColor": field([1.0, 1.0, 1.0], True, note="white: saturate(1 + n.l) = 1"),
        "sheenColor": field([0.0, 0.0, 0.0], True, note="no cloth specular (the fit has none)")},
        derived=f"Filament's fixed cloth wrap 0.5 against the per-channel wrap (variant {variant})",
        notes=["Filament attenuates the whole wrapped term by the shadow; the fit shadows the lit "
               "side only" if t.options["shadows"] else "no shadows in the fit"])
    _, k_l, e_l = wrap_fit(p.wrap, variant, 0.0)
    gltf = gltf_block(albedo * k_l, reflectance_exact=bool(np.all(e_l < 1e-6)),
                      reflectance_err=error(metric.replace("engine", "Lambert"), e_l),
                      derived="Lambert (glTF's diffuse) fitted to the wrap function")
    return {"godot4_base_material": godot, "filament_material": filament, "gltf": gltf,
            **_WRAP_REASONS}


def _wrap_engine(t, p):
    if t.options["variant"] == "baked":
        reason = "a free-form baked n.l ramp; no engine parameter takes it"
        return ({"engines": dict.fromkeys(ENGINES, reason)},
                ["wrap (baked): a free-form n.l ramp; no engine parameter takes it "
                 "(use the exported shader and wrap_ramp texture)"])
    return ({"wrap": {"base_color_linear": _rgb(p.albedo), "wrap": _rgb(p.wrap),
                      "variant": t.options["variant"]},
             "engines": _wrap_blocks(t, p)},
            ["wrap: engines have no per-channel wrap-lighting parameter (it is not a diffusion "
             "profile); Godot and Filament take one scalar wrap (errors in engines), otherwise "
             "use the exported shader"])


def shadows_option(default: bool = True) -> Option:
    return Option("shadows", default, "bool", help="shadow-map visibility")


#: shadow-map / depth-map bias, mm (objects here are ~10 mm)
BIAS_OPTION = Option("bias", SHADOW_BIAS, "float", lo=0.0, hi=100.0, help="shadow-map depth bias, mm")


# ---------------------------------------------------------------------------------------------
# nesting: wrap lighting contains Lambert
# ---------------------------------------------------------------------------------------------


def _wrap_from_lambert(term: Term, parent: Term, p: AlbedoParams):
    """Wrap at w = 0 is Lambert: max((n·l + 0)/1, 0) = max(n·l, 0) in both variants, and the
    lit-side shadow equals Lambert's, which is 0 wherever n·l ≤ 0; a baked ramp holds
    albedo·max(n·l, 0) at its texels (exact between them when a texel sits at n·l = 0: an odd
    ``ramp_size``)."""
    if term.options["variant"] == "baked":
        x = ramp_positions(term.options["ramp_size"], -1.0, 1.0)[:, None]
        return RampParams(jnp.maximum(x, 0.0) * jnp.asarray(p.albedo, jnp.float32)[None, :])
    return WrapParams(jnp.asarray(p.albedo, jnp.float32), jnp.zeros(3, jnp.float32))


LAMBERT = TermKind(
    name="lambert", summary="Lambert diffuse, RGB albedo (the opaque baseline)",
    source="Lambert's cosine law; shadow mapping with 2×2 PCF",
    options=(shadows_option(), BIAS_OPTION),
    build=lambert_term, shader=_lambert_shader, engine=_lambert_engine,
    gl=lambda t: GLNeeds(shadow_ties=t.options["shadows"]))

WRAP = TermKind(
    name="wrap", summary="wrap lighting with a per-channel wrap (or a baked n·l ramp)",
    source="Green, GDC 2004 (NVIDIA, the seed talk): wrap lighting with colour shift",
    options=(Option("variant", "wrap", "str", choices=WRAP_VARIANTS, help="wrap function"),
             Option("ramp_size", 16, "int", lo=2, hi=256, help="texels of the baked ramp"),
             shadows_option(), BIAS_OPTION),
    build=wrap_term, shader=_wrap_shader, engine=_wrap_engine,
    gl=lambda t: GLNeeds(shadow_ties=t.options["shadows"]),
    nest={"lambert": Nesting(_wrap_from_lambert, exact=False, note=(
        "exact for the wrap and energy variants (w = 0) and a baked ramp with an odd ramp_size; "
        "an even ramp has no texel at n.l = 0, so its linear interpolation cannot bend there"))})
